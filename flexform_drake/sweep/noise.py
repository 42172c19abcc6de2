"""Noise scaling: the steady-state formation error against the camera noise level, and its plot."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flexform_drake.scenario import disturbances as dist
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sweep.outcome import outcome, simulate_guarded
from flexform_drake.sweep.spec import DEFAULT_THRESHOLD


def noise_scaling(scenario: Scenario, stds: Sequence[float], *, seeds: Sequence[int] = (0,),
                  duration: float | None = None, threshold: float = DEFAULT_THRESHOLD):
    """Simulates ``scenario`` with camera noise at each std (and each noise seed), in this process.

    Returns a pandas DataFrame with one row per (std, seed): camera_noise, noise_seed and the
    outcome columns of ``outcome`` (``tail_formation_error`` is the steady-state error level).
    """
    import pandas as pd

    rows = []
    base = scenario.disturbances or dist.Disturbances()
    for std in stds:
        for seed in seeds:
            data = dict(base.to_dict(full=True), camera_noise=float(std), noise_seed=int(seed))
            sc = scenario.replace(disturbances=dist.Disturbances(**data))
            if duration is not None:
                sc = sc.replace(duration=duration)
            result = simulate_guarded(sc)
            rows.append({"camera_noise": float(std), "noise_seed": int(seed), **outcome(result, threshold)})
    return pd.DataFrame(rows)


def _medians(table, error: str):
    df = table[(table["camera_noise"] > 0) & np.isfinite(table[error]) & (table[error] > 0)]
    return df, df.groupby("camera_noise")[error].median()


def plot_noise_scaling(table, ax=None, error: str = "tail_formation_error"):
    """Log-log plot of the formation error against the camera noise std, one point per sample,
    the median per noise level, and a least-squares slope (1 = error proportional to noise).

    ``table``: a sweep table (or ``noise_scaling`` output) with ``camera_noise`` and ``error``
    columns; rows without noise are left out. Returns the matplotlib Axes.
    """
    import matplotlib.pyplot as plt

    df, med = _medians(table, error)
    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 4.0))
    ax.loglog(df["camera_noise"], df[error], "o", alpha=0.45, label="samples")
    ax.loglog(med.index, med.values, "s-", color="k", label="median")
    if len(med) >= 2:
        slope, intercept = np.polyfit(np.log(med.index.values), np.log(med.values), 1)
        xs = np.geomspace(med.index.min(), med.index.max(), 20)
        ax.loglog(xs, np.exp(intercept) * xs**slope, "--", color="C3", label=f"fit: slope {slope:.2f}")
    ax.set_xlabel("camera noise std (m)")
    ax.set_ylabel({"tail_formation_error": "steady-state max |e_k| (time average, last 25 %)",
                   "final_formation_error": "final max |e_k|"}.get(error, error))
    ax.set_title("formation error vs camera noise")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return ax


def log_log_slope(table, error: str = "tail_formation_error") -> float:
    """Least-squares slope of log(median error) against log(noise std) over the noise levels."""
    _, med = _medians(table, error)
    if len(med) < 2:
        raise ValueError("camera_noise: need at least two noise levels for a slope")
    return float(np.polyfit(np.log(med.index.values), np.log(med.values), 1)[0])
