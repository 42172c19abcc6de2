"""The paper's figures (Figs. 5-7 and U(t)): what each figure draws, checked against the result's data."""

import dataclasses

import numpy as np
import pytest

from flexform_drake.model import kinematics
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz import figures as plots

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def short_run():
    """Paper Case 2, the transient only (not converged)."""
    return simulate(paper_case(2), duration=6.0)


@pytest.fixture(scope="module")
def converged_run():
    return simulate(paper_case(2))


@pytest.fixture(scope="module")
def displacement_run():
    return simulate(paper_case(2, "displacement"), duration=6.0)


def _data_lines(ax):
    """Lines that carry a legend label (drops axhline and helper lines)."""
    return [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]


def _labels(ax):
    return [ln.get_label() for ln in _data_lines(ax)]


# --- Fig. 5: trajectories ---------------------------------------------------------------------


def test_trajectories_draw_one_path_per_manipulator_through_the_logged_end_effectors(short_run):
    ax = plots.plot_trajectories(short_run).axes[0]
    paths = [ln for ln in ax.get_lines() if ln.get_label().startswith("manipulator ")]
    assert [ln.get_label() for ln in paths] == ["manipulator 1 (FA)", "manipulator 2 (FA)",
                                                "manipulator 3 (AP)", "manipulator 4 (PA)"]
    for i, ln in enumerate(paths):
        expected = np.array([kinematics.end_effector_position(short_run.scenario.manipulators[i], s[i, :2])
                             for s in short_run.states])
        np.testing.assert_allclose(ln.get_xydata(), expected, atol=1e-12)


def test_trajectories_mark_initial_with_x_and_final_with_o(short_run):
    ax = plots.plot_trajectories(short_run).axes[0]
    crosses = [ln.get_xydata()[0] for ln in ax.get_lines() if ln.get_marker() == "x" and len(ln.get_xdata()) == 1]
    circles = [ln.get_xydata()[0] for ln in ax.get_lines()
               if ln.get_marker() == "o" and ln.get_linestyle() == "None" and len(ln.get_xdata()) == 1]
    np.testing.assert_allclose(crosses, short_run.x_end[0], atol=1e-12)
    np.testing.assert_allclose(circles, short_run.x_end[-1], atol=1e-12)


def test_trajectories_mark_the_bases(short_run):
    ax = plots.plot_trajectories(short_run).axes[0]
    squares = [ln.get_xydata()[0] for ln in ax.get_lines() if ln.get_marker() == "s" and len(ln.get_xdata()) == 1]
    np.testing.assert_allclose(squares, [m.base for m in short_run.scenario.manipulators])


def test_trajectories_draw_every_graph_edge_between_the_final_end_effectors(short_run):
    ax = plots.plot_trajectories(short_run).axes[0]
    dashed = [ln.get_xydata() for ln in ax.get_lines() if ln.get_linestyle() == "--" and len(ln.get_xdata()) == 2]
    x = short_run.x_end[-1]
    assert len(dashed) == short_run.scenario.graph.num_edges == 5
    for seg, (i, j) in zip(dashed, short_run.scenario.graph.edges):
        np.testing.assert_allclose(seg, x[[i, j]], atol=1e-12)


# --- Fig. 6: distance errors ------------------------------------------------------------------


def test_distance_errors_have_one_line_per_edge_labelled_with_the_paper_numbers(short_run):
    fig = plots.plot_distance_errors(short_run)
    assert len(fig.axes) == 2
    expected = ["$e_{1,2}$", "$e_{2,3}$", "$e_{3,4}$", "$e_{4,1}$", "$e_{1,3}$"]  # columns of the paper's B
    for ax in fig.axes:
        assert _labels(ax) == expected
    assert fig.axes[1].get_yscale() == "log"


def test_distance_error_lines_are_inner_distance_minus_desired_length(short_run):
    lines = _data_lines(plots.plot_distance_errors(short_run).axes[0])
    sc = short_run.scenario
    x = short_run.x_end
    for ln, (i, j), d in zip(lines, sc.graph.edges, [2, 2, 2, 2, 2 * np.sqrt(2)]):
        np.testing.assert_allclose(ln.get_ydata(), np.linalg.norm(x[:, i] - x[:, j], axis=1) - d, atol=1e-12)


def test_displacement_method_adds_the_displacement_error_norms(displacement_run):
    fig = plots.plot_distance_errors(displacement_run)
    assert len(fig.axes) == 4
    sc = displacement_run.scenario
    x = displacement_run.x_end
    for ln, (i, j) in zip(_data_lines(fig.axes[1]), sc.graph.edges):
        z_err = (x[:, i] - x[:, j]) - (sc.x_star[i] - sc.x_star[j])
        np.testing.assert_allclose(ln.get_ydata(), np.linalg.norm(z_err, axis=1), atol=1e-12)


# --- Fig. 7: joints ---------------------------------------------------------------------------


def test_joints_have_angles_and_velocities_per_manipulator(short_run):
    fig = plots.plot_joints(short_run)
    assert len(fig.axes) == 2 * 4
    angle_axes, velocity_axes = fig.axes[0::2], fig.axes[1::2]
    for i, (a, v) in enumerate(zip(angle_axes, velocity_axes)):
        lines_q, lines_v = _data_lines(a), _data_lines(v)
        assert len(lines_q) == len(lines_v) == 2
        for j in (0, 1):
            np.testing.assert_array_equal(lines_q[j].get_ydata(), short_run.states[:, i, j])
            np.testing.assert_array_equal(lines_v[j].get_ydata(), short_run.states[:, i, 2 + j])
        assert "(rad)" in a.get_ylabel() and "(rad/s)" in v.get_ylabel()


def test_joints_mark_exactly_the_passive_joints(short_run):
    fig = plots.plot_joints(short_run)
    labels = [lab for ax in fig.axes[0::2] for lab in _labels(ax)]
    assert [lab for lab in labels if "(passive)" in lab] == ["$q_{3,2}$ (passive)", "$q_{4,1}$ (passive)"]
    dashed = [ln.get_label() for ax in fig.axes for ln in _data_lines(ax) if ln.get_linestyle() == "--"]
    assert dashed == ["$q_{3,2}$ (passive)", r"$\dot q_{3,2}$ (passive)",
                      "$q_{4,1}$ (passive)", r"$\dot q_{4,1}$ (passive)"]


# --- U ----------------------------------------------------------------------------------------


def test_lyapunov_terms_add_up_to_U(short_run):
    terms = plots.lyapunov_components(short_run)
    np.testing.assert_allclose(terms.sum(axis=1), short_run.U, rtol=1e-12, atol=1e-15)


def test_lyapunov_figure_plots_U_on_a_log_scale(short_run):
    fig = plots.plot_lyapunov(short_run)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and fig.axes[1].get_yscale() == "log"
    U_line = _data_lines(ax)[0]
    assert U_line.get_label() == "$U$, eq. (29)"
    np.testing.assert_allclose(U_line.get_ydata(), short_run.U)
    assert len(_data_lines(ax)) == 4  # U, V, kinetic, passive springs
    assert "(J)" in ax.get_ylabel()


# --- files ------------------------------------------------------------------------------------


def test_save_figures_writes_four_valid_pngs(short_run, tmp_path):
    import matplotlib.image

    paths = plots.save_figures(short_run, tmp_path / "figs")
    assert [p.name for p in paths] == ["case2_trajectories.png", "case2_distance_errors.png",
                                       "case2_joints.png", "case2_lyapunov.png"]
    for p in paths:
        assert p.read_bytes()[:8] == PNG_SIGNATURE
        assert p.stat().st_size > 30_000
        image = matplotlib.image.imread(p)
        assert image.shape[0] > 500 and image.shape[1] > 500
        assert image[..., :3].std() > 0.05  # not a blank canvas


def test_figures_stay_out_of_pyplot(short_run):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    for name in plots.FIGURES:
        plots._PLOTTERS[name](short_run)
    assert plt.get_fignums() == before


def test_save_figures_refuses_a_file_as_directory(short_run, tmp_path):
    target = tmp_path / "taken"
    target.write_text("x")
    with pytest.raises(ValueError, match="out: .* is not a directory"):
        plots.save_figures(short_run, target)


def test_file_stem_is_safe():
    assert plots.safe_file_stem("my case/2: ok") == "my_case_2_ok"
    assert plots.safe_file_stem("../..") == "scenario"


def test_time_series_figures_are_drawn_from_uniform_samples_but_U_from_the_steps(short_run):
    figures = plots.make_figures(short_run, samples=700)
    assert list(figures) == list(plots.FIGURES)
    path = next(ln for ln in figures["trajectories"].axes[0].get_lines() if ln.get_label().startswith("manipulator 1"))
    assert len(path.get_xdata()) == 700
    np.testing.assert_allclose(path.get_xydata()[[0, -1]], short_run.x_end[[0, -1], 0], atol=1e-12)
    for name in ("distance_errors", "joints"):
        t = _data_lines(figures[name].axes[0])[0].get_xdata()
        np.testing.assert_allclose(t, np.linspace(0.0, short_run.times[-1], 700))
    U_line = _data_lines(figures["lyapunov"].axes[0])[0]
    np.testing.assert_array_equal(U_line.get_xdata(), short_run.times)


def test_samples_none_draws_the_logged_steps(short_run):
    figures = plots.make_figures(short_run, samples=None)
    t = _data_lines(figures["joints"].axes[0])[0].get_xdata()
    np.testing.assert_array_equal(t, short_run.times)


def test_auto_samples_resolve_the_transient_of_long_runs(short_run, converged_run):
    assert plots.auto_samples(short_run) == plots.MIN_SAMPLES  # 6 s
    assert plots.auto_samples(converged_run) == 2001  # 100 s at 0.05 s
    assert plots.auto_samples(dataclasses.replace(short_run, times=np.linspace(0, 1e4, 3))) == plots.MAX_SAMPLES
