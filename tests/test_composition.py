"""Composing one's own diagram around the formation: what the compiled twin keeps and compiles.

An external torque on a plant (``external_torque``): unconnected it reads zero; driven by a
constant it is compiled into the twin; driven by a system the twin keeps as it is (a Sine), it
enters through the twin's external input. Each twin's derivatives equal its diagram's.
"""

import warnings

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, Sine
from rewired import push_through_adder
from twin_checks import assert_derivatives_equal

from flexform_drake.sim.compile import compile_formation
from flexform_drake.sim.diagram import add_formation, build_formation_diagram
from flexform_drake.sim.loop import external_torques_wired, outside_loop_inputs
from flexform_drake.sim.relay import SinkRelay
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems.lyapunov import lyapunov_value
from flexform_drake.warning_categories import TwinFallbackWarning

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


def _push_through_adder(scenario):
    return push_through_adder(scenario, ARM)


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


class ULogger(LeafSystem):
    """A plain Python sink (no scalar conversion): records t, U and manipulator 1's state every step."""

    def __init__(self):
        LeafSystem.__init__(self)
        self.U = self.DeclareVectorInputPort("U", 1)
        self.state = self.DeclareVectorInputPort("state", 4)
        self.samples = []
        self.DeclarePerStepPublishEvent(self._record)

    def _record(self, context):
        self.samples.append((context.get_time(), self.U.Eval(context)[0], self.state.Eval(context).copy()))


def _with_sink(scenario, sink):
    builder = DiagramBuilder()
    handles = add_formation(builder, scenario)
    builder.AddNamedSystem("u_logger", sink)
    builder.Connect(handles.lyapunov.GetOutputPort("U"), sink.GetInputPort("U"))
    builder.Connect(handles.plants[0].GetOutputPort("state"), sink.GetInputPort("state"))
    return handles.build(builder)


def test_a_python_sink_keeps_the_twin_and_receives_every_step(case2):
    sink = ULogger()
    handles = _with_sink(case2, sink)
    twin = compile_formation(handles)
    assert twin is not None
    kept = {k.clone.get_name(): k.clone for k in twin.system.wiring.kept}
    assert sorted(kept) == ["u_logger"]  # the sink; the U it reads is the twin's own output
    assert isinstance(kept["u_logger"], SinkRelay) and kept["u_logger"].sink is sink
    with warnings.catch_warnings():
        warnings.simplefilter("error", TwinFallbackWarning)  # the run keeps the twin
        result = simulate(case2, duration=3.0, build=lambda sc: handles)
    times = np.array([t for t, _, _ in sink.samples])
    assert times[0] == 0.0 and times[-1] == pytest.approx(3.0) and np.all(np.diff(times) > 0)
    # Every sample is the twin's state and U at that time: the logged trajectory at the same times.
    index = np.searchsorted(result.times, times)
    np.testing.assert_array_equal(result.times[index], times)
    np.testing.assert_array_equal(np.array([s for _, _, s in sink.samples]), result.states[index, 0])
    U = [lyapunov_value(case2, result.states[k]) for k in index]
    np.testing.assert_allclose([u for _, u, _ in sink.samples], U, rtol=1e-13)


def test_a_python_sink_gets_the_same_samples_as_on_the_interpreted_diagram(case2):
    on_twin, on_diagram = ULogger(), ULogger()
    # Drake's RK5 on both (the continuous twin: a per-step sink sees the integrator's steps, as on the diagram)
    simulate(case2, duration=1.0, monitor=False, integrator="runge_kutta5", build=lambda sc: _with_sink(sc, on_twin))
    simulate(case2, duration=1.0, monitor=False, integrator="runge_kutta5", compiled=False,
             build=lambda sc: _with_sink(sc, on_diagram))
    assert len(on_twin.samples) == len(on_diagram.samples)
    for (t, u, s), (t_ref, u_ref, s_ref) in zip(on_twin.samples, on_diagram.samples, strict=True):
        assert t == pytest.approx(t_ref, abs=1e-9)
        assert u == pytest.approx(u_ref, rel=1e-8)
        np.testing.assert_allclose(s, s_ref, atol=1e-8)


class Feedback(LeafSystem):
    """A plain Python system in the loop: it reads manipulator 3's state and pushes it."""

    def __init__(self):
        LeafSystem.__init__(self)
        self.DeclareVectorInputPort("state", 4)
        self.DeclareVectorOutputPort("torque", 2, lambda context, out: out.SetFromVector(np.zeros(2)))


def test_a_python_system_in_the_loop_still_turns_the_twin_off_with_the_reason(case2):
    builder = DiagramBuilder()
    handles = add_formation(builder, case2)
    feedback = builder.AddNamedSystem("feedback", Feedback())
    builder.Connect(handles.plants[ARM].GetOutputPort("state"), feedback.get_input_port())
    builder.Connect(feedback.get_output_port(), handles.plants[ARM].GetInputPort("external_torque"))
    handles.build(builder)
    with pytest.warns(TwinFallbackWarning, match=r"feedback \(Feedback\) cannot be copied into the twin"):
        assert compile_formation(handles) is None


class PeriodicProbe(LeafSystem):
    """A plain Python sink with a periodic publish event (1/16 s): records its times and U; with
    ``state_period`` it says so in ``publish_period``, as FormationVisualizer does. (A period whose
    multiples are exact binary fractions: no event time lands within rounding of a step's end.)"""

    PERIOD = 0.0625

    def __init__(self, state_period=False):
        LeafSystem.__init__(self)
        self.DeclareVectorInputPort("U", 1)
        self.times, self.U = [], []
        if state_period:
            self.publish_period = self.PERIOD
        self.DeclarePeriodicPublishEvent(self.PERIOD, 0.0, self._record)

    def _record(self, context):
        self.times.append(context.get_time())
        self.U.append(self.get_input_port().Eval(context)[0])


def _reading_U(probe):
    """A diagram factory: the formation and ``probe`` reading lyapunov.U."""

    def build(scenario):
        builder = DiagramBuilder()
        handles = add_formation(builder, scenario)
        builder.AddNamedSystem("probe", probe)
        builder.Connect(handles.lyapunov.GetOutputPort("U"), probe.get_input_port())
        return handles.build(builder)

    return build


@pytest.mark.parametrize("state_period", [False, True], ids=["period-unstated", "period-stated"])
def test_a_periodic_python_sink_sees_exact_values_when_it_states_its_period(case2, state_period):
    probe = PeriodicProbe(state_period)

    # The continuous twin (a Drake integrator): its steps are where the integrator puts them.
    result = simulate(case2, duration=1.0, monitor=False, build=_reading_U(probe), integrator="runge_kutta5")
    np.testing.assert_array_equal(probe.times, PeriodicProbe.PERIOD * np.arange(17))
    at = np.searchsorted(result.times, probe.times, side="right") - 1  # the last sample at or before each
    exact = np.array_equal(result.times[at], probe.times) and np.allclose(
        probe.U, result.U[at], rtol=1e-12, atol=0)
    # Stated: the twin stops at the probe's times, and each U is the one there. Unstated: a probe
    # time inside a step sees the U of the step's end.
    assert exact == state_period


def test_a_sink_reading_V_gets_a_copy_of_the_lyapunov_function(case2):
    probe = PeriodicProbe()
    builder = DiagramBuilder()
    handles = add_formation(builder, case2)
    builder.AddNamedSystem("probe", probe)
    builder.Connect(handles.lyapunov.GetOutputPort("V"), probe.get_input_port())
    twin = compile_formation(handles.build(builder))
    assert sorted(k.clone.get_name() for k in twin.system.wiring.kept) == ["lyapunov", "probe"]


def test_on_the_discrete_twin_a_periodic_sink_sees_a_value_of_the_twin_within_one_period(case2):
    """The discrete twin's state changes once per period: a sink's event between two period
    boundaries sees the twin's value at one of them, as every kept system does."""
    probe = PeriodicProbe(state_period=True)

    result = simulate(case2, duration=1.0, monitor=False, build=_reading_U(probe))
    assert result.path == "discrete twin"
    np.testing.assert_array_equal(probe.times, PeriodicProbe.PERIOD * np.arange(17))
    period = float(np.min(np.diff(result.times)))
    for t, u in zip(probe.times, probe.U, strict=True):
        near = np.abs(result.times - t) <= period * (1 + 1e-9)
        assert np.any(np.isclose(result.U[near], u, rtol=1e-12, atol=0)), t
