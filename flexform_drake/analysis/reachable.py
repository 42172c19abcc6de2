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
import time

import numpy as np

from flexform_drake import checks, executors
from flexform_drake.analysis.dimension import dimension_at
from flexform_drake.analysis.equations import (
    active_end_effectors,
    check_assumptions,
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
from flexform_drake.analysis.results import (
    Classification,
    ReachableResult,
    ReferenceShape,
    Solution,
    Tolerances,
    reference_shape,
)
from flexform_drake.scenario.scenario import Scenario

CONFIG_TOL = 1e-3  # joint configurations closer than this (rad, every angle) count as one
MAX_PROBES = 50  # rank-deficient solutions probed per run; the others keep the rank bound
DEFAULT_STARTS = 1000
DEFAULT_FIND_STARTS = 500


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
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    starts = checks.positive_int("starts", starts)
    workers = checks.positive_int("workers", workers, high=executors.MAX_WORKERS)
    seed = checks.non_negative_int("seed", seed, high=None)
    tol = _tolerances(tolerances)
    max_probes = checks.non_negative_int("max_probes", max_probes)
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
    checks.instance("tolerances", value, Tolerances, "a Tolerances")
    return value


def find_one(scenario: Scenario, *, starts: int = DEFAULT_FIND_STARTS, seed: int = 0, solver: str = "auto",
             tolerances: Tolerances | None = None) -> Solution | None:
    """The first solution of S_W met in the start sequence of ``solve_reachable`` (same seed, same
    starts), or None after ``starts`` starts without one. Stops as soon as one is found."""
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    starts = checks.positive_int("starts", starts)
    seed = checks.non_negative_int("seed", seed, high=None)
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


__all__ = [
    "DEFAULT_FIND_STARTS", "DEFAULT_STARTS", "Classification", "ReachableResult", "ReferenceShape", "Solution",
    "Tolerances", "find_one", "is_reachable", "reference_shape", "solve_reachable",
]
