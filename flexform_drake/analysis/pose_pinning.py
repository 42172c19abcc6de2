"""Pinning the pose of a family: the finitely many poses at which the underactuated arms reach their points.

The distance method's pose (theta, c) has three unknowns; three underactuated arms on their circles
(``pose_equations``: two equations in (theta, phi)) leave finitely many poses, each isolated with the
Krawczyk test (``boxsearch``). ``circle_roots`` solves such a system (once per system: ``SearchCache``);
``pin_poses`` gives its poses, ``filter_poses`` keeps those at which a further arm is not provably
outside its W_i: the pattern search (``pose_families``) prunes a branch when none is left.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flexform_drake.analysis.boxsearch import DOMAIN, Budget, System, merge_roots, search
from flexform_drake.analysis.intervals import ball
from flexform_drake.analysis.pose_equations import PoseEquations, Row, arm_terms

PIN_ARMS = 3  # underactuated arms that pin the pose of the distance method to a finite set
PIN_BOXES = 20_000  # box budget of each pinning search
MIN_WIDTH = 1e-7  # rad: the pose searches' narrowest undecided box (as analysis.certify)


@dataclasses.dataclass(frozen=True)
class Pruned:
    """A family (or a whole subtree of patterns) shown empty by one pair of arms."""

    label: str
    pair: tuple  # (i, j), 0-based
    distance: float  # |y_i - y_j| in the template (m)
    low: float  # the range of |x_i - x_j| over W_i x W_j (m)
    high: float
    patterns: int  # how many complete patterns the pruned subtree held (a Python int: 2^k)
    arm: int | None = None  # an arm outside its W_i at every pose the underactuated arms allow (pair unused)
    poses: int = 0  # how many such poses there were


def anchored(circles) -> list:
    """The underactuated arms with the anchor first: the middle one in index order (for a strip, the one
    nearest the others, so the lever arms d_i of ``pose_equations`` and the search's work stay small)."""
    ordered = sorted(circles)
    mid = ordered.pop(len(ordered) // 2)
    return [mid] + ordered


def circle_roots(sets, points, circles, budget, min_width: float, distance: bool = True, cache=None):
    """(roots, unresolved, explored, excluded) of the equations q_i = r_i^2 of the underactuated arms
    ``circles`` (the first one is the anchor) in (theta, phi), or in phi at theta = 0 (not ``distance``):
    ``boxsearch.search`` with the Krawczyk test, roots merged across the torus seam. ``cache`` (a SearchCache)
    keeps each complete answer for the same arms and points, so the pattern search and the family's
    certificate do not solve one system twice."""
    key = (tuple(circles), tuple(id(points[i]) for i in circles), distance, min_width)
    if cache is not None and key in cache.answers and not any(r == "budget" for _, r in cache.answers[key][0][1]):
        return cache.answers[key][0]  # a complete answer holds for any budget
    sub_sets = [sets[i] for i in circles]
    terms = arm_terms([points[i] for i in circles], sub_sets, 0)
    rows = [Row(terms[k], "level", sub_sets[k].outer * sub_sets[k].outer) for k in range(1, len(circles))]
    k = 2 if distance else 1
    system = System(PoseEquations(rows), 2, free=(0, 1) if distance else (1,), fixed={} if distance else {0: 0.0})
    res = search(system, np.full(k, -DOMAIN), np.full(k, DOMAIN), budget, min_width=min_width, mode="roots")
    roots, ambiguous = merge_roots(res.roots)
    answer = (roots, [((lo, hi), reason) for lo, hi, reason in res.unresolved] + ambiguous, res.explored,
              res.excluded)
    if cache is not None:
        cache.answers[key] = (answer, [points[i] for i in circles])  # the points kept alive: their ids stay theirs
        cache.boxes += res.explored
    return answer


@dataclasses.dataclass
class SearchCache:
    """The answers of ``circle_roots`` by system, and the boxes of every search actually run (each once)."""

    answers: dict = dataclasses.field(default_factory=dict)
    boxes: int = 0


def pin_poses(sets, pts, circles, cache=None) -> list | None:
    """The poses (theta, phi) (arb balls, phi the first arm's angle on its circle) at which the
    underactuated arms ``circles`` (PIN_ARMS of them) all reach their points: a finite set, each proved
    unique in its box. None when the search leaves a box undecided."""
    roots, unresolved, _, _ = circle_roots(sets, pts, circles, Budget(math.inf, PIN_BOXES), MIN_WIDTH, cache=cache)
    if unresolved:
        return None
    return [(ball(*r.enclosure[0]), ball(*r.enclosure[1])) for r in roots]


def filter_poses(poses, sets, pts, anchor, v):
    """The poses at which arm v's point is not provably outside W_v, and a Pruned entry when none is left."""
    sa, ya = sets[anchor], pts[anchor]
    kept, miss = [], math.inf
    for theta, phi in poses:
        ct, st = theta.cos(), theta.sin()
        dx, dy = pts[v][0] - ya[0], pts[v][1] - ya[1]
        x = (ct * dx - st * dy + sa.centre[0] + sa.outer * phi.cos() - sets[v].centre[0],
             st * dx + ct * dy + sa.centre[1] + sa.outer * phi.sin() - sets[v].centre[1])
        rho = (x[0] * x[0] + x[1] * x[1]).sqrt()
        if rho < sets[v].inner or rho > sets[v].outer:
            miss = min(miss, float(max(rho - sets[v].outer, sets[v].inner - rho).mid()))
        else:
            kept.append((theta, phi))
    if kept or not poses:
        return kept, None if kept else Pruned("", (v, v), math.nan, math.nan, math.nan, 1, arm=v, poses=0)
    return kept, Pruned("", (v, v), miss, math.nan, math.nan, 1, arm=v, poses=len(poses))


__all__ = ["MIN_WIDTH", "PIN_ARMS", "PIN_BOXES", "Pruned", "SearchCache", "anchored", "circle_roots",
           "filter_poses", "pin_poses"]
