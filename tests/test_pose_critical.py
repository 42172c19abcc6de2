"""The closed forms of pose_critical against the two-unknown box search they replace, and against floats.

Every budget here counts boxes, never seconds.
"""

import itertools
import math

import numpy as np
import pytest

from flexform_drake.analysis import circle_intervals, pose_critical, pose_geometry
from flexform_drake.analysis.boxsearch import DOMAIN, Budget, System, merge_roots, search
from flexform_drake.analysis.intervals import arb, ball, precision
from flexform_drake.analysis.pose_equations import PoseEquations, Row, arm_terms, target_squares
from flexform_drake.analysis.pose_families import exact_templates
from flexform_drake.analysis.pose_pinning import anchored
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.teams import triangulated_strip

BOXES = 50_000


def _geometry(sc):
    with precision(128):
        sets = pose_geometry.reachable_sets(sc)
    anchor = anchored([i for i, s in enumerate(sets) if s.is_circle])[0]
    terms = arm_terms(exact_templates(sc.x_star)[0].points, sets, anchor)
    with precision(128):  # as pose_sweep: the squared radii exact
        limits = [Row(terms[j], "level", b) for j, s in enumerate(sets) if not s.is_circle for b in target_squares(s)]
    return sets, anchor, terms, limits


def _searched_thetas(rows):
    """theta enclosures of the roots of ``rows`` over the whole torus (the two-unknown box search), and
    whether it left anything undecided."""
    res = search(System(PoseEquations(rows), 2), np.full(2, -DOMAIN), np.full(2, DOMAIN), Budget(math.inf, BOXES),
                 min_width=1e-7, mode="roots")
    roots, ambiguous = merge_roots(res.roots)
    return [tuple(r.enclosure[0]) for r in roots], bool(res.unresolved or ambiguous)


def _same_on_circle(a, b, pad=1e-9) -> bool:
    return any(a[0] - pad <= b[1] + s and b[0] + s <= a[1] + pad for s in (-2 * math.pi, 0.0, 2 * math.pi))


def _matched(closed, searched) -> bool:
    """Every searched theta is in a closed-form enclosure and every closed-form one holds a searched theta."""
    clusters = circle_intervals.clusters(closed)  # two closed-form roots can be one theta (mod 2 pi)
    return (all(any(_same_on_circle(c, s) for c in clusters) for s in searched)
            and all(any(_same_on_circle(c, s) for s in searched) for c in clusters))


TEAMS = [triangulated_strip(n, num_underactuated=u, seed=seed) for n, u, seed in
         [(4, 1, 0), (5, 1, 1), (6, 2, 2), (5, 2, 3)]] + [paper_case(2)]


@pytest.mark.parametrize("sc", TEAMS, ids=lambda s: s.name)
def test_folds_in_closed_form_are_the_roots_of_the_fold_system(sc):
    _, _, _, limits = _geometry(sc)
    checked = 0
    for row in limits:
        searched, undecided = _searched_thetas([row, Row(row.term, "fold")])
        closed = pose_critical.fold_thetas(row.term, row.target)
        if undecided or closed is None:
            continue
        assert not any(singular for _, singular in closed)
        assert _matched([c for c, _ in closed], searched)
        checked += 1
    assert checked >= 2


@pytest.mark.parametrize("sc", TEAMS, ids=lambda s: s.name)
def test_crossings_as_one_equation_in_theta_are_the_crossings_of_two_limits(sc):
    _, _, terms, limits = _geometry(sc)
    checked = 0
    for a, b in itertools.combinations(limits, 2):
        if a.term is b.term:
            continue
        searched, undecided = _searched_thetas([a, b])
        res = search(System(pose_critical.CrossingEquation(a, b), 1), np.full(1, -DOMAIN), np.full(1, DOMAIN),
                     Budget(math.inf, BOXES), min_width=1e-7, mode="roots")
        roots, ambiguous = merge_roots(res.roots)
        if undecided or res.unresolved or ambiguous:
            continue
        assert _matched([tuple(r.enclosure[0]) for r in roots], searched)
        checked += 1
    assert checked >= 1


def test_the_crossing_equation_derivative_matches_finite_differences():
    _, _, _, limits = _geometry(triangulated_strip(5, num_underactuated=1, seed=1))
    eq = pose_critical.CrossingEquation(limits[0], limits[3])
    for theta in np.linspace(-3.0, 3.0, 13):
        h = 1e-6
        f = [float(eq.residual_at([arb(t)])[0].mid()) for t in (theta - h, theta + h)]
        slope = float(eq.jacobian_at([arb(theta)])[0].mid())
        assert slope == pytest.approx((f[1] - f[0]) / (2 * h), rel=1e-6, abs=1e-6)


def test_level_roots_at_a_fixed_theta_are_the_float_roots():
    sets, anchor, terms, limits = _geometry(triangulated_strip(6, num_underactuated=2, seed=2))
    rng = np.random.default_rng(0)
    found = 0
    for row in limits:
        for theta in rng.uniform(-math.pi, math.pi, 5):
            roots = pose_critical.level_phis(row.term, row.target, float(theta))
            assert roots is not None
            grid = np.linspace(-math.pi, math.pi, 20001)
            q = np.array([float(row.term.parts(arb(float(theta)), arb(float(p)))[0].mid()) for p in grid[::20]])
            signs = int(np.sum(np.sign(q[:-1] - float(row.target.mid())) != np.sign(q[1:] - float(row.target.mid()))))
            assert len(roots) == signs  # two simple roots or none
            for enc in roots:
                q_root = row.term.parts(arb(float(theta)), ball(*enc[0]))[0] - row.target
                assert q_root.contains(0) and enc[0][1] - enc[0][0] < 1e-12
            found += len(roots)
    assert found > 0


def test_the_singular_fold_of_case1_is_one_narrow_cluster_at_theta_0():
    """Case 1: arm 3's point can reach its inner limit only at theta = 0 (3 - 2 - 0.8 = 0.2 = L2 - L1): a double
    root of |w(theta)| = r + sqrt(L), enclosed narrowly and marked singular, not missed."""
    _, _, terms, _ = _geometry(paper_case(1))
    with precision(128):
        inner = pose_geometry.reachable_sets(paper_case(1))[2].inner
    (cluster,) = pose_critical.fold_thetas(terms[2], inner * inner)
    (lo, hi), singular = cluster
    assert singular and hi - lo < 1e-7
    assert any(lo <= s <= hi for s in (0.0, 2 * math.pi))


def test_two_limits_that_coincide_at_theta0_have_the_double_root_divided_out():
    """Case 1: arms 2 and 3 have the same inner limit curve at theta = 0 (their bases differ by x*_3 - x*_2):
    F = 4 sin^2((theta - theta0)/2) F~, and F~ is what is searched."""
    _, _, terms, limits = _geometry(paper_case(1))
    a, b = [row for row in limits if row.term.index in (1, 2) and float(row.target.mid()) < 0.1]
    theta0 = pose_critical.coincidence(a, b)
    assert theta0 is not None and abs(float(theta0.mid())) < 1e-15
    assert pose_critical.coincidence(limits[0], limits[2]) is None
    full, reduced = pose_critical.CrossingEquation(a, b), pose_critical.CrossingEquation(a, b, theta0=theta0)
    for theta in np.linspace(-2.5, 2.5, 11):
        f = float(full.residual_at([arb(theta)])[0].mid())
        g = float(reduced.residual_at([arb(theta)])[0].mid())
        assert f == pytest.approx(4 * math.sin(0.5 * (theta - float(theta0.mid()))) ** 2 * g, rel=1e-9, abs=1e-12)
        h = 1e-6
        slope = (float(reduced.residual_at([arb(theta + h)])[0].mid())
                 - float(reduced.residual_at([arb(theta - h)])[0].mid())) / (2 * h)
        assert float(reduced.jacobian_at([arb(theta)])[0].mid()) == pytest.approx(slope, rel=1e-6, abs=1e-6)
