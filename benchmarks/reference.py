"""Scoring a run by fidelity: its final q and q̇ against the tight reference, and its energy balance.

The reference is the numba Dormand-Prince loop of ``numba_peer.py`` at rtol 1e-12, atol 1e-14 (it agrees
with scipy's DOP853 on the numpy peer to <= 1e-13 rad on paper Cases 1-3, both methods); without numba it
falls back to the numpy peer with scipy's DOP853 at the same tolerances (slower, same answer).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import scipy_peer  # noqa: E402

try:
    import numba_peer
except ImportError:  # numba is a dev extra
    numba_peer = None

REFERENCE_RTOL = 1e-12
REFERENCE_ATOL = 1e-14


def reference_state(scenario, duration: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Final q (N, 2) and q̇ (N, 2) of the tight reference run of ``scenario`` over ``duration`` (default: its own)."""
    duration = float(scenario.duration if duration is None else duration)
    if numba_peer is not None:
        return numba_peer.reference_state(scenario, duration, rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL)
    peer = scipy_peer.VectorizedFormation(scenario)
    sol = solve_ivp(peer.rhs, (0.0, duration), peer.y0, method="DOP853", rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL)
    y, n = sol.y[:, -1], peer.n
    return y[:2 * n].reshape(n, 2), y[2 * n:].reshape(n, 2)


def reference_q(scenario, duration: float | None = None) -> np.ndarray:
    """Final q (N, 2) of the tight reference run."""
    return reference_state(scenario, duration)[0]


def final_q(result) -> np.ndarray:
    """(N, 2) q at the last sample of a SimulationResult."""
    return np.asarray(result.states[-1][:, :2])


def deviation(q, reference) -> float:
    """max |q - q_ref| (rad)."""
    return float(np.max(np.abs(np.asarray(q) - np.asarray(reference))))


def energy_balance_error(result) -> float:
    """max_t |U + Σ W_i - U(0)| / U(0) over the logged samples of a SimulationResult (eq. (31))."""
    balance = np.asarray(result.energy_balance)
    return float(np.max(np.abs(balance - balance[0])) / balance[0])


def score(result, scenario=None) -> dict:
    """{"deviation": final-q deviation from the reference (rad), "velocity": final-q̇ deviation (rad/s),
    "energy": relative energy-balance error}."""
    scenario = result.scenario if scenario is None else scenario
    q_ref, v_ref = reference_state(scenario, float(result.times[-1]))
    return {"deviation": deviation(final_q(result), q_ref),
            "velocity": deviation(np.asarray(result.states[-1][:, 2:]), v_ref),
            "energy": energy_balance_error(result)}
