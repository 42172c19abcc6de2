"""Graphviz views of a formation diagram: the formation view, and Drake's full view made reproducible.

The formation view (``formation_graphviz``, what ``flexform diagram`` writes by default) is the
paper's closed loop as a block diagram: one plant and one controller per manipulator, placed where
the manipulator's base is, the loop state -> controller -> actuation -> plant of each arm, and the
camera links along the graph's edges (controller i reads neighbour j's x_j^end, x_j^mid, eq. (27));
cameras and torque saturations when disturbances add them. Loggers and the Lyapunov function are
bookkeeping: they are listed in the caption, not drawn. The layout is Graphviz's ``neato`` with the
nodes pinned (``pos="x,y!"``), so a team of 4-16 arms keeps its geometry and fits a page.

The full view (``diagram_graphviz``, ``flexform diagram --full``) is Drake's ``GetGraphvizString``.
Drake names Graphviz nodes and clusters after ``System::get_system_id()``, a counter global to the
process, so the same diagram gives different text depending on how many systems were built before
it (``digraph _96`` in one run, ``digraph _288`` in the next). ``canonical_graphviz`` renumbers
those ids in order of declaration and sorts runs of edge lines, which makes the text a function
of the diagram alone; the committed ``diagrams/*-full.dot`` files rely on it.

Rendering to SVG/PNG/PDF needs the Graphviz ``dot`` program; the .dot text needs nothing.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from flexform_drake import checks
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.viz.formation_view import formation_view

FORMATS = ("dot", "svg", "png", "pdf")
RENDERED = ("svg", "png", "pdf")
DEFAULT_MAX_DEPTH = 1
INSTALL_HINT = ("the Graphviz 'dot' program is not installed (Debian/Ubuntu: apt-get install graphviz; "
                "macOS: brew install graphviz; conda: conda install graphviz); use --format dot for the text")

# A Drake system id inside a structural line: "digraph _96", "cluster96diagram", "clusters96in",
# "s96", "s96in", "s96out", "s96:y0:e".
_ID = re.compile(r"(?<=digraph _)\d+|(?<=\bcluster)\d+(?=diagram|subsystems)|(?<=\bclusters)\d+(?=in\b|out\b)"
                 r"|(?<=\bs)\d+(?=in\b|out\b|:|\s|\[|$)")
_STRUCTURAL = re.compile(r"^(digraph _\d|subgraph clusters?\d|s\d+(in|out)?[\s:\[])")


class GraphvizNotFoundError(RuntimeError):
    """The ``dot`` program is missing; the message says how to install it."""


def canonical_graphviz(text: str) -> str:
    """``text`` with Drake's process-dependent system ids renumbered 0, 1, ... in order of declaration.

    Only structural lines (``digraph``, ``subgraph``, node and edge statements) are touched, never
    the HTML labels holding system and port names. Runs of consecutive edge statements are sorted,
    so the result does not depend on the order Drake keeps connections in memory.
    """
    lines = text.splitlines()
    numbering: dict[str, str] = {}
    for line in lines:  # declarations first: ids follow the order systems were added
        if _STRUCTURAL.match(line) and " -> " not in line:
            for old in _ID.findall(line):
                numbering.setdefault(old, str(len(numbering)))
    out, edges = [], []
    for line in lines:
        if _STRUCTURAL.match(line):
            line = _ID.sub(lambda m: numbering.setdefault(m.group(0), str(len(numbering))), line)
        if " -> " in line and _STRUCTURAL.match(line):
            edges.append(line)
            continue
        out.extend(sorted(edges))
        edges = []
        out.append(line)
    out.extend(sorted(edges))
    return "\n".join(out) + "\n"


def diagram_graphviz(scenario: Scenario, max_depth: int | None = DEFAULT_MAX_DEPTH,
                     implementation: str = "symbolic") -> str:
    """The Graphviz text of ``scenario``'s assembled diagram, reproducible (see ``canonical_graphviz``).

    Args:
        scenario: what to build with ``build_formation_diagram`` (with its loggers).
        max_depth: levels of nested diagrams to expand (0: the whole diagram as one block;
            1: manipulators, controllers, Lyapunov function and loggers as blocks; None: all).
        implementation: "symbolic" or "python", as in ``build_formation_diagram``.
    """
    diagram = build_formation_diagram(scenario, implementation=implementation).diagram
    return canonical_graphviz(diagram.GetGraphvizString(max_depth=max_depth))


def formation_graphviz(source, implementation: str = "symbolic") -> str:
    """The formation view (see the module docstring) as dot text.

    Args:
        source: a Scenario (its diagram is assembled with ``build_formation_diagram``), or the
            handles of a diagram already built: a FormationDiagram from ``add_formation`` (after
            ``handles.build``) or ``build_formation_diagram``, with whatever the caller added and
            rewired, or its compiled twin (drawn as the diagram it was compiled from).
        implementation: "symbolic" or "python", for a Scenario only.
    """
    if isinstance(source, Scenario):
        return formation_view(build_formation_diagram(source, implementation=implementation))
    handles = getattr(source, "source", source)  # a compiled twin draws the diagram it came from
    if not all(hasattr(handles, name) for name in ("diagram", "scenario", "plants", "controllers")):
        raise checks.CheckTypeError(f"source: expected a Scenario or a formation's handles (FormationDiagram), "
                                    f"got {checks.show(source)}")
    return formation_view(handles)


def dot_program() -> str | None:
    """Path of the Graphviz ``dot`` program, or None."""
    return shutil.which("dot")


def render(dot_text: str, fmt: str) -> bytes:
    """``dot_text`` rendered by Graphviz to ``fmt`` ("svg", "png" or "pdf"; ``dot -T<fmt>``).

    Raises:
        GraphvizNotFoundError: ``dot`` is not on PATH (one line saying how to install it).
        RuntimeError: ``dot`` failed (its first error line).
    """
    checks.choice("format", fmt, RENDERED)
    dot = dot_program()
    if dot is None:
        raise GraphvizNotFoundError(INSTALL_HINT)
    proc = subprocess.run([dot, f"-T{fmt}"], input=dot_text.encode("utf-8"), capture_output=True, timeout=120)
    if proc.returncode != 0:
        first = (proc.stderr.decode("utf-8", "replace").strip().splitlines() or ["(no message)"])[0]
        raise RuntimeError(f"dot -T{fmt} failed: {first}")
    return proc.stdout


def write_graphviz(dot_text: str, path: str | Path, fmt: str | None = None) -> Path:
    """Writes ``dot_text`` to ``path`` as dot, svg, png or pdf (default: ``format_of(path)``)."""
    path = Path(path)
    fmt = fmt or format_of(path)
    checks.choice("format", fmt, FORMATS)
    if fmt == "dot":
        path.write_text(dot_text, encoding="utf-8")
    else:
        path.write_bytes(render(dot_text, fmt))
    return path


def format_of(path: str | Path) -> str:
    """The output format a file name asks for: its suffix (.dot/.gv, .svg, .png, .pdf), dot without one.

    Raises:
        ValueError: any other suffix (a .jpg would otherwise receive dot text).
    """
    suffix = Path(path).suffix.lower().lstrip(".")
    if not suffix or suffix == "gv":
        return "dot"
    if suffix not in FORMATS:
        raise ValueError(f"path: cannot write {suffix!r} files; use .dot, .svg, .png or .pdf, got {str(path)!r}")
    return suffix


def write_paper_diagrams(directory: str | Path, svg: bool | None = None) -> list[Path]:
    """(Re)writes, for every paper scenario file ``<directory>/<name>.yaml`` as loaded now,
    ``<name>.dot`` (the formation view; also ``<name>.svg`` when ``dot`` exists, or ``svg=True``)
    and ``<name>-full.dot`` (Drake's view at ``DEFAULT_MAX_DEPTH``)."""
    from flexform_drake.scenario.files import load_scenario, paper_scenarios

    directory = Path(directory)
    svg = dot_program() is not None if svg is None else svg
    paths = []
    for name in paper_scenarios():
        scenario = load_scenario(directory / f"{name}.yaml")
        text = formation_graphviz(scenario)
        paths.append(write_graphviz(text, directory / f"{name}.dot"))
        if svg:
            paths.append(write_graphviz(text, directory / f"{name}.svg"))
        paths.append(write_graphviz(diagram_graphviz(scenario), directory / f"{name}-full.dot"))
    return paths
