"""The theta-first cover of the pinning searches (pose_pinning.theta_windows, pose_critical.level_windows) against
floats and against the plain box search over the whole torus.

Every budget here counts boxes, never seconds.
"""

import math

import numpy as np
import pytest

from flexform_drake.analysis import pose, pose_geometry
from flexform_drake.analysis.boxsearch import DOMAIN, Budget, System, merge_roots, search
from flexform_drake.analysis.intervals import ball, precision
from flexform_drake.analysis.pose_critical import level_windows
from flexform_drake.analysis.pose_equations import PoseEquations
from flexform_drake.analysis.pose_families import exact_templates
from flexform_drake.analysis.pose_pinning import (
    MIN_WIDTH,
    WINDOW_WIDTH,
    anchored,
    circle_roots,
    circle_rows,
    theta_windows,
)
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.teams import triangulated_strip

BOXES = 50_000


def _system(sc, family=0):
    """(sets, template points, underactuated arms (anchor first), level rows) of a team's S (0) or mirror (1)."""
    with precision(128):
        sets = pose_geometry.reachable_sets(sc)
    circles = anchored([i for i, s in enumerate(sets) if s.is_circle])
    points = exact_templates(sc.x_star)[family].points
    return sets, points, circles, circle_rows(sets, points, circles)


def _float_roots(row, theta) -> list:
    """The phi of q = target at the float theta, from the circle intersection in floats (independent of arb)."""
    t = row.term
    dx, dy, ex, ey, r = (float(v.mid()) for v in (t.dx, t.dy, t.ex, t.ey, t.two_r / 2))
    wx, wy = math.cos(theta) * dx - math.sin(theta) * dy + ex, math.sin(theta) * dx + math.cos(theta) * dy + ey
    w = math.hypot(wx, wy)
    c = (float(row.target.mid()) - r * r - w * w) / (2 * r * w)
    if abs(c) > 1:
        return []
    psi = math.atan2(wy, wx)
    return [psi - math.acos(c), psi + math.acos(c)]


def _in_windows(phi, windows, pad=1e-12) -> bool:
    return any(lo - pad <= phi + s <= hi + pad for lo, hi in windows for s in (-2 * math.pi, 0.0, 2 * math.pi))


TEAMS = [triangulated_strip(n, num_underactuated=u, seed=seed) for n, u, seed in
         [(6, 3, 0), (7, 3, 2), (16, 3, 0), (16, 4, 1), (64, 3, 0)]] + [paper_case(3)]


@pytest.mark.parametrize("sc", TEAMS, ids=lambda s: s.name)
def test_the_phi_windows_of_a_theta_box_hold_every_float_root_at_each_theta_of_it(sc):
    rng = np.random.default_rng(3)
    checked = 0
    for family in (0, 1):
        _, _, _, rows = _system(sc, family)
        for width in (1e-4, 1e-2, 0.3):
            # boxes at theta = 0 (where S meets its circles by construction) and at random places
            for centre in [0.0, *rng.uniform(-math.pi, math.pi, 6)]:
                a, b = centre - width / 2, centre + width / 2
                theta = ball(a, b)
                for row in rows:
                    windows = level_windows(row.term, row.target, theta.cos(), theta.sin())
                    if windows is None:
                        continue
                    for t in np.linspace(a, b, 9):
                        roots = _float_roots(row, float(t))
                        assert not (windows == [] and roots), (t, roots)  # "no root" is proved
                        for phi in roots:
                            assert _in_windows(phi, windows), (t, phi, windows)
                            checked += 1
    assert checked > 50


def test_the_float_roots_of_the_check_are_roots():
    """The float circle intersection above solves q = target (checked with the arb value of q at the point)."""
    from flexform_drake.analysis.intervals import arb
    from flexform_drake.analysis.pose_equations import trig

    _, _, _, rows = _system(TEAMS[2])
    for row in rows:
        for phi in _float_roots(row, 0.0):
            q = row.term.value_at(trig(arb(0.0), arb(phi)))
            assert abs(float((q - row.target).mid())) < 1e-9


def test_a_circle_that_coincides_with_the_anchors_gives_no_window_and_the_other_localizes_phi():
    """Case 3 at theta = 0: arm 2's circle is the anchor's (arm 3's), so it cannot place phi; arm 4's can,
    and the cover around theta = 0 is narrow in phi and holds both certified shapes."""
    sc = paper_case(3)
    sets, points, circles, rows = _system(sc)
    assert circles[:2] == [2, 1]
    theta = ball(-1e-3, 1e-3)
    assert level_windows(rows[0].term, rows[0].target, theta.cos(), theta.sin()) is None
    windows = level_windows(rows[1].term, rows[1].target, theta.cos(), theta.sin())
    assert windows and sum(hi - lo for lo, hi in windows) < 0.05
    start, explored, excluded = theta_windows(rows, BOXES)
    around = [(lo, hi) for lo, hi in start if lo[0] <= 0.0 <= hi[0]]
    assert around and all(hi[1] - lo[1] <= WINDOW_WIDTH for lo, hi in around)
    assert 0 < excluded < explored
    roots, unresolved, _, _ = circle_roots(sets, points, circles, Budget(math.inf, BOXES), MIN_WIDTH)
    assert not unresolved and len(roots) == 2
    for r in roots:
        assert r.enclosure[0, 0] <= 0.0 <= r.enclosure[0, 1]
        assert any(np.all(lo - 1e-12 <= r.enclosure[:, 0]) and np.all(r.enclosure[:, 1] <= hi + 1e-12)
                   for lo, hi in around)
    assert pose.certify_pose(sc, max_boxes=BOXES).num_shapes == 2


def _torus_roots(rows):
    res = search(System(PoseEquations(rows), 2), np.full(2, -DOMAIN), np.full(2, DOMAIN), Budget(math.inf, BOXES),
                 min_width=MIN_WIDTH, mode="roots")
    roots, ambiguous = merge_roots(res.roots)
    return roots, [r for _, _, r in res.unresolved] + [r for _, r in ambiguous], res.explored


SYSTEMS = [(sc, family) for sc in TEAMS + [triangulated_strip(256, num_underactuated=3),
                                          triangulated_strip(64, num_underactuated=4)] for family in (0, 1)]
SYSTEMS += [(triangulated_strip(n, num_underactuated=3, seed=seed), family) for n in (5, 8, 10, 12)
            for seed in (1, 2) for family in (0, 1)]


@pytest.mark.parametrize("sc, family", SYSTEMS, ids=lambda p: getattr(p, "name", str(p)))
def test_the_theta_first_search_finds_the_roots_of_the_search_over_the_whole_torus(sc, family):
    sets, points, circles, rows = _system(sc, family)
    roots, unresolved, explored, _ = circle_roots(sets, points, circles, Budget(math.inf, BOXES), MIN_WIDTH)
    plain, plain_unresolved, plain_explored = _torus_roots(rows)
    assert len(roots) == len(plain)
    for r in plain:
        matched = [s for s in roots if all(any(abs(a - b + k) < 1e-9 for k in (-2 * math.pi, 0.0, 2 * math.pi))
                                           for a, b in zip(s.enclosure.mean(axis=1), r.enclosure.mean(axis=1)))]
        assert len(matched) == 1
    assert sorted(r for _, r in unresolved) == sorted(plain_unresolved)
    keys = [tuple(np.round(r.enclosure.mean(axis=1), 9)) for r in roots]
    assert keys == sorted(keys)  # in increasing theta, then phi


@pytest.mark.parametrize("sc", [triangulated_strip(n, num_underactuated=u) for n in (64, 256) for u in (3, 4)],
                         ids=lambda s: s.name)
def test_on_a_long_strip_the_theta_first_search_takes_at_most_half_the_boxes(sc):
    for family in (0, 1):
        sets, points, circles, rows = _system(sc, family)
        explored = circle_roots(sets, points, circles, Budget(math.inf, BOXES), MIN_WIDTH)[2]
        assert 2 * explored <= _torus_roots(rows)[2]


def test_the_theta_first_search_out_of_boxes_leaves_the_rest_unresolved():
    sets, points, circles, rows = _system(triangulated_strip(64, num_underactuated=3))
    start, explored, _ = theta_windows(rows, 5)
    assert explored == 5 and any(hi[1] - lo[1] >= 2 * math.pi for lo, hi in start)  # the rest: all of phi
    roots, unresolved, explored, _ = circle_roots(sets, points, circles, Budget(math.inf, 5), MIN_WIDTH)
    assert explored == 5 and unresolved and all(r == "budget" for _, r in unresolved)


def test_a_1024_arm_strip_with_three_underactuated_arms_takes_a_bounded_number_of_boxes():
    cert = pose.certify_pose(triangulated_strip(1024, num_underactuated=3))
    assert cert.status == "finite" and cert.num_shapes == 1
    assert cert.boxes_explored < 2_000  # the three-circle searches start from a cover in theta
