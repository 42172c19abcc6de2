"""The paper's Section 4 figures from a SimulationResult (Figs. 5-7) and U(t) on a log scale.

Every function takes a ``SimulationResult`` and returns a ``matplotlib.figure.Figure`` built
without pyplot, so it works under any backend (Agg on a headless machine) and leaves no global
figure state behind; ``save_figures`` writes all of them as PNG, PDF or SVG. Labels use the paper's
1-based numbering: manipulator i, joint q_{i,j}, edge e_{i,j}. Every figure is readable at its own
size: no label is clipped by the figure's edge and no two labels overlap (tests/test_figures_layout.py).

The time-series figures end at ``t_max``: by default the settling window (``settling_window``): the
first time after which every formation error |e_k| of eq. (24) stays below the convergence threshold
CONVERGED_FORMATION_ERROR, times SETTLE_MARGIN, at most the run's end; the whole run when it never
settles. ``titles=False`` drops every title (for a paper's own captions).

Figures:
    plot_trajectories     Fig. 5: end-effector paths, × at x^end(0), ○ at x^end(t_f), bases,
                          arms at t = 0 and t_f, the graph's edges at t_f and the desired shape
                          fitted to the final positions.
    plot_distance_errors  Fig. 6: ||x_i^end - x_j^end|| - d_k per edge (linear and |.| on a log
                          scale); for the displacement method also ||z_k - z_k*|| per edge.
    plot_joints           Fig. 7: q_i and q̇_i per manipulator, passive joints dashed.
    plot_lyapunov         U(t) of eq. (29) and its three terms on a log scale, and the energy
                          balance U + Σ W_i - U(0) of eq. (31) (integration error).
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from flexform_drake import checks
from flexform_drake.model.formation import Method
from flexform_drake.sim.result import CONVERGED_FORMATION_ERROR, SimulationResult
from flexform_drake.sweep.outcome import settling_time
from flexform_drake.systems.lyapunov import lyapunov_terms
from flexform_drake.viz.geometry import arm_points, desired_shape, manipulator_label
from flexform_drake.viz.style import FIGURE_FORMATS

# File-name suffix -> figure function; ``save_figures`` writes them in this order.
FIGURES = ("trajectories", "distance_errors", "joints", "lyapunov")
DPI = 150
# The time-series figures are drawn from uniform samples (see ``make_figures``): one every
# SAMPLE_SPACING seconds (the paper cases' transients oscillate with periods of 1-2 s), at least
# MIN_SAMPLES and at most MAX_SAMPLES.
SAMPLE_SPACING = 0.05
MIN_SAMPLES, MAX_SAMPLES = 1000, 20001
# The settling window is this many times the settling time (room to see the errors stay small).
SETTLE_MARGIN = 1.25


def _colour(i: int) -> str:
    return f"C{i % 10}"


def _edge_label(i: int, j: int) -> str:
    return f"$e_{{{i + 1},{j + 1}}}$"


def _title(result, what: str, sep: str = ": ") -> str:
    sc = result.scenario
    return f"{sc.name} ({sc.method.value}-based){sep}{what}"


def _titles(fig, suptitle: str, axes_titles=(), show: bool = True) -> None:
    """The figure's title and its panels' (``axes_titles``: (Axes, text) pairs), unless ``show`` is False."""
    if not show:
        return
    fig.suptitle(suptitle)
    for ax, text in axes_titles:
        ax.set_title(text)


def _end(result, t_max) -> float:
    return float(result.times[-1]) if t_max is None else float(t_max)


def _manipulator_label(result, i: int) -> str:
    return manipulator_label(i, result.scenario.manipulators[i])


def _monitor_text(result) -> str:
    """The monitor verdict as one short line (a MonitorVerdict or, from older results, a string)."""
    verdict = result.monitor
    message = getattr(verdict, "message", None)
    if message is None:
        return str(verdict)
    return verdict.status if verdict.status == "ok" else f"{verdict.status}: {message}"


def plot_trajectories(result, *, titles: bool = True) -> Figure:
    """Fig. 5: end-effector trajectories in the X-Y plane (m), over the whole run."""
    sc = result.scenario
    x_end = result.x_end
    fig = Figure(figsize=(7.5, 6.5), layout="constrained")
    ax = fig.add_subplot()
    # Where x* would sit had the team reached it from its final positions (the set S of eq. (14)).
    desired = desired_shape(sc, x_end[-1])
    for k, (i, j) in enumerate(sc.graph.edges):
        ax.plot(*desired[[i, j]].T, color="0.55", lw=5, alpha=0.35, solid_capstyle="round",
                label="desired shape (fitted to final)" if k == 0 else None)
    for k, (i, j) in enumerate(sc.graph.edges):
        ax.plot(*x_end[-1, [i, j]].T, color="k", lw=1.0, ls="--",
                label="formation graph at $t_f$" if k == 0 else None)
    for i, m in enumerate(sc.manipulators):
        c = _colour(i)
        for row, style in ((0, dict(ls=":", alpha=0.45)), (-1, dict(ls="-", alpha=0.6))):
            arm = arm_points(m, result.q[row, i])
            ax.plot(*arm.T, color=c, lw=2.5, marker="o", ms=3, **style)
        ax.plot(*x_end[:, i].T, color=c, lw=1.5, label=_manipulator_label(result, i))
        ax.plot(*x_end[0, i], marker="x", color=c, ms=10, mew=2.5, ls="none")
        ax.plot(*x_end[-1, i], marker="o", mfc="none", color=c, ms=11, mew=2.0, ls="none")
        ax.plot(*m.base, marker="s", color="k", ms=8, ls="none")
        ax.annotate(f"{i + 1}", m.base, xytext=(6, 6), textcoords="offset points", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], marker="x", color="k", ls="none", ms=8, mew=2),
                Line2D([], [], marker="o", mfc="none", color="k", ls="none", ms=8),
                Line2D([], [], marker="s", color="k", ls="none", ms=7),
                Line2D([], [], color="k", ls=":", lw=2, alpha=0.5),
                Line2D([], [], color="k", ls="-", lw=2, alpha=0.6)]
    labels += ["initial $x^{end}(0)$", "final $x^{end}(t_f)$", "base", "arm at $t=0$", "arm at $t_f$"]
    ax.legend(handles, labels, loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    ax.margins(0.06)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.grid(True, alpha=0.3)
    _titles(fig, _title(result, f"end-effector trajectories from t = 0 (×) to {result.times[-1]:g} s (○)", "\n"),
            show=titles)
    return fig


def _positive(values: np.ndarray) -> np.ndarray:
    """|values| with exact zeros hidden (they have no place on a log axis)."""
    a = np.abs(np.asarray(values, dtype=float))
    return np.where(a > 0, a, np.nan)


def _error_panels(fig, axes, times, errors, edges, ylabel: str, colours, t_end: float) -> None:
    lin, log = axes
    for k, (i, j) in enumerate(edges):
        lin.plot(times, errors[:, k], color=colours[k], lw=1.4, label=_edge_label(i, j))
        log.semilogy(times, _positive(errors[:, k]), color=colours[k], lw=1.2, label=_edge_label(i, j))
    lin.axhline(0.0, color="k", lw=0.6)
    lin.set_ylabel(f"{ylabel} (m)")
    log.set_ylabel(f"|{ylabel}| (m)")
    log.set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlim(times[0], t_end)
    lin.legend(ncols=min(len(edges), 5), fontsize=8, loc="upper right")


def plot_distance_errors(result, *, t_max: float | None = None, titles: bool = True) -> Figure:
    """Fig. 6: inner-distance errors ||x_i^end - x_j^end|| - d_k per edge (m) over time.

    Two rows: the errors, and their magnitudes on a log scale (convergence rate). For the
    displacement method a second column shows ||(x_i - x_j) - (x_i* - x_j*)|| per edge.
    """
    sc = result.scenario
    edges = sc.graph.edges
    colours = [f"C{k % 10}" for k in range(len(edges))]
    displacement = sc.method is Method.DISPLACEMENT
    cols = 2 if displacement else 1
    fig = Figure(figsize=(7.5 * cols if displacement else 8, 6.5), layout="constrained")
    axes = fig.subplots(2, cols, sharex=True, squeeze=False)
    t = result.times
    end = _end(result, t_max)
    _error_panels(fig, axes[:, 0], t, result.distance_errors(), edges, r"$\|x_i-x_j\|-d_k$", colours, end)
    panels = [(axes[0, 0], "inner-distance errors")]
    if displacement:
        e = result.formation_errors().reshape(len(t), len(edges), 2)
        _error_panels(fig, axes[:, 1], t, np.linalg.norm(e, axis=2), edges, r"$\|z_k-z_k^*\|$", colours, end)
        panels.append((axes[0, 1], "displacement errors"))
    _titles(fig, _title(result, "formation errors of the actual end-effectors"), panels, titles)
    return fig


def plot_joints(result, *, t_max: float | None = None, titles: bool = True) -> Figure:
    """Fig. 7: joint angles q_{i,j} (rad) and velocities q̇_{i,j} (rad/s), one row per manipulator."""
    sc = result.scenario
    n = sc.num_manipulators
    fig = Figure(figsize=(10, 1.9 * n + 1.0), layout="constrained")
    axes = fig.subplots(n, 2, sharex=True, squeeze=False)
    t = result.times
    for i, m in enumerate(sc.manipulators):
        for j in (0, 1):
            passive = j in m.passive_joints
            style = dict(color=f"C{j}", ls="--" if passive else "-", lw=1.6 if passive else 1.3)
            note = " (passive)" if passive else ""
            axes[i, 0].plot(t, result.q[:, i, j], label=f"$q_{{{i + 1},{j + 1}}}$" + note, **style)
            axes[i, 1].plot(t, result.v[:, i, j], label=rf"$\dot q_{{{i + 1},{j + 1}}}$" + note, **style)
        axes[i, 0].set_ylabel(f"{_manipulator_label(result, i)}\nangle (rad)", fontsize=9)
        axes[i, 1].set_ylabel("velocity (rad/s)", fontsize=9)
        for ax in axes[i]:
            ax.axhline(0.0, color="k", lw=0.5)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
        ax.set_xlim(t[0], _end(result, t_max))
    _titles(fig, _title(result, "joint angles and velocities"),
            [(axes[0, 0], "joint angles"), (axes[0, 1], "joint angular velocities")], titles)
    return fig


def lyapunov_components(result) -> np.ndarray:
    """(T, 3) terms of U, eq. (29): V(e) of the virtual end-effectors, ½ q̇^T M q̇, ½ K q_u² (J)."""
    return np.array([[float(v) for v in lyapunov_terms(result.scenario, row)] for row in result.states])


def plot_lyapunov(result, *, t_max: float | None = None, titles: bool = True) -> Figure:
    """U(t) of eq. (29) on a log scale (J), with its formation, kinetic and passive-spring terms.

    A second panel shows the energy balance of eq. (31): U(t) + Σ_i W_i(t) stays U(0), where W_i
    is controller i's dissipated energy ∫ k_D |q̇_i^a|² dt, so |U + ΣW - U(0)| / U(0) measures
    the integration error of the run.
    """
    terms = lyapunov_components(result)
    t = result.times
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    ax, drift_ax = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    ax.semilogy(t, _positive(result.U), color="k", lw=2.0, label="$U$, eq. (29)")
    labels = (r"$V(e)$, virtual springs, eq. (25)", r"$\frac{1}{2}\dot q^T M \dot q$, kinetic",
              r"$\frac{1}{2} K q_u^2$, passive joints")
    for k, label in enumerate(labels):
        if k == 2 and result.scenario.num_underactuated == 0:
            continue
        ax.semilogy(t, _positive(terms[:, k]), lw=1.1, ls="--", color=f"C{k}", label=label)
    ax.set_ylabel("energy (J)")
    ax.legend(fontsize=9, loc="upper right")
    note = (f"$U(0)$ = {result.U[0]:.4g} J, $U(t_f)$ = {result.U[-1]:.3g} J, "
            f"largest rise {result.max_U_rise:.2g} J, monitor: {_monitor_text(result)[:60]}")
    ax.text(0.01, 0.01, note, transform=ax.transAxes, fontsize=8, va="bottom")
    _titles(fig, _title(result, "Lyapunov function U of eq. (29)"), show=titles)
    drift = np.abs(result.energy_balance - result.U[0]) / abs(result.U[0]) if result.U[0] else np.zeros_like(t)
    drift_ax.semilogy(t, _positive(drift), color="C4", lw=1.2)
    drift_ax.set_ylabel("$|U+\\sum W_i-U(0)|/U(0)$", fontsize=9)
    drift_ax.set_xlabel("time (s)")
    drift_ax.text(0.99, 0.05, f"energy balance, eq. (31); integrator {result.integrator}, "
                  f"accuracy {result.accuracy:g}", transform=drift_ax.transAxes, fontsize=8, va="bottom", ha="right")
    for a in (ax, drift_ax):
        a.set_xlim(t[0], _end(result, t_max))
        a.grid(True, which="both", alpha=0.3)
    return fig


_PLOTTERS = {"trajectories": plot_trajectories, "distance_errors": plot_distance_errors,
             "joints": plot_joints, "lyapunov": plot_lyapunov}


def safe_file_stem(name: str) -> str:
    """``name`` with anything but letters, digits, '_', '.' and '-' replaced, for file names."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("._") or "scenario"


def figure_stem(result) -> str:
    """The scenario name made safe for a file name."""
    return safe_file_stem(result.scenario.name)


def auto_samples(result, t_max: float | None = None) -> int:
    """Uniform samples for ``result``'s time-series figures up to ``t_max``: one per SAMPLE_SPACING seconds, clipped."""
    span = _end(result, t_max) - float(result.times[0])
    return int(np.clip(math.ceil(span / SAMPLE_SPACING) + 1, MIN_SAMPLES, MAX_SAMPLES))


def settling_window(result) -> float:
    """The default end of the time axes (s): SETTLE_MARGIN x the settling time, at most the run's end.

    The settling time is the first logged time after which every |e_k| of eq. (24) stays below
    CONVERGED_FORMATION_ERROR (``sweep.outcome.settling_time``).

    The whole run when it has not settled, or settled at its first sample.
    """
    end = float(result.times[-1])
    errors = np.max(np.abs(result.formation_errors()), axis=1)
    settled = settling_time(result.times, errors, CONVERGED_FORMATION_ERROR)  # the sweep's rule
    if not settled > result.times[0]:  # NaN: not settled; or settled from the start
        return end
    return min(end, SETTLE_MARGIN * settled)


def window(result, t_max: float):
    """``result``'s logged samples up to the first one at or after ``t_max`` (the figures clip the axes there)."""
    k = min(int(np.searchsorted(result.times, t_max, side="left")) + 1, len(result.times))
    return dataclasses.replace(result, times=result.times[:k], states=result.states[:k],
                               dissipated=result.dissipated[:k])


def _t_max(result, t_max) -> float:
    if isinstance(t_max, str) and t_max == "auto":
        return settling_window(result)
    if t_max is None:
        return float(result.times[-1])
    return min(checks.positive("t_max", t_max, unit="s"), float(result.times[-1]))  # a time, "auto" or None


def make_figures(result, *, samples: int | str | None = "auto", t_max: float | str | None = "auto",
                 titles: bool = True) -> dict[str, Figure]:
    """Every figure of FIGURES, by name.

    Args:
        result: a SimulationResult.
        samples: the trajectory, error and joint figures are drawn from ``result.resample(samples)``
            (uniform times, dense output or a spline through the steps), since the integrator's
            steps grow to seconds once the arms settle; "auto": ``auto_samples(result)``; None
            draws the logged steps. The Lyapunov figure always uses the logged steps: U is checked
            there, and an interpolant of the states need not keep U monotone between steps.
        t_max: end of the time axes (s, at most the run's end); "auto": ``settling_window(result)``;
            None: the run's end. The trajectory figure always shows the whole run.
        titles: draw the figures' and panels' titles.
    """
    checks.instance("result", result, SimulationResult, "a SimulationResult")
    titles = checks.flag("titles", titles)
    end = _t_max(result, t_max)
    logged = window(result, end)
    if samples == "auto":
        samples = auto_samples(result, end)
    resampled = samples is not None and len(result.times) > 1
    whole = result.resample(samples) if resampled else result
    timed = result.resample(times=np.linspace(result.times[0], end, samples)) if resampled else logged
    out = {"trajectories": plot_trajectories(whole, titles=titles)}
    for name in FIGURES[1:]:
        out[name] = _PLOTTERS[name](logged if name == "lyapunov" else timed, t_max=end, titles=titles)
    return out


def save_figures(result, out_dir, *, dpi: int = DPI, samples: int | str | None = "auto", format: str = "png",
                 t_max: float | str | None = "auto", titles: bool = True) -> list[Path]:
    """Writes ``<scenario>_<figure>.<format>`` for every figure in FIGURES into ``out_dir`` (created).

    ``format``: one of FIGURE_FORMATS; ``samples``, ``t_max``, ``titles``: see ``make_figures``.

    Returns:
        The paths written, in FIGURES order.
    """
    checks.choice("format", format, FIGURE_FORMATS)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {str(out)!r} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    stem = figure_stem(result)
    paths = []
    for name, fig in make_figures(result, samples=samples, t_max=t_max, titles=titles).items():
        path = out / f"{stem}_{name}.{format}"
        fig.savefig(path, dpi=dpi, format=format)
        paths.append(path)
    return paths
