"""S_W of one family when it is a curve or a region: certified intervals of the sweep angle.

With fewer equations than pose unknowns (``pose_equations``), a family's S_W is swept by one angle:
theta for the distance method, phi for the displacement method (theta = 0). Its structure changes only
at *critical* values of that angle:

- displacement, one underactuated arm (arcs of phi): the limits q_j(phi) = inner_j^2 or outer_j^2 of
  every fully actuated arm j;
- distance, two underactuated arms (a curve g(theta, phi) = 0): its folds {g = 0, dg/dphi = 0} and its
  crossings of an annulus limit {g = 0, q_j = inner_j^2 or outer_j^2};
- distance, one underactuated arm (a region of (theta, phi)): the folds of each annulus limit
  {q_j = b, dq_j/dphi = 0} and the crossings of two limits {q_j = b, q_k = b'}.

Folds and roots at a fixed theta are found in closed form, crossings as one equation in theta
(``pose_critical``: phi eliminated exactly), each root isolated with the Krawczyk test (``boxsearch``);
the two-unknown systems of ``pose_equations`` are searched only where that does not apply (a reduced row
of coinciding circles) or to separate what the elimination squared. Before that, a pre-pass bounds the
theta of S_W (``_feasible_theta``) and marks the boxes where a limit can be met.

Between two consecutive critical values nothing changes, so one interior value decides the whole open
interval: there the phi-roots (the curve's branches) or the phi-arcs (the region's sections) are found
and counted exactly, with every fully actuated arm checked in arb. The answer is the list of intervals,
each end an enclosure of a certified critical value, with the count over it. A singular critical point
(a tangency, an arm exactly folded where limits meet) is enclosed in a theta-interval narrower than
CLUSTER_WIDTH that joins the interval ends (the family's reason says so); a critical system that cannot
be decided otherwise makes the family "unresolved", with the reason.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from flexform_drake.analysis.boxsearch import DOMAIN, System, merge_roots, search
from flexform_drake.analysis.circle_intervals import clusters, gaps, gaps_within, merge, shift_into
from flexform_drake.analysis.intervals import arb, ball, lower, precision, upper
from flexform_drake.analysis.pose_critical import (
    CrossingEquation,
    closed_folds,
    closed_level,
    level_phis,
    search_system,
)
from flexform_drake.analysis.pose_equations import (
    ArmTerm,
    PoseEquations,
    Row,
    arm_terms,
    concentric,
    fa_verdict,
    positions,
    target_squares,
    trig,
)

FEASIBLE_WIDTH = 2 * math.pi / 128  # rad: the pre-pass that bounds the theta of S_W stops here
FEASIBLE_BOXES = 20_000
QUICK_BOXES = 2_000  # the pre-pass budget of a quick check (``describe=False``)
CLUSTER_WIDTH = 1e-5  # rad: an undecided box narrower in theta than this joins the critical clusters


def _roots(system, budget, min_width, domain=None):
    """Roots of the square ``system`` (its first unknown theta in ``domain`` = (lo, hi) if given). Returns
    (enclosures (k, 2) of the unknowns searched, unresolved, explored, excluded)."""
    k = system.k
    lo, hi = np.full(k, -DOMAIN), np.full(k, DOMAIN)
    if domain is not None:
        lo[0], hi[0] = domain
    res = search(system, lo, hi, budget, min_width=min_width, mode="roots")
    roots, ambiguous = merge_roots(res.roots)
    unresolved = [((lo, hi), reason) for lo, hi, reason in res.unresolved] + ambiguous
    return [r.enclosure for r in roots], unresolved, res.explored, res.excluded


def _feasible_theta(work, screen, max_boxes: int = FEASIBLE_BOXES):
    """theta-intervals outside which no (theta, phi) passes ``screen`` (a ``Screen``), or None when they would
    cover the circle or the work budget ends first. Boxes are split down to FEASIBLE_WIDTH, except those the
    screen proves inside S_W (their theta-range counts, no limit can be met on them); the boxes kept (they
    cover the closure of S_W where a limit or the curve may pass, where every critical value that matters
    lies) go to ``work.kept``, each with its trig."""
    stack, kept, inside, explored = [(np.array([-DOMAIN, -DOMAIN]), np.array([DOMAIN, DOMAIN]))], [], [], 0
    work.kept = None
    while stack:
        if explored >= max_boxes:
            return None
        lo, hi = stack.pop()
        explored += 1
        X = [ball(lo[0], hi[0]), ball(lo[1], hi[1])]
        t = trig(*X)
        verdict = screen(t)
        if verdict == "out":
            continue
        if verdict == "inside":
            inside.append((lo[0], hi[0]))
            continue
        width = hi - lo
        if max(width) <= FEASIBLE_WIDTH:
            kept.append((X, t))
            continue
        j = int(np.argmax(width))
        mid = 0.5 * (lo[j] + hi[j])
        left_hi, right_lo = hi.copy(), lo.copy()
        left_hi[j], right_lo[j] = mid, mid
        stack.extend([(right_lo, hi), (lo, left_hi)])
    work.explored += explored
    work.kept = kept
    merged = merge([(lower(X[0]), upper(X[0])) for X, _ in kept] + inside)
    if merged and (merged[0][0] <= -math.pi or merged[-1][1] >= math.pi):
        return None  # touches the seam: the whole-circle path handles the wrap
    return merged


def _vanishes(row, X, t) -> bool:
    """Can ``row`` be zero on the box X (its interval contains 0)? t: ``trig(*X)``."""
    if isinstance(row.term, ArmTerm):
        v = row.term.value_at(t) - row.target if row.kind == "level" else row.term.slope_at(t)
    else:
        q, _, q_p, _, _ = row.term.parts(*X)
        v = q - row.target if row.kind == "level" else q_p
    return bool(v.contains(0))


class Screen:
    """The pre-pass test of a box, from its trig: "out" when some fully actuated arm's q_j is provably outside
    its band [inner_j^2, outer_j^2] or the curve's row ``level`` is provably non-zero; "inside" when there is
    no curve and every q_j is strictly inside its band (the whole box lies in S_W); else "maybe"."""

    def __init__(self, terms, sets, fa, level=None):
        with precision(128):
            self.bands = [(terms[j], *target_squares(sets[j])) for j in fa]
        self.level = level

    def __call__(self, t) -> str:
        if self.level is not None and not (self.level.term.value_at(t) - self.level.target).contains(0):
            return "out"
        inside = self.level is None
        for term, lo, hi in self.bands:
            q = term.value_at(t)
            if q < lo or q > hi:
                return "out"
            inside = inside and q > lo and q < hi
        return "inside" if inside else "maybe"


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
        whatever it holds, it is within a critical cluster. Closed forms (``pose_critical``) where they apply."""
        if theta is not None:
            closed = closed_level(rows, theta)
            return closed if closed is not None else self._roots(search_system(rows, theta), critical, None)
        if self.kept is not None and not self._meet(rows):
            return []  # no kept box where every row can vanish: no critical point in the closure of S_W
        folds = closed_folds(rows)
        if folds is not None:
            return self._closed(folds, critical)
        system = search_system(rows)
        theta0 = getattr(system.equations, "theta0", None)
        if theta0 is not None and level_phis(rows[0].term, rows[0].target, theta0) != []:
            self._closed([((lower(theta0), upper(theta0)), False)], critical)  # the limits coincide there
        if self.domains is not None:
            return [e for d in self.domains for e in self._roots(system, critical, d)]
        return self._roots(system, critical, None)

    def _closed(self, found, critical):
        """Closed-form critical values ((lo, hi), singular) into ``critical`` (those on the domains); a singular
        one joins ``self.singular`` when narrower than CLUSTER_WIDTH, else it is unresolved."""
        out = []
        for (lo, hi), singular in found:
            shifted = shift_into(lo, hi, self.domains)
            if shifted is None:
                continue
            if singular and shifted[1] - shifted[0] >= CLUSTER_WIDTH:
                self.unresolved.append(((np.array([shifted[0]]), np.array([shifted[1]])),
                                        "a fold at a tangency wider than the cluster width"))
                continue
            if singular:
                self.singular.append(shifted)
            critical.append(shifted)
            out.append(np.array([shifted]))
        return out

    def _meet(self, rows) -> bool:
        """Some kept box on which every row's interval contains 0."""
        masks = []
        for row in rows:
            key = (id(row.term), row.kind, id(row.target))
            if key not in self._masks:
                self._masks[key] = (row, np.array([_vanishes(row, X, t) for X, t in self.kept], dtype=bool))
            masks.append(self._masks[key][1])
        return bool(np.any(np.logical_and.reduce(masks)))

    def _roots(self, system, critical, domain):
        enc, unresolved, explored, excluded = _roots(system, self.budget, self.min_width, domain)
        self.explored += explored
        self.excluded += excluded
        narrow = []
        for (lo, hi), reason in unresolved:
            if critical is not None and reason.startswith("minimum width") and hi[0] - lo[0] < CLUSTER_WIDTH:
                narrow.append((lo[0], hi[0]))
            else:
                self.unresolved.append(((lo, hi), reason))
        if narrow and isinstance(system.equations, CrossingEquation):
            narrow = self._in_two_unknowns(system.equations, narrow, critical)
        self.singular.extend(narrow)
        if critical is not None:
            critical.extend(narrow + [tuple(e[0]) for e in enc])
            for e in enc:  # a wide enclosure would hide the structure inside it: say so rather than skip it
                if e[0][1] - e[0][0] > CLUSTER_WIDTH:
                    self.unresolved.append(((e[:, 0], e[:, 1]), f"a critical value enclosed only to "
                                                                f"{e[0][1] - e[0][0]:.2g} rad in theta"))
        return enc

    def _in_two_unknowns(self, crossing, narrow, critical) -> list:
        """The narrow theta-ranges a crossing equation left undecided, searched again in (theta, phi): where
        w_i and w_j are parallel the elimination squares a simple crossing into a double root of F. A range that
        overlaps a singular cluster already found stays singular (it joins that cluster). Returns the ranges
        still singular."""
        left = []
        for a, b in merge(narrow):
            if any(lo <= b and a <= hi for lo, hi in self.singular):
                left.append((a, b))
            else:
                self._roots(System(PoseEquations([crossing.a, crossing.b]), 2), critical, (a, b))
        return left


def _verdict(template, sets, anchor, fa, theta, phi):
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
    pieces = gaps([tuple(c) for c in cuts])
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
        arcs = gaps(cuts) if not work.unresolved else None
        branches = []
        for lo, hi, mid in arcs or []:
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
        work.domains = _feasible_theta(work, Screen(terms, sets, fa, g), _prepass_boxes(describe))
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
    work.domains = _feasible_theta(work, Screen(terms, sets, fa), _prepass_boxes(describe))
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


def _all_gaps(work, critical):
    return gaps(critical) if work.domains is None else gaps_within(critical, work.domains)


def _outcome(FamilyOutcome, work, branches, dimension, variable):
    if work.unresolved:
        status, dim = "unresolved", None
    elif branches:
        status, dim = ("curve" if dimension == 1 else "manifold"), dimension
    else:
        status, dim = "empty", None
    reason = work.unresolved[0][1] if status == "unresolved" else ""
    if work.singular and status != "unresolved":
        found = clusters(work.singular)
        width = max(hi - lo for lo, hi in found)
        reason = (f"{len(found)} singular critical point(s) (e.g. an arm exactly folded where the limits "
                  f"meet) are enclosed in theta-intervals of width <= {width:.2g} rad, inside the interval ends")
    return FamilyOutcome(status, [], work.unresolved, work.explored, work.excluded, branches=tuple(branches),
                         dimension=dim, reason=reason, sweep_variable=variable, swept=True)


__all__ = ["Screen", "sweep_family"]
