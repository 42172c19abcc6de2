"""The set S_W of desired and reachable shapes (paper Section 3.3, eqs. (32)-(36), Remarks 3.1-3.2).

The decision variables are the active joint angles q^a of eq. (10), N + N1 of them, ordered
manipulator by manipulator (fully actuated: [q_i,1, q_i,2], AP: [q_i,1], PA: [q_i,2]). A point
of S_W is a q^a whose virtual end-effectors x̂(q^a) (eqs. (32)-(34), the reachable sets W_i)
satisfy f_G(x̂(q^a)) = f_G(x*) (eq. (35) distance, eq. (36) displacement).

The equations are built once from ``kinematics.virtual_end_effector_of_active`` and
``formation.formation_error``, the functions the plant and the controllers use, evaluated on
``pydrake.symbolic`` variables to make a MathematicalProgram (whose constraints Drake then
evaluates and differentiates in C++), on AutoDiffXd for the Jacobian, and on floats to check.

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
from collections.abc import Sequence

import numpy as np
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.math import eq
from pydrake.solvers import IpoptSolver, MathematicalProgram, NloptSolver, SnoptSolver, SolverOptions

from flexform_drake.model import formation, kinematics
from flexform_drake.model.parameters import Kind
from flexform_drake.scenario.scenario import Scenario

# Default tolerances (all stated in every result).
RESIDUAL_TOL = 1e-9  # max |e_k| accepted as a solution (m^2 for distance, m for displacement)
DEDUP_TOL = 1e-6  # two solutions are one when max |x̂ - x̂'| < DEDUP_TOL (m)
RANK_RTOL = 1e-4  # singular values below RANK_RTOL * sigma_max do not count towards the rank
# An A1-A3 margin at or below this (rad) counts as a failure. At a singular configuration (a fold
# of q^a -> x̂, e.g. a fully stretched arm) e grows with the square of the angle error, so a
# solution with max|e| < 1e-9 places the angle only to ~1e-4 rad: a smaller tolerance could not
# tell a singular solution from a regular one.
SINGULAR_TOL = 1e-3
CONFIG_TOL = 1e-3  # joint configurations closer than this (rad, every angle) count as one
# Probing the local dimension at rank-deficient solutions: perturb q^a by PROBE_STEP (rad) in
# 2n random directions, re-solve, and count the directions the x̂ displacements span.
PROBE_STEP = 1e-3
PROBE_ABS = 1e-3 * PROBE_STEP  # m (RMS displacement per probe); below: not a direction of S_W
PROBE_RTOL = 1e-3
MAX_PROBES = 50  # rank-deficient solutions probed per run; the others keep the rank bound
DEFAULT_STARTS = 1000
DEFAULT_FIND_STARTS = 500

SOLVERS = ("snopt", "ipopt", "nlopt")
FORMULATIONS = ("constraints", "least_squares")


# ---------------------------------------------------------------------------------------------
# The equations (generic in the scalar type).


def active_slices(scenario: Scenario) -> tuple[slice, ...]:
    """Where each manipulator's active joint angles sit in q^a (eq. (10))."""
    out, k = [], 0
    for m in scenario.manipulators:
        out.append(slice(k, k + m.num_active))
        k += m.num_active
    return tuple(out)


def num_variables(scenario: Scenario) -> int:
    """N + N1, the number of active joints (the degrees of freedom of x̂ in W)."""
    return sum(m.num_active for m in scenario.manipulators)


def virtual_end_effectors(scenario: Scenario, q_active) -> np.ndarray:
    """x̂(q^a), shape (N, 2) (m): eqs. (32)-(34) through ``kinematics.virtual_end_effector_of_active``."""
    rows = [kinematics.virtual_end_effector_of_active(m, q_active[s])
            for m, s in zip(scenario.manipulators, active_slices(scenario), strict=True)]
    return np.array(rows, dtype=object if any(r.dtype == object for r in rows) else float)


def residual(scenario: Scenario, q_active) -> np.ndarray:
    """e(q^a) = f_G(x̂(q^a)) - f_G(x*) (eqs. (24), (35)/(36)), size p |E|."""
    x = virtual_end_effectors(scenario, q_active)
    return formation.formation_error(scenario.method, x, scenario.graph.edges, scenario.target)


def residual_jacobian(scenario: Scenario, q_active) -> np.ndarray:
    """de/dq^a, shape (p |E|, N + N1), by AutoDiff through the same functions."""
    q = InitializeAutoDiff(np.asarray(q_active, dtype=float)).reshape(-1)
    return ExtractGradient(residual(scenario, q))


def independent_equations(scenario: Scenario) -> int:
    """Rank of df_G/dx at x*: 2N - 3 for an infinitesimally rigid framework (distance), 2N - 2 for a
    connected graph (displacement) — the count of independent defining equations of Remarks 3.1/3.2."""
    x = InitializeAutoDiff(np.asarray(scenario.x_star, dtype=float).reshape(-1)).reshape(-1, 2)
    J = ExtractGradient(formation.formation_function(scenario.method, x, scenario.graph.edges))
    return _rank(J, RANK_RTOL)


def _rank(J: np.ndarray, rtol: float) -> int:
    if J.size == 0:
        return 0
    s = np.linalg.svd(J, compute_uv=False)
    return int(np.sum(s > rtol * max(s[0], 1e-300))) if s[0] > 0 else 0


def rank_dimension(scenario: Scenario, q_active, rank_rtol: float = RANK_RTOL,
                   independent: int | None = None) -> tuple[int, bool]:
    """(n - rank(de/dq^a), regular) at a solution.

    ``regular`` means rank(de/dq^a) equals the number of independent equations (``independent_equations``):
    then S_W is a manifold of dimension n - rank near the solution (implicit-function theorem) and the
    number is exact; or rank = n (an overdetermined system whose solution is isolated). At any other
    (rank-deficient, singular) solution the number is only an upper bound. ``independent`` may pass
    ``independent_equations(scenario)`` when it is known.
    """
    r = _rank(residual_jacobian(scenario, q_active), rank_rtol)
    n = num_variables(scenario)
    if independent is None:
        independent = independent_equations(scenario)
    return n - r, r == n or r == independent


def probe_dimension(program: "MultistartProgram", q_active, *, residual_tol: float = RESIDUAL_TOL,
                    step: float = PROBE_STEP, seed: int = 0) -> int:
    """Dimension of S_W near a solution, measured: re-solve from q^a + step u_k for 2n random unit
    directions u_k and count the directions the x̂ displacements span (singular values of the
    displacement matrix above PROBE_ABS per probe and PROBE_RTOL relative). Works at singular
    solutions, where the Jacobian rank only bounds the dimension. A probe is kept when its
    max|e| < 100 residual_tol (convergence is slow at folds)."""
    sc = program.scenario
    q0 = np.asarray(q_active, dtype=float)
    x0 = virtual_end_effectors(sc, q0).reshape(-1)
    rng = np.random.default_rng(seed)
    displacements = []
    for _ in range(2 * len(q0)):
        u = rng.normal(size=len(q0))
        q, _ = program.solve(q0 + step * u / np.linalg.norm(u))
        if _max_abs(residual(sc, q)) < 100 * residual_tol:
            displacements.append(virtual_end_effectors(sc, q).reshape(-1) - x0)
    if not displacements:
        return 0
    sv = np.linalg.svd(np.asarray(displacements), compute_uv=False) / math.sqrt(len(displacements))
    return int(np.sum((sv > PROBE_ABS) & (sv > PROBE_RTOL * sv[0])))


def local_dimension(scenario: Scenario, q_active, *, rank_rtol: float = RANK_RTOL, probe: bool = True,
                    program: "MultistartProgram | None" = None, residual_tol: float = RESIDUAL_TOL) -> int:
    """The dimension of S_W near the solution q^a (0 = isolated): n - rank(de/dq^a) at a regular
    solution, ``probe_dimension`` at a rank-deficient one (unless ``probe`` is False)."""
    dim, source = _dimension(scenario, q_active, rank_rtol, program if probe else None, residual_tol)
    if source == "rank-bound" and probe:
        dim = probe_dimension(MultistartProgram(scenario), q_active, residual_tol=residual_tol)
    return dim


def _dimension(scenario, q_active, rank_rtol, program, residual_tol, independent=None) -> tuple[int, str]:
    dim, regular = rank_dimension(scenario, q_active, rank_rtol, independent)
    if regular:
        return dim, "rank"
    if program is None:
        return dim, "rank-bound"
    return probe_dimension(program, q_active, residual_tol=residual_tol), "probe"


def wrap_angles(q) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(q, dtype=float), 2.0 * np.pi)


def full_joint_angles(scenario: Scenario, q_active) -> np.ndarray:
    """q (N, 2) with the active angles of q^a and the passive ones at 0 (their steady state)."""
    q = np.zeros((scenario.num_manipulators, 2))
    for i, (m, s) in enumerate(zip(scenario.manipulators, active_slices(scenario), strict=True)):
        q[i, list(m.active_joints)] = np.asarray(q_active, dtype=float)[s]
    return q


# ---------------------------------------------------------------------------------------------
# Assumption 3.1 (A1-A3).


@dataclasses.dataclass(frozen=True)
class AssumptionCheck:
    """One manipulator's singularity condition of Assumption 3.1.

    Attributes:
        manipulator: 1-based index i. assumption: "A1" (fully actuated), "A2" (AP), "A3" (PA).
        angle_name: the angle that must avoid multiples, e.g. "q_2,1 + beta_2".
        angle: its value (rad). spacing: pi (A1) or pi/2 (A2, A3).
        margin: distance of ``angle`` to the nearest multiple of ``spacing`` (rad).
        holds: margin > SINGULAR_TOL (or the tolerance given).
    """

    manipulator: int
    assumption: str
    angle_name: str
    angle: float
    spacing: float
    margin: float
    holds: bool

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def check_assumptions(scenario: Scenario, q_active, singular_tol: float = SINGULAR_TOL) -> tuple[AssumptionCheck, ...]:
    """A1-A3 of Assumption 3.1 at q^a, one check per manipulator."""
    q = full_joint_angles(scenario, q_active)
    checks = []
    for i, m in enumerate(scenario.manipulators):
        if m.kind is Kind.FULLY_ACTUATED:
            name, joint, spacing = "A1", 1, math.pi
        elif m.kind is Kind.AP:
            name, joint, spacing = "A2", 0, math.pi / 2
        else:
            name, joint, spacing = "A3", 1, math.pi / 2
        angle = float(q[i, joint] + m.beta)
        margin = abs(angle - spacing * round(angle / spacing))
        checks.append(AssumptionCheck(manipulator=i + 1, assumption=name,
                                      angle_name=f"q_{i + 1},{joint + 1} + beta_{i + 1}", angle=angle,
                                      spacing=spacing, margin=margin, holds=margin > singular_tol))
    return tuple(checks)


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
    residual_tol: float
    dedup_tol: float
    rank_rtol: float
    singular_tol: float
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
            "tolerances": {"residual": self.residual_tol, "dedup": self.dedup_tol, "rank_rtol": self.rank_rtol,
                           "singular": self.singular_tol},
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


# ---------------------------------------------------------------------------------------------
# The MathematicalProgram, built once and re-solved from each start.


def _validate_choice(name: str, value: str, choices: Sequence[str]) -> str:
    v = str(value).strip().lower()
    if v not in choices:
        raise ValueError(f"{name}: unknown {name} {value!r} (expected one of {', '.join(choices)})")
    return v


def _solver_instance(name: str):
    return {"snopt": SnoptSolver, "ipopt": IpoptSolver, "nlopt": NloptSolver}[name]()


def available_solvers() -> tuple[str, ...]:
    """The nonlinear solvers of this Drake build that can run here, in order of preference."""
    out = []
    for name in SOLVERS:
        s = _solver_instance(name)
        if s.available() and s.enabled():
            out.append(name)
    return tuple(out)


def resolve_solver(solver: str = "auto") -> str:
    """'auto' -> the first available of SNOPT, IPOPT, NLopt; a named solver must be available."""
    v = str(solver).strip().lower()
    avail = available_solvers()
    if v == "auto":
        if not avail:
            raise ValueError("solver: none of SNOPT, IPOPT, NLopt is available in this Drake build")
        return avail[0]
    _validate_choice("solver", v, SOLVERS + ("auto",))
    if v not in avail:
        raise ValueError(f"solver: {v!r} is not available in this Drake build "
                         f"(available: {', '.join(avail) or 'none'})")
    return v


def effective_formulation(scenario: Scenario, solver: str, formulation: str) -> str:
    """The formulation a solver can take: IPOPT needs no more equality constraints than variables."""
    formulation = _validate_choice("formulation", formulation, FORMULATIONS)
    too_many = scenario.method.p * scenario.graph.num_edges > num_variables(scenario)
    if formulation == "constraints" and resolve_solver(solver) == "ipopt" and too_many:
        return "least_squares"
    return formulation


class MultistartProgram:
    """The S_W program for one scenario: variables q^a, e(q^a) = 0 as constraints (or min |e|^2).

    Built once; ``solve(q0)`` only changes the initial guess. The constraints are symbolic
    expressions of the library's kinematics, so Drake evaluates them and their gradients in C++.

    Args:
        scenario: the team and the desired shape.
        solver: "auto", "snopt", "ipopt" or "nlopt".
        formulation: "constraints" (feasibility problem, default) or "least_squares" (cost e^T e).
            IPOPT refuses more equality constraints than variables, so with IPOPT and p|E| > n
            "constraints" becomes "least_squares" (``effective_formulation``); ``formulation`` holds
            what is used.
    """

    def __init__(self, scenario: Scenario, solver: str = "auto", formulation: str = "constraints"):
        self.scenario = scenario
        self.solver_name = resolve_solver(solver)
        self.formulation = effective_formulation(scenario, self.solver_name, formulation)
        self.prog = MathematicalProgram()
        self.q = self.prog.NewContinuousVariables(num_variables(scenario), "qa")
        # numpy reports a spurious "invalid value" floating-point flag after ufuncs on arrays of
        # symbolic.Expression; nothing is evaluated here, so it is silenced for the build only.
        with np.errstate(invalid="ignore"):
            e = residual(scenario, self.q)
            if self.formulation == "constraints":
                self.prog.AddConstraint(eq(e, np.zeros(len(e))))
            else:
                self.prog.AddCost(e @ e)
        self.solver = _solver_instance(self.solver_name)
        self.options = SolverOptions()
        sid = self.solver.solver_id()
        if self.solver_name == "snopt":
            self.options.SetOption(sid, "Major feasibility tolerance", 1e-12)
            self.options.SetOption(sid, "Major optimality tolerance", 1e-12)
        elif self.solver_name == "ipopt":
            self.options.SetOption(sid, "tol", 1e-12)
            self.options.SetOption(sid, "constr_viol_tol", 1e-12)
            self.options.SetOption(sid, "print_level", 0)
        else:
            self.options.SetOption(sid, NloptSolver.ConstraintToleranceName(), 1e-12)
            self.options.SetOption(sid, NloptSolver.XRelativeToleranceName(), 1e-12)

    def solve(self, q0) -> tuple[np.ndarray, bool]:
        """(q^a found, the solver's success flag) from initial guess q0."""
        result = self.solver.Solve(self.prog, np.asarray(q0, dtype=float), self.options)
        return np.asarray(result.GetSolution(self.q), dtype=float), bool(result.is_success())


def random_starts(scenario: Scenario, starts: int, seed: int) -> np.ndarray:
    """(starts, N + N1) initial guesses, uniform on (-pi, pi), from numpy's default_rng(seed)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-np.pi, np.pi, size=(starts, num_variables(scenario)))


def _solve_block(program: MultistartProgram, starts: np.ndarray, on_each=None):
    """(q found (k, n), max |e| (k,) re-evaluated with the float kinematics) for a block of starts."""
    qs = np.empty_like(starts)
    res = np.empty(len(starts))
    for k, q0 in enumerate(starts):
        qs[k], _ = program.solve(q0)
        res[k] = _max_abs(residual(program.scenario, qs[k]))
        if on_each is not None:
            on_each()
    return qs, res


def _solve_chunk(scenario: Scenario, solver: str, formulation: str, starts: np.ndarray):
    """Process-pool worker: builds its own program, then ``_solve_block``."""
    return _solve_block(MultistartProgram(scenario, solver, formulation), starts)


def _max_abs(e) -> float:
    e = np.asarray(e, dtype=float)
    return float(np.max(np.abs(e))) if e.size and np.all(np.isfinite(e)) else math.inf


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


def _run_starts(scenario, solver, formulation, starts, workers, progress):
    """Solves from every start, in order; with ``workers`` > 1 in a process pool."""
    from tqdm import tqdm

    bar = tqdm(total=len(starts), desc=f"S_W {scenario.name}", unit="start", disable=not progress,
               delay=0.5, leave=False)
    try:
        if workers == 1:
            return _solve_block(MultistartProgram(scenario, solver, formulation), starts, lambda: bar.update(1))
        from concurrent.futures import ProcessPoolExecutor

        chunks = np.array_split(starts, min(len(starts), 8 * workers))
        outs = []
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_solve_chunk, scenario, solver, formulation, c) for c in chunks]
            for f, c in zip(futures, chunks, strict=True):  # in order, so the result does not depend on timing
                outs.append(f.result())
                bar.update(len(c))
        return np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs])
    finally:
        bar.close()


def _angular_distance(a, b) -> float:
    return float(np.max(np.abs(wrap_angles(np.asarray(a) - np.asarray(b))))) if len(a) else 0.0


def _make_solution(scenario, q_active, found_by, first_start, joint_configurations, rank_rtol, singular_tol,
                   program, residual_tol, independent=None):
    q = wrap_angles(q_active)
    dim, source = _dimension(scenario, q, rank_rtol, program, residual_tol, independent)
    return Solution(x_hat=virtual_end_effectors(scenario, q).astype(float), q_active=q,
                    residual=_max_abs(residual(scenario, q)), dimension=dim, dimension_source=source,
                    found_by=found_by, first_start=first_start, joint_configurations=joint_configurations,
                    assumptions=check_assumptions(scenario, q, singular_tol))


def _cluster(scenario, qs, res, *, residual_tol, dedup_tol, rank_rtol, singular_tol, program,
             max_probes) -> tuple[Solution, ...]:
    """Keeps starts with max|e| < residual_tol and groups them by x̂ (max-norm < dedup_tol)."""
    converged = np.flatnonzero(res < residual_tol)
    reps = np.empty((len(converged), 2 * scenario.num_manipulators))  # x̂ of each cluster's first member
    members: list[list[int]] = []
    for k in converged:
        x = virtual_end_effectors(scenario, qs[k]).reshape(-1)
        if members:
            d = np.max(np.abs(reps[:len(members)] - x), axis=1)
            j = int(np.argmin(d))
            if d[j] < dedup_tol:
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
        margins = [min(c.margin for c in check_assumptions(scenario, q, singular_tol)) for q in configs]
        best = configs[int(np.argmax(margins))]
        sol = _make_solution(scenario, best, len(group), group[0], len(configs), rank_rtol, singular_tol,
                             program if probes < max_probes else None, residual_tol, independent)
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
                    solver: str = "auto", formulation: str = "constraints", residual_tol: float = RESIDUAL_TOL,
                    dedup_tol: float = DEDUP_TOL, rank_rtol: float = RANK_RTOL, singular_tol: float = SINGULAR_TOL,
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
        residual_tol: accept a start's answer when max |e_k| < residual_tol.
        dedup_tol: merge answers whose x̂ differ by less than this in every coordinate (m).
        rank_rtol: relative singular-value threshold for the rank of de/dq^a.
        singular_tol: an A1-A3 margin at or below this (rad) is reported as a failure.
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
    residual_tol = _positive_float("residual_tol", residual_tol)
    dedup_tol = _positive_float("dedup_tol", dedup_tol)
    rank_rtol = _positive_float("rank_rtol", rank_rtol)
    singular_tol = _positive_float("singular_tol", singular_tol)
    if isinstance(max_probes, bool) or not isinstance(max_probes, (int, np.integer)) or max_probes < 0:
        raise ValueError(f"max_probes: must be a non-negative integer, got {max_probes!r}")
    solver = resolve_solver(solver)
    formulation = effective_formulation(scenario, solver, formulation)
    t0 = time.perf_counter()
    initial = random_starts(scenario, starts, seed)
    qs, res = _run_starts(scenario, solver, formulation, initial, workers, progress)
    solutions = _cluster(scenario, qs, res, residual_tol=residual_tol, dedup_tol=dedup_tol, rank_rtol=rank_rtol,
                         singular_tol=singular_tol, program=MultistartProgram(scenario, solver, formulation),
                         max_probes=max_probes)
    classification = _classify(scenario, solutions, starts)
    return ReachableResult(scenario=scenario, num_starts=starts, seed=seed, solver=solver, formulation=formulation,
                           workers=workers, num_converged=int(np.sum(res < residual_tol)),
                           best_residual=float(np.min(res)), solutions=solutions, classification=classification,
                           residual_tol=residual_tol, dedup_tol=dedup_tol, rank_rtol=rank_rtol,
                           singular_tol=singular_tol, wall_seconds=time.perf_counter() - t0)


def find_one(scenario: Scenario, *, starts: int = DEFAULT_FIND_STARTS, seed: int = 0, solver: str = "auto",
             residual_tol: float = RESIDUAL_TOL, singular_tol: float = SINGULAR_TOL) -> Solution | None:
    """The first solution of S_W met in the start sequence of ``solve_reachable`` (same seed, same
    starts), or None after ``starts`` starts without one. Stops as soon as one is found."""
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    starts = _positive_int("starts", starts)
    seed = _seed(seed)
    residual_tol = _positive_float("residual_tol", residual_tol)
    program = MultistartProgram(scenario, solver)
    for k, q0 in enumerate(random_starts(scenario, starts, seed)):
        q, _ = program.solve(q0)
        if _max_abs(residual(scenario, q)) < residual_tol:
            return _make_solution(scenario, q, 1, k, 1, RANK_RTOL, singular_tol, program, residual_tol)
    return None


def is_reachable(scenario: Scenario, *, starts: int = DEFAULT_FIND_STARTS, seed: int = 0,
                 solver: str = "auto") -> bool:
    """True when a point of S_W is found within ``starts`` random starts (``find_one``)."""
    return find_one(scenario, starts=starts, seed=seed, solver=solver) is not None


# ---------------------------------------------------------------------------------------------
# Fig. 2: x̂_1 of the solutions on the (x̂_1X, x̂_1Y) plane.


def _reachable_outline(manipulator) -> list[np.ndarray]:
    """Curves bounding W_i, traced with the kinematics: the circles q_2 = 0 and q_2 = pi of a fully
    actuated arm (the annulus W_i of eq. (32)), the circle W_i of an AP / PA arm (eqs. (33), (34))."""
    theta = np.linspace(-np.pi, np.pi, 181)
    if manipulator.kind is Kind.FULLY_ACTUATED:
        fixed = (0.0, np.pi)
        return [np.array([kinematics.virtual_end_effector_of_active(manipulator, [t, q2]) for t in theta])
                for q2 in fixed]
    return [np.array([kinematics.virtual_end_effector_of_active(manipulator, [t]) for t in theta])]


def plot_projection(result: ReachableResult, ax=None, title: str | None = None):
    """Scatter of x̂_1 over the distinct solutions (one panel of Fig. 2), with the outline of W_1;
    returns the Axes."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 4.2))
    m1 = result.scenario.manipulators[0]
    for k, curve in enumerate(_reachable_outline(m1)):
        ax.plot(curve[:, 0], curve[:, 1], color="0.6", linestyle="--", linewidth=0.8,
                label=r"boundary of $\mathcal{W}_1$" if k == 0 else None)
    pts = result.x1_projection
    ax.scatter(pts[:, 0], pts[:, 1], s=5 if len(pts) > 50 else 30, color="tab:blue", zorder=3,
               label=r"$\hat{x}_1$ of solutions")
    ax.plot([m1.base[0]], [m1.base[1]], marker="s", color="k", linestyle="none", label=r"$x_1^{\mathrm{base}}$")
    if not len(pts):
        ax.text(0.5, 0.35, f"none found in {result.num_starts} starts", transform=ax.transAxes,
                ha="center", va="top")
    ax.set_xlabel(r"$\hat{x}^{\mathrm{end}}_{1,X}$ (m)")
    ax.set_ylabel(r"$\hat{x}^{\mathrm{end}}_{1,Y}$ (m)")
    ax.set_title(title or f"{result.scenario.name}: {result.classification.text}", fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return ax


def figure_2(results: Sequence[ReachableResult]):
    """The four-panel Fig. 2 (one panel per result, 2 x 2); returns the matplotlib Figure."""
    import matplotlib.pyplot as plt

    cols = 2 if len(results) > 1 else 1
    rows = math.ceil(len(results) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4.5 * rows), squeeze=False)
    for ax, r in zip(axes.flat, results, strict=False):
        plot_projection(r, ax)
    for ax in list(axes.flat)[len(results):]:
        ax.set_visible(False)
    fig.suptitle(r"Projection of $\mathcal{S}_W$ on the $(\hat{x}_{1,X}, \hat{x}_{1,Y})$ plane")
    fig.tight_layout()
    return fig


__all__ = [
    "AssumptionCheck", "Classification", "MultistartProgram", "ReachableResult", "ReferenceShape", "Solution",
    "active_slices", "available_solvers", "check_assumptions", "effective_formulation", "figure_2", "find_one",
    "full_joint_angles",
    "independent_equations", "is_reachable", "local_dimension", "num_variables", "plot_projection",
    "probe_dimension", "rank_dimension",
    "random_starts", "reference_shape", "residual", "residual_jacobian", "resolve_solver", "solve_reachable",
    "virtual_end_effectors", "wrap_angles",
]
