"""Pinning the pose of a family: the finitely many poses at which the underactuated arms reach their points.

The distance method's pose (theta, c) has three unknowns; three underactuated arms on their circles
(``pose_equations``: two equations in (theta, phi)) leave finitely many poses, each isolated with the
Krawczyk test (``boxsearch``). ``circle_roots`` solves such a system (once per system: ``SearchCache``);
``pin_poses`` gives its poses, ``filter_poses`` keeps those at which a further arm is not provably
outside its W_i: the pattern search (``pose_families``) prunes a branch when none is left.

The search in (theta, phi) starts from a cover in theta first (``theta_windows``): for a theta-box, each
further arm's circle meets the anchor's only where phi = psi_i(theta) +- acos(c_i(theta)) (``pose_critical``),
so a theta-box is excluded where a circle misses the anchor's, and otherwise only the narrowest of those
phi-windows (the best-conditioned pair of circles on that box) is searched. On a long team theta is pinned
to a few narrow intervals, and the box search starts there instead of on the whole torus.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flexform_drake.analysis.boxsearch import DOMAIN, Budget, System, merge_roots, search
from flexform_drake.analysis.intervals import ball
from flexform_drake.analysis.pose_critical import level_windows
from flexform_drake.analysis.pose_equations import PoseEquations, Row, arm_terms

PIN_ARMS = 3  # underactuated arms that pin the pose of the distance method to a finite set
PIN_BOXES = 20_000  # box budget of each pinning search
WINDOW_WIDTH = 0.5  # rad: a theta-box whose phi windows are narrower goes to the search in (theta, phi)
THETA_WIDTH = 1e-5  # rad: a theta-box narrower than this goes to it whatever its windows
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
    ``circles`` (the first one is the anchor) in (theta, phi), from the cover of ``theta_windows``, or in phi
    at theta = 0 (not ``distance``): ``boxsearch.search`` with the Krawczyk test, roots merged across the torus
    seam and listed in increasing theta, then phi. ``explored`` and ``excluded`` count the theta-boxes too, and
    the box budget covers both. ``cache`` (a SearchCache)
    keeps each complete answer for the same arms and points, so the pattern search and the family's
    certificate do not solve one system twice."""
    key = (tuple(circles), tuple(id(points[i]) for i in circles), distance, min_width)
    if cache is not None and key in cache.answers and not any(r == "budget" for _, r in cache.answers[key][0][1]):
        return cache.answers[key][0]  # a complete answer holds for any budget
    rows = circle_rows(sets, points, circles)
    k = 2 if distance else 1
    system = System(PoseEquations(rows), 2, free=(0, 1) if distance else (1,), fixed={} if distance else {0: 0.0})
    start, before, cut = theta_windows(rows, budget.max_boxes) if distance else (None, 0, 0)
    res = search(system, np.full(k, -DOMAIN), np.full(k, DOMAIN), Budget(budget.seconds, budget.max_boxes - before),
                 min_width=min_width, mode="roots", start=start)
    res.explored += before
    res.excluded += cut
    roots, ambiguous = merge_roots(res.roots)
    roots.sort(key=lambda r: tuple(np.round(r.enclosure.mean(axis=1), 9)))  # in increasing theta, then phi
    answer = (roots, [((lo, hi), reason) for lo, hi, reason in res.unresolved] + ambiguous, res.explored,
              res.excluded)
    if cache is not None:
        cache.answers[key] = (answer, [points[i] for i in circles])  # the points kept alive: their ids stay theirs
        cache.boxes += res.explored
    return answer


def circle_rows(sets, points, circles) -> list:
    """The level Rows q_i = r_i^2 of the underactuated arms ``circles`` after the first (the anchor)."""
    sub_sets = [sets[i] for i in circles]
    terms = arm_terms([points[i] for i in circles], sub_sets, 0)
    return [Row(terms[k], "level", sub_sets[k].outer * sub_sets[k].outer) for k in range(1, len(circles))]


def theta_windows(rows, max_boxes: int) -> tuple[list, int, int]:
    """(start boxes, theta-boxes explored, theta-boxes excluded) of the (theta, phi) search of the level
    ``rows``: theta is bisected, and a theta-box is excluded where some row's circle misses the anchor's
    (``pose_critical.level_windows``); otherwise the row whose windows in phi are narrowest (a well-conditioned
    pair of circles: a circle that coincides with the anchor's gives none) gives the boxes theta-box x window,
    once they are narrower than WINDOW_WIDTH in phi or the theta-box than THETA_WIDTH (then all of phi when no
    row localizes it). Every zero of the rows lies in a start box (mod 2 pi in phi)."""
    stack, start, explored, excluded = [(-DOMAIN, DOMAIN)], [], 0, 0
    while stack:
        if explored >= max_boxes:
            start.extend((np.array([a, -DOMAIN]), np.array([b, DOMAIN])) for a, b in reversed(stack))
            break
        a, b = stack.pop()
        explored += 1
        theta = ball(a, b)
        ct, st = theta.cos(), theta.sin()
        best = (math.inf, None)
        for row in rows:
            windows = level_windows(row.term, row.target, ct, st)
            if windows == []:
                break
            width = math.inf if windows is None else sum(hi - lo for lo, hi in windows)
            if width < best[0]:
                best = (width, windows)
        else:
            if best[0] <= WINDOW_WIDTH or b - a <= THETA_WIDTH:
                start.extend((np.array([a, lo]), np.array([b, hi])) for lo, hi in _on_circle(best[1]))
                continue
            mid = 0.5 * (a + b)
            stack.extend([(mid, b), (a, mid)])
            continue
        excluded += 1
    return start, explored, excluded


def _on_circle(windows) -> list:
    """The windows moved by 2 pi (widened by the rounding of the shift) to centres in [-pi, pi]; all of
    [-DOMAIN, DOMAIN] for None."""
    if windows is None:
        return [(-DOMAIN, DOMAIN)]
    out = []
    for lo, hi in windows:
        mid = 0.5 * (lo + hi)
        shift = -2 * math.pi if mid > math.pi else 2 * math.pi if mid < -math.pi else 0.0
        pad = 1e-12 * (1 + abs(lo) + abs(hi)) if shift else 0.0
        out.append((lo + shift - pad, hi + shift + pad))
    return out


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


__all__ = ["MIN_WIDTH", "PIN_ARMS", "PIN_BOXES", "THETA_WIDTH", "WINDOW_WIDTH", "Pruned", "SearchCache", "anchored",
           "circle_roots", "circle_rows", "filter_poses", "pin_poses", "theta_windows"]
