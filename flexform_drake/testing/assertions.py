"""Assertions on a SimulationResult for pytest: U never rises, the formation is reached, passive joints rest.

Each raises ``AssertionError`` with a message that says what went wrong, when and by how much,
and whether the run was stopped early (pytest shows it as the test's failure; the helpers' own
frames are hidden from the traceback with ``__tracebackhide__``). They read only
``result.scenario``, ``result.times``, ``result.states`` (T, N, 4) and ``result.U`` (eq. (29) at
every sample), plus the run's monitor verdict where there is one, so they work on any run:
``simulate()``, a resampled result, or a result assembled from a diagram of your own.
"""

from __future__ import annotations

import numpy as np

from flexform_drake import checks
from flexform_drake.model import formation, kinematics
from flexform_drake.model.state import positions, velocities
from flexform_drake.sim.result import CONVERGED_FORMATION_ERROR
from flexform_drake.testing.power_balance import worst_arm

# The paper's "desired shape reached" threshold, the one SimulationResult.summary() uses.
DEFAULT_TOL = CONVERGED_FORMATION_ERROR
# Allowed rise of U relative to U(0): room for rounding and for integrators other than the default,
# far below the rise a push or a wrong controller causes (docs/testing.md).
DEFAULT_RTOL = 1e-9


def monitor_verdict(result) -> tuple[str, str, float | None]:
    """(status, message, time) of the run's Lyapunov monitor, for any form of ``result.monitor``.

    status is "ok", "reported" (a rise was only reported, e.g. under camera noise), "stopped" (the
    monitor stopped the run) or "diverged" (U became non-finite). ``result.monitor`` may be a
    MonitorVerdict (with ``status``, ``message``, ``time``), the older plain string ("ok",
    "reported: ...", or the failure message), or missing (no monitor: "ok").
    """
    __tracebackhide__ = True
    verdict = getattr(result, "monitor", None)
    if verdict is None:
        return "ok", "", None
    if hasattr(verdict, "status"):
        return str(verdict.status), str(getattr(verdict, "message", "") or ""), getattr(verdict, "time", None)
    if isinstance(verdict, str):
        if verdict == "ok":
            return "ok", "", None
        if verdict.startswith("reported"):
            return "reported", verdict.partition(": ")[2] or verdict, None
        return ("diverged" if "not finite" in verdict else "stopped"), verdict, None
    raise TypeError(f"result.monitor: expected a MonitorVerdict or a string, got {type(verdict).__name__}")


def _stopped_note(result) -> str:
    """'. The run was stopped early at t = ... s: <why>' when the monitor ended it, else ''."""
    status, message, when = monitor_verdict(result)
    if status not in ("stopped", "diverged"):
        return ""
    at = f" at t = {when:.6g} s" if when is not None else f" at t = {float(result.times[-1]):.6g} s"
    return f". The run was stopped early{at} (monitor: {status}): {message}"


def _arm_note(result, start: int, stop: int, tolerance: float) -> str:
    """'. Manipulator i (KIND) broke eq. (31) first: ...' for the arm that added energy over [start, stop]."""
    if not hasattr(result.scenario, "manipulators"):
        return ""
    arm = worst_arm(result, start, stop, tolerance)
    return "" if arm is None else ". M" + arm.describe(result.scenario).removeprefix("m")


def _U(result) -> np.ndarray:
    U = getattr(result, "U", None)
    if U is None:
        from flexform_drake.systems.lyapunov import lyapunov_value

        U = [lyapunov_value(result.scenario, row) for row in result.states]
    return np.asarray(U, dtype=float)


def _terms_change(result, a: int, b: int) -> str:
    """How each term of eq. (29) changed from sample a to sample b."""
    from flexform_drake.systems.lyapunov import lyapunov_terms

    before = lyapunov_terms(result.scenario, result.states[a])
    after = lyapunov_terms(result.scenario, result.states[b])
    names = ("V(e) (virtual springs)", "kinetic energy", "passive-joint springs")
    return ", ".join(f"{name} {float(y - x):+.3e} J" for name, x, y in zip(names, before, after))


def assert_lyapunov_nonincreasing(result, *, rtol: float | None = None, atol: float = 1e-14) -> None:
    """U of eq. (29) never rises along ``result``: U(t_k) - min_{s<=k} U(t_s) <= rtol U(0) + atol.

    Along the closed loop U̇ = -k_D |q̇^a|² <= 0 (eq. (31)), so any rise beyond integration error
    means the controller (or a disturbance) injects energy. Give it the integrator's own samples
    (``simulate()``'s result), not ``result.resample(...)``: a cubic spline between steps can
    overshoot.

    Args:
        result: a SimulationResult.
        rtol: allowed rise relative to U(0); default DEFAULT_RTOL.
        atol: allowed absolute rise (J).

    The logged series decides. A run that the monitor stopped (or that diverged) fails too: it
    ended early, so it cannot show U decreasing over the horizon. A violation the monitor only
    *reported* (disturbances on, ``monitor_enforce=False``) fails only if the series shows it.

    Raises:
        AssertionError: naming the largest rise (J), when it happened, from which minimum, how each
            term of U changed, the first arm whose loop broke eq. (31) (``testing.power_balance``),
            and the monitor's verdict when the monitor stopped the run.
    """
    __tracebackhide__ = True
    checks.run("result", result)
    status, message, when = monitor_verdict(result)
    U, t = _U(result), np.asarray(result.times, dtype=float)
    name = getattr(result.scenario, "name", "scenario")
    rtol = DEFAULT_RTOL if rtol is None else float(rtol)
    tolerance = rtol * abs(U[0]) + atol
    if not np.all(np.isfinite(U)):
        k = int(np.flatnonzero(~np.isfinite(U))[0])
        raise AssertionError(f"{name}: U is not finite at t = {t[k]:.6g} s (sample {k}): the run diverged")
    running_min = np.minimum.accumulate(U)
    rise = U - running_min
    k = int(np.argmax(rise))
    if rise[k] > tolerance:
        m = int(np.flatnonzero(U[:k + 1] == running_min[k])[-1])
        first = int(np.flatnonzero(rise > tolerance)[0])
        text = (f"{name}: U rose by {rise[k]:.3e} J (tolerance {tolerance:.1e} J = {rtol:.1e} x U(0) + {atol:.0e}) "
                f"between t = {t[m]:.6g} s (U = {U[m]:.6e} J) and t = {t[k]:.6g} s (U = {U[k]:.6e} J); "
                f"first beyond tolerance at t = {t[first]:.6g} s; U(0) = {U[0]:.6e} J. "
                f"Change of each term of eq. (29): {_terms_change(result, m, k)}")
        text += _arm_note(result, m, k, tolerance) + _stopped_note(result)
        evenly = len(t) > 2 and np.allclose(np.diff(t), t[1] - t[0], rtol=1e-9, atol=0.0)
        if status not in ("stopped", "diverged") and evenly:
            text += (". The samples are evenly spaced: a resampled result? A spline between integrator steps "
                     "can overshoot; assert on simulate()'s own samples")
        raise AssertionError(text)
    if status in ("stopped", "diverged"):
        at = f" at t = {when:.6g} s" if when is not None else ""
        raise AssertionError(f"{name}: the Lyapunov monitor {status} the run{at}: {message} "
                             f"(logged U rose by at most {rise[k]:.3e} J)"
                             f"{_arm_note(result, 0, len(t) - 1, tolerance)}")


def _edge_label(scenario, k: int) -> str:
    i, j = scenario.graph.edges[k]
    return f"edge {k + 1} (manipulator {i + 1} - manipulator {j + 1})"


def assert_formation_reached(result, tol: float = DEFAULT_TOL, *, virtual: bool = False,
                             velocity_tol: float | None = None) -> None:
    """At the last sample every formation error |e| of eq. (24) is below ``tol``.

    Args:
        result: a SimulationResult.
        tol: bound on every component of e = f_G(x) - f_G(x*) (m² per edge for the distance
            method, m per coordinate for the displacement method).
        virtual: check the virtual end-effectors x̂ (what the controllers steer) instead of the
            actual ones.
        velocity_tol: if given, also require every |q̇| below it (rad/s): the team came to rest.

    Raises:
        AssertionError: naming the worst edge (1-based, as in the paper), its error and the time,
            and when the monitor stopped the run early.
    """
    __tracebackhide__ = True
    checks.run("result", result)
    sc, final, t_end = result.scenario, np.asarray(result.states[-1]), float(result.times[-1])
    if virtual:
        x = np.array([kinematics.virtual_end_effector(m, q) for m, q in zip(sc.manipulators, positions(final))])
    else:
        x = np.array([kinematics.end_effector_position(m, q) for m, q in zip(sc.manipulators, positions(final))])
    e = np.abs(np.asarray(formation.formation_error(sc.method, x, sc.graph.edges, sc.target), dtype=float))
    per_edge = e.reshape(sc.graph.num_edges, -1).max(axis=1)
    k = int(np.argmax(per_edge))
    which = "virtual" if virtual else "actual"
    if not per_edge[k] < tol:
        text = (f"{sc.name}: formation not reached at t = {t_end:.6g} s: max |e| = {per_edge[k]:.3e} "
                f"(tolerance {tol:.1e}) on {_edge_label(sc, k)}, {which} end-effectors, eq. (24); "
                f"{int(np.sum(per_edge >= tol))} of {sc.graph.num_edges} edges above tolerance")
        raise AssertionError(text + _stopped_note(result))
    if velocity_tol is not None:
        v = np.abs(velocities(final))
        i, j = np.unravel_index(int(np.argmax(v)), v.shape)
        if not v[i, j] < velocity_tol:
            raise AssertionError(f"{sc.name}: formation reached but not at rest at t = {t_end:.6g} s: "
                                 f"|q̇_{i + 1},{j + 1}| = {v[i, j]:.3e} rad/s (tolerance {velocity_tol:.1e})"
                                 + _stopped_note(result))


def assert_passive_joints_at_rest(result, tol: float = DEFAULT_TOL) -> None:
    """At the last sample every passive joint has |q| < tol (rad) and |q̇| < tol (rad/s).

    At the equilibrium of Theorem 1 the passive springs are relaxed (q^u = 0) and nothing moves.

    Raises:
        AssertionError: naming each passive joint q_i,j (1-based) that is off, with its angle and rate,
            and when the monitor stopped the run early.
    """
    __tracebackhide__ = True
    checks.run("result", result)
    sc, final, t_end = result.scenario, np.asarray(result.states[-1]), float(result.times[-1])
    off = []
    for i, m in enumerate(sc.manipulators):
        for j in m.passive_joints:
            q, v = float(positions(final[i])[j]), float(velocities(final[i])[j])
            if not (abs(q) < tol and abs(v) < tol):
                off.append(f"q_{i + 1},{j + 1} of manipulator_{i + 1} ({m.kind.value.upper()}): q = {q:.3e} rad, "
                           f"q̇ = {v:.3e} rad/s")
    if off:
        raise AssertionError(f"{sc.name}: passive joints not at rest at t = {t_end:.6g} s "
                             f"(tolerance {tol:.1e}): " + "; ".join(off) + _stopped_note(result))
