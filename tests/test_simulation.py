"""Closed-loop simulations of the paper's cases (Section 4): the formation is reached, U never rises."""

import dataclasses
import json

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from scipy.optimize import least_squares

from flexform_drake import checks
from flexform_drake.model import formation, kinematics
from flexform_drake.scenario.paper import PAPER_X_STAR, paper_case
from flexform_drake.sim import config as sim_config
from flexform_drake.sim import simulation
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems.monitor import DRIFT_FACTOR, EPS, ROUNDING_ULPS
from flexform_drake.testing import assert_lyapunov_nonincreasing

CONVERGED = 1e-6


@pytest.fixture(scope="module")
def case2_run():
    return simulate(paper_case(2))


@pytest.fixture(scope="module")
def case3_run():
    return simulate(paper_case(3))


@pytest.mark.parametrize("run", ["case2_run", "case3_run"])
def test_paper_case_reaches_the_formation(run, request):
    result = request.getfixturevalue(run)
    assert result.times[-1] == pytest.approx(100.0)
    assert np.max(np.abs(result.formation_errors()[-1])) < CONVERGED  # actual end-effectors, eq. (24)
    assert np.max(np.abs(result.distance_errors()[-1])) < CONVERGED  # the inner distances of Fig. 6


@pytest.mark.parametrize("run", ["case2_run", "case3_run"])
def test_paper_case_comes_to_rest(run, request):
    result = request.getfixturevalue(run)
    assert np.max(np.abs(result.v[-1])) < CONVERGED


@pytest.mark.parametrize("run, passive", [("case2_run", [(2, 1), (3, 0)]),  # q3,2 and q4,1
                                          ("case3_run", [(1, 1), (2, 1), (3, 0)])])  # q2,2 q3,2 q4,1
def test_paper_case_passive_joints_go_to_zero(run, passive, request):
    result = request.getfixturevalue(run)
    got = [(i, j) for i, m in enumerate(result.scenario.manipulators) for j in m.passive_joints]
    assert got == passive
    for i, j in passive:
        assert abs(result.q[-1, i, j]) < CONVERGED
        assert np.max(np.abs(result.q[:, i, j])) > 1e-2  # they did move: the zero is reached, not kept


@pytest.mark.parametrize("run", ["case2_run", "case3_run"])
def test_paper_case_U_is_non_increasing(run, request):
    assert_lyapunov_nonincreasing(request.getfixturevalue(run))  # rise <= accuracy x U(0), monitor ok


@pytest.mark.parametrize("run", ["case2_run", "case3_run"])
def test_paper_case_U_decays_by_ten_orders(run, request):
    result = request.getfixturevalue(run)
    assert result.U[-1] < 1e-10 * result.U[0]


@pytest.mark.parametrize("run", ["case2_run", "case3_run"])
def test_virtual_and_actual_end_effectors_agree_at_the_end(run, request):
    result = request.getfixturevalue(run)
    np.testing.assert_allclose(result.x_hat[-1], result.x_end[-1], rtol=0, atol=CONVERGED)


def test_case2_starts_from_the_papers_initial_state(case2_run):
    np.testing.assert_array_equal(case2_run.states[0].reshape(-1), paper_case(2).initial_state)
    assert case2_run.U[0] == pytest.approx(4.133166187542, rel=1e-9)  # U(0) of eq. (29)


def test_summary_is_json_with_the_final_state_errors_energy_and_monitor(case2_run):
    summary = json.loads(json.dumps(case2_run.summary()))
    for key in ("final_q", "final_x_end", "max_formation_error", "U_initial", "U_final", "max_U_rise", "monitor",
                "wall_seconds", "steps"):
        assert key in summary
    np.testing.assert_allclose(summary["final_q"], case2_run.q[-1], rtol=0, atol=0)
    assert np.shape(summary["final_x_end"]) == (4, 2)
    assert summary["monitor"]["status"] == "ok" and summary["converged"] is True
    assert summary["monitor"] == case2_run.monitor.to_dict()
    assert summary["max_formation_error"] == pytest.approx(np.max(np.abs(case2_run.formation_errors()[-1])))
    assert summary["steps"] == case2_run.steps > 0


@pytest.fixture(scope="module")
def displacement_run():
    return simulate(paper_case(2, method="displacement"))  # the scenario's (longer) default horizon


def test_displacement_case2_U_is_non_increasing(displacement_run):
    assert_lyapunov_nonincreasing(displacement_run)


def test_displacement_case2_converges(displacement_run):
    result = displacement_run
    assert result.times[-1] == pytest.approx(result.scenario.duration)
    assert np.max(np.abs(result.formation_errors()[-1])) < CONVERGED
    assert np.max(np.abs(result.v[-1])) < CONVERGED
    for i, j in ((2, 1), (3, 0)):
        assert abs(result.q[-1, i, j]) < CONVERGED
    assert result.U[-1] < 1e-10 * result.U[0]


def test_axis_aligned_square_puts_arm_2_at_full_stretch_for_displacement():
    """Why the displacement variant does not use the axis-aligned square of the distance cases.

    At e = 0, x̂_2 - x̂_3 = x*_2 - x*_3 = (0, -2) = x_2^base - x_3^base, so arm 2 (fa) must sit where
    AP arm 3's virtual end-effector is, at distance L1 + L2 from its base: fully stretched, q_2,2 = 0,
    a kinematic singularity where the Jacobian of e(q^a) loses rank (measured: the run then
    converges only algebraically, max |e| ~ 1/t: 6e-3 at 200 s, 4e-4 at 3000 s).
    """
    sc = paper_case(2, method="displacement", x_star=np.array(PAPER_X_STAR))
    ms = sc.manipulators

    def errors(qa):
        split = np.split(qa, np.cumsum([m.num_active for m in ms])[:-1])
        x = np.array([kinematics.virtual_end_effector_of_active(m, a) for m, a in zip(ms, split, strict=True)])
        return formation.formation_error(sc.method, x, sc.graph.edges, sc.target)

    sol = least_squares(errors, [-1.3, 1.0, 0.8, -0.1, 0.8, -1.0], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert np.max(np.abs(errors(sol.x))) < 1e-12
    assert abs(sol.x[3]) < 1e-6  # q_2,2
    eps = 1e-7
    J = np.column_stack([(errors(sol.x + eps * d) - errors(sol.x - eps * d)) / (2 * eps) for d in np.eye(6)])
    s = np.linalg.svd(J, compute_uv=False)
    assert s[-1] < 1e-6 * s[0]


# --- the correct law never trips the monitor (no false alarms) -------------------------------------


def _assert_monitor_silent(result):
    verdict = result.monitor
    assert verdict.status == "ok", verdict
    assert result.times[-1] == pytest.approx(100.0)
    # the integrated check's tolerance: twice the energy-balance error the monitor measured
    assert result.max_U_rise <= DRIFT_FACTOR * result.energy_drift + ROUNDING_ULPS * EPS * result.U[0]
    assert result.U[-1] < result.U[0]  # (Case 4 distance: S_W is empty, U stays away from 0)


@pytest.mark.parametrize("case, method", [(c, m) for c in (1, 2, 3, 4) for m in ("distance", "displacement")
                                          if (c, m) not in ((2, "distance"), (3, "distance"))])
def test_correct_law_never_trips_the_monitor_in_a_paper_case(case, method):
    """100 s of each paper case (Cases 2 and 3 distance: the module's runs, below)."""
    _assert_monitor_silent(simulate(paper_case(case, method=method), duration=100.0))


@pytest.mark.parametrize("run", ["case2_run", "case3_run"])
def test_correct_law_never_trips_the_monitor_in_cases_2_and_3(run, request):
    _assert_monitor_silent(request.getfixturevalue(run))


@pytest.mark.parametrize("num_nodes, method", [(5, "distance"), (6, "displacement"), (8, "distance")])
def test_correct_law_never_trips_the_monitor_in_a_random_team(random_scenario, num_nodes, method):
    result = simulate(random_scenario(num_nodes, method=method), duration=100.0)
    assert result.monitor.status == "ok", result.monitor
    assert result.max_U_rise <= DRIFT_FACTOR * result.energy_drift + ROUNDING_ULPS * EPS * result.U[0]


# --- arguments, SimulatorConfig, progress --------------------------------------------------------


@pytest.mark.parametrize("kwargs, pattern", [
    (dict(duration=-1.0), r"^duration: must be positive"),
    (dict(duration=float("inf")), r"^duration: must be positive and finite"),
    (dict(duration=1e308), r"^duration: must be at most MAX_DURATION = 10000 s"),
    (dict(duration="5"), r"^duration: expected a number"),
    (dict(accuracy=2.0), r"^accuracy: must lie in \(0, 1\)"),
    (dict(accuracy=0.0), r"^accuracy: must lie in \(0, 1\)"),
    (dict(max_step=0), r"^max_step: must be positive and finite"),
    (dict(max_step=float("nan")), r"^max_step: must be positive and finite"),
    (dict(max_step=-1.0), r"^max_step: must be positive and finite"),
    (dict(integrator="rk99"), r"^integrator: unknown choice 'rk99'"),
    (dict(integrator="radau"), r"^integrator: unknown choice 'radau' \(did you mean 'radau[13]'\?\)"),
    (dict(integrator="explicit_euler"), r"^integrator: 'explicit_euler' is fixed-step \(no error estimate"),
    (dict(integrator="cenic"), r"^integrator: 'cenic' needs a MultibodyPlant"),
    (dict(config="radau3"), r"^config: expected a pydrake SimulatorConfig"),
    (dict(config=SimulatorConfig(use_error_control=False)), r"^config.use_error_control: must be True"),
    (dict(config=SimulatorConfig(integration_scheme="runge_kutta2")), r"^config.integration_scheme: 'runge_kutta2' "
                                                                       r"is fixed-step"),
    (dict(config=SimulatorConfig(accuracy=0.0)), r"^config.accuracy: must lie in \(0, 1\)"),
    (dict(config=SimulatorConfig(max_step_size=0.0)), r"^config.max_step_size: must be positive"),
    (dict(config=SimulatorConfig(start_time=1.0)), r"^config.start_time: must be 0"),
    (dict(monitor="yes"), r"^monitor: expected True or False"),
    (dict(progress=1), r"^progress: expected True or False"),
    (dict(monitor_period=0.0), r"^monitor_period:"),
    (dict(implementation="fortran"), r"^implementation:"),
])
def test_simulate_refuses_bad_arguments_naming_them(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        simulate(paper_case(2), **kwargs)


def test_simulate_refuses_a_non_scenario():
    with pytest.raises(TypeError, match=r"^scenario: expected a Scenario"):
        simulate("case2")


def test_every_drake_scheme_is_either_usable_or_refused_with_its_reason():
    """The scheme tables of flexform_drake.checks against Drake: error-controlled schemes run with error control."""
    from pydrake.systems.analysis import GetIntegrationSchemes
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator

    schemes = set(GetIntegrationSchemes())
    assert schemes == set(checks.ERROR_CONTROLLED_SCHEMES) | set(checks.REFUSED_SCHEMES)
    for scheme in sorted(schemes - {"cenic"}):
        builder = DiagramBuilder()
        integrator = builder.AddSystem(Integrator(1))
        source = builder.AddSystem(ConstantVectorSource([1.0]))
        builder.Connect(source.get_output_port(), integrator.get_input_port())
        simulator = Simulator(builder.Build())
        ApplySimulatorConfig(SimulatorConfig(integration_scheme=scheme, accuracy=1e-3), simulator)
        fixed = simulator.get_integrator().get_fixed_step_mode()
        assert fixed == (scheme in checks.REFUSED_SCHEMES), scheme


def test_config_is_applied_and_the_keywords_map_onto_it():
    sc = paper_case(2)
    config = SimulatorConfig(integration_scheme="runge_kutta3", accuracy=1e-5, max_step_size=0.25)
    by_config = simulate(sc, duration=1.0, config=config)
    by_keywords = simulate(sc, duration=1.0, integrator="runge_kutta3", accuracy=1e-5, max_step=0.25)
    assert by_config.integrator == "runge_kutta3" and by_config.accuracy == 1e-5
    np.testing.assert_array_equal(by_config.states, by_keywords.states)
    np.testing.assert_array_equal(by_config.times, by_keywords.times)
    assert np.max(np.diff(by_config.times)) <= 0.25 + 1e-12
    default = sim_config.simulator_config(sc)
    assert default.integration_scheme == sim_config.DEFAULT_INTEGRATOR
    assert default.max_step_size == sim_config.DEFAULT_MAX_STEP and default.use_error_control


def test_a_config_that_leaves_accuracy_unset_keeps_the_scenarios_accuracy():
    sc = dataclasses.replace(paper_case(2), accuracy=1e-9)
    merged = sim_config.simulator_config(sc, config=SimulatorConfig(integration_scheme="radau3", max_step_size=0.05))
    assert merged.accuracy == 1e-9 and merged.max_step_size == 0.05 and merged.integration_scheme == "radau3"


def test_a_config_names_its_scheme_even_drakes_default():
    merged = sim_config.simulator_config(paper_case(2), config=SimulatorConfig(integration_scheme="runge_kutta3"))
    assert merged.integration_scheme == "runge_kutta3"
    assert merged.accuracy == sim_config.default_accuracy("runge_kutta3")


def test_a_config_that_sets_accuracy_wins_over_the_scenarios():
    sc = dataclasses.replace(paper_case(2), accuracy=1e-9)
    assert sim_config.simulator_config(sc, config=SimulatorConfig(accuracy=1e-6)).accuracy == 1e-6


def test_an_explicit_argument_fills_a_field_the_config_leaves_unset():
    merged = sim_config.simulator_config(paper_case(2), accuracy=1e-8, config=SimulatorConfig(max_step_size=0.05))
    assert merged.accuracy == 1e-8 and merged.max_step_size == 0.05


@pytest.mark.parametrize("argument, field, value, config_value", [
    ("accuracy", "accuracy", 1e-3, 1e-5),
    ("integrator", "integration_scheme", "runge_kutta5", "radau3"),
    ("max_step", "max_step_size", 0.05, 0.25),
])
def test_an_argument_that_conflicts_with_a_config_field_names_both(argument, field, value, config_value):
    config = SimulatorConfig(**{field: config_value})
    with pytest.raises(ValueError, match=rf"^{argument}: .* conflicts with config\.{field} = "):
        simulate(paper_case(2), duration=1.0, config=config, **{argument: value})


def test_an_argument_equal_to_the_config_field_is_no_conflict():
    config = SimulatorConfig(accuracy=1e-5)
    assert sim_config.simulator_config(paper_case(2), accuracy=1e-5, config=config).accuracy == 1e-5


def test_progress_bar_over_simulated_time_on_stderr(monkeypatch, capsys):
    monkeypatch.setattr(simulation, "PROGRESS_DELAY", 0.0)
    quiet = simulate(paper_case(2), duration=1.0)
    assert capsys.readouterr().err == ""
    shown = simulate(paper_case(2), duration=1.0, progress=True)
    err = capsys.readouterr().err
    assert "case2 (simulated s)" in err and "/1 s" in err
    np.testing.assert_array_equal(quiet.states, shown.states)  # watching does not change the run
    simulate(paper_case(2), duration=1.0, progress=True, monitor=False)
    assert "case2 (simulated s)" in capsys.readouterr().err
