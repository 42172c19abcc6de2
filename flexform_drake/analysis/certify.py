"""Certified S_W (paper Section 3.3): a proof that S_W is empty, finite with exactly M points, or a curve.

The multistart of ``analysis.reachable`` samples S_W; this module proves things about it, for teams
small enough, by interval branch-and-bound (``analysis.boxsearch``) over the torus of active joint
angles q^a. The equations are not written again: ``analysis.interval_equations`` builds
e = f_G(x̂(q^a)) - f_G(x*) (eqs. (32)-(36)) from the library's ``equations.active_end_effectors`` and
``formation.formation_function`` on ``pydrake.symbolic`` Variables, Drake differentiates it
symbolically, and ``analysis.intervals`` evaluates the Expression trees in arb balls (python-flint).
The displacement method is certified on the equations of a spanning tree (the same solutions).
The result is a ``analysis.certificate.Certificate``.

Statuses (``Certificate.status``):

- "empty": every box of the torus is excluded; S_W has no point (for the doubles of the equations).
- "finite" (m = n equations and unknowns): every box is excluded or holds exactly one solution,
  proved by the Krawczyk test; the count ``num_joint_solutions`` is exact, the solutions are
  distinct on the torus, and ``num_shapes`` virtual end-effector shapes are provably different.
- "curve" / "manifold" (m < n): every box is excluded or J has full row rank m on it, so S_W is a
  compact smooth manifold of dimension n - m, and it is non-empty: ``slice_points`` are certified
  nonsingular solutions on a slice (some angles fixed). "curve" for dimension 1.
- "unresolved": the budget ran out, or boxes remain that no test could decide (a singular root
  stops at ``min_width``; an over-determined system can have its solutions bounded to "at most one
  per box" but not proved). Everything that *was* certified is still reported; nothing is guessed.

The torus seam: a float pi lies below the true pi, so the domain is [-pi - 1e-3, pi + 1e-3] per angle
(it covers the whole torus) and roots found twice across the seam (or on a face shared by two
boxes) are merged only when one provably lies in the other's uniqueness box.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from flexform_drake import checks
from flexform_drake.analysis import equations
from flexform_drake.analysis.boxsearch import DOMAIN, Budget, RootBox, System, merge_roots, search
from flexform_drake.analysis.certificate import METHOD, Certificate, CertifiedSolution
from flexform_drake.analysis.interval_equations import IntervalEquations, certified_edges, interval_equations
from flexform_drake.analysis.intervals import arb, ball, lower, upper
from flexform_drake.model.parameters import Kind
from flexform_drake.scenario.scenario import Scenario

MIN_WIDTH = 1e-7  # rad: undecided boxes narrower than this are reported unresolved
DEFAULT_BUDGET_SECONDS = 60.0
DEFAULT_MAX_BOXES = 5_000_000
MAX_BOXES = 10**9
MAX_BUDGET_SECONDS = 86400.0  # s: a day
SLICE_VALUES = (-0.7, 0.7, -2.1, 2.1, 0.0)  # rad: values tried in turn for the fixed angles of a slice
SLICE_SHARE = 0.3  # fraction of the time budget the slice points may use


def assumption_check(i: int, manipulator, arm_enclosure, singular_tol: float) -> dict:
    """A1-A3 of Assumption 3.1 for manipulator i (0-based) with interval bounds: the distance of its angle
    to the nearest multiple. ``arm_enclosure``: (num_active, 2) [lo, hi] of its active angles (rad)."""
    m = manipulator
    joint, name, spacing = {Kind.FULLY_ACTUATED: (1, "A1", arb.pi()), Kind.AP: (0, "A2", arb.pi() / 2),
                            Kind.PA: (1, "A3", arb.pi() / 2)}[m.kind]
    lo, hi = arm_enclosure[m.active_joints.index(joint)]
    angle = ball(lo, hi) + ball(m.beta, m.beta)
    k0 = round(float(angle.mid()) / float(spacing.mid()))
    margin = abs(angle - k0 * spacing)
    for k in (k0 - 1, k0 + 1):
        margin = margin.min(abs(angle - k * spacing))
    mlo, mhi = max(0.0, lower(margin)), upper(margin)
    holds = True if mlo > singular_tol else (False if mhi <= singular_tol else None)
    return {"manipulator": i + 1, "assumption": name, "margin": [mlo, mhi], "holds": holds}


def _assumption_checks(scenario: Scenario, enclosure: np.ndarray, singular_tol: float) -> tuple:
    """A1-A3 for every manipulator at the (n, 2) enclosure of q^a."""
    return tuple(assumption_check(i, m, enclosure[s], singular_tol)
                 for i, (m, s) in enumerate(zip(scenario.manipulators, equations.active_slices(scenario),
                                                 strict=True)))


def _solutions(eqs: IntervalEquations, system: System, roots: list[RootBox], singular_tol: float) -> tuple:
    """Certified solutions with x̂ enclosures, grouped into shapes whose x̂ enclosures overlap."""
    full = []
    for r in roots:
        box, enc = np.zeros((system.n, 2)), np.zeros((system.n, 2))
        for i, v in system.fixed.items():
            box[i] = enc[i] = (v, v)
        for j, i in enumerate(system.free):
            box[i], enc[i] = r.box[j], r.enclosure[j]
        full.append((box, enc, _x_hat(eqs, enc), _x_hat(eqs, box)))
    # Shapes: classes of the "x̂ enclosures overlap" relation (transitively closed), so that two
    # classes never overlap: different classes are provably different shapes.
    parent = list(range(len(full)))

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(len(full)):
        for j in range(i):
            a, b = full[i][2], full[j][2]
            if np.all(a[..., 0] <= b[..., 1]) and np.all(b[..., 0] <= a[..., 1]):
                parent[root(i)] = root(j)
    labels: dict[int, int] = {}
    shape_of = [labels.setdefault(root(i), len(labels)) for i in range(len(full))]
    return tuple(CertifiedSolution(box=b, enclosure=e, x_hat=x, x_hat_box=xb, shape=s,
                                   assumptions=_assumption_checks(eqs.scenario, e, singular_tol))
                 for (b, e, x, xb), s in zip(full, shape_of, strict=True)), len(labels)


def _x_hat(eqs: IntervalEquations, box: np.ndarray) -> np.ndarray:
    """(N, 2, 2) enclosure [lo, hi] of x̂ over the (n, 2) box (eqs. (32)-(34))."""
    x = eqs.end_effectors.evaluate([ball(a, b) for a, b in box])
    return np.array([[lower(v), upper(v)] for v in x]).reshape(-1, 2, 2)


def _unresolved(system: System, boxes) -> list:
    """Search boxes (over the free variables) as full (lo, hi) over all variables."""
    out = []
    for lo, hi, reason in boxes:
        flo, fhi = np.zeros(system.n), np.zeros(system.n)
        for i, v in system.fixed.items():
            flo[i] = fhi[i] = v
        flo[list(system.free)], fhi[list(system.free)] = lo, hi
        out.append(((flo, fhi), reason))
    return out


def certify(scenario: Scenario, *, budget_seconds: float | None = None,
            max_boxes: int = DEFAULT_MAX_BOXES, min_width: float = MIN_WIDTH,
            singular_tol: float = equations.SINGULAR_TOL, slice_values=SLICE_VALUES) -> Certificate:
    """Certifies S_W of ``scenario`` within a budget.

    Args:
        scenario: the team, graph, method and desired shape.
        budget_seconds: budget in CPU seconds of this process (s; None: no time limit, only ``max_boxes``);
            max_boxes: budget in processed boxes (a work budget: the same answer on any machine).
        min_width: boxes narrower than this (rad) that no test decides are reported unresolved.
        singular_tol: A1-A3 margin (rad) below which an assumption is reported as failing.
        slice_values: for m < n, the values (rad) tried in turn for the n - m fixed angles of the slice.

    Returns:
        Certificate. Raises ValueError naming a bad argument; RuntimeError without python-flint.
    """
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    budget_seconds = seconds_budget(budget_seconds)
    max_boxes = checks.positive_int("max_boxes", max_boxes, high=MAX_BOXES)
    min_width = checks.positive("min_width", min_width, unit="rad")
    singular_tol = checks.positive("singular_tol", singular_tol, unit="rad")
    t0, wall = time.process_time(), time.perf_counter()
    eqs = interval_equations(scenario)
    n, m = eqs.num_variables, eqs.num_equations
    notes = ["equations certified as Drake's symbolic expressions with their double constants taken exactly; "
             "f_G(x*) evaluated exactly from the doubles of x*",
             "seconds and budget_seconds are CPU seconds of this process"]
    if len(eqs.edges) < scenario.graph.num_edges:
        notes.append(f"displacement method: the equations of the spanning tree {[list(e) for e in eqs.edges]} "
                     "(0-based); every other edge's equation is the sum of tree equations along its cycle, so "
                     "the solutions are the same")
    if m >= n:
        cert = _certify_isolated(eqs, budget_seconds, max_boxes, min_width, singular_tol, t0, notes)
    else:
        cert = _certify_manifold(eqs, budget_seconds, max_boxes, min_width, singular_tol, slice_values, t0, notes)
    return dataclasses.replace(cert, wall_seconds=time.perf_counter() - wall, edges=eqs.edges)


def _certify_isolated(eqs, budget_seconds, max_boxes, min_width, singular_tol, t0, notes) -> Certificate:
    n, m = eqs.num_variables, eqs.num_equations
    system = System(eqs, n)
    res = search(system, np.full(n, -DOMAIN), np.full(n, DOMAIN), Budget(budget_seconds, max_boxes),
                 min_width=min_width, mode="roots")
    roots, ambiguous = merge_roots(res.roots)
    unresolved = _unresolved(system, res.unresolved) + ambiguous
    solutions, num_shapes = _solutions(eqs, system, roots, singular_tol)
    if m > n:
        notes.append("over-determined (more equations than unknowns): a solution can be excluded or bounded to "
                     "at most one per box, not proved to exist")
    status = "unresolved" if unresolved else ("finite" if solutions else "empty")
    return Certificate(scenario=eqs.scenario.name, status=status, dimension=0 if status == "finite" else None,
                       num_variables=n, num_equations=m, solutions=solutions, num_shapes=num_shapes,
                       slice_fixed={}, slice_points=(), slice_complete=False, boxes_explored=res.explored,
                       boxes_excluded=res.excluded,
                       boxes_regular=0, unresolved=tuple(unresolved), seconds=time.process_time() - t0,
                       budget_seconds=budget_seconds, notes=tuple(notes))


def _certify_manifold(eqs, budget_seconds, max_boxes, min_width, singular_tol, slice_values, t0,
                      notes) -> Certificate:
    n, m = eqs.num_variables, eqs.num_equations
    fixed_indices = tuple(range(n - m))
    free = tuple(range(n - m, n))
    slice_fixed, points, explored, complete = {}, (), 0, False
    for value in slice_values:  # certified nonsingular points on a slice: S_W is not empty
        remaining = SLICE_SHARE * budget_seconds - (time.process_time() - t0)
        if remaining <= 0:
            break
        system = System(eqs, n, free=free, fixed={i: float(value) for i in fixed_indices})
        res = search(system, np.full(m, -DOMAIN), np.full(m, DOMAIN), Budget(remaining, max_boxes),
                     min_width=min_width, mode="roots")
        explored += res.explored
        roots, ambiguous = merge_roots(res.roots)
        if roots:
            slice_fixed = dict(system.fixed)
            points, _ = _solutions(eqs, system, roots, singular_tol)
            complete = not res.unresolved and not ambiguous
            break
    system = System(eqs, n)
    remaining = max(budget_seconds - (time.process_time() - t0), 1e-3)
    res = search(system, np.full(n, -DOMAIN), np.full(n, DOMAIN), Budget(remaining, max(max_boxes - explored, 1)),
                 min_width=min_width, mode="rank")
    unresolved = _unresolved(system, res.unresolved)
    if not unresolved and res.regular == 0:
        status = "empty"
    elif not unresolved and points:
        status = "curve" if n - m == 1 else "manifold"
    else:
        status = "unresolved"
        if not unresolved:
            notes.append("J has full rank on every box not excluded, but no point of S_W was certified on the slices "
                         "tried (a slice that misses S_W proves nothing)")
    notes.append(f"slice points: angles {list(fixed_indices)} fixed; each is a nonsingular solution of the m x m "
                 "system on the slice, so S_W near it is a smooth piece of dimension n - m"
                 + ("; the slice was searched completely: these are all its points" if complete else ""))
    return Certificate(scenario=eqs.scenario.name, status=status,
                       dimension=n - m if status in ("curve", "manifold") else None, num_variables=n,
                       num_equations=m, solutions=(), num_shapes=0, slice_fixed=slice_fixed, slice_points=points,
                       slice_complete=complete,
                       boxes_explored=explored + res.explored, boxes_excluded=res.excluded,
                       boxes_regular=res.regular, unresolved=tuple(unresolved), seconds=time.process_time() - t0,
                       budget_seconds=budget_seconds, notes=tuple(notes))


def seconds_budget(value) -> float:
    """A CPU-seconds budget: None is no limit (the box budget alone decides)."""
    if value is None:
        return math.inf
    return checks.positive("budget_seconds", value, high=MAX_BUDGET_SECONDS, unit="s")


def certified_empty(scenario: Scenario, budget_seconds: float | None = DEFAULT_BUDGET_SECONDS,
                    max_boxes: int = DEFAULT_MAX_BOXES) -> bool | None:
    """Is S_W certified empty? For ``flexform simulate``'s refusal.

    True: every box of the torus is excluded (``certify`` would say "empty"). False: S_W certifiably
    has a point (a certified solution, or a certified slice point when m < n); the search stops at the
    first one, so a reachable scenario costs little. None: neither was shown within ``budget_seconds``
    (None: no time limit) and ``max_boxes`` per search.
    """
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    budget_seconds = seconds_budget(budget_seconds)
    max_boxes = checks.positive_int("max_boxes", max_boxes, high=MAX_BOXES)
    t0 = time.process_time()
    eqs = interval_equations(scenario)
    n, m = eqs.num_variables, eqs.num_equations
    if m < n:  # a point on a slice proves non-emptiness; emptiness needs the whole torus
        for value in SLICE_VALUES:
            remaining = SLICE_SHARE * budget_seconds - (time.process_time() - t0)
            if remaining <= 0:
                break
            system = System(eqs, n, free=range(n - m, n),
                            fixed={i: float(value) for i in range(n - m)})
            res = search(system, np.full(m, -DOMAIN), np.full(m, DOMAIN), Budget(remaining, max_boxes),
                         min_width=MIN_WIDTH, mode="roots", stop_at_root=True)
            if res.roots:
                return False
        mode, system = "rank", System(eqs, n)
    else:
        mode, system = "roots", System(eqs, n)
    remaining = max(budget_seconds - (time.process_time() - t0), 1e-3)
    res = search(system, np.full(n, -DOMAIN), np.full(n, DOMAIN), Budget(remaining, max_boxes),
                 min_width=MIN_WIDTH, mode=mode, stop_at_root=True)
    if res.roots:
        return False
    if not res.unresolved and not res.regular:
        return True
    return None


__all__ = ["METHOD", "Certificate", "CertifiedSolution", "IntervalEquations", "certified_edges", "certified_empty",
           "certify", "interval_equations"]
