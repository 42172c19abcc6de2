"""The default simulate() is faithful: paper Cases 1-3, both methods, end within 1e-6 rad (and 1e-6 rad/s) of an
independent tight reference, with the energy balance of eq. (31) kept to 1e-6 U(0) — and still do at 2x looser
accuracy (Drake RK5's final deviation is not monotone in the accuracy: one lucky setting proves nothing).

The reference is benchmarks/numba_peer.py (the closed loop written again from the paper's equations, sharing no
code with the library) integrated by a compiled Dormand-Prince loop at rtol 1e-12, atol 1e-14.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.simulation import simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import reference  # noqa: E402
import scipy_peer  # noqa: E402

numba_peer = pytest.importorskip("numba_peer", reason="numba (a dev extra) is not installed: no tight reference")

DEVIATION_LIMIT = 1e-6  # rad, the fidelity every default run must reach
ENERGY_LIMIT = 1e-6  # |U + sum W_i - U(0)| / U(0), eq. (31)
VELOCITY_LIMIT = 1e-6  # rad/s: the final q̇ too (also the summary's convergence threshold)
CASES = [pytest.param(n, m, id=f"case{n}-{m}", marks=[pytest.mark.slow] if m == "displacement" else [])
         for m in ("distance", "displacement") for n in (1, 2, 3)]

_runs: dict = {}


def run(case: int, method: str, looser: float = 1.0):
    """The default simulate() of a paper case (accuracy ``looser`` x the default), scored; cached per module."""
    key = (case, method, looser)
    if key not in _runs:
        scenario = paper_case(case, method)
        accuracy = None
        if looser != 1.0:
            accuracy = looser * run(case, method)[0].accuracy
        result = simulate(scenario, accuracy=accuracy)
        _runs[key] = (result, reference.score(result, scenario))
    return _runs[key]


def status(result) -> str:
    return getattr(result.monitor, "status", result.monitor)


def test_numba_rhs_equals_numpy_peer(random_scenario, rng):
    """The reference's compiled right-hand side is the numpy peer's, for random mixed teams of both methods."""
    for method in ("distance", "displacement"):
        scenario = random_scenario(num_nodes=7, method=method)
        numpy_rhs, numba_rhs = scipy_peer.VectorizedFormation(scenario), numba_peer.NumbaFormation(scenario)
        for _ in range(5):
            y = rng.uniform(-2, 2, numpy_rhs.y0.size)
            np.testing.assert_allclose(numba_rhs.rhs(0.0, y), numpy_rhs.rhs(0.0, y), rtol=1e-12, atol=1e-12)


def test_reference_agrees_with_scipy_dop853():
    """The compiled loop's final q equals scipy DOP853 on the numpy peer (both at rtol 1e-12): converged."""
    scenario = paper_case(2)
    q_scipy = scipy_peer.run(scenario, duration=scenario.duration, rtol=1e-12, atol=1e-14, method="DOP853")[3]
    assert reference.deviation(reference.reference_q(scenario), q_scipy) < 1e-11


def test_reference_agrees_with_tight_library_run():
    """The library at a tight setting ends where the reference does (the peer models the same loop)."""
    scenario = paper_case(3)
    result = simulate(scenario, integrator="runge_kutta5", accuracy=1e-10, monitor=False)
    assert reference.score(result)["deviation"] < 1e-9


@pytest.mark.parametrize("case, method", CASES)
def test_default_final_q_within_1e6_rad_of_reference(case, method):
    result, score = run(case, method)
    assert status(result) == "ok"
    assert result.times[-1] == pytest.approx(result.scenario.duration)
    assert score["deviation"] <= DEVIATION_LIMIT, (result.integrator, result.accuracy, score)


@pytest.mark.parametrize("case, method", CASES)
def test_default_final_velocity_within_1e6_of_reference(case, method):
    """No chatter near rest: an explicit scheme at its stability bound leaves |q̇| ~ 1e-5 rad/s there."""
    result, score = run(case, method)
    assert score["velocity"] <= VELOCITY_LIMIT, (result.integrator, result.accuracy, score)


@pytest.mark.parametrize("case, method", CASES)
def test_default_energy_balance_within_1e6_of_U0(case, method):
    result, score = run(case, method)
    assert score["energy"] <= ENERGY_LIMIT, (result.integrator, result.accuracy, score)


@pytest.mark.parametrize("case, method", CASES)
def test_default_has_margin_at_2x_looser_accuracy(case, method):
    result, score = run(case, method, looser=2.0)
    assert score["deviation"] <= DEVIATION_LIMIT and score["velocity"] <= VELOCITY_LIMIT \
        and score["energy"] <= ENERGY_LIMIT, (result.integrator, result.accuracy, score)


def test_a_loose_setting_is_caught():
    """The yardstick discriminates: the former default (radau3 at 1e-2) ends Case 2 far outside 1e-6 rad."""
    scenario = paper_case(2)
    score = reference.score(simulate(scenario, integrator="radau3", accuracy=1e-2))
    assert score["deviation"] > 10 * DEVIATION_LIMIT and score["energy"] > 10 * ENERGY_LIMIT
