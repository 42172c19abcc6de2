"""``flexform reachable``: the set S_W of desired and reachable shapes (paper Section 3.3, Fig. 2).

The pose-space certifier (``analysis.pose``) runs first, before any multistart: when it proves S_W
empty the command says what cannot be met and exits 1 without sampling.

Exit codes: 0 S_W sampled (or ``--all``), 1 S_W found empty for the scenario, 2 bad input. A certified
status decides: 1 for "empty", 0 for "finite"/"curve"/"manifold"; an "unresolved" certificate leaves the
multistart's verdict.
"""

from __future__ import annotations

import time
from pathlib import Path

from flexform_drake import checks
from flexform_drake.analysis import certify, equations, pose, program, reachable
from flexform_drake.cli import CommandError
from flexform_drake.cli.common import METHODS, add_method_argument, one_of, print_json, resolve_scenario
from flexform_drake.cli.output import save_figure
from flexform_drake.cli.sw_check import precheck, refusal
from flexform_drake.scenario.paper import paper_case, paper_cases
from flexform_drake.viz import certified_figure, reachable_figure

SOLVERS = ("auto",) + program.SOLVERS
# The library's argument names and their flags (checks.flag_names): its messages name the flag.
FLAGS = {"starts": "--starts", "seed": "--seed", "workers": "--workers", "solver": "--solver",
         "budget_seconds": "--budget-seconds"}
FIGURE_2_NAME = "fig2_reachable.png"
FIGURE_2_CERTIFIED_NAME = "fig2_certified.png"  # with --all --certify


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "reachable", help="sample S_W, the desired and reachable shapes (Section 3.3, Fig. 2)",
        description="Solve f_G(x̂(q^a)) = f_G(x*) for the active joint angles q^a from many random starts "
                    "with Drake's MathematicalProgram, classify S_W as empty, finite or d-dimensional, check "
                    "A1-A3 of Assumption 3.1 and pick a reference shape. Exit code 1 when S_W is found empty.")
    parser.add_argument("scenario", nargs="?", default=None,
                        help="a paper case (case1..case4) or a scenario YAML file (omit with --all)")
    add_method_argument(parser)
    parser.add_argument("--all", action="store_true",
                        help="run Cases 1-4 and write the four-panel Fig. 2 to DIR/" + FIGURE_2_NAME
                             + " (DIR defaults to the current directory; with --certify DIR/"
                             + FIGURE_2_CERTIFIED_NAME + ", the certified boxes drawn over the samples)")
    parser.add_argument("--starts", default=reachable.DEFAULT_STARTS, metavar="N",
                        help=f"random starts per scenario (default {reachable.DEFAULT_STARTS}; 0 with --certify: "
                             "the certificate alone)")
    parser.add_argument("--seed", default=0, metavar="N", help="seed of the random starts (default 0)")
    parser.add_argument("--workers", default=1, metavar="W",
                        help="processes to spread the starts over (default 1; the result does not depend on it)")
    parser.add_argument("--solver", metavar=one_of(SOLVERS), default="auto",
                        help="nonlinear solver (default auto: SNOPT, else IPOPT, else NLopt)")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="write the Fig. 2-style scatter of x̂_1 as DIR/reachable_<scenario>.png")
    parser.add_argument("--certify", action="store_true",
                        help="also print the proof of what S_W is (interval branch-and-bound with Krawczyk tests in "
                             "arb balls, in the pose space of the desired shape): certified empty, exactly M "
                             "solutions, a curve or a region over certified angle intervals, or unresolved")
    parser.add_argument("--budget-seconds", default=pose.DEFAULT_BUDGET_SECONDS, metavar="S",
                        help="CPU-time budget of --certify per search "
                             f"(default {pose.DEFAULT_BUDGET_SECONDS:g} s)")
    parser.add_argument("--boxes", action="store_true",
                        help="with --certify --json: list every certified box and joint enclosure (default: counts)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (no progress bar)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def _certify(scenario, args):
    """The pose-space certificate of ``scenario``: with the --budget-seconds budget under --certify, else the
    quick pre-check of ``sw_check.precheck`` (None without python-flint)."""
    if not args.certify:
        return precheck(scenario)
    try:
        with checks.flag_names(FLAGS):
            return pose.certify_pose(scenario, budget_seconds=args.budget_seconds)
    except RuntimeError as exc:  # python-flint missing
        raise CommandError(str(exc)) from None


def _describe_certificate(cert: certify.Certificate) -> list[str]:
    lines = [f"certificate ({certify.METHOD}, {cert.formulation} space): {cert.summary()}"]
    for f in cert.families[:12]:
        text = f"  family {f.label}: {f.status}"
        if f.num_shapes:
            text += f", {f.num_shapes} shape{'s' if f.num_shapes != 1 else ''}"
        for (lo, hi), count in f.branches[:6]:  # the open interval between the two end enclosures
            text += f"; {f.sweep_variable} in ({lo[1]:.6g}, {hi[0]:.6g}): {count}"
        lines.append(text + (f" ({f.reason})" if f.reason else ""))
        for name, pieces in (("A1-A3", f.assumptions), ("S_W", f.pieces)):
            if pieces:
                lines.append(f"    {name}: " + "; ".join(f"{v} for {f.sweep_variable} in ({lo:.6g}, {hi:.6g})"
                                                     for lo, hi, v in pieces[:8]))
    if len(cert.families) > 12:
        lines.append(f"  ... {len(cert.families) - 12} more families (--json lists them)")
    for k, s in enumerate(cert.shapes[:8], 1):
        x = 0.5 * (s.x_hat[0, :, 0] + s.x_hat[0, :, 1])
        lines.append(f"  shape {k} ({s.family}): theta = {0.5 * (s.pose[0, 0] + s.pose[0, 1]):.6f} rad, "
                     f"x̂_1 = ({x[0]:.6f}, {x[1]:.6f}), {s.num_joint_solutions} joint solutions "
                     f"({s.admissible_joint_solutions} with A1-A3 proved)")
    for k, s in enumerate(cert.solutions, 1):
        edge = [f"{a['assumption']} (manipulator {a['manipulator']})" for a in s.assumptions if a["holds"] is not True]
        verdict = "A1-A3 hold (interval bounds)" if not edge else f"A1-A3 not proved: {', '.join(edge)}"
        lines.append(f"  joint solution #{k} (shape {s.shape + 1}): {verdict}")
    return lines


def _exit_code(result, cert) -> int:
    if cert is not None and cert.status != "unresolved":
        return 1 if cert.status == "empty" else 0
    return 1 if result.classification.kind == "empty" else 0


def _solve(scenario, args, progress: bool):
    with checks.flag_names(FLAGS):
        return reachable.solve_reachable(scenario, starts=args.starts, seed=args.seed, workers=args.workers,
                                         solver=args.solver, progress=progress)


def _save(fig, path: Path) -> str:
    import matplotlib.pyplot as plt  # lazily, after run() chose the Agg backend (see run)

    try:
        save_figure(fig, path, dpi=120)  # a temporary name, renamed once complete (cli.output)
    finally:
        plt.close(fig)
    return str(path)


def _describe(result: reachable.ReachableResult) -> list[str]:
    """Human-readable lines for one result."""
    sc = result.scenario
    cl = result.classification
    lines = [f"{sc.name} ({sc.method.value}): {equations.num_variables(sc)} active joint angles, "
             f"{sc.method.p * sc.graph.num_edges} equations ({equations.independent_equations(sc)} independent); "
             f"{result.num_starts} starts, seed {result.seed}, {result.solver.upper()}",
             f"S_W: {cl.text}   [Remark 3.1/3.2 count: n - independent equations = {cl.expected_dimension}]"]
    if cl.kind == "empty":
        lines.append(f"  smallest max|e| reached: {result.best_residual:.3g}")
    elif cl.kind == "finite":
        for k, s in enumerate(result.solutions, 1):
            verdict = (f"A1-A3 hold (margin {s.margin:.3g} rad)" if s.assumptions_hold
                       else f"fails {', '.join(s.failing)} (margin {s.margin:.3g} rad)")
            x = ", ".join(f"({p[0]:.6f}, {p[1]:.6f})" for p in s.x_hat)
            lines.append(f"  #{k} x̂ = [{x}]  found by {s.found_by} starts; {verdict}")
        lines.append(f"  starts since the last new solution: {cl.starts_since_last_new}")
    else:
        failing = sum(not s.assumptions_hold for s in result.solutions)
        lines.append(f"  {result.num_solutions} distinct samples; A1-A3 fail at {failing} of them")
    ref = reachable.reference_shape(result)
    if ref is not None:
        lines.append(f"reference shape: solution #{ref.solution_index + 1} (margin {ref.margin:.3g} rad), "
                     f"q^a = [{', '.join(f'{v:.6f}' for v in ref.q_active)}]")
    elif result.solutions:
        lines.append("reference shape: none (A1-A3 fail at every solution found)")
    lines.append(f"{result.wall_seconds:.2f} s")
    return lines


def run(args) -> int:
    if args.all and args.scenario is not None:
        raise CommandError("--all: give either a scenario or --all, not both")
    if not args.all and args.scenario is None:
        raise CommandError(f"scenario: missing (a paper case {', '.join(paper_cases())} or a YAML file), or --all")
    count = checks.non_negative_int if args.certify and not args.all else checks.positive_int  # 0: certificate only
    args.starts = count("--starts", args.starts, text=True)
    args.seed = checks.seed("--seed", args.seed, text=True)
    args.workers = checks.positive_int("--workers", args.workers, text=True)
    args.solver = checks.choice("--solver", args.solver, SOLVERS)
    with checks.flag_names(FLAGS):  # a solver this Drake build has, before any work
        program.resolve_solver(args.solver)
    if args.method is not None:
        checks.choice("--method", args.method, METHODS)
    args.budget_seconds = checks.positive("--budget-seconds", args.budget_seconds, high=certify.MAX_BUDGET_SECONDS,
                                          unit="s", text=True)
    if args.out is not None or args.all:  # before any work: --out must be a writable directory
        checks.output_dir("--out", args.out or ".")
    progress = not (args.quiet or args.json)
    import matplotlib  # here, not at the top: matplotlib takes a while to load, and --help needs none of it

    matplotlib.use("Agg")
    t0 = time.perf_counter()
    if args.all:
        scenarios = [paper_case(name, args.method or "distance") for name in paper_cases()]
        certificates = [_certify(sc, args) if args.certify else None for sc in scenarios]  # shown only then
        results = [_solve(sc, args, progress) for sc in scenarios]
        if args.certify:
            figure = _save(certified_figure.figure_2_certified(results, certificates),
                           Path(args.out or ".") / FIGURE_2_CERTIFIED_NAME)
        else:
            figure = _save(reachable_figure.figure_2(results), Path(args.out or ".") / FIGURE_2_NAME)
        if args.json:
            cases = [r.to_dict() for r in results]
            for case, cert in zip(cases, certificates):
                if cert is not None:
                    case["certificate"] = cert.to_dict(args.boxes)
            print_json({"cases": cases, "figure": figure, "wall_seconds": time.perf_counter() - t0})
        else:
            for r, cert in zip(results, certificates):
                print("\n".join(_describe(r) + (_describe_certificate(cert) if cert is not None else [])))
                print()
            print(f"wrote {figure}")
        return 0
    scenario = resolve_scenario(args.scenario, args.method)
    cert = _certify(scenario, args)
    if cert is not None and cert.status == "empty":  # proved: no multistart
        if args.json:
            print_json({"scenario": scenario.name, "method": scenario.method.value, "num_starts": 0,
                        "classification": {"kind": "empty", "dimension": None, "num_solutions": 0,
                                           "text": "certified empty"},
                        "num_solutions": 0, "solutions": [], "x1_projection": [], "figure": None,
                        "certificate": cert.to_dict(args.boxes), "wall_seconds": time.perf_counter() - t0})
        else:
            print(refusal(cert))
            if args.certify:
                print("\n".join(_describe_certificate(cert)))
        return 1
    if args.starts == 0:  # --certify --starts 0: the certificate alone (a team too large to sample quickly)
        if args.json:
            print_json({"scenario": scenario.name, "method": scenario.method.value, "num_starts": 0,
                        "certificate": cert.to_dict(args.boxes), "wall_seconds": time.perf_counter() - t0})
        else:
            print("\n".join(_describe_certificate(cert)))
        return 0  # "empty" returned above
    result = _solve(scenario, args, progress)
    figure = None
    if args.out is not None:
        figure = _save(reachable_figure.plot_projection(result).figure,
                       Path(args.out) / f"reachable_{scenario.name}.png")
    shown = cert if args.certify else None
    if args.json:
        out = result.to_dict()
        out["figure"] = figure
        if shown is not None:
            out["certificate"] = shown.to_dict(args.boxes)
        print_json(out)
    else:
        print("\n".join(_describe(result) + (_describe_certificate(shown) if shown is not None else [])))
        if figure:
            print(f"wrote {figure}")
    return _exit_code(result, cert)
