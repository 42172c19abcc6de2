"""The formation drawing: arms where the kinematics puts them, x* best-fitted, and the draw command."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from flexform_drake.cli import diagram as cli_diagram  # noqa: E402
from flexform_drake.cli import main  # noqa: E402
from flexform_drake.model import kinematics  # noqa: E402
from flexform_drake.scenario.paper import paper_case  # noqa: E402
from flexform_drake.sim.simulation import simulate  # noqa: E402
from flexform_drake.viz import drawing, geometry  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def short_run():
    return simulate(paper_case(2), duration=3.0)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _lines_with(ax, points, **props):
    """Lines of ``ax`` whose data are exactly ``points`` (K, 2) and whose properties match."""
    found = []
    for line in ax.get_lines():
        data = np.column_stack(line.get_data())
        if data.shape == np.shape(points) and np.allclose(data, points, atol=1e-12):
            if all(getattr(line, f"get_{k}")() == v for k, v in props.items()):
                found.append(line)
    return found


def test_scenario_drawing_shows_every_arm_at_q0():
    scenario = paper_case(2)
    ax = drawing.draw_formation(scenario)
    for m in scenario.manipulators:
        assert _lines_with(ax, geometry.arm_points(m, m.q0), linestyle="--")
        assert _lines_with(ax, [kinematics.end_effector_position(m, m.q0)], marker="x")


def test_scenario_drawing_shows_graph_edges_and_fitted_shape():
    scenario = paper_case(2)
    ax = drawing.draw_formation(scenario)
    x0 = np.array([kinematics.end_effector_position(m, m.q0) for m in scenario.manipulators])
    shape = geometry.desired_shape(scenario, x0)
    for i, j in scenario.graph.edges:
        assert _lines_with(ax, x0[[i, j]], color=drawing.EDGE_COLOR)
        assert _lines_with(ax, shape[[i, j]], color=drawing.SHAPE_COLOR)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("base" in t for t in labels) and any("desired shape" in t for t in labels)


def test_result_drawing_adds_the_final_arms_paths_and_fits_x_star_to_the_end(short_run):
    scenario = short_run.scenario
    ax = drawing.draw_formation(scenario, short_run)
    final = short_run.states[-1]
    for i, m in enumerate(scenario.manipulators):
        assert _lines_with(ax, geometry.arm_points(m, final[i, :2]), linestyle="-", linewidth=drawing.FINAL_STYLE[
            "linewidth"])
        assert _lines_with(ax, short_run.resample(drawing.PATH_SAMPLES).x_end[:, i])
    shape = geometry.desired_shape(scenario, short_run.x_end[-1])
    assert _lines_with(ax, shape, marker="*")
    assert any("t = 3 s" in t.get_text() for t in ax.get_legend().get_texts())


def test_result_of_another_team_size_is_refused(short_run, random_scenario):
    with pytest.raises(ValueError, match="^result:"):
        drawing.draw_formation(random_scenario(num_nodes=5), short_run)


def test_cli_draw_writes_a_png(tmp_path):
    out = tmp_path / "case3.png"
    assert main(["draw", "case3", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG


def test_cli_draw_simulate_draws_the_final_configuration(tmp_path, monkeypatch):
    seen = {}
    real = drawing.save_formation_drawing

    def spy(scenario, path, result=None, **kwargs):
        seen["result"] = result
        return real(scenario, path, result, **kwargs)

    monkeypatch.setattr(cli_diagram, "save_formation_drawing", spy)
    out = tmp_path / "c2.png"
    assert main(["draw", "case2", "--simulate", "--duration", "1.5", "--out", str(out)]) == 0
    assert seen["result"].times[-1] == pytest.approx(1.5)
    assert out.read_bytes()[:8] == PNG


def test_cli_draw_refuses_an_unknown_image_type(tmp_path, capsys):
    assert main(["draw", "case2", "--out", str(tmp_path / "x.txt")]) == 2
    assert "--out" in capsys.readouterr().err
