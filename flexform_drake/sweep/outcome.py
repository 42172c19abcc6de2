"""One sample on a worker: simulate it with a divergence guard and reduce the run to one row.

Outcome per sample (one row): initial/final/tail formation error (max |e_k|, eq. (24)), final
velocity, settling time (the first time after which max |e_k| stays below ``threshold``),
``converged`` (final max |e_k| and max |q̇| both below ``threshold``, no divergence), the largest
rise of U (eq. (29)) seen by the Lyapunov monitor and its verdict (reported, not enforced: the
monitor stops only a run that diverges, by its own divergence bound; see ``simulate_guarded``),
``diverged``, wall time, sample id and seed.
"""

from __future__ import annotations

import os
import socket
import time

import numpy as np

from flexform_drake.executors import limit_threads
from flexform_drake.model import formation, kinematics
from flexform_drake.model.state import positions, velocities
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim.simulation import simulate
from flexform_drake.sweep.spec import SampleTask, sample_scenario
from flexform_drake.systems.lyapunov import lyapunov_value

TAIL_FRACTION = 0.25  # tail_formation_error: time average of max |e_k| over this last share of the run
MAX_ERROR_SAMPLES = 4000  # formation errors are evaluated on at most this many logged samples

# The outcome columns of a row and their values when the sample failed before producing them.
OUTCOME_DEFAULTS = {
    "num_manipulators": -1, "initial_formation_error": float("nan"), "final_formation_error": float("nan"),
    "tail_formation_error": float("nan"), "final_velocity": float("nan"), "settling_time": float("nan"),
    "converged": False, "diverged": False, "U_initial": float("nan"), "U_final": float("nan"),
    "max_U_rise": float("nan"), "monitor": "", "simulated_time": 0.0, "steps": 0, "sim_wall_seconds": 0.0,
}


def max_formation_errors(scenario: Scenario, states: np.ndarray) -> np.ndarray:
    """max_k |e_k| of the actual end-effectors (eq. (24)) for states (T, N, 4)."""
    states = np.asarray(states, dtype=float)
    x = np.stack([kinematics.end_effector_position(m, positions(states[:, i]).T)
                  for i, m in enumerate(scenario.manipulators)])  # (N, 2, T): every sample at once
    e = formation.formation_error(scenario.method, x, scenario.graph.edges, scenario.target)
    return np.max(np.abs(e), axis=0)


def settling_time(times: np.ndarray, errors: np.ndarray, threshold: float) -> float:
    """The first time after which ``errors`` stays below ``threshold``; NaN if it ends above."""
    above = np.flatnonzero(~(errors < threshold))
    if above.size == 0:
        return float(times[0])
    if above[-1] == len(errors) - 1:
        return float("nan")
    return float(times[above[-1] + 1])


def tail_average(times: np.ndarray, values: np.ndarray, fraction: float = TAIL_FRACTION) -> float:
    """Time average of ``values`` over the last ``fraction`` of [times[0], times[-1]] (trapezoid)."""
    start = times[-1] - fraction * (times[-1] - times[0])
    keep = times >= start
    t, v = times[keep], values[keep]
    if len(t) < 2 or t[-1] == t[0]:
        return float(values[-1])
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def _verdict(monitor) -> tuple[bool, str]:
    """(whether the run diverged, the monitor column) from a ``MonitorVerdict``.

    The sweep's monitor only reports (``simulate_guarded``), so "diverged" — a non-finite state or
    U, or U past ``monitor.DIVERGENCE_FACTOR`` x max(U(0), E_ref) — is the one status that stops a
    run; "reported" (e.g. eq. (31) broken by camera noise) is kept in the column but is no divergence.
    """
    return monitor.status == "diverged", "ok" if monitor.ok else f"{monitor.status}: {monitor.message}"


def outcome(result, threshold: float) -> dict:
    """The outcome columns of a row (the keys of OUTCOME_DEFAULTS) from a SimulationResult."""

    sc, times, states = result.scenario, result.times, result.states
    finite = bool(np.all(np.isfinite(states)))
    picks = np.unique(np.concatenate([np.linspace(0, len(times) - 1, min(len(times), MAX_ERROR_SAMPLES)).astype(int),
                                      [len(times) - 1]]))
    errors = max_formation_errors(sc, states[picks]) if finite else np.full(len(picks), np.nan)
    t = times[picks]
    U0 = float(lyapunov_value(sc, states[0]))
    U1 = float(lyapunov_value(sc, states[-1])) if finite else float("nan")
    final_velocity = float(np.max(np.abs(velocities(states[-1])))) if finite else float("nan")
    diverged, verdict = _verdict(result.monitor)
    diverged = diverged or (not finite) or float(times[-1]) < 0.999999 * sc.duration
    final_error = float(errors[-1])
    converged = bool(not diverged and final_error < threshold and final_velocity < threshold)
    return {
        "num_manipulators": sc.num_manipulators,
        "initial_formation_error": float(errors[0]),
        "final_formation_error": final_error,
        "tail_formation_error": tail_average(t, errors) if finite else float("nan"),
        "final_velocity": final_velocity,
        "settling_time": settling_time(t, errors, threshold) if not diverged else float("nan"),
        "converged": converged,
        "diverged": bool(diverged),
        "U_initial": U0,
        "U_final": U1,
        "max_U_rise": float(result.max_U_rise),
        "monitor": verdict,
        "simulated_time": float(times[-1]),
        "steps": int(result.steps),
        "sim_wall_seconds": float(result.wall_seconds),
    }


def simulate_guarded(scenario: Scenario, **kwargs):
    """``simulation.simulate`` with the Lyapunov monitor reporting only: every check is recorded in
    the verdict, and only its divergence bound stops the run (``outcome`` reads the verdict)."""

    return simulate(scenario, monitor=True, monitor_enforce=False, **kwargs)


def run_sample(task: SampleTask) -> dict:
    """Simulates one sample and returns its row (inputs, outcome, bookkeeping); never raises
    for a failing simulation: the row's ``error`` says what went wrong."""
    limit_threads()
    start = time.perf_counter()
    row = {"sample_id": task.sample_id, "seed": task.seed, **task.values}
    row.update(OUTCOME_DEFAULTS)
    row["error"] = ""
    try:
        scenario = sample_scenario(task.scenario, task.values, task.seed)
        duration = task.duration if task.duration is not None else scenario.duration
        scenario = scenario.replace(duration=duration)
        result = simulate_guarded(scenario, integrator=task.integrator, accuracy=task.accuracy)
        row.update(outcome(result, task.threshold))
    except Exception as exc:  # noqa: BLE001 - a failed sample is a row, not a failed sweep
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
    row["wall_seconds"] = time.perf_counter() - start
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["spec_id"] = task.spec_id
    return row
