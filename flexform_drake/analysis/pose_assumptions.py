"""A1-A3 (Assumption 3.1) over the certified intervals of a curve or a region (``pose_sweep``).

Along the set the active angles of every arm follow from its point (``pose_joints``), so A1-A3 can be
tested on a whole pose box with interval bounds (``certify.assumption_check``). Over each certified
interval of the sweep angle the family's set is covered by boxes, each split until it is outside S_W
(the pre-pass screen of ``pose_sweep``) or every assumption is proved on it (margin > singular_tol at
every point of the box); a box narrower than ASSUMPTION_WIDTH that is neither is "not decided". In a
region a box can also prove a failure: when it lies wholly in S_W (every fully actuated arm strictly
inside) and a coordinate of an AP or PA arm's link vector x_i - o_i has opposite signs on its two faces
phi = lo and phi = hi, then at every theta of the box some point of S_W has that link axis-aligned
(A2 or A3 fails, margin 0). On a curve (or the displacement method's arcs) the points where an AP or PA
link is axis-aligned are found in closed form (``link_failures``) and each certified one is a "fail" piece
(a theta-enclosure ~1e-14 wide). Per interval the answer is its pieces: "fail" (at every theta of the piece
some point of S_W fails), else "undecided" (a box not decided: around a failure, where the margin is below
singular_tol), else "hold" (A1-A3 proved at every point of S_W over the piece).

A1 of a fully actuated arm with beta = 0 (mod pi) is exact and not boxed: q_2 + beta = k pi exactly when
the arm is stretched or folded, i.e. on an annulus limit. It holds wherever the arm is strictly inside
W_j and fails on the limits: at the ends of a curve's intervals that lie on that limit, and at the ends
of a region's arcs (``EXACT_A1``).
"""

from __future__ import annotations

import math

import numpy as np

from flexform_drake.analysis.boxsearch import DOMAIN
from flexform_drake.analysis.certify import assumption_check
from flexform_drake.analysis.circle_intervals import SHIFT_PAD, TWO_PI, merge
from flexform_drake.analysis.intervals import arb, ball, lower, precision, upper
from flexform_drake.analysis.pose_critical import sinusoid_roots
from flexform_drake.analysis.pose_equations import Row, arm_terms, fa_verdict, positions, trig
from flexform_drake.analysis.pose_joints import joint_options, standard_angle
from flexform_drake.analysis.pose_sweep import Screen
from flexform_drake.model.parameters import Kind

ASSUMPTION_WIDTH = 1e-3  # rad: a cover box this narrow that is not decided marks its range "undecided"
ASSUMPTION_BOXES = 20_000  # per family (a work budget: what it leaves is "undecided")
EXACT_A1 = ("A1 of a fully actuated arm with beta = 0 (mod pi) holds exactly where it is strictly inside its "
            "annulus and fails on the limits (the ends of the intervals or arcs that lie there)")


def exact_a1(manipulator) -> bool:
    """True for a fully actuated arm whose A1 is its annulus limits (beta = 0 mod pi): not boxed."""
    return manipulator.kind is Kind.FULLY_ACTUATED and math.remainder(float(manipulator.beta), math.pi) == 0.0


def _holds(scenario, sets, template, anchor, theta, phi, arms, singular_tol) -> bool:
    """A1-A3 proved at every point of the pose box (theta, phi balls) for the manipulators ``arms``."""
    ct, st = theta.cos(), theta.sin()
    ya, oa, ra = template.points[anchor], sets[anchor].centre, sets[anchor].outer
    px, py = oa[0] + ra * phi.cos(), oa[1] + ra * phi.sin()
    for i in arms:
        m = scenario.manipulators[i]
        dx, dy = template.points[i][0] - ya[0], template.points[i][1] - ya[1]
        x = (ct * dx - st * dy + px, st * dx + ct * dy + py)  # pose_equations.positions for arm i alone
        if not all(assumption_check(i, m, o, singular_tol)["holds"] is True
                   for o in joint_options(m, x, sets[i].centre)):
            return False
    return True


def assumption_intervals(scenario, sets, template, anchor, under, fa, branches, sweep_variable: str,
                         singular_tol: float, max_boxes: int = ASSUMPTION_BOXES) -> tuple[tuple, int]:
    """((lo, hi, "hold" | "undecided") per piece of every certified interval, boxes explored).

    branches: the family's ((lo enclosure, hi enclosure), count) of ``pose_sweep``; sweep_variable "theta"
    (distance) or "phi" (displacement, theta = 0). The pieces of one interval cover its open range between
    the certified ends."""
    terms = arm_terms(template.points, sets, anchor)
    level = None
    if len(under) == 2:
        with precision(128):
            level = Row(terms[under[1]], "level", sets[under[1]].outer * sets[under[1]].outer)
    screen = Screen(terms, sets, fa, level)
    arms = [i for i, m in enumerate(scenario.manipulators) if not exact_a1(m)]
    axis = 0 if sweep_variable == "theta" else 1
    points = link_failures(sets, template, anchor, under, fa, branches, sweep_variable)
    out, explored = [], 0
    for (lo_end, hi_end), _ in branches:
        a, b = lo_end[1], hi_end[0]
        lo = np.array([a, -DOMAIN]) if axis == 0 else np.array([0.0, a])
        hi = np.array([b, DOMAIN]) if axis == 0 else np.array([0.0, b])
        stack, undecided, failed = [(lo, hi)], [], []
        while stack:
            if explored >= max_boxes:
                undecided.extend((s[0][axis], s[1][axis]) for s in stack)
                break
            blo, bhi = stack.pop()
            if axis == 0 and any(lo_ <= blo[0] and bhi[0] <= hi_ for lo_, hi_ in failed):
                continue  # its theta-range already fails: nothing in this box can change that
            explored += 1
            X = [ball(blo[0], bhi[0]), ball(blo[1], bhi[1])]
            verdict = screen(trig(*X))
            if verdict == "out" or _holds(scenario, sets, template, anchor, *X, arms, singular_tol):
                continue
            if verdict == "inside" and axis == 0 and _fails_across(sets, template, anchor, X[0], blo[1], bhi[1]):
                failed.append((blo[0], bhi[0]))
                continue
            width = bhi - blo
            j = int(np.argmax(width))
            if width[j] <= ASSUMPTION_WIDTH:
                undecided.append((blo[axis], bhi[axis]))
                continue
            mid = 0.5 * (blo[j] + bhi[j])
            left_hi, right_lo = bhi.copy(), blo.copy()
            left_hi[j], right_lo[j] = mid, mid
            stack.extend([(right_lo, bhi), (blo, left_hi)])
        out.extend(_pieces(a, b, merge(failed + [p for p in points if a < p[0] and p[1] < b]), merge(undecided)))
    return tuple(out), explored


def _fails_across(sets, template, anchor, theta, phi_lo: float, phi_hi: float) -> bool:
    """Some coordinate of an AP or PA arm's x_i - o_i provably changes sign (or is 0) between the faces phi = phi_lo
    and phi = phi_hi, for every theta in the ball ``theta``."""
    faces = [_links(sets, template, anchor, theta, ball(p, p)) for p in (phi_lo, phi_hi)]
    return any((u >= 0 and v <= 0) or (u <= 0 and v >= 0) for a, b in zip(*faces) for u, v in zip(a, b))


def _links(sets, template, anchor, theta, phi) -> list:
    """x_i - o_i of every AP and PA arm (arb ball pairs) at the pose balls."""
    ct, st = theta.cos(), theta.sin()
    ya, oa, ra = template.points[anchor], sets[anchor].centre, sets[anchor].outer
    px, py = oa[0] + ra * phi.cos(), oa[1] + ra * phi.sin()
    out = []
    for i, s in enumerate(sets):
        if s.is_circle:
            dx, dy = template.points[i][0] - ya[0], template.points[i][1] - ya[1]
            out.append((ct * dx - st * dy + px - s.centre[0], st * dx + ct * dy + py - s.centre[1]))
    return out


AXES = ((1, 0), (0, 1), (-1, 0), (0, -1))  # the unit vectors along which a link is axis-aligned


def link_failures(sets, template, anchor, under, fa, branches, sweep_variable: str) -> list:
    """(lo, hi) enclosures of the sweep angle at certified points of S_W where an AP or PA link is axis-aligned
    (A2 or A3 fails, margin 0). On a curve (two underactuated arms a, u; d = y_u - y_a):

    - the anchor's link at phi = k pi/2: |R(theta) d + E|^2 = r_u^2 with E = o_a - o_u + r_a e_k;
    - arm u's link along e_k: x_a = o_u + r_u e_k - R(theta) d on the anchor's circle, |R(theta) d - F|^2 = r_a^2
      with F = o_u - o_a + r_u e_k;

    each A cos theta + B sin theta = k (``pose_critical.sinusoid_roots``). For the displacement method (theta = 0,
    one underactuated arm) the anchor at phi = k pi/2. A root counts when it is simple, strictly inside a
    certified interval, and every fully actuated arm is strictly inside its annulus there (arb)."""
    ya, oa, ra = template.points[anchor], sets[anchor].centre, sets[anchor].outer
    found = []  # (theta ball, phi ball)
    if sweep_variable == "phi":
        found = [(arb(0), arb.pi() * k / 2) for k in range(4)]
    elif len(under) == 2:
        u = under[1]
        su, yu = sets[u], template.points[u]
        dx, dy = yu[0] - ya[0], yu[1] - ya[1]
        d2 = dx * dx + dy * dy
        for k, (ex, ey) in enumerate(AXES):
            E = (oa[0] - su.centre[0] + ra * ex, oa[1] - su.centre[1] + ra * ey)
            F = (su.centre[0] - oa[0] + su.outer * ex, su.centre[1] - oa[1] + su.outer * ey)
            anchor_roots = sinusoid_roots(dx * E[0] + dy * E[1], dx * E[1] - dy * E[0],
                                          (su.outer * su.outer - d2 - E[0] * E[0] - E[1] * E[1]) / 2) or []
            for (lo, hi), singular in anchor_roots:
                if not singular:
                    found.append((ball(lo, hi), arb.pi() * k / 2))
            link_roots = sinusoid_roots(dx * F[0] + dy * F[1], dx * F[1] - dy * F[0],
                                        (d2 + F[0] * F[0] + F[1] * F[1] - ra * ra) / 2) or []
            for (lo, hi), singular in link_roots:
                if not singular:
                    theta = ball(lo, hi)
                    ct, st = theta.cos(), theta.sin()
                    found.append((theta, standard_angle(F[0] - (ct * dx - st * dy), F[1] - (st * dx + ct * dy))))
    out = []
    for theta, phi in found:
        swept = theta if sweep_variable == "theta" else phi
        lo, hi = lower(swept), upper(swept)
        for (lo_end, hi_end), _ in branches:
            shift = TWO_PI * round((0.5 * (lo + hi) - 0.5 * (lo_end[1] + hi_end[0])) / TWO_PI)
            if lo_end[1] < lo - shift - SHIFT_PAD and hi - shift + SHIFT_PAD < hi_end[0]:
                if fa_verdict(positions(template.points, sets, anchor, theta, phi), sets, fa)[0] == "inside":
                    out.append((lo - shift - SHIFT_PAD, hi - shift + SHIFT_PAD))
                break
    return out


def _pieces(a: float, b: float, failed, undecided) -> list:
    """[a, b] cut into "fail", "undecided" and "hold" pieces, in that priority (ranges clipped to [a, b])."""
    cuts = sorted({a, b} | {min(max(v, a), b) for lo, hi in failed + undecided for v in (lo, hi)})
    out = []
    for lo, hi in zip(cuts, cuts[1:]):
        mid = 0.5 * (lo + hi)
        verdict = ("fail" if any(f[0] <= mid <= f[1] for f in failed) else
                   "undecided" if any(u[0] <= mid <= u[1] for u in undecided) else "hold")
        if out and out[-1][2] == verdict:
            out[-1] = (out[-1][0], hi, verdict)
        else:
            out.append((lo, hi, verdict))
    return out


__all__ = ["ASSUMPTION_BOXES", "ASSUMPTION_WIDTH", "EXACT_A1", "assumption_intervals", "exact_a1", "link_failures"]
