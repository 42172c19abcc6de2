"""Fig. 2 drawn from the certificate: the projection of S_W onto the (x̂_1X, x̂_1Y) plane, with the samples.

``plot_certified(result, certificate)`` draws one panel of ``reachable_figure.plot_projection`` (x̂_1 of
the multistart's solutions, the boundary of W_1) and over it, in red, what the pose-space certificate
(``analysis.pose``) proved: the certified shapes of a finite S_W as points, the branches of a curve over
their certified theta-intervals as curves, a region as the area its arcs sweep, nothing for an empty
S_W. Curves and regions are traced in floating point inside the certified intervals (the interval ends
and the number of branches are the certificate's); the samples drawn over them show that they lie on it.
A joint-space certificate (``analysis.certify``) is drawn as the rectangles that enclose x̂_1 over its
certified boxes. ``figure_2_certified`` puts the panels on a grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from flexform_drake.analysis.intervals import precision
from flexform_drake.analysis.pose_equations import positions_float
from flexform_drake.analysis.pose_families import enumerate_families
from flexform_drake.analysis.pose_geometry import reachable_sets
from flexform_drake.analysis.pose_pinning import anchored
from flexform_drake.model.formation import Method
from flexform_drake.viz import style
from flexform_drake.viz.reachable_figure import plot_projection

MIN_DRAWN = 0.02  # m: rectangles narrower than this are drawn as markers too (they would be invisible)
THETA_SAMPLES = 300  # per certified interval
PHI_SAMPLES = 2880  # phi grid for the float tracing of branches and arcs
RED = "tab:red"


def _short_status(cert) -> str:
    """The certificate in a few words (the full text is ``Certificate.summary``)."""
    if cert.status == "empty":
        return "certified empty"
    if cert.status == "finite":
        return f"certified: exactly {cert.num_joint_solutions} joint solutions, {cert.num_shapes} shapes"
    if cert.status in ("curve", "manifold"):
        kind = "curve" if cert.dimension == 1 else f"region (dimension {cert.dimension})"
        return f"certified {kind}"
    return "unresolved"


def _family_geometry(scenario, label):
    """(points (N, 2), sets, anchor, under, fa) of the family ``label`` (a float template)."""
    with precision(128):
        sets = reachable_sets(scenario)
    search = enumerate_families(scenario.x_star, scenario.graph.edges, sets,
                                distance=scenario.method is Method.DISTANCE)
    (template,) = [t for t in search.templates if t.label == label]
    under = anchored([i for i, s in enumerate(sets) if s.is_circle])  # the certificate's anchor first
    fa = [i for i, s in enumerate(sets) if not s.is_circle]
    return template.points_float, sets, under[0], under, fa


def _inside(x, sets, fa) -> np.ndarray:
    """Which poses put every fully actuated arm inside its annulus; x: (..., N, 2)."""
    ok = np.ones(x.shape[:-2], dtype=bool)
    for j in fa:
        rho = np.linalg.norm(x[..., j, :] - sets[j].centre_float, axis=-1)
        lo, hi = sets[j].radii_float
        ok &= (rho >= lo) & (rho <= hi)
    return ok


def _branches_at(points, sets, anchor, u, fa, theta) -> np.ndarray:
    """phi of the branches of q_u = r_u^2 at theta (float: sign changes on a grid, then secant steps),
    fully actuated arms inside, sorted."""
    phi = np.linspace(-math.pi, math.pi, PHI_SAMPLES + 1)

    def g(p):
        x = positions_float(points, sets, anchor, np.full_like(p, theta), p)
        return np.sum((x[..., u, :] - sets[u].centre_float) ** 2, axis=-1) - sets[u].radii_float[1] ** 2

    v = g(phi)
    k = np.flatnonzero(np.sign(v[:-1]) != np.sign(v[1:]))
    a, b, fa_, fb = phi[k], phi[k + 1], v[k], v[k + 1]
    for _ in range(30):  # regula falsi: stays in the bracket
        c = b - fb * (b - a) / (fb - fa_)
        fc = g(c)
        left = np.sign(fc) == np.sign(fa_)
        a, fa_ = np.where(left, c, a), np.where(left, fc, fa_)
        b, fb = np.where(left, b, c), np.where(left, fb, fc)
    roots = 0.5 * (a + b)
    x = positions_float(points, sets, anchor, np.full_like(roots, theta), roots)
    return np.sort(roots[_inside(x, sets, fa)])


def _trace(scenario, family):
    """x̂_1 of S_W of one family: a list of (M, 2) curves, or an (M, 2) cloud for a region."""
    points, sets, anchor, under, fa = _family_geometry(scenario, family.label)
    if family.sweep_variable == "phi":  # displacement, arcs of phi at theta = 0
        curves = []
        for (lo, hi), _ in family.branches:
            phi = np.linspace(lo[1], hi[0], THETA_SAMPLES)
            curves.append(positions_float(points, sets, anchor, np.zeros_like(phi), phi)[:, 0, :])
        return curves, None
    if len(under) == 2:  # a curve: the k-th branch of each interval joined across theta
        curves = []
        for (lo, hi), count in family.branches:
            thetas = np.linspace(lo[1], hi[0], THETA_SAMPLES + 2)[1:-1]
            tracks: list = []  # each branch followed by continuity in phi (mod 2 pi)
            for t in thetas:
                roots = list(_branches_at(points, sets, anchor, under[1], fa, t))
                if len(roots) != count:
                    continue
                if not tracks:
                    tracks = [[(t, r)] for r in roots]
                    continue
                for track in tracks:
                    k = min(range(len(roots)), key=lambda j: abs(math.remainder(roots[j] - track[-1][1], 2 * math.pi)))
                    track.append((t, roots.pop(k)))
            for track in tracks:
                t_k, p_k = np.array(track).T
                curves.append(positions_float(points, sets, anchor, t_k, p_k)[:, 0, :])
        return curves, None
    clouds = []  # a region: the poses of a (theta, phi) grid inside every annulus
    for (lo, hi), _ in family.branches:
        t, p = np.meshgrid(np.linspace(lo[1], hi[0], THETA_SAMPLES), np.linspace(-math.pi, math.pi, 720))
        x = positions_float(points, sets, anchor, t.ravel(), p.ravel())
        clouds.append(x[_inside(x, sets, fa)][:, 0, :])
    return [], np.concatenate(clouds) if clouds else np.zeros((0, 2))


def plot_certified(result, certificate, ax=None):
    """One Fig. 2 panel: the samples of ``result`` and the certified projection of S_W; returns the Axes.

    Args:
        result: a ReachableResult (the samples). certificate: a ``Certificate`` of the same scenario.
        ax: matplotlib Axes (default: a new figure's).
    """
    from matplotlib.patches import Rectangle

    if ax is None:
        _, ax = style.subplots()
    plot_projection(result, ax, title=f"{result.scenario.name}: {_short_status(certificate)}\n"
                                      f"samples: {result.classification.text}")
    if certificate.formulation == "pose":
        labelled = False
        for family in certificate.families:
            if not family.branches or family.status == "unresolved":
                continue
            curves, cloud = _trace(result.scenario, family)
            name = f"certified S_W ({family.label})"
            if cloud is not None:
                ax.scatter(cloud[:, 0], cloud[:, 1], s=0.4, color=RED, alpha=0.25, zorder=2, rasterized=True,
                           linewidths=0)
                if not labelled:  # a legend entry large enough to see
                    ax.scatter([], [], s=12, color=RED, alpha=0.5, label=name)
            for curve in curves:  # under the samples, wide enough to show them lying on it
                ax.plot(curve[:, 0], curve[:, 1], color=RED, linewidth=4, alpha=0.45, zorder=2,
                        solid_capstyle="round", label=name if not labelled else None)
                labelled = True
            labelled = labelled or cloud is not None
        for k, s in enumerate(certificate.shapes):
            (xlo, xhi), (ylo, yhi) = s.x_hat[0]
            ax.plot([0.5 * (xlo + xhi)], [0.5 * (ylo + yhi)], marker="o", markersize=11, markerfacecolor="none",
                    markeredgecolor=RED, markeredgewidth=1.5, linestyle="none", zorder=4,
                    label="certified shape" if k == 0 else None)
    else:
        boxes = list(certificate.solutions) + list(certificate.slice_points)
        for k, s in enumerate(boxes):
            (xlo, xhi), (ylo, yhi) = s.x_hat_box[0]
            ax.add_patch(Rectangle((xlo, ylo), xhi - xlo, yhi - ylo, fill=False, edgecolor=RED, linewidth=1.0,
                                   zorder=4, label="x̂_1 over a certified box" if k == 0 else None))
            if max(xhi - xlo, yhi - ylo) < MIN_DRAWN:
                ax.plot([0.5 * (xlo + xhi)], [0.5 * (ylo + yhi)], marker="s", markersize=9, markerfacecolor="none",
                        markeredgecolor=RED, zorder=4)
    if certificate.status == "empty":
        ax.text(0.5, 0.25, "certified empty", transform=ax.transAxes, ha="center", color=RED)
    ax.legend(fontsize=6, loc="upper left")
    return ax


def figure_2_certified(results: Sequence, certificates: Sequence):
    """Fig. 2 (one panel per result, 2 columns) with the certificates; returns the Figure."""
    import matplotlib.pyplot as plt

    cols = 2 if len(results) > 1 else 1
    rows = math.ceil(len(results) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 5.5 * rows), squeeze=False)
    for ax, r, c in zip(axes.flat, results, certificates):
        plot_certified(r, c, ax)
    for ax in list(axes.flat)[len(results):]:
        ax.set_visible(False)
    fig.suptitle(r"Projection of $\mathcal{S}_W$ on the $(\hat{x}_{1,X}, \hat{x}_{1,Y})$ plane: certified (red) "
                 "and sampled (blue)")
    fig.tight_layout()
    return fig
