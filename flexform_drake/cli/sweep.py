"""``flexform sweep``: Monte Carlo sweeps on Dask, region of attraction and local stability.

Exit codes: 0 done (every sample finished), 1 some samples failed on the cluster (rerun to
retry them), 2 bad input or an unreachable scheduler (nothing written), 130 interrupted (finished
rows are kept; rerun the same command to resume). Every argument is checked before any cluster work.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from flexform_drake import checks, executors, sweep
from flexform_drake.analysis import stability
from flexform_drake.cli import CommandError, disturbance_flags
from flexform_drake.cli.common import add_scenario_argument, print_json, resolve_scenario
from flexform_drake.cli.output import save_figure
from flexform_drake.sweep import attraction, store

RANGE_HELP = ("FIELD=RANGE with RANGE lo:hi (uniform), lo:hi:log (log-uniform), a,b,c (list) or lo:hi:n[:log] "
              "(n evenly/log-spaced values); lists form a grid with --samples samples per grid point. "
              "Fields: " + ", ".join(sweep.FIELDS))


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep", help="Monte Carlo sweep over initial conditions, gains, disturbances or team size (Dask)",
        description="Run many variations of a scenario on a Dask cluster (a LocalCluster by default) and write "
                    "one row per sample (inputs, convergence, final and settling error, U rise, wall time) to "
                    "a Parquet or CSV table. Rerunning with the same --out resumes. With --linearize: the local "
                    "stability picture at the scenario's final equilibrium instead.")
    add_scenario_argument(parser)
    parser.add_argument("--vary", action="append", default=[], metavar="FIELD=RANGE", help=RANGE_HELP)
    parser.add_argument("--samples", default=sweep.DEFAULT_SAMPLES, metavar="N",
                        help=f"samples (per grid point) (default {sweep.DEFAULT_SAMPLES})")
    parser.add_argument("--seed", default=0, metavar="N", help="seed of the sweep (default 0)")
    parser.add_argument("--out", metavar="PATH", default=None,
                        help="result table, .parquet or .csv (default sweep_<scenario>.parquet)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the results at --out (a table and store of another spec); they are replaced "
                             "only once the cluster is reached, and never under a sweep that is still running")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", default=None, metavar="W",
                       help="LocalCluster worker processes, one thread each (default: the number of CPUs)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                       help="use an existing Dask scheduler instead of a LocalCluster")
    parser.add_argument("--connect-timeout", default=executors.DEFAULT_CONNECT_TIMEOUT, metavar="S",
                        help="give up on --scheduler after S seconds (default "
                             f"{executors.DEFAULT_CONNECT_TIMEOUT:g})")
    parser.add_argument("--duration", default=None, metavar="S",
                        help="simulated time per sample (default: the scenario's)")
    parser.add_argument("--threshold", default=sweep.DEFAULT_THRESHOLD, metavar="E",
                        help="converged / settled when max |e_k| and max |q̇| are below E "
                             f"(default {sweep.DEFAULT_THRESHOLD:g})")
    parser.add_argument("--integrator", metavar="NAME", default=None,
                        help="integrator scheme (default: simulate's default)")
    parser.add_argument("--accuracy", metavar="A", default=None, help="integrator accuracy (default: its default)")
    parser.add_argument("--plot", action="store_true",
                        help="write the figures that apply next to --out: <stem>_noise.png (final error vs "
                             "camera_noise, log-log) and <stem>_roa.png (converged fraction vs initial error)")
    parser.add_argument("--roa", action="store_true",
                        help="region of attraction: write <stem>_roa.png and print the linearization at the "
                             "scenario's final equilibrium")
    parser.add_argument("--linearize", action="store_true",
                        help="no sweep: linearize the closed loop at the scenario's final equilibrium "
                             "(Drake Linearize) and print its eigenvalues")
    parser.add_argument("--json", action="store_true", help="print one JSON object (no progress bar)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    disturbance_flags.add_disturbance_arguments(parser)
    parser.set_defaults(func=run)


# The library's argument names and their flags: SweepSpec and run_sweep check each value once, under
# its name; inside checks.flag_names the message names the flag.
FLAGS = {"vary": "--vary", "samples": "--samples", "seed": "--seed", "duration": "--duration",
         "threshold": "--threshold", "integrator": "--integrator", "accuracy": "--accuracy", "output": "--out",
         "workers": "--workers", "scheduler": "--scheduler", "connect_timeout": "--connect-timeout"}
INTEGER_FLAGS = ("samples", "seed", "workers")
NUMBER_FLAGS = ("duration", "threshold", "accuracy", "connect_timeout")


def _convert_numbers(args) -> None:
    """The numeric flags, converted from text in place (``--samples: expected an integer, got 'x'``); their
    bounds are checked by the library (SweepSpec, run_sweep), inside ``checks.flag_names(FLAGS)``."""
    for name in INTEGER_FLAGS + NUMBER_FLAGS:
        text = getattr(args, name)
        if text is not None:
            convert = checks.integer if name in INTEGER_FLAGS else checks.number
            setattr(args, name, convert(FLAGS[name], text, text=True))


def _scenario(args):
    scenario = resolve_scenario(args.scenario, args.method)
    disturbances = disturbance_flags.disturbances_from_args(args, scenario.disturbances)
    if disturbances is not scenario.disturbances:
        scenario = scenario.replace(disturbances=disturbances)
    return scenario


def _linearize(scenario, args) -> int:
    with checks.flag_names(FLAGS):
        report = stability.analyse(scenario, duration=args.duration)
    if args.json:
        print_json(report.to_dict())
    else:
        print("\n".join(report.describe()))
    return 0 if report.locally_asymptotically_stable else 1


def _figure_suffixes(args, fields) -> list[str]:
    """The figures the command writes next to --out: "noise" (--plot with camera_noise), "roa"."""
    noise = args.plot and "camera_noise" in fields
    roa = args.roa or (args.plot and "q0_perturbation" in fields)
    return [suffix for wanted, suffix in ((noise, "noise"), (roa, "roa")) if wanted]


def _figure_path(output: Path, suffix: str) -> Path:
    return output.with_name(f"{output.stem}_{suffix}.png")


def _figures(output: Path, suffixes: list[str]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after choosing the Agg backend: pyplot fixes it on import

    table = sweep.read_table(output)
    plots = {"noise": sweep.plot_noise_scaling, "roa": attraction.plot_region_of_attraction}
    written = []
    for suffix in suffixes:
        ax = plots[suffix](table)
        path = save_figure(ax.figure, _figure_path(output, suffix), dpi=120, bbox_inches="tight")
        plt.close(ax.figure)
        written.append(str(path))
    return written


def _spec(args, scenario):
    """The SweepSpec and output of the command line, the output locations checked (no cluster work)."""
    if not args.vary:
        raise CommandError("--vary: give at least one FIELD=RANGE (e.g. --vary q0_perturbation=0:0.5)")
    with checks.flag_names(FLAGS):
        spec = sweep.SweepSpec(scenario, args.vary, samples=args.samples, seed=args.seed, duration=args.duration,
                               threshold=args.threshold, integrator=args.integrator, accuracy=args.accuracy,
                               source=args.scenario)
    fields = {v.field for v in spec.vary}
    if args.roa and "q0_perturbation" not in fields:
        raise CommandError("--roa: needs --vary q0_perturbation=... (a sweep over initial conditions)")
    output = checks.output_file("--out", args.out or f"sweep_{scenario.name}.parquet", suffixes=store.SUFFIXES)
    for suffix in _figure_suffixes(args, fields):
        checks.output_file("--roa" if suffix == "roa" else "--plot", _figure_path(output, suffix))
    # run_sweep checks the rest (workers, scheduler, timeout, the store beside --out, sample scenarios)
    # before any work.
    return spec, output


def run(args) -> int:
    _convert_numbers(args)
    scenario = _scenario(args)
    if args.linearize:
        if args.vary:
            raise CommandError("--linearize: analyses one scenario; drop --vary")
        return _linearize(scenario, args)
    spec, output = _spec(args, scenario)
    fields = {v.field for v in spec.vary}
    progress = not (args.quiet or args.json)

    def terminate(signum, frame):  # SIGTERM: stop like Ctrl-C, keeping the finished rows
        raise KeyboardInterrupt

    kept = f"finished rows are kept in {store.database_path(output).name}"
    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        with checks.flag_names(FLAGS):
            report = sweep.run_sweep(spec, output, workers=args.workers, scheduler=args.scheduler,
                                     progress=progress, overwrite=args.overwrite,
                                     connect_timeout=args.connect_timeout)
    except KeyboardInterrupt:
        print(f"flexform sweep: interrupted; {kept}; rerun the same command to resume", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    for notice in report.notices:
        print(f"flexform sweep: warning: {notice}", file=sys.stderr)
    if report.interrupted:
        print(f"flexform sweep: interrupted after {report.done} of {report.total} samples; {kept} and {output}; "
              "rerun the same command to resume", file=sys.stderr)
        if args.json:
            print_json(report.to_dict())
        return 130
    table = sweep.read_table(output)
    out = report.to_dict()
    out.update(spec_id=spec.fingerprint, converged=int(table["converged"].sum()),
               diverged=int(table["diverged"].sum()), errors=int((table["error"].astype(str) != "").sum()))
    figures = _figures(output, _figure_suffixes(args, fields))
    out["figures"] = figures
    local = None
    if args.roa:  # the local picture at the base scenario's final equilibrium (its own duration)
        try:
            local = stability.analyse(scenario)
            out["linearization"] = local.to_dict()
        except ValueError as exc:
            out["linearization"] = {"skipped": str(exc)}
            print(f"flexform sweep: linearization skipped: {exc}", file=sys.stderr)
    if args.json:
        print_json(out)
    else:
        print(f"{output}: {report.total} samples ({report.reused} reused, {report.computed} computed now) in "
              f"{report.wall_seconds:.1f} s; converged {out['converged']}, diverged {out['diverged']}, "
              f"errors {out['errors']}; spec {spec.fingerprint}")
        for path in figures:
            print(f"wrote {path}")
        if local is not None:
            print("\n".join(local.describe()))
        if report.failed:
            print(f"{len(report.failed)} samples failed on the cluster (not written): rerun to retry them",
                  file=sys.stderr)
    return 1 if report.failed else 0
