"""One picture of a formation: bases, arms, graph edges and the desired shape (matplotlib).

``draw_formation(scenario)`` shows the arms at q(0); given a SimulationResult it adds the
end-effector paths and the arms at the end (initial end-effectors ×, final ○, as the paper's
Figs. 5 and 8). The desired shape x* is drawn where it fits best onto the end-effectors shown
(``geometry.desired_shape``: rotation in SO(2) and translation for the distance method, the set S
of eq. (14); translation only for the displacement method).
"""

from __future__ import annotations

import numpy as np

from flexform_drake.model.formation import Method
from flexform_drake.model.state import positions
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.viz.geometry import arm_points, desired_shape, kind_label, reachable_outline

FIGSIZE = (10, 6)
PATH_SAMPLES = 500  # points per drawn end-effector path
INITIAL_STYLE = dict(linestyle="--", linewidth=1.5, alpha=0.55)
FINAL_STYLE = dict(linestyle="-", linewidth=2.5, alpha=1.0)
SHAPE_COLOR = "tab:purple"
EDGE_COLOR = "0.45"


def draw_formation(scenario: Scenario, result=None, ax=None, *, show_reachable: bool = False,
                   show_paths: bool = True, title: str | None = None):
    """Draws ``scenario`` (and, given a SimulationResult ``result``, how it ended) on ``ax``.

    Shows: the bases (black squares, labelled with the paper's number and kind); the arms at
    q(0) (dashed; end-effector ×); with ``result``, the end-effector paths and the arms at the
    final time (solid; end-effector ○); the graph edges between the end-effectors shown last
    (grey, numbered like the paper's edges); the best-fitted desired shape x* (green); with
    ``show_reachable``, the boundaries of the reachable sets W_i (dotted).

    Args:
        scenario: the Scenario (its q(0) is drawn).
        result: optional SimulationResult of this scenario.
        ax: matplotlib Axes (default: a new figure's).

    Returns:
        The Axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    if ax is None:
        _, ax = plt.subplots(figsize=FIGSIZE, layout="constrained")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ms = scenario.manipulators
    initial = [arm_points(m, m.q0) for m in ms]
    final = None
    if result is not None:
        if result.states.shape[1] != len(ms):
            raise ValueError(f"result: has {result.states.shape[1]} manipulators, the scenario {len(ms)}")
        final = [arm_points(m, positions(s)) for m, s in zip(ms, result.states[-1], strict=True)]
    shown = np.array([arm[2] for arm in (final or initial)])
    paths = None
    if result is not None and show_paths:
        # Implicit integrators take steps of seconds once the arms settle: draw the smooth resampling.
        resample = getattr(result, "resample", None)
        paths = (resample(PATH_SAMPLES) if resample is not None else result).x_end

    for i, m in enumerate(ms):
        c = colors[i % len(colors)]
        if show_reachable:
            for curve in reachable_outline(m):
                ax.plot(curve[:, 0], curve[:, 1], ":", color=c, linewidth=0.8, alpha=0.6)
        if result is not None and show_paths:
            path = paths[:, i]
            ax.plot(path[:, 0], path[:, 1], "-", color=c, linewidth=0.8, alpha=0.7)
        ax.plot(initial[i][:, 0], initial[i][:, 1], color=c, **INITIAL_STYLE)
        ax.plot(*initial[i][1], "o", color=c, markersize=3, alpha=0.55)
        ax.plot(*initial[i][2], "x", color=c, markersize=9, markeredgewidth=2)
        if final is not None:
            ax.plot(final[i][:, 0], final[i][:, 1], color=c, **FINAL_STYLE)
            ax.plot(*final[i][1], "o", color=c, markersize=4)
            ax.plot(*final[i][2], "o", color=c, markersize=9, markerfacecolor="none", markeredgewidth=2)
        ax.plot(*m.base, "s", color="black", markersize=9)
        ax.annotate(f"{i + 1} ({kind_label(m.kind)})", m.base, textcoords="offset points", xytext=(8, -14),
                    color=c, fontsize=9, fontweight="bold")

    for k, (i, j) in enumerate(scenario.graph.edges):
        a, b = shown[i], shown[j]
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color=EDGE_COLOR, linewidth=1.0, alpha=0.8, zorder=1)
        ax.annotate(str(k + 1), (a + b) / 2, color=EDGE_COLOR, fontsize=8, ha="center", va="center",
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))

    shape = desired_shape(scenario, shown)
    for i, j in scenario.graph.edges:
        ax.plot(*shape[[i, j]].T, "-", color=SHAPE_COLOR, linewidth=5, alpha=0.25, solid_capstyle="round", zorder=0)
    ax.plot(shape[:, 0], shape[:, 1], "*", color=SHAPE_COLOR, markersize=11, alpha=0.8, linestyle="none")

    handles = [Line2D([], [], marker="s", color="black", linestyle="none", label="base"),
               Line2D([], [], color="0.3", marker="x", label="arm at q(0), end-effector ×", **INITIAL_STYLE)]
    if final is not None:
        handles.append(Line2D([], [], color="0.3", marker="o", markerfacecolor="none",
                              label=f"arm at t = {result.times[-1]:g} s, end-effector ○", **FINAL_STYLE))
        if show_paths:
            handles.append(Line2D([], [], color="0.3", linewidth=0.8, label="end-effector path"))
    fit = "rotation + translation" if scenario.method is Method.DISTANCE else "translation"
    handles += [Line2D([], [], color=EDGE_COLOR, label="graph edge k (between end-effectors)"),
                Line2D([], [], color=SHAPE_COLOR, linewidth=5, alpha=0.35, marker="*", markersize=11,
                       label=f"desired shape x* (best fit: {fit})")]
    if show_reachable:
        handles.append(Line2D([], [], color="0.3", linestyle=":", label="boundary of reachable set W_i"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, framealpha=0.9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.grid(True, alpha=0.3)
    ax.set_title(title if title is not None else f"{scenario.name} ({scenario.method.value})")
    return ax


def save_formation_drawing(scenario: Scenario, path, result=None, **kwargs):
    """Draws the formation (``draw_formation``) into a new figure saved at ``path``; returns the path."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=FIGSIZE, layout="constrained")
    try:
        draw_formation(scenario, result, ax, **kwargs)
        fig.savefig(path, dpi=150)
    finally:
        plt.close(fig)
    return path
