"""A1-A3 over the certified intervals of a curve (Case 2) and a region (Case 1), against a float sampling of S_W.

Every budget here counts boxes, never seconds.
"""

import math

import numpy as np

from flexform_drake.analysis import pose
from flexform_drake.analysis.pose_assumptions import exact_a1
from flexform_drake.model.parameters import Kind
from flexform_drake.scenario.paper import paper_case

BOXES = 50_000
TOL = 1e-3  # rad: certify_pose's default singular_tol


PHIS = np.linspace(-math.pi, math.pi, 20001)


def _samples(sc, thetas, phis=PHIS):
    """Float points of S_W of family S: (theta, x̂ (N, 2)) over a theta grid, the anchor (the middle underactuated
    arm, as the certifier's) on its circle at phi; for two underactuated arms the other one's circle equation
    solved by sign changes in phi."""
    arms = sc.manipulators
    under = sorted(i for i, m in enumerate(arms) if m.kind is not Kind.FULLY_ACTUATED)
    anchor = under[len(under) // 2]
    other = [i for i in under if i != anchor]

    def centre(m):
        if m.kind is Kind.PA:
            return np.asarray(m.base) + m.params.L1 * np.array([-math.sin(m.beta), math.cos(m.beta)])
        return np.asarray(m.base, dtype=float)

    def radius(m):
        return m.params.L2 if m.kind is Kind.PA else m.params.L1 + m.params.L2

    out = []
    for th in thetas:
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        y = (R @ (sc.x_star - sc.x_star[anchor]).T).T
        xa = centre(arms[anchor]) + radius(arms[anchor]) * np.column_stack([np.cos(phis), np.sin(phis)])
        x = xa[:, None, :] + y[None, :, :]
        if other:
            u = other[0]
            g = np.linalg.norm(x[:, u] - centre(arms[u]), axis=1) - radius(arms[u])
            k = np.flatnonzero(np.sign(g[:-1]) != np.sign(g[1:]))
            x = x[k] - (g[k] / (g[k + 1] - g[k]))[:, None, None] * (x[k + 1] - x[k])
        inside = np.ones(len(x), dtype=bool)
        for j, m in enumerate(arms):
            if m.kind is Kind.FULLY_ACTUATED:
                rho = np.linalg.norm(x[:, j] - m.base, axis=1)
                inside &= (rho > abs(m.params.L1 - m.params.L2)) & (rho < m.params.L1 + m.params.L2)
        out.extend((th, p) for p in x[inside])
    return out


def _link_margin(sc, x) -> float:
    """The smallest A2/A3 margin (rad) over the AP and PA arms at x̂: the link angle's distance to k pi/2."""
    worst = math.inf
    for i, m in enumerate(sc.manipulators):
        if m.kind is Kind.FULLY_ACTUATED:
            assert exact_a1(m)  # beta = 0: A1 is the annulus limits, strictly inside here
            continue
        o = np.asarray(m.base, dtype=float)
        if m.kind is Kind.PA:
            o = o + m.params.L1 * np.array([-math.sin(m.beta), math.cos(m.beta)])
        d = x[i] - o
        psi = math.atan2(-d[0], d[1])  # d = |d| (-sin psi, cos psi)
        worst = min(worst, abs(math.remainder(psi, math.pi / 2)))
    return worst


def _pieces(cert):
    (family,) = [f for f in cert.families if f.branches]
    return family.assumptions


def _verdict_at(pieces, theta):
    found = [v for lo, hi, v in pieces if lo < theta < hi]
    return found[0] if found else None


def test_case2_curve_a1_a3_hold_where_certified_and_every_failure_is_in_an_undecided_piece():
    sc = paper_case(2)
    pieces = _pieces(pose.certify_pose(sc, max_boxes=BOXES))
    assert {v for _, _, v in pieces} == {"hold", "undecided", "fail"}  # a curve: failures are isolated points
    assert sum(hi - lo for lo, hi, v in pieces if v == "undecided") < 0.01
    (fail,) = [(lo, hi) for lo, hi, v in pieces if v == "fail"]  # a certified point: a link axis-aligned there
    assert fail[1] - fail[0] < 1e-9
    near = _samples(sc, np.linspace(fail[0] - 1e-7, fail[1] + 1e-7, 3))
    assert near and min(_link_margin(sc, x) for _, x in near) < 1e-5
    samples = _samples(sc, np.linspace(1e-4, 0.2250, 4000))
    failing = 0
    for th, x in samples:
        verdict, margin = _verdict_at(pieces, th), _link_margin(sc, x)
        if verdict == "hold":
            assert margin > TOL, (th, margin)
        if margin <= TOL:
            assert verdict in ("undecided", "fail", None), (th, margin)
            failing += 1
    assert failing > 0  # the sampling does meet the failure the undecided piece encloses


def test_case1_region_has_a_certified_failing_piece_where_the_anchor_link_is_axis_aligned():
    sc = paper_case(1)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    pieces = _pieces(cert)
    assert "fail" in {v for _, _, v in pieces} and "hold" in {v for _, _, v in pieces}
    assert any("A1-A3 over the certified intervals" in n for n in cert.notes)
    for lo, hi, verdict in pieces:
        thetas = np.linspace(lo, hi, 7)[1:-1]
        margins = {}
        for th, x in _samples(sc, thetas, np.linspace(-math.pi, math.pi, 4001)):
            margins.setdefault(th, []).append(_link_margin(sc, x))
        if verdict == "fail":  # at every theta some point of S_W has a link within TOL of axis-aligned
            assert margins and all(min(v) <= TOL for v in margins.values())
        if verdict == "hold":
            assert margins and all(min(v) > TOL for v in margins.values())


def test_displacement_arc_fails_exactly_where_the_anchor_link_is_vertical():
    from flexform_drake.scenario.teams import triangulated_strip

    sc = triangulated_strip(5, num_underactuated=1, seed=1, method="displacement")  # arcs of phi at theta = 0
    (family,) = [f for f in pose.certify_pose(sc, max_boxes=BOXES).families if f.branches]
    assert family.sweep_variable == "phi"
    (fail,) = [(lo, hi) for lo, hi, v in family.assumptions if v == "fail"]
    assert fail[0] <= math.pi / 2 <= fail[1] and fail[1] - fail[0] < 1e-12  # the AP anchor's link at phi = pi/2
    assert "hold" in {v for *_, v in family.assumptions}
