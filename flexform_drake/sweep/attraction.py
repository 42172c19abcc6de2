"""The region of attraction, sampled: a sweep's runs classified and binned by their distance from the shape.

Every finished row of a sweep table (``sweep.read_table``; rows with an ``error`` are left out) is
classified (``classify``):

- ``converged``: the row's ``converged`` flag (final max |e_k| and max |q̇| below the sweep's threshold);
- ``converging``: not converged, did not diverge, and still getting closer at the end: the final
  formation error is below its time average over the run's last quarter (``tail_formation_error``),
  i.e. a run that a longer horizon may bring in;
- ``failed``: diverged, or stopped getting closer (stalled at a singular configuration, or oscillating).

``region_of_attraction`` bins the rows by one column and counts each class; ``plot_region_of_attraction``
draws the fraction of each class against it, or, when a second input of the sweep varies (e.g. ``k_d``
beside ``q0_perturbation``), every run in the plane of the two, so that no variation is averaged away.
"""

from __future__ import annotations

import numpy as np

from flexform_drake.sweep.fields import FIELDS

CLASSES = ("converged", "converging", "failed")
COLOURS = {"converged": "C2", "converging": "C1", "failed": "C3"}
MARKERS = {"converged": "o", "converging": "^", "failed": "x"}
# The sweep's inputs that define the initial condition: their variation is what x shows.
INITIAL_CONDITION_FIELDS = ("q0_perturbation",)
AXIS_LABELS = {
    "initial_formation_error": "initial formation error max |e_k(0)|, eq. (24) (m² distance, m displacement)",
    "final_formation_error": "final formation error max |e_k(t_f)| (m² distance, m displacement)",
    "q0_perturbation": "perturbation radius ||Δq(0)|| (rad)",
    "k_s": "virtual spring gain k_S (J/m⁴ distance, J/m² displacement)",
    "k_d": "damping gain k_D (N m s/rad)",
    "team_size": "team size (arms)",
}


def axis_label(column: str) -> str:
    """The axis label of a table column, with its unit."""
    if column in AXIS_LABELS:
        return AXIS_LABELS[column]
    info = FIELDS.get(column)
    return f"{column}: {info.help}" if info is not None else column


def finished(table):
    """The rows of ``table`` that finished (no ``error``)."""
    if "error" not in table.columns:
        return table
    return table[table["error"].astype(str) == ""]


def classify(table) -> np.ndarray:
    """One of CLASSES per row of ``table`` (see the module docstring); object array."""
    converged = table["converged"].astype(bool).to_numpy()
    diverged = table["diverged"].astype(bool).to_numpy() if "diverged" in table.columns else np.zeros(len(table), bool)
    if {"final_formation_error", "tail_formation_error"} <= set(table.columns):
        closing = (table["final_formation_error"] < table["tail_formation_error"]).to_numpy()
    else:  # a table without the tail average cannot tell; nothing counts as still converging
        closing = np.zeros(len(table), bool)
    return np.where(converged, "converged", np.where(~diverged & closing, "converging", "failed")).astype(object)


def varied_inputs(table) -> list[str]:
    """The sweep inputs (``sweep.fields.FIELDS``) that take more than one value among the finished rows."""
    rows = finished(table)
    return [name for name in FIELDS if name in rows.columns and rows[name].nunique(dropna=True) > 1]


def region_of_attraction(table, x: str = "initial_formation_error", bins: int = 8):
    """Counts of each class per bin of ``x`` (a pandas DataFrame).

    Columns of the result: lo, hi, centre, samples, converged, converging, failed, fraction (converged
    share) and fraction_converging (converged or still converging).
    """
    import pandas as pd

    if x not in table.columns:
        raise ValueError(f"x: the table has no column {x!r}")
    rows = finished(table)
    df = rows[np.isfinite(rows[x])]
    if df.empty:
        raise ValueError("table: no finished samples to bin")
    classes = classify(df)
    edges = np.linspace(df[x].min(), df[x].max(), bins + 1)
    if edges[0] == edges[-1]:
        edges = np.array([edges[0] - 0.5, edges[0] + 0.5])
    which = np.clip(np.digitize(df[x], edges[1:-1]), 0, len(edges) - 2)
    out = []
    for b in range(len(edges) - 1):
        sel = classes[which == b]
        counts = {c: int(np.sum(sel == c)) for c in CLASSES}
        n = len(sel)
        out.append({"lo": edges[b], "hi": edges[b + 1], "centre": 0.5 * (edges[b] + edges[b + 1]), "samples": n,
                    **counts, "fraction": counts["converged"] / n if n else float("nan"),
                    "fraction_converging": (counts["converged"] + counts["converging"]) / n if n else float("nan")})
    return pd.DataFrame(out)


def _second_field(table, x: str, y: str | None) -> str | None:
    """The second axis: ``y``, or the one sweep input besides the initial condition that varies."""
    if y is not None:
        if y not in table.columns:
            raise ValueError(f"y: the table has no column {y!r}")
        return y
    others = [f for f in varied_inputs(table) if f != x and f not in INITIAL_CONDITION_FIELDS]
    if len(others) > 1:
        raise ValueError(f"table: {len(others)} inputs vary besides the initial condition ({', '.join(others)}); "
                         "a region-of-attraction plot shows one more: pass y=<one of them>, or sweep fewer")
    return others[0] if others else None


def plot_region_of_attraction(table, x: str = "initial_formation_error", bins: int = 8, ax=None, *,
                              y: str | None = None):
    """The sampled region of attraction; returns the matplotlib Axes.

    One varied input: the share of converged (and of converged or still converging) runs per bin of
    ``x``, every run drawn at 1 (converged), 0.5 (still converging) or 0 (failed). Two varied inputs
    (``y``, default the other one that varies): every run in the (x, y) plane, marked by class. More
    than two: ValueError naming them.
    """
    import matplotlib.pyplot as plt

    second = _second_field(table, x, y)
    roa = region_of_attraction(table, x, bins)
    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 4.8), layout="constrained")
    rows = finished(table)
    df = rows[np.isfinite(rows[x])]
    classes = classify(df)
    if second is None:
        level = {"converged": 1.0, "converging": 0.5, "failed": 0.0}
        jitter = np.random.default_rng(0).uniform(-0.03, 0.03, len(df))
        heights = np.array([level[c] for c in classes]) + jitter
        have = roa["samples"] > 0
        for column, style_kw, label in (("fraction", dict(color="k"), "fraction converged"),
                                        ("fraction_converging", dict(color="C1", ls="--"),
                                         "fraction converged or still converging")):
            ax.step(np.r_[roa["lo"][have], roa["hi"][have].iloc[-1]],
                    np.r_[roa[column][have], roa[column][have].iloc[-1]], where="post", label=label, **style_kw)
        ax.set_ylim(-0.1, 1.15)
        ax.set_yticks([0.0, 0.5, 1.0])
        ax.set_ylabel("share of runs; run: 1 converged, 0.5 converging, 0 failed")
    else:
        heights = df[second].to_numpy(dtype=float)
        ax.set_ylabel(axis_label(second))
    for c in CLASSES:
        sel = classes == c
        if np.any(sel):
            ax.scatter(df[x].to_numpy()[sel], heights[sel], s=16, alpha=0.6, color=COLOURS[c], marker=MARKERS[c],
                       label=f"{c} ({int(np.sum(sel))})")
    ax.set_xlabel(axis_label(x))
    within = f" within {df['simulated_time'].max():g} s" if "simulated_time" in df.columns else ""
    ax.set_title(f"region of attraction (sampled){within}", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return ax
