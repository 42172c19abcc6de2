"""The sampled region of attraction: runs classified as converged, still converging or failed; 1-D and 2-D plots."""

import matplotlib
import numpy as np
import pandas as pd
import pytest
from layout import layout_problems

from flexform_drake.sweep import attraction

matplotlib.use("Agg")


def _table():
    """40 samples at four distances (10 each), converging 9, 10, 3 and 1 times; one failed row."""
    x = np.repeat([0.5, 1.5, 2.5, 3.5], 10)
    converged = np.zeros(40, bool)
    converged[:9] = True
    converged[10:20] = True
    converged[20:23] = True
    converged[30] = True
    error = [""] * 40
    error[39] = "RuntimeError: boom"  # failed samples are left out
    return pd.DataFrame({"initial_formation_error": x, "q0_perturbation": x / 4, "converged": converged,
                         "error": error})


def _with_outcomes(table):
    """The same rows with the tail columns: rows 20-29 still closing in at the end, row 31 diverged."""
    t = table.copy()
    t["tail_formation_error"] = 1.0
    t["final_formation_error"] = np.where(t["converged"], 1e-8, 2.0)
    t.loc[23:29, "final_formation_error"] = 0.1
    t["diverged"] = False
    t.loc[31, ["diverged", "final_formation_error"]] = (True, 0.1)
    return t


def test_region_of_attraction_counts_per_bin():
    roa = attraction.region_of_attraction(_table(), bins=4)
    np.testing.assert_allclose(roa["centre"], [0.875, 1.625, 2.375, 3.125])
    assert roa["samples"].tolist() == [10, 10, 10, 9]
    assert roa["converged"].tolist() == [9, 10, 3, 1]
    np.testing.assert_allclose(roa["fraction"], [0.9, 1.0, 0.3, 1 / 9])


def test_still_converging_runs_are_counted_apart_from_failed_ones():
    roa = attraction.region_of_attraction(_with_outcomes(_table()), bins=4)
    assert roa["converging"].tolist() == [0, 0, 7, 0]  # row 31 diverged: failed although its error is small
    assert roa["failed"].tolist() == [1, 0, 0, 8]
    np.testing.assert_allclose(roa["fraction_converging"], [0.9, 1.0, 1.0, 1 / 9])


def test_one_varied_input_draws_both_fractions_and_units():
    ax = attraction.plot_region_of_attraction(_with_outcomes(_table()), x="q0_perturbation", bins=4)
    assert ax.get_xlabel() == "perturbation radius ||Δq(0)|| (rad)"
    converged, converging = ax.get_lines()[:2]
    np.testing.assert_allclose(converged.get_ydata()[:4], [0.9, 1.0, 0.3, 1 / 9])
    np.testing.assert_allclose(converging.get_ydata()[:4], [0.9, 1.0, 1.0, 1 / 9])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "converged (23)" in labels and "converging (7)" in labels and "failed (9)" in labels
    assert "(m² distance, m displacement)" in attraction.axis_label("initial_formation_error")
    assert layout_problems(ax.figure) == []


def test_a_second_varied_input_becomes_the_y_axis():
    table = _with_outcomes(_table())
    table["k_d"] = np.tile([0.2, 0.4, 0.8, 1.6], 10)
    ax = attraction.plot_region_of_attraction(table, bins=4)
    assert ax.get_ylabel() == "damping gain k_D (N m s/rad)"
    ys = np.concatenate([c.get_offsets()[:, 1] for c in ax.collections])
    assert sorted(set(ys)) == [0.2, 0.4, 0.8, 1.6]
    assert layout_problems(ax.figure) == []


def test_more_than_one_other_varied_input_is_refused_naming_them():
    table = _table()
    table["k_d"] = np.tile([0.2, 0.4], 20)
    table["k_s"] = np.tile([0.5, 1.0, 2.0, 4.0], 10)
    with pytest.raises(ValueError, match=r"^table: 2 inputs vary besides the initial condition \(k_s, k_d\)"):
        attraction.plot_region_of_attraction(table)
    attraction.plot_region_of_attraction(table, y="k_s")  # choosing one is fine


def test_unknown_columns_are_refused():
    with pytest.raises(ValueError, match="^x: the table has no column 'nope'"):
        attraction.region_of_attraction(_table(), x="nope")
    with pytest.raises(ValueError, match="^y: the table has no column 'nope'"):
        attraction.plot_region_of_attraction(_table(), y="nope")
