"""``flexform simulate``: run a scenario's closed loop, print a summary, write the paper's figures.

Exit codes: 0 the formation was reached (errors and velocities below the thresholds of
``simulation``, monitor ok); 1 the run finished but the formation was not reached, the Lyapunov
monitor failed, or the S_W check found no reachable desired shape (refused unless ``--force``);
2 bad input (one line on stderr).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from flexform_drake.cli import CommandError
from flexform_drake.cli.common import add_scenario_argument, print_json, resolve_scenario
from flexform_drake.sim.diagram import IMPLEMENTATIONS


def register(subparsers) -> None:
    from flexform_drake.analysis.reachable import DEFAULT_FIND_STARTS

    p = subparsers.add_parser(
        "simulate", help="simulate a scenario, print a summary and write the paper's figures (Figs. 5-7, U)",
        description="Builds the scenario's formation diagram (one plant and one distributed controller per "
                    "manipulator, eq. (27)), simulates it with Drake's Simulator and an error-controlled "
                    "integrator while a monitor checks that U of eq. (29) never rises, then reports whether "
                    "the desired formation was reached and writes <scenario>_trajectories.png, "
                    "_distance_errors.png, _joints.png and _lyapunov.png. Before simulating, a short "
                    "multistart looks for one point of S_W (Section 3.3); a scenario whose S_W is found "
                    "empty is refused unless --force.",
        epilog="exit codes: 0 formation reached; 1 not reached, monitor failed, or S_W found empty "
               "(refused); 2 bad input")
    add_scenario_argument(p)
    p.add_argument("--duration", metavar="S", default=None,
                   help="simulated time in seconds (default: the scenario's; paper cases 100, their "
                        "displacement variants 1000)")
    p.add_argument("--accuracy", metavar="A", default=None,
                   help="integrator target accuracy in (0, 1) (default: the scenario's, else the integrator's)")
    p.add_argument("--integrator", metavar="NAME", default=None,
                   help="a Drake error-controlled scheme: radau3 (default for up to 8 manipulators), "
                        "runge_kutta5 (default above), runge_kutta3, bogacki_shampine3, radau1, implicit_euler, "
                        "velocity_implicit_euler (the last two are very slow at tight accuracy)")
    p.add_argument("--implementation", choices=IMPLEMENTATIONS, default="symbolic",
                   help="symbolic (default: the equations as Drake symbolic systems, C++ evaluation) or python "
                        "(the reference LeafSystems; same trajectories, much slower)")
    p.add_argument("--out", metavar="DIR", default=None, help="directory for the figures (default out/<scenario>)")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    p.add_argument("--animate", metavar="FILE.html", default=None,
                   help="also record a Meshcat animation of the arms and save it as self-contained HTML")
    p.add_argument("--reference-shape", action="store_true",
                   help="sample S_W and use its reference shape (A1-A3 hold with the largest margin) as x*")
    p.add_argument("--force", action="store_true", help="simulate even when no point of S_W is found")
    p.add_argument("--starts", metavar="K", default=str(DEFAULT_FIND_STARTS),
                   help=f"random starts of the S_W check and of --reference-shape (default {DEFAULT_FIND_STARTS}; "
                        "0 skips the check)")
    p.add_argument("--seed", metavar="N", default="0", help="seed of those starts (default 0)")
    # --- Disturbances (issue 6, flexform_drake.scenario.disturbances): --viscous-friction, --camera-noise, ... ---
    from flexform_drake.cli.disturbance_flags import add_disturbance_arguments

    add_disturbance_arguments(p)
    # --- end of disturbances ---
    p.set_defaults(func=run)


# ---------------------------------------------------------------------------------------------
# Input checks (one line each; argparse's own errors print the usage too, so numbers are parsed here).


def _number(name: str, text) -> float | None:
    if text is None:
        return None
    try:
        return float(text)
    except (TypeError, ValueError):
        raise CommandError(f"{name}: expected a number, got {text!r}") from None


def _duration(text) -> float | None:
    value = _number("duration", text)
    if value is not None and not (math.isfinite(value) and value > 0):
        raise CommandError(f"duration: must be positive and finite (seconds), got {text}")
    return value


def _accuracy(text) -> float | None:
    value = _number("accuracy", text)
    if value is not None and not (math.isfinite(value) and 0 < value < 1):
        raise CommandError(f"accuracy: must lie in (0, 1), got {text}")
    return value


def _count(name: str, text, minimum: int) -> int:
    try:
        value = int(str(text))
    except ValueError:
        raise CommandError(f"{name}: expected an integer, got {text!r}") from None
    if value < minimum:
        raise CommandError(f"{name}: must be at least {minimum}, got {value}")
    return value


def check_integrator(name: str | None) -> str | None:
    """``name`` if it is a Drake scheme with error control that can run a formation diagram."""
    if name is None:
        return None
    from pydrake.systems.analysis import GetIntegrationSchemes

    schemes = GetIntegrationSchemes()
    if name in schemes and _integrator_problem(name) is None:
        return name
    usable = ", ".join(s for s in schemes if _integrator_problem(s) is None)
    if name not in schemes:
        raise CommandError(f"integrator: unknown scheme {name!r} (expected one of {usable})")
    raise CommandError(f"integrator: {name!r} {_integrator_problem(name)}; use one of {usable}")


def _integrator_problem(scheme: str) -> str | None:
    """Why ``scheme`` cannot run here (None: it can), tried on a one-state system."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
    from pydrake.systems.primitives import Integrator

    simulator = Simulator(Integrator(1))
    try:
        integrator = ResetIntegratorFromFlags(simulator, scheme, 0.1)
    except RuntimeError:
        return "cannot integrate these systems (it needs a MultibodyPlant)"
    try:
        integrator.set_target_accuracy(1e-3)
        simulator.Initialize()
    except RuntimeError:
        return "is fixed-step (no error control)"
    return None


def _animation_path(text: str | None) -> Path | None:
    if text is None:
        return None
    path = Path(text)
    if path.suffix.lower() not in (".html", ".htm"):
        raise CommandError(f"animate: expected a .html file, got {text!r}")
    if path.is_dir():
        raise CommandError(f"animate: {text!r} is a directory")
    return path


def _out_dir(args, scenario) -> Path | None:
    if args.no_figures:
        if args.out is not None:
            raise CommandError("out: give either --out or --no-figures, not both")
        return None
    from flexform_drake.viz.figures import safe_file_stem

    out = Path(args.out) if args.out is not None else Path("out") / safe_file_stem(scenario.name)
    if out.exists() and not out.is_dir():
        raise CommandError(f"out: {str(out)!r} exists and is not a directory")
    return out


# ---------------------------------------------------------------------------------------------
# S_W: the reachability check and the reference shape (flexform_drake.analysis.reachable).


def check_reachable(scenario, starts: int, seed: int, force: bool) -> dict | None:
    """One point of S_W (``reachable.find_one``); refuses (exit 1) when none is found, unless ``force``.

    Returns a JSON-ready record of the check, or None when ``starts`` is 0 (not checked).
    """
    if starts == 0:
        return None
    from flexform_drake.analysis import reachable

    t0 = time.perf_counter()
    solution = reachable.find_one(scenario, starts=starts, seed=seed)
    record = {"starts": starts, "seed": seed, "found": solution is not None,
              "wall_seconds": time.perf_counter() - t0}
    if solution is None:
        if not force:
            raise CommandError(f"S_W is empty: no reachable desired shape found in {starts} starts "
                               "(paper Section 3.3); use --force to simulate anyway", 1)
        return record
    record.update(first_start=solution.first_start, x_hat=solution.x_hat.tolist(),
                  assumptions_hold=solution.assumptions_hold, failing=list(solution.failing),
                  margin=solution.margin)
    return record


def use_reference_shape(scenario, starts: int, seed: int):
    """``scenario`` with x* = the reference shape of S_W (``reachable.reference_shape``), and two
    JSON-ready records: the reference and the S_W check it implies.

    f_G(x_ref) = f_G(x*) on S_W, so the controllers' targets are unchanged; what the reference
    adds is a desired shape in absolute coordinates that the team can reach with A1-A3 holding,
    against which the final virtual end-effectors are compared.
    """
    from flexform_drake.analysis import reachable

    if starts == 0:
        raise CommandError("starts: --reference-shape needs at least 1 start")
    result = reachable.solve_reachable(scenario, starts=starts, seed=seed)
    ref = reachable.reference_shape(result)
    if ref is None:
        if result.classification.kind == "empty":
            raise CommandError(f"S_W is empty: no reachable desired shape found in {starts} starts "
                               "(paper Section 3.3); no reference shape", 1)
        raise CommandError(f"reference-shape: A1-A3 fail at all {result.num_solutions} solutions found in "
                           f"{starts} starts; no reference shape", 1)
    record = {"x_hat": ref.x_hat.tolist(), "q": ref.q.tolist(), "margin": ref.margin,
              "solution_index": ref.solution_index, "classification": result.classification.text,
              "num_solutions": result.num_solutions, "starts": starts, "seed": seed,
              "wall_seconds": result.wall_seconds}
    solution = result.solutions[ref.solution_index]
    reach = {"starts": starts, "seed": seed, "found": True, "first_start": solution.first_start,
             "x_hat": ref.x_hat.tolist(), "assumptions_hold": True, "failing": [], "margin": ref.margin,
             "wall_seconds": result.wall_seconds}
    return scenario.replace(x_star=ref.x_hat, edge_lengths=None), record, reach


# ---------------------------------------------------------------------------------------------
# Reporting.


def verdict(summary: dict) -> str:
    """'formation reached' or 'formation NOT reached: <why>' from a SimulationResult summary."""
    from flexform_drake.sim.simulation import CONVERGED_FORMATION_ERROR, CONVERGED_VELOCITY

    if summary["converged"]:
        return "formation reached"
    why = []
    if summary["monitor"] != "ok":
        why.append(f"the Lyapunov monitor stopped the run at t = {summary['duration']:.4g} s: {summary['monitor']}")
    if not summary["max_formation_error"] < CONVERGED_FORMATION_ERROR:
        why.append(f"max |e_k| = {summary['max_formation_error']:.3g} at t = {summary['duration']:.4g} s "
                   f"(needs < {CONVERGED_FORMATION_ERROR:g})")
    if not summary["max_final_velocity"] < CONVERGED_VELOCITY:
        why.append(f"max |q̇| = {summary['max_final_velocity']:.3g} rad/s (needs < {CONVERGED_VELOCITY:g})")
    reach = summary.get("reachable")
    if reach is not None and not reach["found"]:
        why.append(f"S_W found empty in {reach['starts']} starts (simulated with --force)")
    return "formation NOT reached: " + "; ".join(why)


def format_summary(result, summary: dict) -> str:
    """The human-readable report printed without --json."""
    sc = result.scenario
    kinds = " ".join(m.kind.value.upper() for m in sc.manipulators)
    lines = [f"{sc.name}: {sc.method.value}-based, {sc.num_manipulators} manipulators ({kinds}), "
             f"{sc.graph.num_edges} edges; {summary['implementation']} systems, "
             f"{result.integrator} at accuracy {result.accuracy:g}",
             ""]
    reach = summary.get("reachable")
    if reach is None:
        lines.append("S_W check: skipped (--starts 0)")
    elif reach["found"]:
        holds = ("A1-A3 hold there" if reach["assumptions_hold"]
                 else f"A1-A3 fail there: {', '.join(reach['failing'])}")
        lines.append(f"S_W check: a reachable desired shape found at start {reach['first_start'] + 1} of "
                     f"{reach['starts']} ({holds})")
    else:
        lines.append(f"S_W check: none found in {reach['starts']} starts (simulated anyway: --force)")
    ref = summary.get("reference_shape")
    if ref is not None:
        lines.append(f"reference shape: solution {ref['solution_index'] + 1} of {ref['num_solutions']} "
                     f"(S_W {ref['classification']}), A1-A3 margin {ref['margin']:.3g} rad; "
                     f"final max |x̂ - x_ref| = {ref['final_distance']:.3g} m")
    lines += ["",
              f"  {'manipulator':<12}{'kind':<6}{'q_1 (rad)':>12}{'q_2 (rad)':>12}"
              f"{'x_end X (m)':>14}{'x_end Y (m)':>14}"]
    for i, m in enumerate(sc.manipulators):
        q, x = summary["final_q"][i], summary["final_x_end"][i]
        passive = "".join("*" if j in m.passive_joints else " " for j in (0, 1))
        lines.append(f"  {i + 1:<12}{m.kind.value.upper():<6}{q[0]:>11.6f}{passive[0]}{q[1]:>11.6f}{passive[1]}"
                     f"{x[0]:>14.6f}{x[1]:>14.6f}")
    lines += ["  (* passive joint)",
              "",
              f"  t_f                          {summary['duration']:.6g} s",
              f"  max |e_k| (actual)           {summary['max_formation_error']:.3g}"
              f"  [{'m^2' if sc.method.value == 'distance' else 'm'}, eq. (24)]",
              f"  max | ||x_i-x_j|| - d_k |    {summary['max_distance_error']:.3g} m",
              f"  max |q̇|                      {summary['max_final_velocity']:.3g} rad/s",
              f"  max |passive angle|          {summary['max_final_passive_angle']:.3g} rad",
              f"  U(0) -> U(t_f)               {summary['U_initial']:.6g} J -> {summary['U_final']:.3g} J",
              f"  largest rise of U            {summary['max_U_rise']:.3g} J (monitor: {summary['monitor']})",
              f"  steps, derivative evals      {summary['steps']}, {summary['derivative_evaluations']}",
              f"  wall time                    {summary['wall_seconds']:.3f} s (AdvanceTo)",
              ""]
    for path in summary["figures"]:
        lines.append(f"wrote {path}")
    if summary["animation"]:
        lines.append(f"wrote {summary['animation']}")
    lines.append(summary["verdict"])
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------


def run(args) -> int:
    duration = _duration(args.duration)
    accuracy = _accuracy(args.accuracy)
    integrator = check_integrator(args.integrator)
    starts = _count("starts", args.starts, 0)
    seed = _count("seed", args.seed, 0)
    animation = _animation_path(args.animate)
    scenario = resolve_scenario(args.scenario, args.method)
    # --- Disturbances (issue 6): the flags override the scenario's disturbances field by field. ---
    from flexform_drake.cli.disturbance_flags import disturbances_from_args

    disturbances = disturbances_from_args(args, scenario.disturbances)
    if disturbances is not scenario.disturbances:
        scenario = scenario.replace(disturbances=disturbances)
    # --- end of disturbances ---
    out_dir = _out_dir(args, scenario)

    reference = None
    if args.reference_shape:
        scenario, reference, reach = use_reference_shape(scenario, starts, seed)
    else:
        reach = check_reachable(scenario, starts, seed, args.force)

    from flexform_drake.sim.simulation import simulate

    try:
        result = simulate(scenario, duration=duration, accuracy=accuracy, integrator=integrator,
                          implementation=args.implementation)
    except RuntimeError as exc:
        # Drake reports some failures (e.g. a monitor's) by raising from AdvanceTo.
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CommandError(f"formation NOT reached: the simulation stopped: {first}", 1) from None

    summary = result.summary()
    summary["implementation"] = args.implementation
    summary["reachable"] = reach
    if reference is not None:
        import numpy as np

        reference["final_distance"] = float(np.max(np.abs(result.x_hat[-1] - np.asarray(reference["x_hat"]))))
    summary["reference_shape"] = reference
    figures = []
    if out_dir is not None:
        from flexform_drake.viz.figures import save_figures

        figures = [str(p) for p in save_figures(result, out_dir)]
    summary["figures"] = figures
    summary["animation"] = None
    if animation is not None:
        from flexform_drake.viz.animation import save_animation

        animation.parent.mkdir(parents=True, exist_ok=True)
        try:
            summary["animation"] = str(save_animation(result, animation))
        except RuntimeError as exc:  # e.g. Meshcat could not open a port
            raise CommandError(f"animate: could not record the animation: {str(exc).strip().splitlines()[0]}",
                               1) from None
    summary["verdict"] = verdict(summary)
    if args.json:
        print_json(summary)
    else:
        print(format_summary(result, summary))
    return 0 if summary["converged"] else 1
