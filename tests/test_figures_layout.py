"""Every figure is readable at its default size (no clipped or overlapping labels); figure files are valid.

The layout check (tests/layout.py) compares matplotlib's own text extents after a draw with the
figure's bounding box and with each other.
"""

import xml.etree.ElementTree as ET

import matplotlib
import numpy as np
import pytest
from layout import layout_problems
from matplotlib.figure import Figure

from flexform_drake.cli import main
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz import figures as plots

matplotlib.use("Agg")

SCENARIOS = {
    "case1": lambda: paper_case(1),
    "case2": lambda: paper_case(2),
    "case2-displacement": lambda: paper_case(2, "displacement"),
    "case4": lambda: paper_case(4),
    "strip6": lambda: triangulated_strip(6),
}


@pytest.fixture(scope="module", params=list(SCENARIOS))
def run(request):
    return simulate(SCENARIOS[request.param](), duration=20.0)


@pytest.mark.parametrize("titles", [True, False], ids=["titles", "no-titles"])
def test_every_simulation_figure_is_readable_at_its_size(run, titles):
    for name, fig in plots.make_figures(run, titles=titles).items():
        assert layout_problems(fig) == [], name


def test_the_layout_check_catches_a_clipped_label_and_overlapping_ticks():
    fig = Figure(figsize=(2.0, 1.5))  # no layout engine: the y label sits outside a small figure
    ax = fig.add_subplot()
    ax.set_xticks(np.arange(20))
    ax.set_xticklabels([f"label {k}" for k in range(20)])
    ax.set_ylabel("a long axis label (unit)")
    problems = layout_problems(fig)
    assert any(p.startswith("clipped: 'a long axis label") for p in problems)
    assert any(p.startswith("overlap: 'label 0' and 'label 1'") for p in problems)


def test_titles_false_draws_no_title(run):
    for name, fig in plots.make_figures(run, titles=False).items():
        assert fig.get_suptitle() == "", name
        assert all(ax.get_title() == "" for ax in fig.axes), name


def test_the_formation_drawing_is_readable(run):
    import matplotlib.pyplot as plt

    from flexform_drake.viz.drawing import draw_formation

    for kwargs in ({}, {"result": run, "show_reachable": True}):
        ax = draw_formation(run.scenario, **kwargs)
        assert layout_problems(ax.figure) == [], kwargs
        plt.close(ax.figure)


# --- the S_W projections and the region of attraction -------------------------------------------------


def test_single_case_reachable_figure_is_readable():
    import matplotlib.pyplot as plt

    from flexform_drake.analysis.reachable import solve_reachable
    from flexform_drake.viz.reachable_figure import figure_2, plot_projection

    result = solve_reachable(paper_case(3), starts=40)
    for fig in (plot_projection(result).figure, figure_2([result, result])):
        assert layout_problems(fig) == []
        plt.close(fig)


def test_certified_reachable_figures_are_readable():
    import matplotlib.pyplot as plt

    from flexform_drake.analysis.certify import certify
    from flexform_drake.analysis.reachable import solve_reachable
    from flexform_drake.viz.certified_figure import figure_2_certified, plot_certified

    scenario = paper_case(4)  # certified empty within a few boxes
    result, certificate = solve_reachable(scenario, starts=20), certify(scenario, max_boxes=2000)
    assert certificate.status == "empty"
    for fig in (plot_certified(result, certificate).figure, figure_2_certified([result] * 2, [certificate] * 2)):
        assert layout_problems(fig) == []
        plt.close(fig)


# --- files ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_run():
    return simulate(paper_case(2), duration=3.0)


def test_pdf_figures_are_pdf_files(short_run, tmp_path):
    paths = plots.save_figures(short_run, tmp_path, format="pdf")
    assert [p.suffix for p in paths] == [".pdf"] * 4
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(b"%PDF-1.") and data.rstrip().endswith(b"%%EOF")


def test_svg_figures_parse_as_svg(short_run, tmp_path):
    for p in plots.save_figures(short_run, tmp_path, format="svg"):
        root = ET.parse(p).getroot()
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
        assert float(root.get("width").removesuffix("pt")) > 100


def test_save_figures_refuses_an_unknown_format(short_run, tmp_path):
    with pytest.raises(ValueError, match=r"^format: unknown choice 'jpg' .*; expected one of png, pdf, svg$"):
        plots.save_figures(short_run, tmp_path, format="jpg")


# --- the time window ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def converged_run():
    return simulate(paper_case(2))


def test_settling_window_is_the_margin_times_when_the_errors_stay_below_the_threshold(converged_run):
    errors = np.max(np.abs(converged_run.formation_errors()), axis=1)
    end = plots.settling_window(converged_run)
    settled = end / plots.SETTLE_MARGIN
    assert 0 < settled < converged_run.times[-1]
    assert np.all(errors[converged_run.times >= settled] < plots.CONVERGED_FORMATION_ERROR)
    assert errors[converged_run.times < settled][-1] >= plots.CONVERGED_FORMATION_ERROR


def test_a_run_that_never_settles_is_shown_whole(short_run):
    assert plots.settling_window(short_run) == short_run.times[-1]


def test_time_series_figures_end_at_the_window_and_the_trajectories_show_the_whole_run(converged_run):
    figures = plots.make_figures(converged_run)
    end = plots.settling_window(converged_run)
    for name in ("distance_errors", "joints", "lyapunov"):
        assert figures[name].axes[0].get_xlim() == (0.0, end), name
    path = next(ln for ln in figures["trajectories"].axes[0].get_lines()
                if ln.get_label().startswith("manipulator 1"))
    np.testing.assert_allclose(path.get_xydata()[-1], converged_run.x_end[-1, 0], atol=1e-12)
    explicit = plots.make_figures(converged_run, t_max=15.0, samples=None)
    assert explicit["joints"].axes[0].get_xlim() == (0.0, 15.0)
    assert explicit["joints"].axes[0].get_lines()[0].get_xdata()[-1] >= 15.0  # data reaches the edge
    assert plots.make_figures(converged_run, t_max=None)["lyapunov"].axes[0].get_xlim() == (0.0, 100.0)


def test_t_max_beyond_the_run_is_the_runs_end_and_a_bad_one_is_refused(short_run):
    assert plots.make_figures(short_run, t_max=50.0)["joints"].axes[0].get_xlim() == (0.0, 3.0)
    with pytest.raises(ValueError, match=r"^t_max: must be positive, got -1.0$"):
        plots.make_figures(short_run, t_max=-1.0)
    with pytest.raises(TypeError, match=r"^t_max: expected a number, got 'soon'$"):
        plots.make_figures(short_run, t_max="soon")


# --- the CLI --------------------------------------------------------------------------------------------


def test_cli_writes_svg_figures_without_titles_to_the_window(tmp_path, capsys):
    out = tmp_path / "figs"
    code = main(["simulate", "case2", "--duration", "3", "--out", str(out), "--figure-format", "svg", "--no-titles",
                 "--t-max", "2", "--quiet"])
    assert code == 1  # 3 s: not converged yet
    names = sorted(p.name for p in out.iterdir())
    assert names == ["case2_distance_errors.svg", "case2_joints.svg", "case2_lyapunov.svg", "case2_trajectories.svg"]
    assert ET.parse(out / "case2_joints.svg").getroot().tag == "{http://www.w3.org/2000/svg}svg"
    assert "wrote " + str(out / "case2_joints.svg") in capsys.readouterr().out


def test_cli_figure_flags_reach_save_figures():
    from flexform_drake.cli import build_parser
    from flexform_drake.cli.output_flags import output_options

    args = build_parser().parse_args(["simulate", "case2", "--figure-format", "pdf", "--no-titles", "--t-max", "12"])
    assert output_options(args).figure_kwargs == {"format": "pdf", "t_max": 12.0, "titles": False}
    default = output_options(build_parser().parse_args(["simulate", "case2"]))
    assert default.figure_kwargs == {"format": "png", "t_max": "auto", "titles": True}


@pytest.mark.parametrize("flag,value,fragment", [
    ("--figure-format", "jpg", "--figure-format: unknown choice 'jpg'"),
    ("--t-max", "0", "--t-max: must be positive, got 0"),
    ("--t-max", "soon", "--t-max:"),
])
def test_cli_refuses_bad_figure_flags_in_one_line(flag, value, fragment, capsys):
    assert main(["simulate", "case2", flag, value]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("flexform simulate: error: " + fragment) and "\n" not in err


def test_cli_single_case_reachable_figure_has_its_readable_size(tmp_path, capsys):
    import matplotlib.image

    from flexform_drake.viz import style

    main(["reachable", "case3", "--starts", "40", "--out", str(tmp_path)])
    image = matplotlib.image.imread(tmp_path / "reachable_case3.png")
    assert image.shape[:2] == (round(style.SINGLE_PANEL[1] * 120), round(style.SINGLE_PANEL[0] * 120))
