"""The S_W program (Drake ``MathematicalProgram``), built once and re-solved from many starts.

``MultistartProgram`` states e(q^a) = 0 (``analysis.equations.residual`` on symbolic variables) as
equality constraints, or min |e|^2, for SNOPT, IPOPT or NLopt; ``run_starts`` solves it from a block
of initial guesses in this process or in a process pool.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import eq
from pydrake.solvers import IpoptSolver, MathematicalProgram, NloptSolver, SnoptSolver, SolverOptions

from flexform_drake import checks
from flexform_drake.analysis.equations import num_variables, residual
from flexform_drake.executors import open_executor
from flexform_drake.scenario.scenario import Scenario

SOLVERS = ("snopt", "ipopt", "nlopt")
FORMULATIONS = ("constraints", "least_squares")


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
    checks.choice("solver", v, SOLVERS + ("auto",))
    if v not in avail:
        raise ValueError(f"solver: {v!r} is not available in this Drake build "
                         f"(available: {', '.join(avail) or 'none'})")
    return v


def effective_formulation(scenario: Scenario, solver: str, formulation: str) -> str:
    """The formulation a solver can take: IPOPT needs no more equality constraints than variables."""
    formulation = checks.choice("formulation", str(formulation).strip().lower(), FORMULATIONS)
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
        res[k] = max_abs(residual(program.scenario, qs[k]))
        if on_each is not None:
            on_each()
    return qs, res


def _solve_chunk(scenario: Scenario, solver: str, formulation: str, starts: np.ndarray):
    """Process-pool worker: builds its own program, then ``_solve_block``."""
    return _solve_block(MultistartProgram(scenario, solver, formulation), starts)


def max_abs(e) -> float:
    e = np.asarray(e, dtype=float)
    return float(np.max(np.abs(e))) if e.size and np.all(np.isfinite(e)) else math.inf


def run_starts(scenario, solver, formulation, starts, workers, progress):
    """Solves from every start, in order; with ``workers`` > 1 on a process pool
    (``executors.open_executor``). The result does not depend on ``workers``."""
    from tqdm import tqdm

    bar = tqdm(total=len(starts), desc=f"S_W {scenario.name}", unit="start", disable=not progress,
               delay=0.5, leave=False)
    try:
        if workers == 1:
            return _solve_block(MultistartProgram(scenario, solver, formulation), starts, lambda: bar.update(1))
        chunks = np.array_split(starts, min(len(starts), 8 * workers))
        outs = []
        with open_executor(workers, kind="process") as pool:
            futures = [pool.submit(_solve_chunk, scenario, solver, formulation, c) for c in chunks]
            for f, c in zip(futures, chunks, strict=True):  # in order, so the result does not depend on timing
                outs.append(f.result())
                bar.update(len(c))
        return np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs])
    finally:
        bar.close()
