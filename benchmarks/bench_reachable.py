"""Benchmark: the S_W multistart with Drake's MathematicalProgram against scipy least_squares.

Every row solves the same equations e(q^a) = f_G(x̂(q^a)) - f_G(x*) = 0 (``equations.residual``,
built from the library's kinematics) from the same seeded random starts, and every answer is
re-checked the same way (max|e| < 1e-9, then deduplicated in x̂ space to 1e-6 m). Rows:

- ``MP snopt``: the library's ``MultistartProgram`` — built once, symbolic constraints (Drake
  evaluates them and their gradients in C++), only the initial guess changes per start.
- ``MP ipopt``: the same program solved by IPOPT.
- ``MP snopt rebuilt``: the program rebuilt for every start (what the build costs).
- ``MP snopt py-callback``: SNOPT with the residual as a Python function constraint evaluated
  on AutoDiffXd (what Python per-iteration evaluation costs).
- ``scipy trf`` / ``scipy lm``: ``scipy.optimize.least_squares`` on the float residual with its
  default 2-point finite-difference Jacobian (the plain multistart); lm only when there are at
  least as many equations as unknowns.
- ``scipy trf + AD jac``: the same with the AutoDiff Jacobian ``equations.residual_jacobian``.

Run:  python benchmarks/bench_reachable.py [--starts 300] [--cases case3 case2] [--json]
Times are wall and process CPU seconds (the CPU column is less sensitive to a shared machine).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from pydrake.solvers import MathematicalProgram

from flexform_drake.analysis import equations, program, reachable
from flexform_drake.analysis.program import MultistartProgram
from flexform_drake.scenario.paper import paper_case

RESIDUAL_TOL = reachable.Tolerances().residual
DEDUP_TOL = reachable.Tolerances().dedup


def _distinct(scenario, qs, ok):
    """Distinct x̂ among the converged answers, and the start index that found the last new one."""
    reps, last = [], -1
    for k in np.flatnonzero(ok):
        x = equations.active_end_effectors(scenario, qs[k]).reshape(-1)
        if not reps or np.min(np.max(np.abs(np.asarray(reps) - x), axis=1)) >= DEDUP_TOL:
            reps.append(x)
            last = int(k)
    return len(reps), last


def _mp_runner(scenario, solver):
    program = MultistartProgram(scenario, solver)
    return lambda q0: program.solve(q0)[0]


def _mp_rebuilt_runner(scenario, solver):
    return lambda q0: program.MultistartProgram(scenario, solver).solve(q0)[0]


def _mp_callback_runner(scenario, solver):
    program = MultistartProgram(scenario, solver)
    prog = MathematicalProgram()
    q = prog.NewContinuousVariables(equations.num_variables(scenario), "qa")
    m = scenario.method.p * scenario.graph.num_edges
    prog.AddConstraint(lambda z: equations.residual(scenario, z), np.zeros(m), np.zeros(m), q)

    def run(q0):
        result = program.solver.Solve(prog, q0, program.options)
        return result.GetSolution(q)

    return run


def _scipy_runner(scenario, method, analytic_jac=False):
    from scipy.optimize import least_squares

    fun = lambda q: equations.residual(scenario, q)  # noqa: E731
    jac = (lambda q: equations.residual_jacobian(scenario, q)) if analytic_jac else "2-point"
    return lambda q0: least_squares(fun, q0, jac=jac, method=method, xtol=1e-15, ftol=1e-15, gtol=1e-15).x


def _rows(scenario):
    rows = [("MP snopt", lambda: _mp_runner(scenario, "snopt"))]
    if "ipopt" in program.available_solvers():
        rows.append(("MP ipopt", lambda: _mp_runner(scenario, "ipopt")))
    rows += [("MP snopt rebuilt", lambda: _mp_rebuilt_runner(scenario, "snopt")),
             ("MP snopt py-callback", lambda: _mp_callback_runner(scenario, "snopt")),
             ("scipy trf", lambda: _scipy_runner(scenario, "trf"))]
    if scenario.method.p * scenario.graph.num_edges >= equations.num_variables(scenario):  # lm needs m >= n
        rows.append(("scipy lm", lambda: _scipy_runner(scenario, "lm")))
    rows.append(("scipy trf + AD jac", lambda: _scipy_runner(scenario, "trf", analytic_jac=True)))
    return rows


def bench(scenario, starts: int, seed: int) -> list[dict]:
    initial = program.random_starts(scenario, starts, seed)
    out = []
    for name, make in _rows(scenario):
        w0, c0 = time.perf_counter(), time.process_time()
        solve = make()  # the build counts
        qs = np.array([solve(q0) for q0 in initial])
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        res = np.array([np.max(np.abs(equations.residual(scenario, q))) for q in qs])
        ok = res < RESIDUAL_TOL
        distinct, last = _distinct(scenario, qs, ok)
        out.append({"scenario": scenario.name, "row": name, "starts": starts, "wall_s": wall, "cpu_s": cpu,
                    "ms_per_start": 1e3 * cpu / starts, "converged": int(ok.sum()), "distinct": distinct,
                    "last_new_start": last, "distinct_per_cpu_s": distinct / cpu,
                    "converged_per_cpu_s": ok.sum() / cpu})
    base = next(r for r in out if r["row"] == "scipy trf")
    for r in out:
        r["vs_scipy_trf"] = r["distinct_per_cpu_s"] / base["distinct_per_cpu_s"] if base["distinct"] else float("nan")
    return out


def _table(rows) -> str:
    head = (f"{'scenario':<10} {'row':<22} {'wall s':>7} {'cpu s':>7} {'ms/start':>8} {'conv':>5} {'dist':>5} "
            f"{'last new':>8} {'dist/cpu s':>10} {'conv/cpu s':>10} {'x scipy':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['scenario']:<10} {r['row']:<22} {r['wall_s']:7.2f} {r['cpu_s']:7.2f} "
                     f"{r['ms_per_start']:8.2f} {r['converged']:5d} {r['distinct']:5d} {r['last_new_start']:8d} "
                     f"{r['distinct_per_cpu_s']:10.1f} {r['converged_per_cpu_s']:10.1f} {r['vs_scipy_trf']:7.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cases", nargs="+", default=["case3", "case2"],
                        help="paper cases (distance method); add ':displacement' for the other method")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    args = parser.parse_args(argv)
    if args.starts < 1:
        parser.error(f"--starts: must be a positive integer, got {args.starts}")
    rows = []
    for spec in args.cases:
        name, _, method = spec.partition(":")
        rows += bench(paper_case(name, method or "distance"), args.starts, args.seed)
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"S_W multistart, {args.starts} starts (seed {args.seed}); converged = max|e| < {RESIDUAL_TOL:g}, "
              f"distinct in x̂ to {DEDUP_TOL:g} m; 'x scipy' = distinct/cpu s relative to scipy trf")
        print(_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
