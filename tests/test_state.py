"""The named views of the state: ArmState, positions/velocities, and a built diagram's StateLayout."""

import numpy as np
import pytest

from flexform_drake.model.state import (
    ARM_STATE_SIZE,
    ArmSlot,
    ArmState,
    CameraMeasurement,
    StateLayout,
    measured_end,
    measured_mid,
    positions,
    velocities,
)
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.systems.lyapunov import state_layout


def test_arm_state_names_the_four_entries_in_order():
    s = ArmState(np.array([0.1, 0.2, 0.3, 0.4]))
    assert (s.q1, s.q2, s.v1, s.v2) == (0.1, 0.2, 0.3, 0.4)
    assert ARM_STATE_SIZE == 4


def test_positions_and_velocities_split_stacked_states():
    states = np.arange(24.0).reshape(3, 2, 4)
    np.testing.assert_array_equal(positions(states), states[..., :2])
    np.testing.assert_array_equal(velocities(states), states[..., 2:])


def test_layout_reads_states_and_dissipation_from_vectors_and_stacks():
    layout = StateLayout(((4, 0), (10, 1)))
    x = np.arange(14.0)
    np.testing.assert_array_equal(layout.states(x), [[4, 5, 6, 7], [10, 11, 12, 13]])
    np.testing.assert_array_equal(layout.dissipated(x), [0, 1])
    np.testing.assert_array_equal(layout.velocity_indices, [6, 7, 12, 13])
    stacked = np.stack([x, x + 100])
    assert layout.states(stacked).shape == (2, 2, 4)
    assert [tuple(slot) for slot in layout] == [(4, 0), (10, 1)]
    assert layout[1] == ArmSlot(state=10, dissipated=1)


def test_arm_view_writes_through_to_the_state_vector():
    layout = StateLayout(((0, 4),))
    x = np.zeros(5)
    layout.arm(x, 0).v2 = 7.0
    assert x[3] == 7.0


@pytest.mark.parametrize("case", [2, 3])
def test_state_layout_of_a_built_diagram_finds_each_plant(case):
    sc = paper_case(case)
    handles = build_formation_diagram(sc)
    layout = state_layout(handles)
    context = handles.diagram.CreateDefaultContext()
    x = np.random.default_rng(case).normal(size=context.num_continuous_states())
    context.SetContinuousState(x)
    for plant, arm in zip(handles.plants, layout.states(x), strict=True):
        np.testing.assert_array_equal(plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context)), arm)


def test_camera_measurement_names_end_effector_then_mid_joint():
    m = np.array([1.0, 2.0, 3.0, 4.0])
    view = CameraMeasurement(m)
    assert (view.end_x, view.end_y, view.mid_x, view.mid_y) == (1.0, 2.0, 3.0, 4.0)
    np.testing.assert_array_equal(measured_end(m), [1.0, 2.0])
    np.testing.assert_array_equal(measured_mid(np.stack([m, m])), [[3.0, 4.0], [3.0, 4.0]])


def test_the_camera_port_matches_the_named_view(case2):
    handles = build_formation_diagram(case2)
    context = handles.diagram.CreateDefaultContext()
    plant = handles.plants[2]
    measurement = plant.GetOutputPort("camera_measurement").Eval(plant.GetMyContextFromRoot(context))
    sub = plant.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(measured_end(measurement), plant.GetOutputPort("end_effector_position").Eval(sub))
    np.testing.assert_array_equal(measured_mid(measurement), plant.GetOutputPort("mid_joint_position").Eval(sub))
