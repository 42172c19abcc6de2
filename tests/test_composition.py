"""Composing one's own diagram around the formation: what the compiled twin keeps and compiles.

An external torque on a plant (``external_torque``): unconnected it reads zero; driven by a
constant it is compiled into the twin; driven by a system the twin keeps as it is (a Sine), it
enters through the twin's external input. Each twin's derivatives equal its diagram's.
"""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, Sine
from twin_checks import assert_derivatives_equal

from flexform_drake.sim.diagram import add_formation, build_formation_diagram
from flexform_drake.sim.loop import external_torques_wired, outside_loop_inputs
from flexform_drake.sim.simulation import simulate

PUSH = np.array([0.0, 0.4])  # N m on the joints of manipulator 3 (Case 2: AP, elbow passive)
ARM = 2


def _pushed(scenario, push_system=None, arm=ARM):
    builder = DiagramBuilder()
    handles = add_formation(builder, scenario)
    if push_system is not None:
        push = builder.AddNamedSystem("push", push_system)
        builder.Connect(push.get_output_port(0), handles.plants[arm].GetInputPort("external_torque"))
    return handles.build(builder)


def test_case2_arm3_has_a_passive_elbow(case2):
    assert case2.manipulators[ARM].passive_joints == (1,)


def test_unconnected_external_torque_compiles_as_zero(case2, rng):
    handles = _pushed(case2)
    twin = assert_derivatives_equal(handles, rng)
    assert not twin.system.wiring.inputs  # nothing kept: the zeros are constants of the C function


def test_constant_push_is_compiled_into_the_twin(case2, rng):
    handles = _pushed(case2, ConstantVectorSource(PUSH))
    twin = assert_derivatives_equal(handles, rng)
    assert not twin.system.wiring.inputs
    free = assert_derivatives_equal(_pushed(case2), rng, samples=1)
    x = twin.initial_state()
    context, free_context = twin.diagram.CreateDefaultContext(), free.diagram.CreateDefaultContext()
    twin.system.GetMyMutableContextFromRoot(context).SetContinuousState(x)
    free.system.GetMyMutableContextFromRoot(free_context).SetContinuousState(x)
    first = twin.state_slices[ARM][0]
    pushed = twin.diagram.EvalTimeDerivatives(context).CopyToVector()[first + 2:first + 4]
    unpushed = free.diagram.EvalTimeDerivatives(free_context).CopyToVector()[first + 2:first + 4]
    assert np.max(np.abs(pushed - unpushed)) > 1e-3  # the push moves arm 3


def test_push_from_a_kept_system_enters_the_twin_as_an_input(case2, rng):
    sine = Sine(amplitudes=PUSH, frequencies=np.full(2, 2.0), phases=np.full(2, 0.3))
    handles = _pushed(case2, sine)
    for time in (0.0, 1.3):  # the push depends on time: kept, not compiled as its value at t = 0
        twin = assert_derivatives_equal(handles, rng, time=time)
    assert [name for name, _ in twin.system.wiring.inputs] == ["from_push_y0"]


@pytest.mark.parametrize("compiled", [True, False], ids=["twin", "diagram"])
def test_a_push_on_the_passive_joint_moves_it(case2, compiled):
    """The passive elbow of arm 3 settles away from 0 under a constant push (the spring holds it)."""
    result = simulate(case2, duration=5.0, monitor=False, compiled=compiled,
                      build=lambda sc: _pushed(sc, ConstantVectorSource(PUSH)))
    free = simulate(case2, duration=5.0, monitor=False, compiled=compiled)
    gap = abs(result.states[-1, ARM, 1] - free.states[-1, ARM, 1])
    assert gap > 1e-2


def _push_through_adder(scenario, arm=ARM):
    """controller -> sum -> plant, with a constant push as the sum's second input."""
    builder = DiagramBuilder()
    handles = add_formation(builder, scenario)
    controller, plant = handles.controllers[arm], handles.plants[arm]
    size = scenario.manipulators[arm].num_active
    builder.Disconnect(controller.GetOutputPort("actuation"), plant.GetInputPort("actuation"))
    adder = builder.AddNamedSystem(f"sum_{arm + 1}", Adder(2, size))
    push = builder.AddNamedSystem("push", ConstantVectorSource(np.full(size, 0.3)))
    builder.Connect(controller.GetOutputPort("actuation"), adder.get_input_port(0))
    builder.Connect(push.get_output_port(), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(), plant.GetInputPort("actuation"))
    return handles.build(builder)


def test_outside_loop_inputs_name_the_push_and_the_inserted_sum(case2):
    assert outside_loop_inputs(_pushed(case2)) == ()
    assert outside_loop_inputs(_pushed(case2, ConstantVectorSource(PUSH))) == ("manipulator_3.external_torque",)
    assert outside_loop_inputs(_push_through_adder(case2)) == ("manipulator_3.actuation (from sum_3)",)
    limited = build_formation_diagram(case2, disturbances={"torque_limit": 1.0})
    assert outside_loop_inputs(limited) == ()  # a torque limit is part of the loop's wiring
    assert external_torques_wired(_push_through_adder(case2)) == ()


def test_a_system_inserted_before_a_plant_keeps_the_monitor_enforcing(case2):
    """A push through an Adder breaks eq. (31): the monitor stops (the inserted system might be the
    controller under test) and the message names the inserted input and monitor_enforce=False."""
    result = simulate(case2, duration=2.0, build=_push_through_adder)
    assert result.monitor.status == "stopped"
    assert "manipulator_3.actuation (from sum_3)" in result.monitor.message
    assert "monitor_enforce=False" in result.monitor.message


def test_a_push_is_reported_by_default_and_a_forced_stop_names_monitor_enforce(case2):
    build = lambda sc: _pushed(sc, ConstantVectorSource(PUSH))  # noqa: E731
    reported = simulate(case2, duration=2.0, build=build)
    assert reported.monitor.status == "reported"
    stopped = simulate(case2, duration=2.0, build=build, monitor_enforce=True)
    assert stopped.monitor.status == "stopped"
    assert "manipulator_3.external_torque" in stopped.monitor.message
    assert "monitor_enforce=False" in stopped.monitor.message
