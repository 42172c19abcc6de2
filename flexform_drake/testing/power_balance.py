"""Which arm's loop broke eq. (31): the power balance of every manipulator along a logged run.

U of eq. (29) splits over the arms' states, and along the paper's closed loop each arm's share of
U̇ is its own damping: ∂U/∂x_i · ẋ_i = -k_D,i ||q̇_i^a||² (the controller of eq. (27) cancels the
spring and formation terms on the arm's active joints; the passive springs do no work on U). So

    r_i = ∂U/∂x_i · ẋ_i + k_D,i ||q̇_i^a||²

is zero for an arm whose loop is the paper's, and positive where its controller (or a push on it)
adds energy. Between two logged samples the first term is ∇_{x_i}U at the midpoint times the step
of x_i (``systems.lyapunov.SymbolicGradient``: the library's U) and the second the trapezoidal
integral of the scenario's damping power (``systems.controller.dissipation_rate``): with the
scenario's gains, as the theorem states them, whatever the wired controller logs as its W_i. The
quadrature's own error is estimated per arm (midpoint against trapezoidal rule) and an arm is named
only when what it added exceeds SAFETY times that estimate.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flexform_drake.model.state import ARM_STATE_SIZE
from flexform_drake.systems.controller import LocalFormation, dissipation_rate
from flexform_drake.systems.lyapunov import SymbolicGradient

SUBSTEPS = 16  # dense-output samples per logged step for the quadrature
MAX_SAMPLES = 8_000
# An arm is named only when what it added exceeds this many times the quadrature's error estimate:
# the estimate is the size of the error, not a bound on it.
SAFETY = 10.0


def arm_energy_excess(times, states, scenario) -> tuple[np.ndarray, np.ndarray]:
    """(excess, error) between consecutive samples of ``states`` (T, N, 4) at ``times`` (T,), both (T-1, N).

    excess: the energy (J) each arm's loop added beyond eq. (31), by Simpson's rule on each step
    (∇U and the damping power at both ends and at the midpoint). error: an estimate of that
    quadrature's own error per arm, |midpoint rule - trapezoidal rule| (J), which bounds it unless
    the samples are far too sparse for the motion.
    """
    x = np.asarray(states, dtype=float)
    n = scenario.num_manipulators
    gradient = SymbolicGradient(scenario)
    locals_ = [LocalFormation.from_scenario(scenario, i) for i in range(n)]

    def grad_and_rate(rows):
        g = np.array([gradient(row)[1] for row in rows]).reshape(len(rows), n, ARM_STATE_SIZE)
        r = np.array([[float(dissipation_rate(local, s)) for local, s in zip(locals_, row)] for row in rows])
        return g, r

    g_end, r_end = grad_and_rate(x)
    g_mid, r_mid = grad_and_rate(0.5 * (x[1:] + x[:-1]))
    dx = np.diff(x, axis=0)
    dt = np.diff(np.asarray(times, dtype=float))[:, None]
    mid = np.sum(g_mid * dx, axis=2) + r_mid * dt
    trap = np.sum(0.5 * (g_end[1:] + g_end[:-1]) * dx, axis=2) + 0.5 * (r_end[1:] + r_end[:-1]) * dt
    return (2.0 * mid + trap) / 3.0, np.abs(mid - trap)


def _samples(result, start: int, stop: int):
    """(times, states) over logged samples [start, stop]: SUBSTEPS per step from the dense output when the
    run has one (the midpoint quadrature's error falls with the square of the spacing), else the samples."""
    times = np.asarray(result.times, dtype=float)[start:stop + 1]
    if getattr(result, "dense", None) is None or len(times) < 2:
        return times, np.asarray(result.states)[start:stop + 1]
    count = min(MAX_SAMPLES, SUBSTEPS * (len(times) - 1) + 1)
    fine = np.unique(np.concatenate([np.linspace(times[0], times[-1], count), times]))
    return fine, result.resample(times=fine).states


@dataclasses.dataclass(frozen=True)
class ArmExcess:
    """The arm that added the most energy beyond eq. (31) over samples [start, stop] of a run.

    ``manipulator``: 0-based index; ``energy``: J added over the interval; ``since``: the time (s)
    at which what it added since ``start`` first exceeded ``tolerance``; ``share``: its part of
    the energy all arms added there.
    """

    manipulator: int
    energy: float
    since: float
    share: float

    def describe(self, scenario) -> str:
        i = self.manipulator
        kind = scenario.manipulators[i].kind.value.upper()
        return (f"manipulator {i + 1} ({kind}) broke eq. (31) first: its loop added {self.energy:.3e} J beyond "
                f"-k_D |q̇^a|² ({self.share:.0%} of the excess), beyond tolerance from t = {self.since:.6g} s")


def worst_arm(result, start: int, stop: int, tolerance: float) -> ArmExcess | None:
    """The ArmExcess over logged samples [start, stop], or None when no arm added energy beyond
    ``tolerance`` plus SAFETY times the quadrature's own error estimate for that arm over the interval."""
    if stop <= start:
        return None
    times, states = _samples(result, start, stop)
    excess, error = arm_energy_excess(times, states, result.scenario)
    floor = tolerance + SAFETY * np.cumsum(error, axis=0)
    added = np.cumsum(excess, axis=0)
    beyond = added[-1] - floor[-1]
    i = int(np.argmax(beyond))
    if not beyond[i] > 0:
        return None
    k = int(np.flatnonzero(added[:, i] > floor[:, i])[0])
    total = added[-1]
    positive = float(np.sum(total[total > 0]))
    return ArmExcess(manipulator=i, energy=float(total[i]), since=float(times[k + 1]), share=float(total[i]) / positive)
