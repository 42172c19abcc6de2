"""``flexform simulate``: run a scenario's closed loop, print a summary, write the paper's figures.

Exit codes: 0 the formation was reached (errors and velocities below the thresholds of
``simulation``, monitor ok); 1 the run finished but the formation was not reached, the Lyapunov
monitor failed, or the S_W check found no reachable desired shape (refused unless ``--force``);
2 bad input (one line on stderr).
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from flexform_drake import checks
from flexform_drake.analysis.equations import check_assumptions
from flexform_drake.analysis.reachable import DEFAULT_FIND_STARTS
from flexform_drake.cli import CommandError
from flexform_drake.cli.common import add_scenario_argument, one_of, print_json, resolve_scenario
from flexform_drake.cli.disturbance_flags import add_disturbance_arguments, disturbances_from_args
from flexform_drake.cli.output import atomic_path, staged_directory
from flexform_drake.cli.output_flags import add_output_arguments, output_options, write_trajectory
from flexform_drake.cli.sw_check import check_reachable, use_reference_shape
from flexform_drake.sim.config import simulator_config
from flexform_drake.sim.diagram import IMPLEMENTATIONS
from flexform_drake.sim.result import CONVERGED_FORMATION_ERROR, CONVERGED_VELOCITY
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz.animation import save_animation

# viz.figures is imported where figures are made: it loads matplotlib (about a second), which --help,
# --no-figures and the S_W refusals never need.

# Below this joint speed (rad/s) a run that ends away from the formation has stalled there.
STALLED_VELOCITY = 1e-3


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="simulate a scenario, print a summary and write the paper's figures (Figs. 5-7, U)",
        description="Builds the scenario's formation diagram (one plant and one distributed controller per "
                    "manipulator, eq. (27)), simulates it with Drake's Simulator and an error-controlled "
                    "integrator while a monitor checks Theorem 3.1 (U̇ = -Σ k_D |q̇^a|² of eq. (31) at every "
                    "check, U of eq. (29) never rising, no divergence), then reports whether "
                    "the desired formation was reached and writes <scenario>_trajectories.png, "
                    "_distance_errors.png, _joints.png and _lyapunov.png (or .pdf, .svg: --figure-format), and with "
                    "--trajectory the time series. Before simulating, a short "
                    "multistart looks for one point of S_W (Section 3.3); a scenario whose S_W is found "
                    "empty is refused unless --force.",
        epilog="exit codes: 0 formation reached; 1 not reached, monitor stopped the run (or it diverged), or "
               "S_W found empty (refused); 2 bad input")
    add_scenario_argument(p)
    p.add_argument("--duration", metavar="S", default=None,
                   help="simulated time in seconds (default: the scenario's; paper cases 100, their "
                        "displacement variants 1000)")
    p.add_argument("--accuracy", metavar="A", default=None,
                   help="integrator target accuracy in (0, 1) (default: the scenario's, else the integrator's)")
    p.add_argument("--integrator", metavar="NAME", default=None,
                   help="discrete_dopri5 (default, chosen by fidelity: docs/performance.md; the discrete twin, "
                        "its compiled library integrating each period) or a Drake error-controlled scheme on the "
                        "continuous twin: runge_kutta5, radau3, runge_kutta3, bogacki_shampine3, radau1, "
                        "implicit_euler, velocity_implicit_euler (the last two are very slow at tight accuracy)")
    p.add_argument("--implementation", metavar=one_of(IMPLEMENTATIONS), default="symbolic",
                   help="symbolic (default: the equations as Drake symbolic systems, C++ evaluation) or python "
                        "(the reference LeafSystems; same trajectories, much slower)")
    p.add_argument("--interpreted", action="store_true",
                   help="simulate the block diagram itself instead of its compiled twin (one C function with the "
                        "same state layout, used by default when a C compiler is available; same results)")
    p.add_argument("--out", metavar="DIR", default=None, help="directory for the figures (default out/<scenario>)")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    p.add_argument("--quiet", action="store_true",
                   help="no header before the work and no progress bar (only the final report)")
    p.add_argument("--animate", metavar="FILE.html", default=None,
                   help="also record a Meshcat animation of the arms and save it as self-contained HTML")
    p.add_argument("--reference-shape", action="store_true",
                   help="sample S_W and use its reference shape (A1-A3 hold with the largest margin) as x*")
    p.add_argument("--force", action="store_true", help="simulate even when no point of S_W is found")
    p.add_argument("--starts", metavar="K", default=str(DEFAULT_FIND_STARTS),
                   help=f"random starts of the S_W check and of --reference-shape (default {DEFAULT_FIND_STARTS}; "
                        "0 skips the check)")
    p.add_argument("--seed", metavar="N", default="0", help="seed of those starts (default 0)")
    add_disturbance_arguments(p)  # --viscous-friction, --camera-noise, ... (scenario.disturbances)
    add_output_arguments(p)  # --trajectory, --figure-format, --t-max, --no-titles
    p.set_defaults(func=run)


# ---------------------------------------------------------------------------------------------
# Output locations, checked before any work (cli.output).


def _animation_path(text: str | None) -> Path | None:
    """A writable place for a .html file, or None (no --animate)."""
    if text is None:
        return None
    return checks.output_file("--animate", text, suffixes=(".html", ".htm"))


def _out_dir(args, scenario) -> Path | None:
    if args.no_figures:
        if args.out is not None:
            raise CommandError("--out: give either --out or --no-figures, not both")
        return None
    from flexform_drake.viz.figures import safe_file_stem  # matplotlib: see the note at the imports

    out = args.out if args.out is not None else Path("out") / safe_file_stem(scenario.name)
    return checks.output_dir("--out", out)  # before any work: a writable directory, or one that can be made


# ---------------------------------------------------------------------------------------------
# Reporting.


def verdict(summary: dict) -> str:
    """'formation reached' or 'formation NOT reached: <why>' from a SimulationResult summary.

    A monitor that only reported a violation (disturbances) does not fail the run, but is named.
    """
    monitor = summary["monitor"]
    if summary["converged"]:
        note = "; the Lyapunov monitor reported: " + monitor["message"] \
            if monitor["status"] == "reported" else ""
        return "formation reached" + note
    why = []
    if monitor["status"] == "stopped":
        why.append(f"the Lyapunov monitor stopped the run at t = {summary['duration']:.4g} s ({monitor['check']} "
                   f"check): {monitor['message']}")
    elif monitor["status"] == "diverged":
        why.append(f"the run {monitor['message']}")
    if not summary["max_formation_error"] < CONVERGED_FORMATION_ERROR:
        why.append(f"max |e_k| = {summary['max_formation_error']:.3g} at t = {summary['duration']:.4g} s "
                   f"(needs < {CONVERGED_FORMATION_ERROR:g})")
    if not summary["max_final_velocity"] < CONVERGED_VELOCITY:
        why.append(f"max |q̇| = {summary['max_final_velocity']:.3g} rad/s (needs < {CONVERGED_VELOCITY:g})")
    failing = [a for a in summary.get("final_assumptions") or () if not a["holds"]]
    if failing and monitor["status"] in ("ok", "reported"):
        at_rest = summary["max_final_velocity"] < STALLED_VELOCITY
        names = ", ".join(f"{a['assumption']} of manipulator {a['manipulator']} ({a['angle_name']} = "
                          f"{a['angle']:.4g} rad)" for a in failing)
        why.append(("the formation stalled at a singular configuration: " if at_rest else
                    "a singular configuration at the final state: ") + f"{names} "
                   f"{'fails' if len(failing) == 1 else 'fail'} (Assumption 3.1)")
    if monitor["status"] == "reported":
        why.append(f"the Lyapunov monitor reported: {monitor['message']}")
    reach = summary.get("reachable")
    if reach is not None and not reach["found"]:
        why.append(f"S_W found empty in {reach['starts']} starts (simulated with --force)")
    return "formation NOT reached: " + "; ".join(why)


def final_assumptions(result) -> list[dict]:
    """A1-A3 of Assumption 3.1 at the run's final active angles (``analysis.equations.check_assumptions``)."""
    final = result.states[-1]
    q_active = [final[i, j] for i, m in enumerate(result.scenario.manipulators) for j in m.active_joints]
    return [c.to_dict() for c in check_assumptions(result.scenario, q_active)]


def header(scenario, implementation: str, integrator: str, accuracy: float) -> str:
    """The report's first line: what is simulated, and how."""
    kinds = " ".join(m.kind.value.upper() for m in scenario.manipulators)
    return (f"{scenario.name}: {scenario.method.value}-based, {scenario.num_manipulators} manipulators ({kinds}), "
            f"{scenario.graph.num_edges} edges; {implementation} systems, {integrator} at accuracy {accuracy:g}")


def format_summary(result, summary: dict, with_header: bool = True) -> str:
    """The human-readable report printed without --json (``with_header``: start with ``header``)."""
    sc = result.scenario
    lines = [header(sc, summary["implementation"], result.integrator, result.accuracy), ""] if with_header else []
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
              f"  largest rise of U            {summary['max_U_rise']:.3g} J",
              f"  Lyapunov monitor             {summary['monitor']['status']}: {summary['monitor']['message']}",
              f"  A1-A3 at t_f                 {_assumptions_text(summary['final_assumptions'])}",
              f"  steps, derivative evals      {summary['steps']}, {summary['derivative_evaluations']}",
              f"  wall time                    {summary['wall_seconds']:.3f} s (AdvanceTo)",
              ""]
    for path in summary["figures"]:
        lines.append(f"wrote {path}")
    for key in ("animation", "trajectory"):
        if summary.get(key):
            lines.append(f"wrote {summary[key]}")
    lines.append(summary["verdict"])
    return "\n".join(lines)


def _assumptions_text(assumptions: list[dict]) -> str:
    failing = [a for a in assumptions if not a["holds"]]
    if not failing:
        return f"hold (smallest margin {min(a['margin'] for a in assumptions):.3g} rad)" if assumptions else "-"
    return "FAIL: " + ", ".join(f"{a['assumption']} of manipulator {a['manipulator']} ({a['angle_name']} = "
                                f"{a['angle']:.4g} rad)" for a in failing)


# ---------------------------------------------------------------------------------------------


def run(args) -> int:
    duration = None if args.duration is None else checks.duration(args.duration, "--duration", text=True)
    accuracy = checks.accuracy(args.accuracy, "--accuracy", text=True)
    integrator = checks.integrator("--integrator", args.integrator)
    checks.choice("--implementation", args.implementation, IMPLEMENTATIONS)
    starts = checks.non_negative_int("--starts", args.starts, text=True)
    seed = checks.seed("--seed", args.seed, text=True)
    if args.reference_shape and starts == 0:
        raise CommandError("--starts: --reference-shape needs at least 1 start, got 0")
    animation = _animation_path(args.animate)
    outputs = output_options(args)
    scenario = resolve_scenario(args.scenario, args.method)
    disturbances = disturbances_from_args(args, scenario.disturbances)  # the flags override field by field
    if disturbances is not scenario.disturbances:
        scenario = scenario.replace(disturbances=disturbances)
    out_dir = _out_dir(args, scenario)
    config = simulator_config(scenario, integrator=integrator, accuracy=accuracy)
    chatty = not (args.json or args.quiet)
    if chatty:  # at once: the S_W check, the simulation and the figures take a while
        print(header(scenario, args.implementation, config.integration_scheme, config.accuracy) + "\n", flush=True)

    reference = None
    if args.reference_shape:
        scenario, reference, reach = use_reference_shape(scenario, starts, seed)
    else:
        reach = check_reachable(scenario, starts, seed, args.force)

    try:
        result = simulate(scenario, duration=duration, config=config, progress=chatty,
                          implementation=args.implementation, compiled=not args.interpreted)
    except RuntimeError as exc:
        # Drake reports some failures (e.g. a monitor's) by raising from AdvanceTo.
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CommandError(f"formation NOT reached: the simulation stopped: {first}", 1) from None

    summary = result.summary()
    summary["implementation"] = args.implementation
    summary["reachable"] = reach
    if reference is not None:
        reference["final_distance"] = float(np.max(np.abs(result.x_hat[-1] - np.asarray(reference["x_hat"]))))
    summary["reference_shape"] = reference
    summary["final_assumptions"] = final_assumptions(result)
    figures = []
    summary["animation"] = None
    # Nothing partial (cli.output): the figures are staged beside out_dir and appear together, after the
    # animation has been written to a temporary name and renamed; a failure leaves neither behind.
    with staged_directory(out_dir) if out_dir is not None else contextlib.nullcontext() as stage:
        if stage is not None:
            from flexform_drake.viz.figures import save_figures  # matplotlib: see the note at the imports

            figures = [str(out_dir / p.name) for p in save_figures(result, stage, **outputs.figure_kwargs)]
        if animation is not None:
            try:
                with atomic_path(animation) as tmp:
                    save_animation(result, tmp)
            except RuntimeError as exc:  # e.g. Meshcat could not open a port
                raise CommandError(f"--animate: could not record the animation: "
                                   f"{str(exc).strip().splitlines()[0]}", 1) from None
            summary["animation"] = str(animation)
    summary["figures"] = figures
    summary["trajectory"] = write_trajectory(result, outputs)
    summary["verdict"] = verdict(summary)
    if args.json:
        print_json(summary)
    else:
        print(format_summary(result, summary, with_header=args.quiet))
    return 0 if summary["converged"] else 1
