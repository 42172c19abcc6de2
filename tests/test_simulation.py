"""Closed-loop simulations of the paper's cases (Section 4): the formation is reached, U never rises."""

import json

import numpy as np
import pytest
from scipy.optimize import least_squares

from flexform_drake.model import formation, kinematics
from flexform_drake.scenario.paper import PAPER_X_STAR, paper_case
from flexform_drake.sim.simulation import simulate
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


def test_summary_is_json_with_the_issue_fields(case2_run):
    summary = json.loads(json.dumps(case2_run.summary()))
    for key in ("final_q", "final_x_end", "max_formation_error", "U_initial", "U_final", "max_U_rise", "monitor",
                "wall_seconds", "steps"):
        assert key in summary
    np.testing.assert_allclose(summary["final_q"], case2_run.q[-1], rtol=0, atol=0)
    assert np.shape(summary["final_x_end"]) == (4, 2)
    assert summary["monitor"] == "ok" and summary["converged"] is True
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


def test_simulate_refuses_bad_settings(case2_run):
    sc = case2_run.scenario
    with pytest.raises(ValueError, match=r"^duration:"):
        simulate(sc, duration=-1.0)
    with pytest.raises(ValueError, match=r"^accuracy:"):
        simulate(sc, accuracy=2.0)
    with pytest.raises(ValueError, match=r"^integrator: unknown scheme 'rk99'"):
        simulate(sc, duration=0.1, integrator="rk99")
    with pytest.raises(ValueError, match=r"^implementation:"):
        simulate(sc, duration=0.1, implementation="fortran")
