"""simulate()'s public steps on a Simulator the user drives: attach_monitor, collect_result, MonitorOptions."""

import numpy as np
import pytest
from broken_controllers import factory
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

import flexform_drake as ff
from flexform_drake.sim.config import simulator_config
from flexform_drake.sim.simulation import monitor_options


def _hand_driven(scenario, **build_kwargs):
    handles = ff.build_formation_diagram(scenario, **build_kwargs)
    simulator = Simulator(handles.diagram)
    handles.set_initial_state(simulator.get_mutable_context())
    simulator.get_mutable_integrator().set_target_accuracy(1e-6)
    return handles, simulator


def test_attach_monitor_stops_a_broken_controller_in_a_hand_driven_simulator():
    handles, simulator = _hand_driven(ff.paper_case(2), controller_factory=factory("spring_short_1pct", 2))
    monitor = ff.attach_monitor(simulator, handles)
    simulator.Initialize()
    with pytest.raises(RuntimeError, match=r"eq\. \(31\) violated"):
        simulator.AdvanceTo(20.0)
    result = ff.collect_result(simulator, handles, monitor)
    assert result.monitor.status == "stopped" and result.monitor.check == "identity"
    assert 0 < result.monitor.time < 1.0
    assert result.times[-1] == pytest.approx(result.monitor.time)


def test_collect_result_of_a_hand_driven_run_matches_simulate():
    sc = ff.paper_case(2)
    config = simulator_config(sc, integrator="runge_kutta3", accuracy=1e-6)
    handles = ff.build_formation_diagram(sc)
    simulator = Simulator(handles.diagram)
    ApplySimulatorConfig(config, simulator)
    handles.set_initial_state(simulator.get_mutable_context())
    monitor = ff.attach_monitor(simulator, handles, duration=1.0)
    simulator.AdvanceTo(1.0)
    by_hand = ff.collect_result(simulator, handles, monitor, config=config)
    assert by_hand.monitor.status == "ok" and by_hand.monitor.message.startswith("eq. (31) held")
    assert (by_hand.integrator, by_hand.accuracy) == ("runge_kutta3", 1e-6)
    ours = ff.simulate(sc, duration=1.0, config=config, compiled=False)
    np.testing.assert_array_equal(by_hand.times, ours.times)  # the same integrator on the same diagram
    np.testing.assert_array_equal(by_hand.states, ours.states)


def test_collect_result_without_a_config_reads_the_integrators_accuracy():
    handles, simulator = _hand_driven(ff.paper_case(2))
    simulator.AdvanceTo(0.2)
    result = ff.collect_result(simulator, handles)
    assert (result.integrator, result.accuracy) == ("unknown", 1e-6)


def test_collect_result_without_a_monitor_says_not_monitored():
    handles, simulator = _hand_driven(ff.paper_case(3))
    simulator.AdvanceTo(0.5)
    result = ff.collect_result(simulator, handles)
    assert result.monitor.status == "ok" and "not monitored" in result.monitor.message
    assert result.times[-1] == pytest.approx(0.5)


def test_attach_monitor_refuses_what_is_not_a_formation():
    handles, simulator = _hand_driven(ff.paper_case(2))
    with pytest.raises(TypeError, match=r"^handles: the monitor needs handles with lyapunov_rates"):
        ff.attach_monitor(simulator, object())
    with pytest.raises(TypeError, match=r"^simulator: expected a pydrake Simulator"):
        ff.attach_monitor("sim", handles)
    with pytest.raises(TypeError, match=r"^options: expected MonitorOptions"):
        ff.attach_monitor(simulator, handles, {"period": 1})


@pytest.mark.parametrize("kwargs, pattern", [
    (dict(period=0.0), r"^monitor\.period: must be positive"),
    (dict(rtol=-1.0), r"^monitor\.rtol: must be positive"),
    (dict(enforce=1), r"^monitor\.enforce: expected True or False"),
    (dict(enabled="yes"), r"^monitor\.enabled: expected True or False"),
])
def test_monitor_options_refuse_bad_fields_naming_them(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        ff.MonitorOptions(**kwargs)


def test_monitor_shorthands_fill_unset_options_and_a_disagreement_names_both():
    assert monitor_options(ff.MonitorOptions(period=0.5), enforce=False) == ff.MonitorOptions(period=0.5, enforce=False)
    assert monitor_options(False).enabled is False
    with pytest.raises(ValueError, match=r"^monitor_period: 0\.1 conflicts with monitor\.period = 0\.5"):
        monitor_options(ff.MonitorOptions(period=0.5), period=0.1)


def test_simulate_takes_monitor_options():
    """The continuous path checks every period; the discrete twin at every accepted step in compiled code."""
    options = ff.MonitorOptions(period=0.5)
    result = ff.simulate(ff.paper_case(2), duration=1.0, integrator="runge_kutta5", monitor=options)
    assert result.monitor.message.startswith("eq. (31) held at 3 checks")  # t = 0, 0.5 and the final state
    result = ff.simulate(ff.paper_case(2), duration=1.0, monitor=ff.MonitorOptions(period=0.5))
    assert result.monitor.message.startswith(f"eq. (31) held at {result.steps + 1} checks")


def test_an_unknown_keyword_names_itself_with_a_suggestion():
    with pytest.raises(TypeError, match=r"^durration: not an argument of simulate\(\) .*did you mean 'duration'"):
        ff.simulate(ff.paper_case(2), durration=5)


def test_a_keyword_of_the_build_factory_passes():
    result = ff.simulate(ff.paper_case(2), duration=0.2, implementation="python", compiled=False)
    assert result.times[-1] == pytest.approx(0.2)
