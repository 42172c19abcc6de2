"""The set S_W of desired and reachable shapes (paper Section 3.3, eqs. (32)-(36), Remarks 3.1-3.2).

The decision variables are the active joint angles q^a of eq. (10), N + N1 of them, ordered
manipulator by manipulator (fully actuated: [q_i,1, q_i,2], AP: [q_i,1], PA: [q_i,2]). A point
of S_W is a q^a whose virtual end-effectors x̂(q^a) (eqs. (32)-(34), the reachable sets W_i)
satisfy f_G(x̂(q^a)) = f_G(x*) (eq. (35) distance, eq. (36) displacement).

The equations are in ``analysis.equations`` (written once, generic in the scalar type) and the
MathematicalProgram in ``analysis.program``; this module runs the multistart and reads its answers.

The program is solved from many seeded random starts (uniform on the torus (-pi, pi]^n); the
solutions are post-processed (residual filter, angle wrapping, deduplication in x̂ space), the
local dimension of the set is estimated at each solution as n - rank(de/dq^a) (Remark 3.1 /
3.2 made computable), and each solution is checked against the singularity conditions A1-A3
of Assumption 3.1.

Main entry points: ``solve_reachable`` (the full multistart), ``find_one`` / ``is_reachable``
(stop at the first solution), ``reference_shape`` (the solution with the largest A1-A3 margin).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time

import numpy as np

from flexform_drake.analysis.dimension import RESIDUAL_TOL, dimension_at
from flexform_drake.analysis.equations import (
    RANK_RTOL,
    SINGULAR_TOL,
    AssumptionCheck,
    active_end_effectors,
    check_assumptions,
    full_joint_angles,
    independent_equations,
    num_variables,
    residual,
    wrap_angles,
)
from flexform_drake.analysis.program import (
    MultistartProgram,
    effective_formulation,
    max_abs,
    random_starts,
    resolve_solver,
    run_starts,
)
from flexform_drake.scenario.scenario import Scenario

DEDUP_TOL = 1e-6  # two solutions are one when max |x̂ - x̂'| < DEDUP_TOL (m)
CONFIG_TOL = 1e-3  # joint configurations closer than this (rad, every angle) count as one
MAX_PROBES = 50  # rank-deficient solutions probed per run; the others keep the rank bound
DEFAULT_STARTS = 1000
DEFAULT_FIND_STARTS = 500


@dataclasses.dataclass(frozen=True)
class Tolerances:
    """How the multistart's answers are read (all stated in every result).

    Attributes:
        residual: accept a start's answer when max |e_k| < residual (m^2 distance, m displacement).
        dedup: answers whose x̂ agree to this in every coordinate are one solution (m).
        rank_rtol: singular values of de/dq^a below rank_rtol * sigma_max do not count towards the rank.
        singular: an A1-A3 margin at or below this (rad) is reported as a failure.
    """

    residual: float = RESIDUAL_TOL
    dedup: float = DEDUP_TOL
    rank_rtol: float = RANK_RTOL
    singular: float = SINGULAR_TOL

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _positive_float(f"tolerances.{f.name}", getattr(self, f.name)))

    def to_dict(self) -> dict:
        return {"residual": self.residual, "dedup": self.dedup, "rank_rtol": self.rank_rtol,
                "singular": self.singular}


# ---------------------------------------------------------------------------------------------
# Results.


@dataclasses.dataclass(frozen=True)
class Solution:
    """One distinct element of S_W.

    Attributes:
        x_hat: (N, 2) virtual end-effector positions (m), computed from ``q_active`` with the kinematics.
        q_active: (N + N1,) active joint angles (rad), wrapped to (-pi, pi]. Among the joint
            configurations that give this x̂ (e.g. elbow up/down), the one with the largest A1-A3 margin.
        residual: max |e_k| at ``q_active``.
        dimension: local dimension of S_W at ``q_active``; dimension_source says how it was found:
            "rank" (n - rank(de/dq^a) at a regular solution: exact), "probe" (measured by
            ``probe_dimension`` at a rank-deficient solution) or "rank-bound" (rank-deficient and not
            probed, MAX_PROBES reached: an upper bound).
        found_by: how many starts converged to this x̂. first_start: 0-based index of the first one.
        joint_configurations: how many distinct q^a (on the torus) gave this x̂.
        assumptions: A1-A3 checks, one per manipulator.
    """

    x_hat: np.ndarray
    q_active: np.ndarray
    residual: float
    dimension: int
    dimension_source: str
    found_by: int
    first_start: int
    joint_configurations: int
    assumptions: tuple[AssumptionCheck, ...]

    @property
    def margin(self) -> float:
        """Smallest A1-A3 margin over the manipulators (rad)."""
        return min(c.margin for c in self.assumptions)

    @property
    def assumptions_hold(self) -> bool:
        return all(c.holds for c in self.assumptions)

    @property
    def failing(self) -> tuple[str, ...]:
        """E.g. ("A2 (manipulator 3)",) for the checks that fail."""
        return tuple(f"{c.assumption} (manipulator {c.manipulator})" for c in self.assumptions if not c.holds)

    def to_dict(self) -> dict:
        return {"x_hat": self.x_hat.tolist(), "q_active": self.q_active.tolist(), "residual": self.residual,
                "dimension": self.dimension,
                "dimension_source": self.dimension_source, "found_by": self.found_by, "first_start": self.first_start,
                "joint_configurations": self.joint_configurations, "margin": self.margin,
                "assumptions_hold": self.assumptions_hold, "failing": list(self.failing),
                "assumptions": [c.to_dict() for c in self.assumptions]}


@dataclasses.dataclass(frozen=True)
class Classification:
    """What the multistart says about S_W.

    Attributes:
        kind: "empty", "finite" or "d-dimensional".
        dimension: None (empty), 0 (finite) or d >= 1: the most common local dimension over the solutions.
        num_solutions: distinct solutions found.
        expected_dimension: n - (independent equations) of Remarks 3.1/3.2 (negative: overdetermined).
        dimension_counts: {local dimension: number of solutions}.
        starts_since_last_new: starts run after the one that found the last new solution.
        possibly_incomplete: a finite set with a solution found by one start only (False otherwise;
            "empty" is always only "none found in K starts").
        text: "empty (none found in K starts)", "finite: M isolated solutions" or "d-dimensional".
    """

    kind: str
    dimension: int | None
    num_solutions: int
    expected_dimension: int
    dimension_counts: dict
    starts_since_last_new: int
    possibly_incomplete: bool
    text: str

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["dimension_counts"] = {str(k): v for k, v in self.dimension_counts.items()}
        return d


@dataclasses.dataclass(frozen=True)
class ReferenceShape:
    """A reference point of S_W where A1-A3 hold with the largest margin (Section 3.4).

    Attributes:
        x_hat: (N, 2) desired/reachable virtual end-effector positions (m).
        q_active: (N + N1,) active angles (rad). q: (N, 2) joint angles with passive joints at 0.
        margin: smallest A1-A3 margin (rad). solution_index: index into ``ReachableResult.solutions``.
    """

    x_hat: np.ndarray
    q_active: np.ndarray
    q: np.ndarray
    margin: float
    solution_index: int

    def to_dict(self) -> dict:
        return {"x_hat": self.x_hat.tolist(), "q_active": self.q_active.tolist(), "q": self.q.tolist(),
                "margin": self.margin, "solution_index": self.solution_index}


@dataclasses.dataclass(frozen=True)
class ReachableResult:
    """The multistart's findings. ``solutions`` are ordered by the start that first found them."""

    scenario: Scenario
    num_starts: int
    seed: int
    solver: str
    formulation: str
    workers: int
    num_converged: int
    best_residual: float
    solutions: tuple[Solution, ...]
    classification: Classification
    tolerances: Tolerances
    wall_seconds: float

    @property
    def num_solutions(self) -> int:
        return len(self.solutions)

    @property
    def x1_projection(self) -> np.ndarray:
        """(M, 2) x̂_1 of every distinct solution: the points of Fig. 2."""
        return np.array([s.x_hat[0] for s in self.solutions]).reshape(-1, 2)

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``flexform reachable --json`` object)."""
        ref = reference_shape(self)
        sc = self.scenario
        return {
            "scenario": sc.name, "method": sc.method.value,
            "num_variables": num_variables(sc), "num_equations": sc.method.p * sc.graph.num_edges,
            "independent_equations": independent_equations(sc),
            "num_starts": self.num_starts, "seed": self.seed, "solver": self.solver,
            "formulation": self.formulation, "workers": self.workers,
            "num_converged": self.num_converged, "best_residual": self.best_residual,
            "num_solutions": self.num_solutions,
            "classification": self.classification.to_dict(),
            "solutions": [s.to_dict() for s in self.solutions] if self.classification.kind == "finite" else [],
            "x1_projection": self.x1_projection.tolist(),
            "reference_shape": ref.to_dict() if ref is not None else None,
            "tolerances": self.tolerances.to_dict(),
            "wall_seconds": self.wall_seconds,
        }


def reference_shape(result: ReachableResult) -> ReferenceShape | None:
    """The solution where A1-A3 hold with the largest margin; None if S_W was found empty or every
    solution found violates A1-A3."""
    good = [(s.margin, -k, k) for k, s in enumerate(result.solutions) if s.assumptions_hold]
    if not good:
        return None
    k = max(good)[2]
    s = result.solutions[k]
    return ReferenceShape(x_hat=s.x_hat.copy(), q_active=s.q_active.copy(),
                          q=full_joint_angles(result.scenario, s.q_active), margin=s.margin, solution_index=k)


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: must be a positive integer, got {value!r}")
    return int(value)


def _positive_float(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: must be positive and finite, got {value!r}")
    return v


def _seed(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {value!r}")
    return int(value)


def _angular_distance(a, b) -> float:
    return float(np.max(np.abs(wrap_angles(np.asarray(a) - np.asarray(b))))) if len(a) else 0.0


def _make_solution(scenario, q_active, found_by, first_start, joint_configurations, tol: Tolerances,
                   program, independent=None):
    q = wrap_angles(q_active)
    dim, source = dimension_at(scenario, q, tol.rank_rtol, program, tol.residual, independent)
    return Solution(x_hat=active_end_effectors(scenario, q).astype(float), q_active=q,
                    residual=max_abs(residual(scenario, q)), dimension=dim, dimension_source=source,
                    found_by=found_by, first_start=first_start, joint_configurations=joint_configurations,
                    assumptions=check_assumptions(scenario, q, tol.singular))


def _cluster(scenario, qs, res, tol: Tolerances, *, program, max_probes) -> tuple[Solution, ...]:
    """Keeps starts with max|e| < tol.residual and groups them by x̂ (max-norm < tol.dedup)."""
    converged = np.flatnonzero(res < tol.residual)
    reps = np.empty((len(converged), 2 * scenario.num_manipulators))  # x̂ of each cluster's first member
    members: list[list[int]] = []
    for k in converged:
        x = active_end_effectors(scenario, qs[k]).reshape(-1)
        if members:
            d = np.max(np.abs(reps[:len(members)] - x), axis=1)
            j = int(np.argmin(d))
            if d[j] < tol.dedup:
                members[j].append(int(k))
                continue
        reps[len(members)] = x
        members.append([int(k)])
    independent = independent_equations(scenario)
    solutions = []
    probes = 0
    for group in members:
        configs: list[np.ndarray] = []
        for k in group:
            q = wrap_angles(qs[k])
            if not any(_angular_distance(q, c) < CONFIG_TOL for c in configs):
                configs.append(q)
        margins = [min(c.margin for c in check_assumptions(scenario, q, tol.singular)) for q in configs]
        best = configs[int(np.argmax(margins))]
        sol = _make_solution(scenario, best, len(group), group[0], len(configs), tol,
                             program if probes < max_probes else None, independent)
        probes += sol.dimension_source == "probe"
        solutions.append(sol)
    return tuple(solutions)


def _classify(scenario, solutions, num_starts) -> Classification:
    expected = num_variables(scenario) - independent_equations(scenario)
    counts = collections.Counter(s.dimension for s in solutions)
    # Exact (regular) and probed dimensions decide; unprobed rank bounds only when nothing else is known.
    known = [s.dimension for s in solutions if s.dimension_source != "rank-bound"] or [s.dimension for s in solutions]
    decisive = collections.Counter(known)
    if not solutions:
        return Classification(kind="empty", dimension=None, num_solutions=0, expected_dimension=expected,
                              dimension_counts={}, starts_since_last_new=num_starts, possibly_incomplete=False,
                              text=f"empty (none found in {num_starts} starts)")
    # The most common local dimension (ties: the smaller).
    dim = min(decisive, key=lambda d: (-decisive[d], d))
    since = num_starts - 1 - max(s.first_start for s in solutions)
    if dim == 0:
        incomplete = any(s.found_by == 1 for s in solutions)
        text = f"finite: {len(solutions)} isolated solution{'s' if len(solutions) != 1 else ''}"
        if incomplete:
            text += " (possibly incomplete: a solution was found only once)"
        return Classification(kind="finite", dimension=0, num_solutions=len(solutions), expected_dimension=expected,
                              dimension_counts=dict(counts), starts_since_last_new=since,
                              possibly_incomplete=incomplete, text=text)
    return Classification(kind="d-dimensional", dimension=dim, num_solutions=len(solutions),
                          expected_dimension=expected, dimension_counts=dict(counts), starts_since_last_new=since,
                          possibly_incomplete=False, text=f"{dim}-dimensional")


def solve_reachable(scenario: Scenario, *, starts: int = DEFAULT_STARTS, seed: int = 0, workers: int = 1,
                    solver: str = "auto", formulation: str = "constraints", tolerances: Tolerances | None = None,
                    max_probes: int = MAX_PROBES, progress: bool = False) -> ReachableResult:
    """Samples S_W by solving e(q^a) = 0 from ``starts`` random initial guesses.

    Args:
        scenario: the team, graph, method and desired shape x*.
        starts: number of random starts K. seed: numpy seed of the starts (same seed, same result).
        workers: processes to spread the starts over (1 = in this process; the result does not
            depend on it).
        solver: "auto" (SNOPT if available, then IPOPT, then NLopt), "snopt", "ipopt", "nlopt".
        formulation: "constraints" (e = 0 as equality constraints) or "least_squares" (min e^T e);
            IPOPT with more equations than unknowns always gets "least_squares".
        tolerances: how answers are accepted, merged, ranked and checked (default ``Tolerances()``).
        max_probes: how many rank-deficient solutions get their dimension measured by
            ``probe_dimension`` (about 2n extra solves each); the others keep the rank bound.
        progress: show a tqdm bar on stderr (only if the run takes longer than 0.5 s).

    Returns:
        ReachableResult with the distinct solutions and the classification of S_W.

    Raises:
        ValueError: one line naming the bad argument.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    starts = _positive_int("starts", starts)
    workers = _positive_int("workers", workers)
    seed = _seed(seed)
    tol = _tolerances(tolerances)
    if isinstance(max_probes, bool) or not isinstance(max_probes, (int, np.integer)) or max_probes < 0:
        raise ValueError(f"max_probes: must be a non-negative integer, got {max_probes!r}")
    solver = resolve_solver(solver)
    formulation = effective_formulation(scenario, solver, formulation)
    t0 = time.perf_counter()
    initial = random_starts(scenario, starts, seed)
    qs, res = run_starts(scenario, solver, formulation, initial, workers, progress)
    solutions = _cluster(scenario, qs, res, tol, program=MultistartProgram(scenario, solver, formulation),
                         max_probes=max_probes)
    classification = _classify(scenario, solutions, starts)
    return ReachableResult(scenario=scenario, num_starts=starts, seed=seed, solver=solver, formulation=formulation,
                           workers=workers, num_converged=int(np.sum(res < tol.residual)),
                           best_residual=float(np.min(res)), solutions=solutions, classification=classification,
                           tolerances=tol, wall_seconds=time.perf_counter() - t0)


def _tolerances(value) -> Tolerances:
    if value is None:
        return Tolerances()
    if not isinstance(value, Tolerances):
        raise TypeError(f"tolerances: expected a Tolerances, got {type(value).__name__}")
    return value


def find_one(scenario: Scenario, *, starts: int = DEFAULT_FIND_STARTS, seed: int = 0, solver: str = "auto",
             tolerances: Tolerances | None = None) -> Solution | None:
    """The first solution of S_W met in the start sequence of ``solve_reachable`` (same seed, same
    starts), or None after ``starts`` starts without one. Stops as soon as one is found."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    starts = _positive_int("starts", starts)
    seed = _seed(seed)
    tol = _tolerances(tolerances)
    program = MultistartProgram(scenario, solver)
    for k, q0 in enumerate(random_starts(scenario, starts, seed)):
        q, _ = program.solve(q0)
        if max_abs(residual(scenario, q)) < tol.residual:
            return _make_solution(scenario, q, 1, k, 1, tol, program)
    return None


def is_reachable(scenario: Scenario, *, starts: int = DEFAULT_FIND_STARTS, seed: int = 0,
                 solver: str = "auto") -> bool:
    """True when a point of S_W is found within ``starts`` random starts (``find_one``)."""
    return find_one(scenario, starts=starts, seed=seed, solver=solver) is not None
