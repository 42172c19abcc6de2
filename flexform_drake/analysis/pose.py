"""Certified S_W in the pose space of the desired shape (paper eq. (14)): at most two unknowns for any N.

S = {(I_N ⊗ R(theta)) x* + 1_N ⊗ c} (eq. (14)) and S_W = S ∩ W, W_i the circles and annuli of eqs.
(W_fa), (W_ap), (W_pa) (``pose_geometry``). The distance method admits, besides S, the mirror image of x*
and the flips of a Henneberg graph (``pose_families``); each family is certified on its own, in the
coordinates (theta, phi) of ``pose_equations``: phi places the first underactuated arm on its circle, every
other underactuated arm adds one equation, every fully actuated arm an inequality. The displacement
method fixes theta = 0 (R = I) and keeps the family S.

With U underactuated arms a family has U - 1 equations in d = 2 unknowns (distance) or d = 1 (displacement):

- U - 1 >= d: finite or empty. Interval branch-and-bound with the Krawczyk test (``boxsearch``) isolates
  every solution of the equations with existence and uniqueness in its box, or excludes the box; each
  solution is then checked against every fully actuated arm's annulus in arb (linear in N). U - 1 > d is
  over-determined: boxes are excluded or left "at most one solution" (unresolved: OVER_DETERMINED says why);
- U - 1 = d - 1: a curve, U - 1 = d - 2: a region, described by theta-intervals (``pose_sweep``);
- U = 0 (every arm fully actuated): an open region of dimension d + 1, described by theta-pieces that are
  certified non-empty, empty or undecided (``pose_open``).

The statuses mean what they mean for ``analysis.certify`` (same ``Certificate``): "empty" is proved
only when the families cover S_W (``Certificate.coverage``); a root on an annulus limit (an arm exactly
stretched or folded, where the count changes) or a singular root is "unresolved" with its reason.
Joint angles come from the closed-form inverse kinematics (``pose_joints``) and A1-A3 are checked on them at
every certified shape; over a curve or a region they are checked on the whole certified set, piece by piece
of the sweep angle (``pose_assumptions``).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from flexform_drake import checks
from flexform_drake.analysis import pose_sweep
from flexform_drake.analysis.boxsearch import Budget
from flexform_drake.analysis.certificate import (
    MAX_LISTED_SOLUTIONS,
    Certificate,
    CertifiedFamily,
    CertifiedShape,
    CertifiedSolution,
)
from flexform_drake.analysis.certify import MAX_BOXES, MIN_WIDTH, assumption_check, seconds_budget
from flexform_drake.analysis.equations import SINGULAR_TOL, active_slices, num_variables
from flexform_drake.analysis.intervals import arb, ball, lower, precision, require_flint, upper
from flexform_drake.analysis.pose_assumptions import EXACT_A1, assumption_intervals
from flexform_drake.analysis.pose_equations import fa_verdict, positions
from flexform_drake.analysis.pose_families import MAX_NODES, enumerate_families
from flexform_drake.analysis.pose_geometry import reachable_sets
from flexform_drake.analysis.pose_joints import joint_options
from flexform_drake.analysis.pose_open import open_pieces, open_reason
from flexform_drake.analysis.pose_pinning import SearchCache, anchored, circle_roots
from flexform_drake.model.formation import Method
from flexform_drake.scenario.scenario import Scenario

DEFAULT_MAX_BOXES = 200_000  # per family search
DEFAULT_BUDGET_SECONDS = 60.0  # CPU s per search: the CLI's default (the library's is no time limit)
OVER_DETERMINED = ("over-determined ({1} equations in {2} unknowns): {0} box(es) each hold at most one shape, but "
                   "a solution of an over-determined system is not robust (the slightest change of the data removes "
                   "it), so interval arithmetic can exclude such a box but never prove that it holds a solution")


@dataclasses.dataclass
class FamilyOutcome:
    """One family's search: its CertifiedFamily fields, roots and unresolved boxes (pose unknowns)."""

    status: str
    roots: list  # (pose_box (k, 2), enclosure (k, 2), positions over the enclosure, positions over the box)
    unresolved: list  # ((lo, hi), reason)
    explored: int = 0
    excluded: int = 0
    branches: tuple = ()
    reason: str = ""
    dimension: int | None = None
    sweep_variable: str = "theta"
    swept: bool = False  # its boxes are the sweep's own (the finite path's are counted in the SearchCache)
    pieces: tuple = ()  # no underactuated arm: (lo, hi, verdict) theta pieces (pose_open)


def _balls(box) -> list:
    return [ball(lo, hi) for lo, hi in box]


def _pose_inputs(box, distance: bool):
    """(theta, phi) balls of a (k, 2) pose box."""
    return (_balls(box) if distance else [arb(0)] + _balls(box))


def _finite_family(sets, template, anchor, under, fa, distance, budget, min_width, cache) -> FamilyOutcome:
    roots, unresolved, explored, excluded = circle_roots(sets, template.points, under, budget, min_width,
                                                         distance, cache)
    unresolved = list(unresolved)
    kept = []
    for r in roots:
        x = positions(template.points, sets, anchor, *_pose_inputs(r.enclosure, distance))
        verdict, arm = fa_verdict(x, sets, fa)
        if verdict == "outside":
            continue
        if verdict == "boundary":
            unresolved.append(((r.box[:, 0], r.box[:, 1]), f"a solution on the annulus limit of W_{arm + 1} "
                                                             "(arm stretched or folded: the count changes there)"))
            continue
        kept.append((r.box, r.enclosure, x, positions(template.points, sets, anchor, *_pose_inputs(r.box, distance))))
    status = "unresolved" if unresolved else ("finite" if kept else "empty")
    over = sum(reason.startswith("at most one solution") for _, reason in unresolved)
    reason = OVER_DETERMINED.format(over, len(under) - 1, 2 if distance else 1) if over else ""
    return FamilyOutcome(status, kept, unresolved, explored, excluded, dimension=0 if kept else None, reason=reason)


def certify_family(scenario, sets, template, budget: Budget, min_width: float = MIN_WIDTH, cache=None,
                   describe: bool = True) -> FamilyOutcome:
    """S_W of one family (a ``pose_families.Template``); ``cache``: see ``pose_pinning.circle_roots``;
    ``describe``: see ``certify_pose``."""
    distance = scenario.method is Method.DISTANCE
    under = anchored([i for i, s in enumerate(sets) if s.is_circle]) if any(s.is_circle for s in sets) else []
    fa = [i for i, s in enumerate(sets) if not s.is_circle]
    if not under:  # an open region over theta-intervals (pose_open)
        pieces, boxes, witness = open_pieces(template, sets, scenario.graph.edges, distance)
        reason = open_reason(pieces, witness, distance)
        undecided = [((np.array([lo]), np.array([hi])), reason) for lo, hi, v in pieces if v == "undecided"]
        status = "manifold" if witness else ("unresolved" if undecided else "empty")
        return FamilyOutcome(status, [], [] if witness else undecided, boxes, reason=reason, swept=True,
                             dimension=(3 if distance else 2) if witness else None, pieces=pieces)
    d = 2 if distance else 1
    if len(under) - 1 >= d:
        return _finite_family(sets, template, under[0], under, fa, distance, budget, min_width, cache)
    return pose_sweep.sweep_family(sets, template, under[0], under, fa, distance, budget, min_width, describe)


def _x_hat(x) -> np.ndarray:
    return np.array([[[lower(v), upper(v)] for v in p] for p in x])


def _pose(x, template, anchor, theta) -> np.ndarray:
    """(3, 2) enclosure of (theta, c) with c = x_a - R(theta) y_a."""
    ya = template.points[anchor]
    ct, st = theta.cos(), theta.sin()
    cx = x[anchor][0] - (ct * ya[0] - st * ya[1])
    cy = x[anchor][1] - (st * ya[0] + ct * ya[1])
    return np.array([[lower(v), upper(v)] for v in (theta, cx, cy)])


def _shape(scenario, sets, template, anchor, distance, root, singular_tol):
    """(CertifiedShape, joint options over the pose box, x̂ over the pose box, A1-A3 per arm and option) of one
    certified root."""
    box, enc, x, x_box = root
    theta = ball(*enc[0]) if distance else arb(0)
    arms = list(enumerate(scenario.manipulators))
    options = tuple(joint_options(m, x[i], sets[i].centre) for i, m in arms)
    box_options = tuple(joint_options(m, x_box[i], sets[i].centre) for i, m in arms)
    checked = tuple(tuple(assumption_check(i, m, o, singular_tol) for o in options[i]) for i, m in arms)
    admissible = math.prod(sum(c["holds"] is True for c in arm) for arm in checked)  # the joint solutions with A1-A3
    shape = CertifiedShape(template.label, _pose(x, template, anchor, theta), box, _x_hat(x), options,
                           math.prod(len(o) for o in options), admissible)
    return shape, box_options, _x_hat(x_box), checked


def _joint_solutions(scenario, shape, box_options, x_hat_box, shape_index, checked) -> list:
    """Every joint solution of a shape (the product of the per-arm options) as CertifiedSolution; ``checked``:
    A1-A3 per arm and option (``_shape``)."""
    out = []
    slices = active_slices(scenario)
    n = num_variables(scenario)
    choices = [list(range(len(o))) for o in shape.joint_options]
    for pick in np.ndindex(*[len(c) for c in choices]):
        enc, box = np.zeros((n, 2)), np.zeros((n, 2))
        for i, s in enumerate(slices):
            enc[s] = shape.joint_options[i][pick[i]]
            opts = box_options[i]
            box[s] = opts[min(pick[i], len(opts) - 1)]
        out.append(CertifiedSolution(box=box, enclosure=enc, x_hat=shape.x_hat, x_hat_box=x_hat_box,
                                     shape=shape_index, assumptions=tuple(c[k] for c, k in zip(checked, pick)),
                                     family=shape.family))
    return out


def certify_pose(scenario: Scenario, *, max_boxes: int = DEFAULT_MAX_BOXES,
                 budget_seconds: float | None = None, min_width: float = MIN_WIDTH,
                 singular_tol: float = SINGULAR_TOL, max_nodes: int = MAX_NODES, describe: bool = True) -> Certificate:
    """Certifies S_W of ``scenario`` in pose space (see the module docstring).

    Args:
        scenario: the team, graph, method and desired shape.
        max_boxes: work budget per family search (boxes processed); budget_seconds: CPU budget per search (s;
            None: no time limit, the work budgets alone decide: the same answer on any machine).
        min_width: pose boxes narrower than this (rad) that no test decides are reported unresolved.
        singular_tol: A1-A3 margin (rad) below which an assumption is reported as failing.
        max_nodes: work budget of the flip search (vertex placements).
        describe: False for a quick check (``flexform simulate``'s): a curve or region family is only tested
            for emptiness (a bounded pre-pass) and otherwise left "unresolved" (not described).

    Returns:
        Certificate with ``formulation`` "pose". Raises ValueError naming a bad argument; RuntimeError
        without python-flint.
    """
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    max_boxes = checks.positive_int("max_boxes", max_boxes, high=MAX_BOXES)
    budget_seconds = seconds_budget(budget_seconds)
    min_width = checks.positive("min_width", min_width, unit="rad")
    singular_tol = checks.positive("singular_tol", singular_tol, unit="rad")
    max_nodes = checks.positive_int("max_nodes", max_nodes, high=MAX_BOXES)
    require_flint()
    t0, wall = time.process_time(), time.perf_counter()
    with precision(128):  # centres and radii exact where the doubles allow (pose_equations.concentric)
        sets = reachable_sets(scenario)
    distance = scenario.method is Method.DISTANCE
    cache = SearchCache()
    search_ = enumerate_families(scenario.x_star, scenario.graph.edges, sets, distance=distance, max_nodes=max_nodes,
                                 cache=cache)
    under = anchored([i for i, s in enumerate(sets) if s.is_circle]) if any(s.is_circle for s in sets) else []
    families, shapes, solutions, unresolved, outcomes = [], [], [], [], []
    excluded = 0
    for p in search_.pruned:
        families.append(CertifiedFamily(p.label, (), "pruned", reason=pair_reason(p)))
    fa = [i for i, s in enumerate(sets) if not s.is_circle]
    assumption_boxes = 0
    for t in search_.templates:
        out = certify_family(scenario, sets, t, Budget(budget_seconds, max_boxes), min_width, cache, describe)
        outcomes.append((t, out))
        held = ()
        if out.branches and out.status in ("curve", "manifold"):
            held, boxes = assumption_intervals(scenario, sets, t, under[0], under, fa, out.branches,
                                               out.sweep_variable, singular_tol)
            assumption_boxes += boxes
        excluded += out.excluded
        unresolved.extend(out.unresolved)
        fam_shapes = []
        for root in out.roots:
            fam_shapes.append(_shape(scenario, sets, t, under[0], distance, root, singular_tol))
        shapes.extend(fam_shapes)
        families.append(CertifiedFamily(t.label, tuple(v + 1 for v in t.flipped), out.status, len(fam_shapes),
                                        sum(s.num_joint_solutions for s, *_ in fam_shapes), out.reason,
                                        out.branches, out.explored, out.sweep_variable, held, out.pieces))
    rank = {"S": 0, "mirror": 1}
    families.sort(key=lambda f: rank.get(f.label, 2))
    joint_total = sum(s.num_joint_solutions for s, *_ in shapes)
    if joint_total <= MAX_LISTED_SOLUTIONS:
        for k, (shape, box_options, x_hat_box, checked) in enumerate(shapes):
            solutions.extend(_joint_solutions(scenario, shape, box_options, x_hat_box, k, checked))
    status, dimension, notes = _combine(families, search_, outcomes)
    # Every box searched once: the circle systems (shared by the pattern search and the families) and the sweeps.
    explored = cache.boxes + sum(o.explored for _, o in outcomes if o.swept) + assumption_boxes
    m = scenario.method.p * scenario.graph.num_edges
    return Certificate(
        scenario=scenario.name, status=status, dimension=dimension, num_variables=num_variables(scenario),
        num_equations=m, solutions=tuple(solutions), num_shapes=len(shapes), slice_fixed={}, slice_points=(),
        slice_complete=False, boxes_explored=explored, boxes_excluded=excluded, boxes_regular=0,
        unresolved=tuple(unresolved), seconds=time.process_time() - t0, budget_seconds=budget_seconds,
        notes=tuple(notes), wall_seconds=time.perf_counter() - wall, edges=tuple(scenario.graph.edges),
        formulation="pose", families=tuple(families), coverage=search_.coverage,
        flips_searched=search_.flips_searched, flips_pruned=search_.flips_pruned,
        joint_count=joint_total, shapes=tuple(s for s, *_ in shapes),
        diagnosis=tuple(f.reason for f in families if f.status == "pruned" and f.label in ("S", "mirror")))


certify = certify_pose  # ``flexform_drake.certify``: the default certifier of S_W (analysis.certify: the joint space)


def pair_reason(p) -> str:
    if p.arm is not None:
        if not p.poses:
            return "the underactuated arms cannot all reach their points at any pose of this shape"
        return (f"arm {p.arm + 1}: at each of the {p.poses} poses where the underactuated arms reach their points, "
                f"its point misses W_{p.arm + 1} by at least {p.distance:.4g} m")
    i, j = p.pair
    if math.isnan(p.distance):
        return f"the edge ({i + 1}, {j + 1}) cannot keep its length in this pattern"
    side = "too far apart" if p.distance > p.high else "too close"
    miss = p.distance - p.high if p.distance > p.high else p.low - p.distance
    return (f"arms {i + 1} and {j + 1}: the shape puts their points {p.distance:.4g} m apart, but W_{i + 1} and "
            f"W_{j + 1} are between {p.low:.4g} and {p.high:.4g} m apart ({side} by {miss:.4g} m)")


def _combine(families, search_, outcomes) -> tuple[str, int | None, list]:
    notes = [f"pose space (paper eq. (14)): families {', '.join(f.label for f in families[:8])}"
             f"{' ...' if len(families) > 8 else ''}; coverage: {search_.coverage}"]
    if search_.flips_searched:
        notes.append(f"flip search: {search_.flips_searched} vertex placements, {search_.flips_pruned} patterns pruned "
                     "by a pair of arms")
    complete = not search_.exhausted and not search_.coverage.startswith("S and mirror only")
    statuses = [f.status for f in families]
    dims = [o.dimension for _, o in outcomes if o.dimension is not None and o.status != "unresolved"]
    if "unresolved" in statuses:
        return "unresolved", None, notes
    if not dims:
        if complete:
            return "empty", None, notes
        notes.append("every family searched is empty, but the families do not cover S_W")
        return "unresolved", None, notes
    dim = max(dims)
    if dim >= 1:
        undecided = sum(v == "undecided" for f in families for _, _, v in f.assumptions)
        notes.append(f"A1-A3 over the certified intervals (families' assumptions): {undecided} piece(s) not "
                     f"decided, the rest proved to hold at every point of S_W; {EXACT_A1}")
    if not complete:
        notes.append("points of S_W are certified, but the families do not cover S_W: the count may be incomplete")
        return "unresolved", None, notes
    return ("finite" if dim == 0 else "curve" if dim == 1 else "manifold"), dim, notes


__all__ = ["DEFAULT_MAX_BOXES", "FamilyOutcome", "certify", "certify_family", "certify_pose", "fa_verdict",
           "pair_reason"]
