"""The paper's Fig. 2: the projection of S_W onto the (x̂_1X, x̂_1Y) plane, from ``solve_reachable`` results.

``plot_projection(result)`` draws one panel: x̂_1 of every distinct solution found, the boundary
of W_1 (``geometry.reachable_outline``) and the base of manipulator 1; ``figure_2(results)``
puts one panel per result on a grid (the paper shows Cases 1-4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from flexform_drake.viz import style
from flexform_drake.viz.geometry import reachable_outline


def plot_projection(result, ax=None, title: str | None = None):
    """Scatter of x̂_1 over the distinct solutions (one panel of Fig. 2), with the outline of W_1.

    Args:
        result: a ReachableResult (``flexform_drake.analysis.reachable.solve_reachable``).
        ax: matplotlib Axes (default: a new pyplot figure's).
        title: panel title (default: the scenario's name and the classification).

    Returns:
        The Axes.
    """

    if ax is None:
        _, ax = style.subplots()
    m1 = result.scenario.manipulators[0]
    for k, curve in enumerate(reachable_outline(m1)):
        ax.plot(curve[:, 0], curve[:, 1], color="0.6", linestyle="--", linewidth=0.8,
                label=r"boundary of $\mathcal{W}_1$" if k == 0 else None)
    pts = result.x1_projection
    ax.scatter(pts[:, 0], pts[:, 1], s=5 if len(pts) > 50 else 30, color="tab:blue", zorder=3,
               label=r"$\hat{x}_1$ of solutions")
    ax.plot([m1.base[0]], [m1.base[1]], marker="s", color="k", linestyle="none", label=r"$x_1^{\mathrm{base}}$")
    if not len(pts):
        ax.text(0.5, 0.35, f"none found in {result.num_starts} starts", transform=ax.transAxes,
                ha="center", va="top")
    ax.set_xlabel(r"$\hat{x}^{\mathrm{end}}_{1,X}$ (m)")
    ax.set_ylabel(r"$\hat{x}^{\mathrm{end}}_{1,Y}$ (m)")
    ax.set_title(title or f"{result.scenario.name}: {result.classification.text}", fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return ax


def figure_2(results: Sequence):
    """The four-panel Fig. 2 (one panel per ReachableResult, 2 columns); returns the matplotlib Figure."""
    import matplotlib.pyplot as plt

    cols = 2 if len(results) > 1 else 1
    rows = math.ceil(len(results) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4.5 * rows), squeeze=False)
    for ax, r in zip(axes.flat, results, strict=False):
        plot_projection(r, ax)
    for ax in list(axes.flat)[len(results):]:
        ax.set_visible(False)
    fig.suptitle(r"Projection of $\mathcal{S}_W$ on the $(\hat{x}_{1,X}, \hat{x}_{1,Y})$ plane")
    fig.tight_layout()
    return fig
