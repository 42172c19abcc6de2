"""Fig. 2 with the certificate drawn over the sampled points (``analysis.certify``).

``plot_certified(result, certificate)`` draws one panel of ``reachable_figure.plot_projection`` (x̂_1 of
the multistart's solutions, the boundary of W_1) and over it, in red, the rectangle that encloses x̂_1
over each certified box: for a finite S_W the box in which the solution is the only one, for a curve
the certified slice points. The panel title gives the certified status. ``figure_2_certified`` puts
the panels on a grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from flexform_drake.viz import style
from flexform_drake.viz.reachable_figure import plot_projection

MIN_DRAWN = 0.02  # m: rectangles narrower than this are drawn as markers too (they would be invisible)


def _short_status(cert) -> str:
    """The certificate in a few words (the full text is ``Certificate.summary``)."""
    if cert.status == "empty":
        return "certified empty"
    if cert.status == "finite":
        return f"certified: exactly {cert.num_joint_solutions} joint solutions, {cert.num_shapes} shapes"
    if cert.status in ("curve", "manifold"):
        return f"certified smooth {cert.status} (dimension {cert.dimension})"
    found = f"; {len(cert.slice_points)} certified slice points" if cert.slice_points else ""
    return f"unresolved within {cert.budget_seconds:g} s CPU{found}"


def plot_certified(result, certificate, ax=None):
    """One Fig. 2 panel with the certified boxes' x̂_1 enclosures; returns the Axes.

    Args:
        result: a ReachableResult (the samples). certificate: a ``certify.Certificate`` of the same scenario.
        ax: matplotlib Axes (default: a new figure's).
    """
    from matplotlib.patches import Rectangle

    if ax is None:
        _, ax = style.subplots()
    plot_projection(result, ax, title=f"{result.scenario.name}: {result.classification.text}\n"
                                      f"{_short_status(certificate)}")
    boxes = list(certificate.solutions) + list(certificate.slice_points)
    label = "x̂_1 over a certified box" if certificate.solutions else "x̂_1 over a certified slice point's box"
    for k, s in enumerate(boxes):
        (xlo, xhi), (ylo, yhi) = s.x_hat_box[0]
        ax.add_patch(Rectangle((xlo, ylo), xhi - xlo, yhi - ylo, fill=False, edgecolor="tab:red", linewidth=1.0,
                               zorder=4, label=label if k == 0 else None))
        if max(xhi - xlo, yhi - ylo) < MIN_DRAWN:
            ax.plot([0.5 * (xlo + xhi)], [0.5 * (ylo + yhi)], marker="s", markersize=9, markerfacecolor="none",
                    markeredgecolor="tab:red", zorder=4)
    if certificate.status == "empty":
        ax.text(0.5, 0.25, "certified empty", transform=ax.transAxes, ha="center", color="tab:red")
    ax.legend(fontsize=6, loc="upper left")
    return ax


def figure_2_certified(results: Sequence, certificates: Sequence):
    """Fig. 2 (one panel per result, 2 columns) with the certificates; returns the Figure."""
    import matplotlib.pyplot as plt

    cols = 2 if len(results) > 1 else 1
    rows = math.ceil(len(results) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 5 * rows), squeeze=False)
    for ax, r, c in zip(axes.flat, results, certificates):
        plot_certified(r, c, ax)
    for ax in list(axes.flat)[len(results):]:
        ax.set_visible(False)
    fig.suptitle(r"Projection of $\mathcal{S}_W$ on the $(\hat{x}_{1,X}, \hat{x}_{1,Y})$ plane, with certified boxes")
    fig.tight_layout()
    return fig
