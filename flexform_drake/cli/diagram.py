"""``flexform diagram`` (the Drake diagram as Graphviz) and ``flexform draw`` (a picture of the formation)."""

from __future__ import annotations

import sys

from flexform_drake import checks
from flexform_drake.cli import CommandError
from flexform_drake.cli.common import add_scenario_argument, one_of, resolve_scenario
from flexform_drake.cli.output import atomic_path
from flexform_drake.sim.diagram import IMPLEMENTATIONS
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz.drawing import save_formation_drawing
from flexform_drake.viz.graphviz import (
    DEFAULT_MAX_DEPTH,
    FORMATS,
    GraphvizNotFoundError,
    diagram_graphviz,
    format_of,
    formation_graphviz,
    write_graphviz,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "diagram", help="write the scenario's Drake diagram as Graphviz (dot, svg, png, pdf)",
        description="Builds the scenario's formation diagram (build_formation_diagram) and writes its "
                    "formation view: plants and controllers placed by their bases, the camera links along the "
                    "graph's edges, cameras and saturations when disturbances add them; loggers and the "
                    "Lyapunov function are named in the caption. --full writes Drake's GetGraphvizString "
                    "instead (every system and port), with system ids renumbered so the text is reproducible. "
                    "svg/png/pdf need the Graphviz 'dot' program; the dot text needs nothing.")
    add_scenario_argument(p)
    p.add_argument("--format", metavar=one_of(FORMATS), default=None,
                   help="output format (default: from the --out suffix: .dot/.gv, .svg, .png, .pdf; dot without one)")
    p.add_argument("--full", action="store_true",
                   help="Drake's full view (every system, loggers included, every port) instead of the formation view")
    p.add_argument("--max-depth", default=None, metavar="N",
                   help="with --full: levels of nested diagrams to expand: 0 = one block, 1 (default) = "
                        "manipulators, controllers, Lyapunov function and loggers as blocks, 'all' = everything")
    p.add_argument("--implementation", metavar=one_of(IMPLEMENTATIONS), default="symbolic",
                   help="which systems to build (default: symbolic)")
    p.add_argument("--out", required=True, metavar="FILE", help="output file ('-' writes dot text to stdout)")
    p.set_defaults(func=run_diagram)

    d = subparsers.add_parser(
        "draw", help="draw the formation (bases, arms, graph edges, desired shape) as an image",
        description="Draws the arms at q(0), the graph edges and the best-fitted desired shape; with "
                    "--simulate also the end-effector paths and the arms at the end.")
    add_scenario_argument(d)
    d.add_argument("--out", required=True, metavar="FILE", help="image file (.png, .svg or .pdf)")
    d.add_argument("--simulate", action="store_true", help="simulate first and draw the final configuration too")
    d.add_argument("--duration", default=None, metavar="S", help="simulated time with --simulate (s)")
    d.add_argument("--reachable", action="store_true", help="draw the boundaries of the reachable sets W_i")
    d.set_defaults(func=run_draw)


def _max_depth(text: str | None) -> int | None:
    """--max-depth: a non-negative integer, or None for 'all' (and for DEFAULT_MAX_DEPTH when not given)."""
    if text is None:
        return DEFAULT_MAX_DEPTH
    if text.strip().lower() == "all":
        return None
    return checks.non_negative_int("--max-depth", text, text=True)


def run_diagram(args) -> int:
    checks.choice("--implementation", args.implementation, IMPLEMENTATIONS)
    if args.format is not None:
        checks.choice("--format", args.format, FORMATS)
    if args.max_depth is not None and not args.full:
        raise CommandError("--max-depth: only with --full (the formation view has one level)")
    depth = _max_depth(args.max_depth)
    fmt = args.format
    if fmt is None and args.out != "-":
        with checks.flag_names({"path": "--out"}):
            fmt = format_of(args.out)
    fmt = fmt or "dot"
    if args.out == "-" and fmt != "dot":
        raise CommandError(f"--out: '-' writes dot text only; give a file for svg/png/pdf, got --format {fmt}")
    if args.out != "-":
        checks.output_file("--out", args.out)  # before any work (cli.output)
    scenario = resolve_scenario(args.scenario, args.method)
    if args.full:
        text = diagram_graphviz(scenario, max_depth=depth, implementation=args.implementation)
    else:
        text = formation_graphviz(scenario, implementation=args.implementation)
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    try:
        with atomic_path(args.out) as tmp:  # renamed onto --out only once complete
            write_graphviz(text, tmp, fmt)
        path = args.out
    except GraphvizNotFoundError as exc:
        raise CommandError(str(exc), 2) from None
    except RuntimeError as exc:
        raise CommandError(str(exc), 1) from None
    view = "full Drake view" if args.full else "formation view"
    print(f"wrote {path} ({fmt}, {view}, {scenario.name})", file=sys.stderr)
    return 0


def run_draw(args) -> int:
    checks.output_file("--out", args.out, suffixes=(".png", ".svg", ".pdf"))  # before any work
    if args.duration is not None and not args.simulate:
        raise CommandError("--duration: needs --simulate")
    duration = None if args.duration is None else checks.duration(args.duration, "--duration", text=True)
    scenario = resolve_scenario(args.scenario, args.method)
    result = None
    if args.simulate:
        result = simulate(scenario, duration=duration)
    with atomic_path(args.out) as tmp:  # renamed onto --out only once complete
        save_formation_drawing(scenario, tmp, result, show_reachable=args.reachable)
    print(f"wrote {args.out} ({scenario.name}{', simulated' if result is not None else ''})", file=sys.stderr)
    return 0
