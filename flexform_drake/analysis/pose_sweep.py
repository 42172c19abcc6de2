"""S_W of one family when it is a curve or a region: certified intervals of the sweep angle.

With fewer equations than pose unknowns (``pose_equations``), a family's S_W is swept by one angle:
theta for the distance method, phi for the displacement method (theta = 0). Its structure changes only
at *critical* values of that angle, each a nonsingular root of a square system, isolated and proved
unique with the Krawczyk test (``boxsearch``):

- displacement, one underactuated arm (arcs of phi): the limits q_j(phi) = inner_j^2 or outer_j^2 of
  every fully actuated arm j;
- distance, two underactuated arms (a curve g(theta, phi) = 0): its folds {g = 0, dg/dphi = 0} and its
  crossings of an annulus limit {g = 0, q_j = inner_j^2 or outer_j^2};
- distance, one underactuated arm (a region of (theta, phi)): the folds of each annulus limit
  {q_j = b, dq_j/dphi = 0} and the crossings of two limits {q_j = b, q_k = b'}.

Between two consecutive critical values nothing changes, so one interior value decides the whole open
interval: there the phi-roots (the curve's branches) or the phi-arcs (the region's sections) are found
and counted exactly, with every fully actuated arm checked in arb. The answer is the list of intervals,
each end an enclosure of a certified critical value, with the count over it; a critical system that
cannot be decided (a tangency: a singular root) makes the family "unresolved", with the reason.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from flexform_drake.analysis.boxsearch import DOMAIN, System, merge_roots, search
from flexform_drake.analysis.intervals import arb, ball, lower, precision, upper
from flexform_drake.analysis.pose_equations import (
    ArmTerm,
    PoseEquations,
    Row,
    arm_terms,
    concentric,
    positions,
    target_squares,
)

TWO_PI = 2 * math.pi
FEASIBLE_WIDTH = 2 * math.pi / 128  # rad: the pre-pass that bounds the theta of S_W stops here
FEASIBLE_BOXES = 20_000
QUICK_BOXES = 2_000  # the pre-pass budget of a quick check (``describe=False``)
CLUSTER_WIDTH = 1e-5  # rad: an undecided box narrower in theta than this joins the critical clusters


def _roots(rows, budget, min_width, theta=None, domain=None):
    """Roots of the square system ``rows``: in (theta, phi) (theta in ``domain`` = (lo, hi) if given), or in
    phi at the float ``theta``. Returns (enclosures (k, 2) of the unknowns searched, unresolved, explored,
    excluded)."""
    if theta is None:
        system = System(PoseEquations(rows), 2)
    else:
        system = System(PoseEquations(rows), 2, free=(1,), fixed={0: float(theta)})
    k = system.k
    lo, hi = np.full(k, -DOMAIN), np.full(k, DOMAIN)
    if domain is not None:
        lo[0], hi[0] = domain
    res = search(system, lo, hi, budget, min_width=min_width, mode="roots")
    roots, ambiguous = merge_roots(res.roots)
    unresolved = [((lo, hi), reason) for lo, hi, reason in res.unresolved] + ambiguous
    return [r.enclosure for r in roots], unresolved, res.explored, res.excluded


def _on_circle(intervals):
    """(lo, hi) intervals moved into [-pi, pi) by their midpoints, sorted."""
    out = []
    for lo, hi in intervals:
        shift = TWO_PI * math.floor((0.5 * (lo + hi) + math.pi) / TWO_PI)
        out.append((lo - shift, hi - shift))
    return sorted(out)


def _merge(intervals) -> list:
    """Sorted (lo, hi) intervals with the overlapping ones merged."""
    out = []
    for lo, hi in sorted(intervals):
        if out and lo <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], hi))
        else:
            out.append((lo, hi))
    return out


def _clusters(intervals):
    """Critical enclosures on the circle, overlapping ones merged into one (lo, hi): a cluster may hold
    several critical values (e.g. two crossings at the same theta); the open gaps between clusters hold none."""
    out = _merge(_on_circle(intervals))
    if len(out) > 1 and out[-1][1] >= out[0][0] + TWO_PI:  # the last one wraps onto the first
        first = out.pop(0)
        out[-1] = (out[-1][0], max(out[-1][1], first[1] + TWO_PI))
    return out


def _gaps(critical):
    """The open intervals between consecutive critical clusters on the circle, as
    ((lo enclosure), (hi enclosure), interior value)."""
    pts = _clusters(critical)
    if not pts:
        return [((-math.pi, -math.pi), (math.pi, math.pi), 0.0)]
    gaps = []
    for k, a in enumerate(pts):
        b = pts[(k + 1) % len(pts)]
        if k + 1 == len(pts):
            b = (b[0] + TWO_PI, b[1] + TWO_PI)
        if b[0] - a[1] <= 0:
            continue  # one cluster covering the whole circle: no gap
        gaps.append((a, b, 0.5 * (a[1] + b[0])))
    return gaps


def _gaps_within(critical, domains):
    """The open intervals between the critical clusters inside each theta-interval of ``domains`` (whose ends
    bound S_W: outside them it is proved empty), as in ``_gaps``."""
    out = []
    for a, b in domains:
        ends = [(a, a)] + _merge(c for c in critical if c[1] >= a and c[0] <= b) + [(b, b)]
        for left, right in zip(ends, ends[1:]):
            if right[0] > left[1]:
                out.append((left, right, 0.5 * (left[1] + right[0])))
    return out


def _feasible_theta(work, checks, max_boxes: int = FEASIBLE_BOXES):
    """theta-intervals outside which no (theta, phi) passes ``checks`` (each a function of the (theta, phi)
    balls that is True when the box provably holds no point of S_W), or None when they would cover the
    circle or the work budget ends first. Boxes are split down to FEASIBLE_WIDTH; the boxes kept (they cover
    the closure of S_W, where every critical value that matters lies) go to ``work.kept``."""
    stack, kept, explored = [(np.array([-DOMAIN, -DOMAIN]), np.array([DOMAIN, DOMAIN]))], [], 0
    work.kept = None
    while stack:
        if explored >= max_boxes:
            return None
        lo, hi = stack.pop()
        explored += 1
        X = [ball(lo[0], hi[0]), ball(lo[1], hi[1])]
        if any(check(*X) for check in checks):
            continue
        width = hi - lo
        if max(width) <= FEASIBLE_WIDTH:
            kept.append((lo, hi))
            continue
        j = int(np.argmax(width))
        mid = 0.5 * (lo[j] + hi[j])
        left_hi, right_lo = hi.copy(), lo.copy()
        left_hi[j], right_lo[j] = mid, mid
        stack.extend([(right_lo, hi), (lo, left_hi)])
    work.explored += explored
    work.kept = [[ball(lo[0], hi[0]), ball(lo[1], hi[1])] for lo, hi in kept]
    merged = _merge((lo[0], hi[0]) for lo, hi in kept)
    if merged and (merged[0][0] <= -math.pi or merged[-1][1] >= math.pi):
        return None  # touches the seam: the whole-circle path handles the wrap
    return merged


def _vanishes(row, theta, phi) -> bool:
    """Can ``row`` be zero on the box (its interval contains 0)?"""
    q, _, q_p, _, _ = row.term.parts(theta, phi)
    return bool((q - row.target if row.kind == "level" else q_p).contains(0))


def _outside(term, lo, hi):
    """A check: q_i provably outside [lo, hi] on the box."""
    def check(theta, phi):
        q = term.parts(theta, phi)[0]
        return bool(q < lo or q > hi)
    return check


def _off(row):
    """A check: the equation of ``row`` provably non-zero on the box."""
    def check(theta, phi):
        return not (row.term.parts(theta, phi)[0] - row.target).contains(0)
    return check


class _Work:
    def __init__(self, budget, min_width):
        self.budget, self.min_width = budget, min_width
        self.unresolved, self.explored, self.excluded = [], 0, 0
        self.singular = []  # theta-enclosures of undecided (singular) critical points
        self.domains = None  # theta-intervals outside which S_W is proved empty (None: the whole circle)
        self.kept = None  # the pre-pass's boxes covering the closure of S_W (None: not known)
        self._masks = {}  # per row, on which kept boxes it can vanish (the row kept alive with its mask)

    def roots(self, rows, theta=None, critical=None):
        """Roots of ``rows``; for a critical system (``critical`` given, theta free, searched over each
        theta-interval of ``self.domains``) the theta-range of a narrow undecided box joins ``critical``:
        whatever it holds, it is within a critical cluster."""
        if theta is None and self.kept is not None and not self._meet(rows):
            return []  # no kept box where every row can vanish: no critical point in the closure of S_W
        if theta is None and self.domains is not None:
            return [e for d in self.domains for e in self._roots(rows, None, critical, d)]
        return self._roots(rows, theta, critical, None)

    def _meet(self, rows) -> bool:
        """Some kept box on which every row's interval contains 0."""
        masks = []
        for row in rows:
            key = (id(row.term), row.kind, id(row.target))
            if key not in self._masks:
                self._masks[key] = (row, np.array([_vanishes(row, *X) for X in self.kept], dtype=bool))
            masks.append(self._masks[key][1])
        return bool(np.any(np.logical_and.reduce(masks)))

    def _roots(self, rows, theta, critical, domain):
        enc, unresolved, explored, excluded = _roots(rows, self.budget, self.min_width, theta, domain)
        for (lo, hi), reason in unresolved:
            if critical is not None and reason.startswith("minimum width") and hi[0] - lo[0] < CLUSTER_WIDTH:
                critical.append((lo[0], hi[0]))
                self.singular.append((lo[0], hi[0]))
            else:
                self.unresolved.append(((lo, hi), reason))
        self.explored += explored
        self.excluded += excluded
        if critical is not None:
            critical.extend(tuple(e[0]) for e in enc)
        return enc


def _verdict(template, sets, anchor, fa, theta, phi):
    from flexform_drake.analysis.pose import fa_verdict

    x = positions(template.points, sets, anchor, theta, phi)
    return fa_verdict(x, sets, fa)[0]


def _limits(terms, sets, fa):
    with precision(128):
        return [Row(terms[j], "level", b) for j in fa for b in target_squares(sets[j])]


def _critical_rows(row, r_anchor, critical):
    """The row to use in the critical systems: its reduced form when its zero set holds a whole line
    theta = theta0 (``pose_equations.concentric``; theta0 then joins the critical values)."""
    reduced = concentric(row.term, row.target, r_anchor) if isinstance(row.term, ArmTerm) else None
    if reduced is None:
        return row
    critical.append((lower(reduced.theta0), upper(reduced.theta0)))
    return Row(reduced, "level", arb(0))


def _arcs(work, template, sets, anchor, fa, limits, theta: float) -> int | None:
    """Number of arcs of phi at the float ``theta`` on which every fully actuated arm is inside (None:
    undecided)."""
    cuts = [enc[0] for row in limits for enc in work.roots([row], theta)]
    if work.unresolved:
        return None
    pieces = _gaps([tuple(c) for c in cuts])
    count = 0
    for _, _, mid in pieces:
        verdict = _verdict(template, sets, anchor, fa, arb(theta), arb(mid))
        if verdict == "boundary":
            return None
        count += verdict == "inside"
    return count


def sweep_family(sets, template, anchor, under, fa, distance, budget, min_width, describe: bool = True):
    """A family's S_W as sweep intervals (module docstring); a ``pose.FamilyOutcome``. Without ``describe``
    only the pre-pass runs: "empty" when it proves it, else "unresolved" (not described)."""
    from flexform_drake.analysis.pose import FamilyOutcome

    work = _Work(budget, min_width)
    terms = arm_terms(template.points, sets, anchor)
    limits = _limits(terms, sets, fa)
    if not distance:  # arcs of phi at theta = 0
        cuts = [tuple(enc[0]) for row in limits for enc in work.roots([row], 0.0)]
        gaps = _gaps(cuts) if not work.unresolved else None
        branches = []
        for lo, hi, mid in gaps or []:
            verdict = _verdict(template, sets, anchor, fa, arb(0), arb(mid))
            if verdict == "boundary":
                work.unresolved.append(((np.array([mid]), np.array([mid])), "an arc on an annulus limit"))
            elif verdict == "inside":
                branches.append(((lo, hi), 1))
        return _outcome(FamilyOutcome, work, branches, 1, "phi")
    r_anchor = sets[anchor].outer
    critical = []
    if len(under) == 2:  # a curve g(theta, phi) = 0
        with precision(128):
            g = Row(terms[under[1]], "level", sets[under[1]].outer * sets[under[1]].outer)
        if concentric(g.term, g.target, r_anchor) is not None:
            work.unresolved.append(((np.array([-DOMAIN]), np.array([DOMAIN])),
                                    f"the circles of arms {anchor + 1} and {under[1] + 1} coincide on a line of "
                                    "theta: S_W holds a whole circle of shapes there, not described"))
            return _outcome(FamilyOutcome, work, [], 1, "theta")
        work.domains = _feasible_theta(work, [_off(g)] + _fa_checks(terms, sets, fa), _prepass_boxes(describe))
        if work.domains == [] or not describe:
            return _outcome(FamilyOutcome, _undescribed(work), [], 1, "theta")
        work.roots([g, Row(g.term, "fold")], critical=critical)
        for row in limits:
            work.roots([g, _critical_rows(row, r_anchor, critical)], critical=critical)
        branches = []
        for lo, hi, mid in (_all_gaps(work, critical) if not work.unresolved else []):
            verdicts = [_verdict(template, sets, anchor, fa, arb(mid), ball(*enc[0]))
                        for enc in work.roots([g], mid)]
            if "boundary" in verdicts:
                work.unresolved.append(((np.array([mid]), np.array([mid])), "a branch on an annulus limit"))
            count = verdicts.count("inside")
            if count:
                branches.append(((lo, hi), count))
        return _outcome(FamilyOutcome, work, branches, 1, "theta")
    # a region: folds and crossings of limits
    work.domains = _feasible_theta(work, _fa_checks(terms, sets, fa), _prepass_boxes(describe))
    if work.domains == [] or not describe:
        return _outcome(FamilyOutcome, _undescribed(work), [], 2, "theta")
    rows = [_critical_rows(row, r_anchor, critical) for row in limits]
    for row in rows:
        work.roots([row, Row(row.term, "fold")], critical=critical)
    for (a, ra), (b, rb) in itertools.combinations(zip(limits, rows), 2):
        if a.term is not b.term:
            work.roots([ra, rb], critical=critical)
    branches = []
    for lo, hi, mid in (_all_gaps(work, critical) if not work.unresolved else []):
        count = _arcs(work, template, sets, anchor, fa, limits, mid)
        if count:
            branches.append(((lo, hi), count))
    return _outcome(FamilyOutcome, work, branches, 2, "theta")


def _prepass_boxes(describe: bool) -> int:
    return FEASIBLE_BOXES if describe else QUICK_BOXES


def _undescribed(work):
    """``work`` marked unresolved unless the pre-pass proved the family empty."""
    if work.domains != []:
        work.unresolved.append(((np.array([-DOMAIN]), np.array([DOMAIN])),
                                "not described (a quick check: only emptiness was tested)"))
    return work


def _fa_checks(terms, sets, fa):
    with precision(128):
        return [_outside(terms[j], *target_squares(sets[j])) for j in fa]


def _all_gaps(work, critical):
    return _gaps(critical) if work.domains is None else _gaps_within(critical, work.domains)


def _outcome(FamilyOutcome, work, branches, dimension, variable):
    if work.unresolved:
        status, dim = "unresolved", None
    elif branches:
        status, dim = ("curve" if dimension == 1 else "manifold"), dimension
    else:
        status, dim = "empty", None
    reason = work.unresolved[0][1] if status == "unresolved" else ""
    if work.singular and status != "unresolved":
        width = max(hi - lo for lo, hi in work.singular)
        reason = (f"{len(work.singular)} singular critical point(s) (e.g. an arm exactly folded where the limits "
                  f"meet) are enclosed in theta-intervals of width <= {width:.2g} rad, inside the interval ends")
    return FamilyOutcome(status, [], work.unresolved, work.explored, work.excluded, branches=tuple(branches),
                         dimension=dim, reason=reason, sweep_variable=variable, swept=True)


__all__ = ["sweep_family"]
