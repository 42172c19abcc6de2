"""The discrete twin (sim/discrete.py): the compiled library integrates every period itself and runs the
monitor's checks at every accepted step.

It agrees with the continuous path within the fidelity limits (paper Cases 1-3, both methods, against the
tight reference; random mixed teams and cameras that sample, with noise or a delay, against a tight run
of the continuous twin); the compiled checks stop broken controllers (compiled ones: a spring compensation
1 % short, an edge gain 0.1 % off) within the first second and pass the correct law; divergence ends
the run at once; the period rules are one-line errors; without a compiler the run still happens.
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from flexform_drake import checks
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim import periods, toolchain
from flexform_drake.sim.compile import compile_formation
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.discrete import Settings, discrete_reason, discrete_twin
from flexform_drake.sim.path import CONTINUOUS, DISCRETE, INTERPRETED
from flexform_drake.sim.periods import PERIODS_PER_CALL, PeriodError, default_period, periods_per_call, sample_periods
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems import monitor as monitor_module
from flexform_drake.systems.symbolic import SymbolicController
from flexform_drake.warning_categories import TwinFallbackWarning

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import reference  # noqa: E402

DISCRETE_SCHEME = checks.DISCRETE_SCHEME
LIMIT = 1e-6  # rad and rad/s: the fidelity limits of tests/test_fidelity.py
TIGHT = dict(integrator="runge_kutta5", accuracy=1e-11, monitor=False)  # the continuous twin, tight


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path_factory.getbasetemp() / "twin-cache"))


def final(result):
    return result.states[-1][:, :2], result.states[-1][:, 2:]


def assert_agree(result, other, limit=LIMIT):
    (q, v), (q_other, v_other) = final(result), final(other)
    assert np.max(np.abs(q - q_other)) < limit and np.max(np.abs(v - v_other)) < limit


# --- agreement with the continuous path ---------------------------------------------------------------

@pytest.mark.parametrize("case, method", [pytest.param(n, m, id=f"case{n}-{m}",
                                                       marks=[pytest.mark.slow] if m == "displacement" else [])
                                          for m in ("distance", "displacement") for n in (1, 2, 3)])
def test_both_paths_end_within_the_limits_of_the_reference(case, method):
    scenario = paper_case(case, method)
    q_ref, v_ref = reference.reference_state(scenario)
    for integrator, path in ((DISCRETE_SCHEME, DISCRETE), ("runge_kutta5", CONTINUOUS)):
        result = simulate(scenario, integrator=integrator)
        assert result.path == path and result.monitor.status == "ok", result.monitor
        q, v = final(result)
        assert reference.deviation(q, q_ref) < LIMIT and reference.deviation(v, v_ref) < LIMIT
        assert reference.energy_balance_error(result) < LIMIT


@pytest.mark.parametrize("num_nodes, method", [(5, "distance"), (7, "displacement")])
def test_random_mixed_team_ends_within_the_limit_and_no_further_than_the_continuous_path(random_scenario, num_nodes,
                                                                                           method):
    """100 s against the tight reference. These teams still move a little at 100 s (|q̇| up to 1e-4 rad/s),
    so the limit is on q, and the continuous default ends up to 3.7e-6 rad away: the discrete default is
    within the limit and at least as close."""
    scenario = random_scenario(num_nodes, method=method)
    q_ref, v_ref = reference.reference_state(scenario, 100.0)
    deviations = {}
    for integrator, path in ((DISCRETE_SCHEME, DISCRETE), ("runge_kutta5", CONTINUOUS)):
        result = simulate(scenario, duration=100.0, integrator=integrator)
        assert result.path == path and result.monitor.status == "ok", result.monitor
        deviations[path] = reference.deviation(final(result)[0], q_ref)
    assert deviations[DISCRETE] < LIMIT and deviations[DISCRETE] <= deviations[CONTINUOUS]


@pytest.mark.parametrize("disturbances", [Disturbances(camera_rate=50.0),
                                          Disturbances(camera_rate=50.0, camera_noise=1e-3),
                                          Disturbances(camera_rate=20.0, camera_delay=0.1)],
                         ids=["sampled", "noisy-sampled", "delayed"])
def test_cameras_are_held_over_a_period_as_they_hold_their_frames(case2, disturbances):
    """The period is the camera's; the twin reads the frame taken at the period's start, as the diagram does."""
    scenario = case2.replace(disturbances=disturbances)
    discrete = simulate(scenario, duration=5.0)
    assert discrete.path == DISCRETE
    assert np.diff(discrete.times)[0] == pytest.approx(1.0 / disturbances.camera_rate)
    tight = simulate(scenario, duration=5.0, **TIGHT)
    assert_agree(discrete, tight)
    assert_agree(simulate(scenario, duration=5.0, integrator=DISCRETE_SCHEME, accuracy=1e-10), tight, 1e-8)


def test_a_camera_that_does_not_sample_keeps_the_continuous_twin(case2):
    scenario = case2.replace(disturbances=Disturbances(camera_noise=1e-3))
    twin = compile_formation(build_formation_diagram(scenario))
    assert "passes its input straight through" in discrete_reason(twin)
    result = simulate(scenario, duration=1.0)
    assert result.path == CONTINUOUS and result.integrator == "runge_kutta5"


# --- the compiled checks ------------------------------------------------------------------------------

def _spring_short(local):
    """Controller 3 compensates its springs 1 % short (a compiled controller)."""
    if local.index != 2:
        return None
    m = local.manipulator
    params = dataclasses.replace(m.params, K1=0.99 * m.params.K1, K2=0.99 * m.params.K2)
    return SymbolicController(dataclasses.replace(local, manipulator=dataclasses.replace(m, params=params)))


def _edge_off(local):
    """Controller 2's gain on its first edge is 0.1 % off (a compiled controller)."""
    if local.index != 1:
        return None
    k_s = local.k_s.copy()
    k_s[0] *= 1.001
    return SymbolicController(dataclasses.replace(local, k_s=k_s))


@pytest.mark.parametrize("factory", [_spring_short, _edge_off], ids=["spring-1pct-short", "edge-gain-0.1pct"])
def test_compiled_checks_stop_a_broken_compiled_controller_within_the_first_second(case2, factory):
    result = simulate(case2, controller_factory=factory)
    verdict = result.monitor
    assert result.path == DISCRETE
    assert verdict.status == "stopped" and verdict.check == "identity", verdict
    assert 0 < verdict.time < 1.0 and result.times[-1] == pytest.approx(verdict.time)
    assert verdict.message.startswith(f"eq. (31) violated at t = {verdict.time:.6g} s")
    assert verdict.max_violation > 1e3 * monitor_module.IDENTITY_RTOL * abs(result.U[0])
    assert result.steps < 10  # it ended at once, not at the period's end


def test_compiled_checks_report_when_not_enforcing(case2):
    result = simulate(case2, duration=1.0, monitor_enforce=False, controller_factory=_spring_short)
    assert result.monitor.status == "reported" and result.monitor.check == "identity"
    assert result.times[-1] == pytest.approx(1.0) and "reported, not enforced" in result.monitor.message


def test_compiled_checks_cover_every_step_and_pass_the_correct_law(case2):
    result = simulate(case2)
    assert result.path == DISCRETE and result.monitor.status == "ok", result.monitor
    assert f"held at {result.steps + 1} checks" in result.monitor.message  # x(0) and every accepted step
    assert result.max_U_rise <= (monitor_module.DRIFT_FACTOR * result.energy_drift
                                 + monitor_module.ROUNDING_ULPS * monitor_module.EPS * result.U[0])


def test_divergence_ends_the_run_at_once(case2):
    """30 % stiffness mismatch: the arms spin up; the compiled checks end the run at the step that passes the bound."""
    result = simulate(case2.replace(disturbances=Disturbances(stiffness_mismatch=0.3)), duration=30.0)
    verdict = result.monitor
    assert result.path == DISCRETE
    assert verdict.status == "diverged" and verdict.check == "bound"
    assert verdict.message.startswith(f"diverged at t = {verdict.time:.6g} s: U = ")
    assert 0.5 < verdict.time < 2.0 and result.times[-1] == pytest.approx(verdict.time)
    assert verdict.max_violation > monitor_module.DIVERGENCE_FACTOR * result.U[0]
    assert result.times[-2] < verdict.time  # the last logged period boundary before it


def test_without_a_monitor_no_checks_run(case2):
    result = simulate(case2, duration=5.0, monitor=False, controller_factory=_spring_short)
    assert result.path == DISCRETE and result.monitor.message.startswith("not monitored")
    assert result.times[-1] == pytest.approx(5.0)


# --- the period ---------------------------------------------------------------------------------------

def test_default_period_gives_the_resolution_and_divides_the_duration():
    assert default_period(100.0) == pytest.approx(0.1) and default_period(10.0) == pytest.approx(0.01)
    assert default_period(1000.0) == pytest.approx(0.1) and default_period(250.05) <= 0.1
    assert (250.05 / default_period(250.05)) == pytest.approx(round(250.05 / default_period(250.05)))


def test_a_set_period_is_the_log_resolution(case2):
    result = simulate(case2, duration=2.0, period=0.25)
    assert result.path == DISCRETE and np.allclose(result.times, np.arange(9) * 0.25)


@pytest.mark.parametrize("kwargs, pattern", [
    (dict(period=0.0), r"^period: must be positive"),
    (dict(period=-0.1), r"^period: must be positive"),
    (dict(period=float("nan")), r"^period: must be finite, got nan$"),
    (dict(period=3.0), r"^period: must be at most the duration 2 s, got 3.0 s$"),
    (dict(period=0.3), r"^period: must divide the duration 2 s into whole periods, got 0.3 s$"),
    (dict(period=0.1, integrator="runge_kutta5"), r"^period: only the discrete twin .* got integrator 'runge_kutta5'$"),
])
def test_bad_periods_are_one_line_errors(case2, kwargs, pattern):
    with pytest.raises(ValueError, match=pattern) as error:
        simulate(case2, duration=2.0, **kwargs)
    assert "\n" not in str(error.value)


def test_a_camera_period_that_is_not_a_multiple_is_a_one_line_error(case2):
    scenario = case2.replace(disturbances=Disturbances(camera_rate=50.0))
    with pytest.raises(PeriodError, match=r"^period: the sample period 0.02 s of camera_\d is not a whole number "
                                          r"of periods, got 0.015 s$"):
        simulate(scenario, duration=0.03, period=0.015)
    assert sample_periods(compile_formation(build_formation_diagram(scenario)).system.wiring)[0]


def test_a_duration_that_is_no_whole_number_of_camera_periods_runs_continuously(case2):
    result = simulate(case2.replace(disturbances=Disturbances(camera_rate=50.0)), duration=0.51)
    assert result.path == CONTINUOUS and result.times[-1] == pytest.approx(0.51)


# --- the path in the summary, and the fallbacks -------------------------------------------------------

def test_the_summary_names_the_path(case2):
    assert simulate(case2, duration=1.0).summary()["path"] == DISCRETE
    assert simulate(case2, duration=1.0, integrator="runge_kutta5").summary()["path"] == CONTINUOUS
    assert simulate(case2, duration=1.0, compiled=False).summary()["path"] == INTERPRETED


def test_without_a_compiler_the_discrete_scheme_runs_the_diagram(case2, monkeypatch, tmp_path):
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))  # empty: nothing cached
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.warns(TwinFallbackWarning, match="no C compiler found"):
        result = simulate(case2, duration=1.0, integrator=DISCRETE_SCHEME)
    assert result.path == INTERPRETED and result.integrator == "runge_kutta5"
    assert result.monitor.status == "ok" and result.times[-1] == pytest.approx(1.0)


# --- free running: periods shorter than the steps ---------------------------------------------------

def test_free_running_takes_fewer_steps_than_periods_and_reads_the_boundaries_from_the_dense_output(case2):
    result = simulate(case2, duration=10.0)  # period 0.01 s, steps up to 0.1 s
    assert result.path == DISCRETE and len(result.times) == 1001 and result.steps < 1000  # fewer steps than periods
    tight = simulate(case2, duration=10.0, **TIGHT)
    assert tight.dense is not None
    error = np.abs(result.states - tight.resample(times=result.times).states)
    # Mid-transient (|q̇| up to 1.5 rad/s) the order-4 dense output adds to the step's own error in q̇
    # (measured: q 8e-8 rad, q̇ 4.7e-6 rad/s at the samples, 1.8e-6 rad/s where steps end).
    assert error[..., :2].max() < LIMIT and error[..., 2:].max() < 10 * LIMIT
    assert_agree(result, tight)


def test_the_free_integrator_starts_again_in_a_fresh_context(case2):
    """Its own state is scratch: a second context (or a state written by hand) does not reuse it."""
    from pydrake.systems.analysis import Simulator

    dtwin = discrete_twin(compile_formation(build_formation_diagram(case2)), 2.0, Settings(5e-7, 0.1))
    assert dtwin.system.free
    finals = []
    for _ in range(2):
        simulator = Simulator(dtwin.diagram)
        dtwin.set_initial_state(simulator.get_mutable_context())
        simulator.AdvanceTo(2.0)
        finals.append(dtwin.state_vector(simulator.get_context()))
    np.testing.assert_array_equal(finals[0], finals[1])


# --- several periods per call -------------------------------------------------------------------------

def test_periods_per_call_divide_the_run_evenly():
    assert periods_per_call(100.0, 0.1) == PERIODS_PER_CALL  # 1000 periods
    assert periods_per_call(0.7, 0.1) == 7 and periods_per_call(2.3, 0.1) == 23
    assert periods_per_call(10.1, 0.1) == 1  # 101 periods: prime, more than PERIODS_PER_CALL
    assert periods_per_call(120.0, 0.1) == 100  # 1200 periods: the most that divide them
    assert periods_per_call(float("inf"), 0.1) == 1


@pytest.mark.parametrize("kwargs", [dict(), dict(duration=10.0), dict(controller_factory=_spring_short)],
                         ids=["clipped", "free-running", "stopped"])
def test_several_periods_per_call_log_what_one_period_per_call_logs(case2, monkeypatch, kwargs):
    blocked = simulate(case2, **kwargs)
    monkeypatch.setattr(periods, "PERIODS_PER_CALL", 1)
    single = simulate(case2, **kwargs)
    assert blocked.path == single.path == DISCRETE and blocked.monitor.status == single.monitor.status
    np.testing.assert_allclose(blocked.times, single.times, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(blocked.states, single.states)
    np.testing.assert_array_equal(blocked.dissipated, single.dissipated)


def test_drake_steps_once_per_call_not_once_per_period(case2):
    from pydrake.systems.analysis import Simulator

    dtwin = discrete_twin(compile_formation(build_formation_diagram(case2)), 100.0, Settings(2.5e-7, 0.1))
    simulator = Simulator(dtwin.diagram)
    dtwin.set_initial_state(simulator.get_mutable_context())
    simulator.AdvanceTo(100.0)
    assert dtwin.system.count == PERIODS_PER_CALL and simulator.get_num_steps_taken() == 1000 // PERIODS_PER_CALL


def test_a_hand_driven_run_logs_the_boundaries_up_to_the_simulators_time(case2):
    from pydrake.systems.analysis import Simulator

    dtwin = discrete_twin(compile_formation(build_formation_diagram(case2)), 100.0, Settings(2.5e-7, 0.1))
    simulator = Simulator(dtwin.diagram)
    dtwin.set_initial_state(simulator.get_mutable_context())
    simulator.AdvanceTo(3.05)  # inside the second call, whose update already wrote the boundaries up to 4 s
    log = dtwin.state_loggers[0].FindLog(simulator.get_context())
    np.testing.assert_allclose(log.sample_times(), np.arange(31) * 0.1, rtol=0, atol=1e-12)
    assert log.data().shape == (4, 31)


@pytest.mark.parametrize("factory", [None, _spring_short], ids=["ran-through", "stopped"])
def test_the_record_read_at_once_is_what_the_per_arm_loggers_read(case2, factory):
    from pydrake.systems.analysis import Simulator

    from flexform_drake.sim.monitoring import attach_monitor

    handles = build_formation_diagram(case2, controller_factory=factory) if factory else build_formation_diagram(case2)
    dtwin = discrete_twin(compile_formation(handles), 4.0, Settings(2.5e-7, 0.1))
    simulator = Simulator(dtwin.diagram)
    dtwin.set_initial_state(simulator.get_mutable_context())
    attach_monitor(simulator, dtwin, duration=4.0)
    simulator.AdvanceTo(4.0)
    root = simulator.get_context()
    times, states, dissipated = dtwin.logged_states(root)
    logs = [logger.FindLog(root) for logger in dtwin.state_loggers]
    assert (dtwin.memory(root)["stop_status"] != 0) == (factory is not None)
    np.testing.assert_array_equal(times, logs[0].sample_times())
    np.testing.assert_array_equal(states, np.stack([log.data().T for log in logs], axis=1))
    np.testing.assert_array_equal(dissipated, np.stack([lg.FindLog(root).data()[0] for lg in dtwin.dissipation_loggers],
                                                       axis=1))


def test_the_discrete_path_builds_no_continuous_twin(case2, monkeypatch):
    from flexform_drake.sim.twin import TwinParts

    def refuse(self):
        raise AssertionError("the continuous twin's Diagram was built for a discrete run")

    monkeypatch.setattr(TwinParts, "continuous", refuse)
    assert simulate(case2, duration=1.0).path == DISCRETE


@pytest.mark.parametrize("build", [None, "factory"], ids=["recalled", "built"])
def test_a_twin_diagram_that_drake_refuses_runs_the_interpreted_diagram(case2, monkeypatch, build):
    from flexform_drake.sim import path as path_module

    simulate(case2, duration=0.1)  # the recalled case finds the twin in the cache

    def refuse(*args, **kwargs):
        raise RuntimeError("DiagramBuilder: algebraic loop\nmore detail")

    monkeypatch.setattr(path_module, "discrete_twin", refuse)
    kwargs = {} if build is None else {"build": lambda scenario, **kw: build_formation_diagram(scenario, **kw)}
    with pytest.warns(TwinFallbackWarning, match=r"diagram could not be built: DiagramBuilder: algebraic loop\)$"):
        result = simulate(case2, duration=1.0, **kwargs)
    assert result.path == INTERPRETED and result.monitor.status == "ok"


def test_a_record_written_anew_at_another_boundary_starts_again_there():
    from flexform_drake.sim.period_record import PeriodRecord

    record = PeriodRecord(2, capacity=4)
    record.write(0, np.array([[0.0, 0.0]]))
    record.write(1, np.array([[1.0, 1.0], [2.0, 2.0]]))
    assert (record.first, record.filled) == (0, 3)
    record.write(7, np.array([[7.0, 7.0]]))  # a gap: rows 3-6 were never written
    assert (record.first, record.filled) == (7, 8) and record.rows[7, 0] == 7.0
    record.write(0, np.array([[5.0, 5.0]]))  # a run from the start again
    assert (record.first, record.filled) == (0, 1) and record.rows[0, 0] == 5.0


def test_rows_opened_in_place_count_up_to_where_they_are_closed():
    from flexform_drake.sim.period_record import PeriodRecord

    record = PeriodRecord(2, capacity=8)
    record.write(0, np.array([[0.0, 0.0]]))
    rows = record.open(1, 4)  # what an update's C call writes into
    assert rows.flags.c_contiguous and rows.shape == (4, 2)
    rows[:2] = [[1.0, 1.0], [2.0, 2.0]]
    record.close(3)  # the call stopped after two boundaries
    assert (record.first, record.filled) == (0, 3)
    np.testing.assert_array_equal(record.rows[:3, 0], [0.0, 1.0, 2.0])
    record.open(2, 4)  # rewriting from row 2: row 2 on is no longer counted until closed
    assert record.filled == 2
