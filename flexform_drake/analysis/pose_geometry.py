"""The reachable sets W_i as circles and annuli (paper eqs. (W_fa), (W_ap), (W_pa)), in arb balls.

With the passive joint at rest the virtual end-effector of ``kinematics.virtual_end_effector_of_active``
sweeps

- an AP arm: h_i(q_1, 0) + x_i^base, the circle of centre x_i^base and radius L1 + L2 (eq. (W_ap));
- a PA arm: h_i(0, q_2) + x_i^base = x_i^base + L1 (-sin beta, cos beta) + L2 (-sin(q_2 + beta), cos(q_2 + beta)),
  the circle of centre x_i^base + L1 (-sin beta, cos beta) (the elbow at q_1 = 0,
  ``kinematics.mid_joint_position``) and radius L2 (eq. (W_pa));
- a fully actuated arm: the annulus |L1 - L2| <= |x - x_i^base| <= L1 + L2 around its base (eq. (W_fa)).

``reachable_sets`` gives each as a ``ReachableSet`` with arb-ball centre and radii (the doubles of the
parameters taken exactly); ``distance_range`` bounds the distance between a point of one set and a
point of another (the exact range, in closed form), which is what a pair of arms can stretch an edge to.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flexform_drake.analysis.intervals import arb, require_flint
from flexform_drake.model.parameters import Kind
from flexform_drake.scenario.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class ReachableSet:
    """W_i: the points at distance in [inner, outer] of ``centre`` (a circle when inner == outer).

    index: 0-based manipulator index. centre: two arb balls (m). inner, outer: arb balls (m).
    """

    index: int
    kind: Kind
    centre: tuple
    inner: object
    outer: object

    @property
    def is_circle(self) -> bool:
        return self.kind is not Kind.FULLY_ACTUATED

    @property
    def centre_float(self) -> np.ndarray:
        return np.array([float(self.centre[0].mid()), float(self.centre[1].mid())])

    @property
    def radii_float(self) -> tuple[float, float]:
        return float(self.inner.mid()), float(self.outer.mid())

    def describe(self) -> str:
        cx, cy = self.centre_float
        lo, hi = self.radii_float
        if self.is_circle:
            return f"the circle of radius {hi:.4g} m around ({cx:.4g}, {cy:.4g})"
        return f"the annulus {lo:.4g} m <= rho <= {hi:.4g} m around ({cx:.4g}, {cy:.4g})"


def reachable_set(index: int, manipulator) -> ReachableSet:
    """W_i of one manipulator (eqs. (W_fa), (W_ap), (W_pa))."""
    require_flint()
    p, beta = manipulator.params, arb(float(manipulator.beta))
    base = (arb(float(manipulator.base[0])), arb(float(manipulator.base[1])))
    L1, L2 = arb(float(p.L1)), arb(float(p.L2))
    if manipulator.kind is Kind.AP:
        return ReachableSet(index, Kind.AP, base, L1 + L2, L1 + L2)
    if manipulator.kind is Kind.PA:
        elbow = (base[0] - L1 * beta.sin(), base[1] + L1 * beta.cos())  # the elbow at q_1 = 0
        return ReachableSet(index, Kind.PA, elbow, L2, L2)
    return ReachableSet(index, Kind.FULLY_ACTUATED, base, abs(L1 - L2), L1 + L2)


def reachable_sets(scenario: Scenario) -> tuple[ReachableSet, ...]:
    return tuple(reachable_set(i, m) for i, m in enumerate(scenario.manipulators))


def distance_range(a: ReachableSet, b: ReachableSet) -> tuple:
    """(lo, hi) arb balls: every |p - q| with p in a, q in b lies in [lo, hi], and both ends are attained.

    a - b is the annulus around c_a - c_b with radii [max(0, r_a - R_b, r_b - R_a), R_a + R_b]; its
    distances to the origin run from max(0, D - outer, inner - D) to D + outer, D = |c_a - c_b|.
    """
    dx, dy = a.centre[0] - b.centre[0], a.centre[1] - b.centre[1]
    D = (dx * dx + dy * dy).sqrt()
    outer = a.outer + b.outer
    inner = arb(0).max(a.inner - b.outer).max(b.inner - a.outer)
    return arb(0).max(D - outer).max(inner - D), D + outer


def float_sets(sets) -> tuple[np.ndarray, np.ndarray]:
    """(centres (N, 2), radii (N, 2) [inner, outer]) as floats, for screening many pairs at once."""
    return np.array([s.centre_float for s in sets]), np.array([s.radii_float for s in sets])


def distance_range_float(floats, i: int, others) -> tuple[np.ndarray, np.ndarray]:
    """``distance_range`` of W_i and each W_j, j in ``others``, as float arrays from ``float_sets`` (a screen:
    confirm in arb)."""
    c, r = floats
    others = np.asarray(others, dtype=int)
    gap = c[others] - c[i]
    D = np.sqrt((gap * gap).sum(axis=1))  # as np.linalg.norm computes it
    outer = r[i, 1] + r[others, 1]
    inner = np.maximum(0.0, np.maximum(r[i, 0] - r[others, 1], r[others, 0] - r[i, 1]))
    return np.maximum(0.0, np.maximum(D - outer, inner - D)), D + outer


__all__ = ["ReachableSet", "distance_range", "distance_range_float", "float_sets", "reachable_set",
           "reachable_sets"]
