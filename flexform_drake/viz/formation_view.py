"""The formation view of a formation diagram: plants, controllers and camera links as Graphviz text.

``formation_view(handles)`` takes the handles a factory returned (``FormationDiagram``: plants,
controllers, cameras, saturations) and reads the wiring from the built diagram's own connection
map, so what is drawn is what is connected. Every system from which a plant's input can be
reached is drawn too: what a user inserted into the loop or feeds the plants with (a push and an
Adder between controller_i and manipulator_i, a torque on ``external_torque``), placed beside its
arm and named in the caption as added. Systems that only read the loop (loggers, the Lyapunov
function, a user's sinks) are named in the caption, not drawn.

Layout: each arm's plant sits where its base is (scaled so neighbouring bases are
``ARM_SPACING`` inches apart) and its controller just clear of it (``NODE_BOX``), further out from
the team's centre; when bases nearly coincide the arms go on a ring in the order of their angle about
the centre. Nodes are pinned (``pos="x,y!"``) and laid out by ``neato``; ``size`` caps the page at
``PAGE_INCHES`` (larger teams are scaled down to fit).
"""

from __future__ import annotations

import html
import math

import numpy as np

from flexform_drake.viz.geometry import kind_label

ARM_SPACING = 3.0  # in, between the plants of the two closest bases
NODE_BOX = (2.1, 0.85)  # in, the clearance a node needs around its centre (width, height)
SIDE_OFFSET = 1.6  # in, plant -> camera, plant/controller midpoint -> saturation, sideways
MAX_SPAN = 13.0  # in; wider base layouts are scaled down, and crowded ones go on a ring
PORT_LABELS_UP_TO = 6  # camera links carry their input port's name for teams this small
PAGE_INCHES = (16.0, 12.0)  # 1536 x 1152 px at 96 dpi
_COLOURS = {"plant": "#dbe9f6", "controller": "#fde5cc", "camera": "#e3f1dc", "saturation": "#f3dede",
            "added": "#eeeeee"}


def _layout(bases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plant positions (N, 2) in inches and each arm's outward unit vector (N, 2)."""
    n = len(bases)
    centre = bases.mean(axis=0)
    rel = bases - centre
    span = float(np.ptp(bases, axis=0).max()) if n > 1 else 0.0
    gaps = [np.linalg.norm(bases[i] - bases[j]) for i in range(n) for j in range(i + 1, n)]
    nearest = min(gaps) if gaps else 0.0
    scale = ARM_SPACING / nearest if nearest > 0 else math.inf
    if n > 1 and (scale * span > MAX_SPAN or not math.isfinite(scale)):
        scale = MAX_SPAN / span if span > 0 else math.inf
        if not math.isfinite(scale) or scale * nearest < 0.8 * ARM_SPACING:  # crowded: a ring, in angular order
            order = np.argsort(np.arctan2(rel[:, 1], rel[:, 0]) if span > 0 else np.arange(n))
            radius = max(ARM_SPACING * n / (2 * math.pi), ARM_SPACING / 2)
            angles = np.empty(n)
            angles[order] = 2 * math.pi * np.arange(n) / n
            ring = radius * np.column_stack([np.cos(angles), np.sin(angles)])
            return ring, ring / radius
    pos = rel * (scale if n > 1 else 0.0)
    norms = np.linalg.norm(pos, axis=1, keepdims=True)
    outward = np.where(norms > 1e-9, pos / np.where(norms > 1e-9, norms, 1.0), [0.0, -1.0])
    return pos, outward


def _node(name: str, kind: str, detail: str, xy) -> str:
    label = f'<<b>{html.escape(name)}</b><br/><font point-size="9">{html.escape(detail)}</font>>'
    x, y = (float(v) for v in xy)  # neato reads pos in inches
    return (f'  "{name}" [label={label}, fillcolor="{_COLOURS[kind]}", pos="{x:.3f},{y:.3f}!", '
            f'tooltip="{html.escape(name)} ({kind})"];')


def _type_name(system) -> str:
    """The system's class without pydrake's template suffix (Adder_𝓣float𝓤 -> Adder)."""
    return type(system).__name__.split("_𝓣")[0]


def _edge_label(kinds, a, out_port, b, in_port) -> str:
    if in_port == "state":
        return "state"
    if kinds[b] == "plant" and in_port == "external_torque":
        return "τ_ext"
    if (kinds[b] == "plant" and in_port == "actuation") or (kinds[a] == "controller" and out_port == "actuation"):
        return "u"
    if kinds[a] in ("saturation", "controller") or kinds[b] == "saturation":
        return "u"
    return out_port


def _feeding_the_plants(diagram, plants, drawn) -> list:
    """(system, arm index) for every system not in ``drawn`` from which a plant input can be
    reached through the connections, each with the arm it first leads to, in a stable order."""
    feeders = {}  # id(destination) -> [source system]
    for (dst, _), (src, _) in diagram.connection_map().items():
        feeders.setdefault(id(dst), []).append(src)
    names = {p.get_name(): i for i, p in enumerate(plants)}
    arm, queue, found = {}, [(p, i) for i, p in enumerate(plants)], []
    while queue:
        system, i = queue.pop(0)
        for src in sorted(feeders.get(id(system), []), key=lambda s: s.get_name()):
            name = src.get_name()
            if name in names or name in arm:
                continue
            arm[name] = i
            queue.append((src, i))
            if name not in drawn:
                found.append((src, i))
    return found


def formation_view(handles) -> str:
    """Graphviz text of ``handles``' formation (see the module docstring).

    Args:
        handles: a FormationDiagram (``build_formation_diagram``) whose diagram is built, or any
            object with its attributes ``diagram``, ``scenario``, ``plants`` and ``controllers``
            (and optionally ``cameras``, ``saturations``), e.g. for a diagram built by hand.

    Returns:
        dot text (``layout=neato``); render with ``dot -Tsvg`` (the graph selects neato itself).
    """
    diagram = handles.diagram
    if diagram is None:
        raise ValueError("handles: the diagram is not built yet (call builder.Build() first)")
    scenario = handles.scenario
    bases = np.array([m.base for m in scenario.manipulators], dtype=float)
    pos, out = _layout(bases)
    side = np.column_stack([-out[:, 1], out[:, 0]])
    # Along the outward direction, far enough to clear the plant's box.
    reach = np.min(np.column_stack([NODE_BOX[0] / np.maximum(np.abs(out[:, 0]), 1e-9),
                                    NODE_BOX[1] / np.maximum(np.abs(out[:, 1]), 1e-9)]), axis=1)
    ctrl = pos + reach[:, None] * out
    kinds, lines = {}, []
    for i, (plant, controller, m) in enumerate(zip(handles.plants, handles.controllers, scenario.manipulators,
                                                   strict=True)):
        passive = ", ".join(f"q{i + 1},{j + 1}" for j in m.passive_joints)
        plant_detail = f"{kind_label(m.kind)} plant, eq. (5)" + (f"; passive {passive}" if passive else "")
        lines.append(_node(plant.get_name(), "plant", plant_detail, pos[i]))
        lines.append(_node(controller.get_name(), "controller", "controller, eq. (27)",
                           ctrl[i]))
        kinds[plant.get_name()], kinds[controller.get_name()] = "plant", "controller"
    arm_of = {p.get_name(): i for i, p in enumerate(handles.plants)}
    for camera in getattr(handles, "cameras", []) or []:
        if camera is None:
            continue
        j = next(arm_of[src.get_name()] for (dst, _), (src, _) in diagram.connection_map().items()
                 if dst.get_name() == camera.get_name())
        lines.append(_node(camera.get_name(), "camera", "camera (noise, rate, delay)", pos[j] + SIDE_OFFSET * side[j]))
        kinds[camera.get_name()] = "camera"
    controller_of = {c.get_name(): i for i, c in enumerate(handles.controllers)}
    for saturation in getattr(handles, "saturations", []) or []:
        i = next(controller_of[src.get_name()] for (dst, _), (src, _) in diagram.connection_map().items()
                 if dst.get_name() == saturation.get_name())
        xy = (pos[i] + ctrl[i]) / 2 - SIDE_OFFSET * side[i]
        lines.append(_node(saturation.get_name(), "saturation", "torque limit", xy))
        kinds[saturation.get_name()] = "saturation"

    added = _feeding_the_plants(diagram, handles.plants, kinds)
    for k, (system, i) in enumerate(added):
        xy = (pos[i] + ctrl[i]) / 2 + SIDE_OFFSET * (1 + sum(1 for _, j in added[:k] if j == i)) * side[i]
        lines.append(_node(system.get_name(), "added", f"added: {_type_name(system)}", xy))
        kinds[system.get_name()] = "added"

    edges = []
    for (dst, in_index), (src, out_index) in diagram.connection_map().items():
        a, b = src.get_name(), dst.get_name()
        if a not in kinds or b not in kinds:
            continue
        out_port, in_port = src.get_output_port(int(out_index)).get_name(), dst.get_input_port(int(in_index)).get_name()
        tip = html.escape(f"{a}.{out_port} -> {b}.{in_port}")
        if in_port.startswith("neighbour_"):  # a camera link along a graph edge
            style = 'style=dashed, color="#1f77b4"'
            if scenario.num_manipulators <= PORT_LABELS_UP_TO:
                style += f', headlabel="{html.escape(in_port)}"'
        elif kinds[a] == "plant" and kinds[b] == "camera":
            style = 'color="#1f77b4"'
        else:
            style = f'label="{html.escape(_edge_label(kinds, a, out_port, b, in_port))}"'
        edges.append(f'  "{a}" -> "{b}" [{style}, tooltip="{tip}"];')

    hidden = [s.get_name() for s in diagram.GetSystems() if s.get_name() not in kinds]
    loggers = [name for name in hidden if name.endswith("_logger")]
    others = [name for name in hidden if not name.endswith("_logger")]
    not_shown = ", ".join(others + ([f"{len(loggers)} loggers"] if loggers else [])) or "nothing"
    caption = "\\n".join([
        f"{diagram.get_name()}: formation view, {scenario.num_manipulators} manipulators, "
        f"{scenario.graph.num_edges} graph edges",
        "dashed: camera links (controller i reads neighbour j's x_j^end, x_j^mid)",
        *([f"added to the loop: {', '.join(system.get_name() for system, _ in added)}"] if added else []),
        f"not drawn: {not_shown} (flexform diagram --full)"])
    header = [f'digraph "{diagram.get_name()}" {{',
              f'  graph [layout=neato, splines=true, overlap=true, size="{PAGE_INCHES[0]:g},{PAGE_INCHES[1]:g}", '
              f'labelloc=t, fontname="Helvetica", fontsize=12, label="{html.escape(caption)}"];',
              '  node [shape=box, style="rounded,filled", fontname="Helvetica", fontsize=11, margin="0.08,0.04"];',
              '  edge [fontname="Helvetica", fontsize=8, arrowsize=0.7, labelfontsize=8, labelfontcolor="#1f77b4"];']
    return "\n".join(header + lines + sorted(edges) + ["}"]) + "\n"
