"""``flexform diagram`` (the Drake diagram as Graphviz) and ``flexform draw`` (a picture of the formation)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flexform_drake.cli import CommandError
from flexform_drake.cli.common import add_scenario_argument, resolve_scenario
from flexform_drake.sim.diagram import IMPLEMENTATIONS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "diagram", help="write the assembled Drake diagram of a scenario as Graphviz (dot, svg, png)",
        description="Builds the scenario's formation diagram (build_formation_diagram) and writes "
                    "Drake's GetGraphvizString, with system ids renumbered so the text is reproducible. "
                    "svg/png need the Graphviz 'dot' program; the dot text needs nothing.")
    add_scenario_argument(p)
    p.add_argument("--format", choices=("dot", "svg", "png"), default=None,
                   help="output format (default: from the --out suffix, else dot)")
    p.add_argument("--max-depth", type=_depth, default=1, metavar="N",
                   help="levels of nested diagrams to expand: 0 = one block, 1 (default) = manipulators, "
                        "controllers, Lyapunov function and loggers as blocks, 'all' = everything")
    p.add_argument("--implementation", choices=IMPLEMENTATIONS, default="symbolic",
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
    d.add_argument("--duration", type=float, default=None, help="simulated time with --simulate (s)")
    d.add_argument("--reachable", action="store_true", help="draw the boundaries of the reachable sets W_i")
    d.set_defaults(func=run_draw)


def _depth(text: str) -> int | None:
    if text.strip().lower() in ("all", "none", "-1"):
        return None
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer or 'all', got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer or 'all', got {text!r}")
    return value


def run_diagram(args) -> int:
    from flexform_drake.viz.graphviz import GraphvizNotFoundError, diagram_graphviz, write_graphviz

    scenario = resolve_scenario(args.scenario, args.method)
    fmt = args.format
    if fmt is None:
        suffix = Path(args.out).suffix.lower().lstrip(".")
        fmt = {"gv": "dot"}.get(suffix, suffix) if suffix in ("dot", "gv", "svg", "png") else "dot"
    text = diagram_graphviz(scenario, max_depth=args.max_depth, implementation=args.implementation)
    if args.out == "-":
        if fmt != "dot":
            raise CommandError("--out - writes dot text only; give a file for svg/png")
        sys.stdout.write(text)
        return 0
    try:
        path = write_graphviz(text, args.out, fmt)
    except GraphvizNotFoundError as exc:
        raise CommandError(str(exc), 2) from None
    except RuntimeError as exc:
        raise CommandError(str(exc), 1) from None
    print(f"wrote {path} ({fmt}, {scenario.name})", file=sys.stderr)
    return 0


def run_draw(args) -> int:
    from flexform_drake.viz.drawing import save_formation_drawing

    scenario = resolve_scenario(args.scenario, args.method)
    suffix = Path(args.out).suffix.lower()
    if suffix not in (".png", ".svg", ".pdf"):
        raise CommandError(f"--out: expected a .png, .svg or .pdf file, got {args.out!r}")
    if args.duration is not None and not args.simulate:
        raise CommandError("--duration needs --simulate")
    result = None
    if args.simulate:
        from flexform_drake.sim.simulation import simulate

        result = simulate(scenario, duration=args.duration)
    save_formation_drawing(scenario, args.out, result, show_reachable=args.reachable)
    print(f"wrote {args.out} ({scenario.name}{', simulated' if result is not None else ''})", file=sys.stderr)
    return 0
