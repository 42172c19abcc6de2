"""A Simulator monitor that checks Theorem 3.1 along a run: eq. (31) exactly, U never rising, no divergence.

Three checks, at most every ``period`` simulated seconds (the finiteness of the state after every step):

- **identity** (eq. (31)): U̇ = ∂U/∂x · ẋ, from the diagram's own derivatives, must equal
  U̇_ideal = -Σ_i k_D ||q̇_i^a||^2 - friction power. Both sides are evaluated at the same state, so
  the integrator plays no part: they agree to rounding, |U̇ - U̇_ideal| <= IDENTITY_RTOL x scale,
  where scale is the size of the terms summed and cancelled (``lyapunov.LyapunovRates``).
  IDENTITY_RTOL sits far above rounding and far below the violations the check must catch
  (docs/simulate.md has the measured margins).
- **integrated**: U must not rise above its running minimum by more than the integration error,
  measured as it happens: the energy balance B = U + Σ_i W_i equals U(0) exactly by eq. (31) (the
  controllers integrate W_i), so |B - U(0)| is the integrator's error in U + ΣW. A rise of the
  computed U over its running minimum is at most the error at both ends: tolerance =
  DRIFT_FACTOR (2) x the largest |B - U(0)| so far + ROUNDING_ULPS ulps of U(0). Under friction
  the friction's work W_f (not integrated by the controllers) is added to B, integrated by the
  trapezoid rule over the integrator's steps, so the measured error includes that quadrature error
  and the integrated check is looser there, while the identity check is as tight as ever.
- **divergence**: a non-finite state or U, or U above DIVERGENCE_FACTOR x max(U(0), E_ref)
  (E_ref = Σ ½ (K_1 + K_2) (1 rad)^2, so that a team starting at rest is guarded too; since
  ½ q̇^T M q̇ <= U this also bounds every joint speed), or a joint speed above MAX_SPEED, stops the
  run with status "diverged". An ideal closed loop never comes near: U <= U(0).

With ``enforce`` (the paper's loop, and friction alone) a failed identity or integrated check stops
the run; without (noise, sampling, delay, saturation, model mismatch: eq. (31) need not hold) the
largest violation of each check is recorded and reported. ``verdict()`` gives the MonitorVerdict.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from flexform_drake import checks
from flexform_drake.systems.lyapunov import MonitorVerdict

EPS = float(np.finfo(float).eps)
IDENTITY_RTOL = 1e-12
DRIFT_FACTOR = 2.0
ROUNDING_ULPS = 64
DIVERGENCE_FACTOR = 100.0
# The compiled checks' codes for how a run stopped (``sim/integrator_c.py``): status, and check
# (finite: a = 0 for the state, 1 for U or U̇; bound: 4 for U, 5 for a joint speed).
STOP_STATUS = {1: "stopped", 2: "diverged"}
STOP_CHECK = {1: "identity", 2: "integrated", 3: "finite", 4: "bound", 5: "bound"}
MAX_SPEED = checks.MAX_RATE  # rad/s (1e3, about 160 revolutions per second): the bound on any input velocity too


@dataclasses.dataclass
class _Worst:
    """The largest violation of one check: value, when, the tolerance then, and how many checks failed."""

    value: float = 0.0
    time: float | None = None
    tolerance: float = 0.0
    count: int = 0

    def record(self, value: float, time: float, tolerance: float) -> None:
        self.count += 1
        if self.time is None or value > self.value:
            self.value, self.time, self.tolerance = value, time, tolerance


@dataclasses.dataclass
class LyapunovMonitor:
    """A ``Simulator.set_monitor`` callback for the checks of this module.

    Args:
        rates: root context -> (U, U̇, U̇_ideal) (``FormationDiagram.lyapunov_rates``); a ``scale``
            attribute on the result (``LyapunovRates``) sets the identity tolerance, else |U̇| + |U̇_ideal|.
        dissipated: root context -> Σ_i W_i (J), for the energy balance; None: rounding-only tolerance.
        velocity_indices: where the joint velocities sit in the continuous state, for the speed
            bound; None: not checked.
        period: simulated seconds between checks (0: after every step).
        enforce: stop on a failed identity or integrated check (else report it).
        friction_power: continuous state -> Σ_i q̇_i · τ_f(q̇_i) (W), when the plants have friction; its
            integral over the steps (trapezoid rule) enters the energy balance.
        identity: check eq. (31) pointwise (False: only the integrated and divergence checks).
        rise_tolerance: a fixed tolerance (J) for the integrated check instead of the measured one.
        reference_energy: E_ref of the divergence bound (J). progress: callable(t) after every step.
        outside_loop: the plant inputs fed from outside the paper's loop ('<plant>.<port>',
            ``sim.loop.outside_loop_inputs``); a stop then names them and ``monitor_enforce=False``.
        record: root context -> the memory of the same checks run in compiled code at every
            accepted integration step (``sim.integrator_c.Memory``, the discrete twin, which ends
            the run itself when they stop it): the monitor then evaluates nothing, ``check`` reads
            the record and the verdict reports from it; ``rates`` is not called.

    Attributes after a run: ``checks``, ``U_initial``, ``U_last``, ``max_rise`` (J) and its
    ``max_rise_time``, ``max_drift``
    (J, the largest energy-balance error), ``max_identity_error`` (W), ``max_identity_ratio``
    (|U̇ - U̇_ideal| / scale), ``stopped`` (the MonitorVerdict that ended the run, or None).
    """

    rates: Callable
    dissipated: Callable | None = None
    velocity_indices: object = None
    period: float = 0.0
    enforce: bool = True
    friction_power: Callable | None = None
    identity: bool = True
    rise_tolerance: float | None = None
    reference_energy: float = 0.0
    progress: Callable | None = None
    outside_loop: tuple = ()
    record: Callable | None = None
    checks: int = 0
    U_initial: float | None = None
    U_last: float | None = None
    U_min: float = np.inf
    max_rise: float = 0.0
    max_rise_time: float | None = None
    max_drift: float = 0.0
    max_identity_error: float = 0.0
    max_identity_ratio: float = 0.0
    stopped: MonitorVerdict | None = None
    friction_work: float = 0.0
    _last_power: tuple | None = None
    _B_initial: float | None = None
    _next_check: float = -np.inf
    _identity_worst: _Worst = dataclasses.field(default_factory=_Worst)
    _rise_worst: _Worst = dataclasses.field(default_factory=_Worst)

    @property
    def divergence_bound(self) -> float:
        """U above this (J) is divergence: DIVERGENCE_FACTOR x max(U(0), E_ref)."""
        return DIVERGENCE_FACTOR * max(self.U_initial or 0.0, self.reference_energy)

    @property
    def integrated_tolerance(self) -> float:
        """Largest allowed rise of U over its running minimum now (J)."""
        if self.rise_tolerance is not None:
            return float(self.rise_tolerance)
        return DRIFT_FACTOR * self.max_drift + ROUNDING_ULPS * EPS * (self.U_initial or 0.0)

    def __call__(self, root_context):
        t = root_context.get_time()
        if self.progress is not None:
            self.progress(t)
        if self.record is not None:  # the compiled checks end the run themselves; ``check`` reads them
            return EventStatus.DidNothing()
        x = root_context.get_continuous_state_vector().CopyToVector()
        # After every step, so cheaply: the sum is finite iff every entry is (or it overflowed, beyond any bound).
        if not math.isfinite(x.sum()):
            return self._stop("diverged", "finite", _finite_message(t, "the state"), t, np.inf)
        if self.friction_power is not None:
            power = float(self.friction_power(x))
            if self._last_power is not None and t > self._last_power[0]:
                self.friction_work += 0.5 * (power + self._last_power[1]) * (t - self._last_power[0])
            self._last_power = (t, power)
        if self.velocity_indices is not None and len(self.velocity_indices):
            v = x[self.velocity_indices]
            speed = max(float(v.max()), -float(v.min()))
            if speed > MAX_SPEED:
                return self._stop("diverged", "bound", _speed_message(t, speed), t, speed)
        if t < self._next_check:
            return EventStatus.DidNothing()
        return self.check(root_context)

    def check(self, root_context):
        """Runs every check now (with ``record``: reads the compiled checks' record whole); returns
        EventStatus.Failed when the run must stop."""
        if self.record is not None:
            return self.read(self.record(root_context))
        t = root_context.get_time()
        self._next_check = t + self.period
        rates = self.rates(root_context)
        U, U_dot, U_dot_ideal = (float(r) for r in rates)
        self.checks += 1
        self.U_last = U
        if self.U_initial is None:
            self.U_initial = U
        if not (np.isfinite(U) and np.isfinite(U_dot)):
            return self._stop("diverged", "finite", _finite_message(t, "U or U̇"), t, np.inf)
        if U > self.divergence_bound:
            return self._stop("diverged", "bound", _bound_message(t, U, self.divergence_bound), t, U)
        if self.identity:
            status = self._check_identity(t, U_dot, U_dot_ideal, getattr(rates, "scale", np.nan))
            if status is not None:
                return status
        return self._check_rise(t, U, root_context) or EventStatus.Succeeded()

    def _check_identity(self, t, U_dot, U_dot_ideal, scale):
        if not np.isfinite(scale):
            scale = abs(U_dot) + abs(U_dot_ideal)
        error = abs(U_dot - U_dot_ideal)
        tolerance = IDENTITY_RTOL * scale
        self.max_identity_error = max(self.max_identity_error, error)
        if scale > 0:
            self.max_identity_ratio = max(self.max_identity_ratio, error / scale)
        if error <= tolerance:
            return None
        self._identity_worst.record(error, t, tolerance)
        if self.enforce:
            return self._stop("stopped", "identity", _identity_message(t, U_dot, U_dot_ideal, error, tolerance),
                              t, error)
        return None

    def _check_rise(self, t, U, root_context):
        if self.dissipated is not None:
            B = U + float(self.dissipated(root_context)) + self.friction_work
            if self._B_initial is None:  # U(0) + Σ W_i(0): W_i need not start at 0 in a user's diagram
                self._B_initial = B
            self.max_drift = max(self.max_drift, abs(B - self._B_initial))
        rise = U - self.U_min
        if rise > self.max_rise:
            self.max_rise, self.max_rise_time = rise, t
        self.U_min = min(self.U_min, U)
        tolerance = self.integrated_tolerance
        if rise <= tolerance:
            return None
        self._rise_worst.record(rise, t, tolerance)
        if self.enforce:
            return self._stop("stopped", "integrated", _rise_message(t, rise, tolerance, U), t, rise)
        return None

    def read(self, memory):
        """Takes over everything the compiled checks recorded (``memory``: ``integrator_c.Memory``);
        EventStatus.Failed when they stopped the run."""
        self.checks = int(memory["checks"])
        if self.checks:
            self.U_initial, self.U_last, self.U_min = memory["U_initial"], memory["U_last"], memory["U_min"]
        self.max_rise, self.max_drift = memory["max_rise"], memory["max_drift"]
        self.max_rise_time = memory["max_rise_time"] if self.max_rise > 0 else None
        self.max_identity_error, self.max_identity_ratio = memory["max_identity_error"], memory["max_identity_ratio"]
        self.friction_work = memory["friction_work"]
        for worst, prefix in ((self._identity_worst, "identity"), (self._rise_worst, "rise")):
            worst.count = int(memory[f"{prefix}_count"])
            if worst.count:
                worst.value, worst.time = memory[f"{prefix}_value"], memory[f"{prefix}_time"]
                worst.tolerance = memory[f"{prefix}_tolerance"]
        code = int(memory["stop_status"])
        if not code:
            return EventStatus.Succeeded()
        t, violation = memory["stop_time"], memory["stop_violation"]
        a, b, tolerance = memory["stop_a"], memory["stop_b"], memory["stop_tolerance"]
        check = int(memory["stop_check"])
        message = {1: lambda: _identity_message(t, a, b, violation, tolerance),
                   2: lambda: _rise_message(t, violation, tolerance, a),
                   3: lambda: _finite_message(t, "the state" if a == 0.0 else "U or U̇"),
                   4: lambda: _bound_message(t, a, b),
                   5: lambda: _speed_message(t, a)}[check]()
        return self._stop(STOP_STATUS[code], STOP_CHECK[check], message, t, violation)

    def _stop(self, status, check, message, t, violation):
        if status == "stopped" and self.outside_loop:
            message += (f"; inputs from outside the paper's loop are wired ({', '.join(self.outside_loop)}), under "
                        "which eq. (31) need not hold: if they caused this, monitor_enforce=False reports "
                        "instead of stopping")
        self.stopped = MonitorVerdict(status, check, message, float(t), float(violation))
        return EventStatus.Failed(None, message)

    def verdict(self) -> MonitorVerdict:
        """The verdict so far: the stop, else the largest reported violations, else ok."""
        if self.stopped is not None:
            return self.stopped
        ident, rise = self._identity_worst, self._rise_worst
        if ident.count == 0 and rise.count == 0:
            return MonitorVerdict("ok", None, f"eq. (31) held at {self.checks} checks (largest |U̇ - U̇_ideal| = "
                                  f"{self.max_identity_ratio:.1e} of its scale); largest rise of U "
                                  f"{self.max_rise:.2e} J (tolerance {self.integrated_tolerance:.1e} J)")
        parts = []
        if ident.count:
            parts.append(f"eq. (31) violated at {ident.count} of {self.checks} checks, most at t = {ident.time:.6g} s "
                         f"(|U̇ - U̇_ideal| = {ident.value:.2e} W, tolerance {ident.tolerance:.1e} W)")
        if rise.count:
            parts.append(f"U rose at {rise.count} checks, most by {rise.value:.3e} J at t = {rise.time:.6g} s "
                         f"(tolerance {rise.tolerance:.1e} J)")
        elif self.max_rise > 0:  # within the balance error, which the disturbances' own work inflates here
            parts.append(f"largest rise of U {self.max_rise:.3e} J at t = {self.max_rise_time:.6g} s")
        worst, check = (rise, "integrated") if rise.count else (ident, "identity")
        message = "; ".join(parts) + " (reported, not enforced)"
        return MonitorVerdict("reported", check, message, worst.time, worst.value)

    def attach(self, simulator: Simulator) -> None:
        simulator.set_monitor(self)


def _finite_message(t, what: str) -> str:
    return f"diverged at t = {t:.6g} s: {what} is not finite"


def _speed_message(t, speed) -> str:
    return f"diverged at t = {t:.6g} s: a joint turns at {speed:.3g} rad/s, beyond MAX_SPEED = {MAX_SPEED:g} rad/s"


def _bound_message(t, U, bound) -> str:
    return (f"diverged at t = {t:.6g} s: U = {U:.3e} J passed the divergence bound {bound:.3e} J "
            f"(= {DIVERGENCE_FACTOR:g} x max(U(0), E_ref))")


def _identity_message(t, U_dot, U_dot_ideal, error, tolerance) -> str:
    return (f"eq. (31) violated at t = {t:.6g} s: U̇ = {U_dot:.6e} W but -Σ k_D ||q̇^a||² - friction power = "
            f"{U_dot_ideal:.6e} W (difference {error:.2e} W, tolerance {tolerance:.1e} W)")


def _rise_message(t, rise, tolerance, U) -> str:
    return (f"U rose by {rise:.3e} J above its running minimum at t = {t:.6g} s (tolerance {tolerance:.1e} J, "
            f"from the measured energy-balance error): U = {U:.6e} J")
