"""Building a formation: work per arm shape, not per arm; the initial state in one write; the twin
started without a context of the interpreted diagram."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim.compile import compile_formation
from flexform_drake.sim.diagram import add_formation, build_formation_diagram
from flexform_drake.systems import symbolic
from flexform_drake.systems.controller import LocalFormation


def test_the_symbolic_work_is_done_once_per_arm_shape():
    scenario = triangulated_strip(64, num_underactuated=3)
    locals_ = [LocalFormation.from_scenario(scenario, i) for i in range(scenario.num_manipulators)]
    shapes = [symbolic.controller_shape(local) for local in locals_]
    repeated = {s for s in shapes if shapes.count(s) > 1}
    # One expression set per repeated shape (bases as variables), one per shape seen once (bases as constants).
    expected_controllers = len(repeated) + sum(1 for s in shapes if s not in repeated)
    expected_plants = len({(symbolic.ArmShape.of(m), None) for m in scenario.manipulators})
    symbolic.controller_expressions.cache_clear()
    symbolic.plant_expressions.cache_clear()
    build_formation_diagram(scenario)
    assert symbolic.controller_expressions.cache_info().misses == expected_controllers < 20
    assert symbolic.plant_expressions.cache_info().misses == expected_plants == 3
    build_formation_diagram(scenario)  # a second team of the same shapes derives nothing
    assert symbolic.controller_expressions.cache_info().misses == expected_controllers
    assert symbolic.plant_expressions.cache_info().misses == expected_plants


@pytest.mark.parametrize("implementation", ["symbolic", "python"])
def test_set_initial_state_writes_every_arm_at_once(case2, implementation, rng):
    handles = build_formation_diagram(case2, implementation=implementation)
    context = handles.diagram.CreateDefaultContext()
    x = rng.normal(size=context.num_continuous_states())
    context.SetContinuousState(x)
    handles.set_initial_state(context)
    after = context.get_continuous_state_vector().CopyToVector()
    layout = handles.state_layout
    np.testing.assert_array_equal(layout.states(after), case2.initial_state.reshape(-1, 4))
    np.testing.assert_array_equal(layout.dissipated(after), layout.dissipated(x))  # W_i untouched
    for plant, m in zip(handles.plants, case2.manipulators):
        np.testing.assert_array_equal(plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context)),
                                      np.concatenate([m.q0, m.v0]))


def test_set_initial_state_in_a_callers_diagram(case2):
    builder = DiagramBuilder()
    handles = add_formation(builder, case2)
    diagram = builder.Build()  # the caller's own build: handles.diagram stays None
    context = diagram.CreateDefaultContext()
    context.SetContinuousState(np.zeros(context.num_continuous_states()))
    handles.set_initial_state(context)
    for plant, m in zip(handles.plants, case2.manipulators):
        np.testing.assert_array_equal(plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context)),
                                      np.concatenate([m.q0, m.v0]))


class _NoContexts:
    """Stands in for the interpreted diagram once the twin is made: any context made of it fails."""

    def __init__(self, diagram):
        self._diagram = diagram

    def CreateDefaultContext(self):
        raise AssertionError("a context of the interpreted diagram was made")

    def __getattr__(self, name):
        return getattr(self._diagram, name)


@pytest.mark.parametrize("disturbances", [None, {"camera_noise": 0.001, "camera_rate": 40.0}], ids=["paper", "camera"])
def test_the_twin_starts_without_a_context_of_the_interpreted_diagram(case2, disturbances):
    handles = build_formation_diagram(case2, disturbances=disturbances)
    context = handles.diagram.CreateDefaultContext()
    handles.set_initial_state(context)
    expected = context.get_continuous_state_vector().CopyToVector()
    twin = compile_formation(handles)
    real = handles.diagram
    handles.diagram = _NoContexts(real)
    try:
        twin_context = twin.diagram.CreateDefaultContext()
        twin.set_initial_state(twin_context)
    finally:
        handles.diagram = real
    np.testing.assert_array_equal(twin.system.GetMyContextFromRoot(twin_context).get_continuous_state_vector()
                                  .CopyToVector(), expected)
    for kept in twin.system.wiring.kept:  # the cameras' holds filled and noise seeded as in the diagram
        mine = kept.clone.GetMyContextFromRoot(twin_context)
        theirs = kept.original.GetMyContextFromRoot(context)
        for group in range(theirs.num_discrete_state_groups()):
            np.testing.assert_array_equal(mine.get_discrete_state(group).CopyToVector(),
                                          theirs.get_discrete_state(group).CopyToVector())
