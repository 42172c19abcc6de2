"""``flexform reachable``: JSON output, figures, exit codes, bad input."""

import json

import numpy as np
import pytest

from flexform_drake import cli
from flexform_drake.analysis import reachable
from flexform_drake.scenario.paper import paper_case


def _run(capsys, *argv):
    code = cli.main(["reachable", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_json_case3_has_the_documented_fields(capsys):
    code, out, err = _run(capsys, "case3", "--starts", "60", "--seed", "0", "--json")
    assert code == 0
    data = json.loads(out)
    assert out.count("\n") == 1  # one object, one line
    assert data["num_starts"] == 60
    assert data["classification"]["kind"] == "finite"
    assert data["classification"]["dimension"] == 0
    assert data["num_solutions"] == len(data["solutions"]) == data["classification"]["num_solutions"] >= 1
    for s in data["solutions"]:
        assert np.shape(s["x_hat"]) == (4, 2)
        assert len(s["q_active"]) == 5
        assert s["residual"] < 1e-8
    np.testing.assert_array_equal(data["x1_projection"], [s["x_hat"][0] for s in data["solutions"]])
    assert data["wall_seconds"] > 0
    assert data["reference_shape"] is not None


def test_json_matches_the_library(capsys):
    code, out, _ = _run(capsys, "case3", "--starts", "30", "--seed", "4", "--json")
    direct = reachable.solve_reachable(paper_case(3), starts=30, seed=4)
    data = json.loads(out)
    assert data["num_solutions"] == direct.num_solutions
    np.testing.assert_allclose(data["x1_projection"], direct.x1_projection)


def test_json_d_dimensional_lists_projection_not_solutions(capsys):
    code, out, _ = _run(capsys, "case2", "--starts", "20", "--json")
    data = json.loads(out)
    assert code == 0
    assert data["classification"]["kind"] == "d-dimensional"
    assert data["classification"]["dimension"] == 1
    assert data["solutions"] == []
    assert len(data["x1_projection"]) == data["num_solutions"] > 0


def test_method_option_switches_to_displacement(capsys):
    code, out, _ = _run(capsys, "case2", "--method", "displacement", "--starts", "60", "--json")
    data = json.loads(out)
    assert data["method"] == "displacement"
    assert data["classification"]["kind"] == "finite"
    assert data["num_equations"] == 10 and data["independent_equations"] == 6
    admissible = [s for s in data["solutions"] if s["assumptions_hold"]]
    assert (data["reference_shape"] is None) == (not admissible)
    assert all(s["assumptions_hold"] == (s["failing"] == []) for s in data["solutions"])


def test_empty_set_exits_1_before_any_multistart_naming_the_arm(capsys, monkeypatch):
    def no_sampling(*args, **kwargs):
        raise AssertionError("the multistart ran although S_W is certified empty")

    monkeypatch.setattr(reachable, "solve_reachable", no_sampling)
    code, out, _ = _run(capsys, "case4", "--starts", "40", "--quiet")
    assert code == 1
    assert out.startswith("S_W is certified empty") and "arm 4" in out


def test_out_writes_the_scatter_png(capsys, tmp_path):
    code, out, _ = _run(capsys, "case3", "--starts", "20", "--quiet", "--out", str(tmp_path / "figs"))
    assert code == 0
    png = tmp_path / "figs" / "reachable_case3.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(png) in out


def test_all_writes_the_four_panel_figure(capsys, tmp_path):
    code, out, _ = _run(capsys, "--all", "--starts", "15", "--out", str(tmp_path), "--json")
    assert code == 0
    data = json.loads(out)
    assert [c["scenario"] for c in data["cases"]] == ["case1", "case2", "case3", "case4"]
    assert (tmp_path / "fig2_reachable.png").read_bytes()[:4] == b"\x89PNG"


def test_zero_starts_is_a_one_line_error(capsys):
    code, out, err = _run(capsys, "case3", "--starts", "0")
    assert code == 2
    assert out == ""
    assert err.strip().count("\n") == 0
    assert err.startswith("flexform reachable: error: --starts: must be at least 1, got 0")


def test_missing_scenario_is_a_one_line_error(capsys):
    code, _, err = _run(capsys)
    assert code == 2 and err.startswith("flexform reachable: error: scenario:")


def test_scenario_and_all_together_are_refused(capsys):
    code, _, err = _run(capsys, "case3", "--all")
    assert code == 2 and "either a scenario or --all" in err


def test_unknown_scenario_is_a_one_line_error(capsys):
    code, _, err = _run(capsys, "case9")
    assert code == 2 and err.startswith("flexform reachable: error: scenario:")


def test_bad_workers_is_a_one_line_error(capsys):
    code, _, err = _run(capsys, "case3", "--workers", "0")
    assert code == 2 and err.startswith("flexform reachable: error: --workers: must be at least 1, got 0")


def test_help_exits_0(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["reachable", "--help"])
    assert exc.value.code == 0
    assert "--starts" in capsys.readouterr().out


@pytest.mark.parametrize("flags, progress", [((), True), (("--quiet",), False), (("--json",), False)])
def test_progress_bar_is_off_with_quiet_and_json(capsys, monkeypatch, flags, progress):
    seen = {}
    real = reachable.solve_reachable

    def spy(scenario, **kwargs):
        seen.update(kwargs)
        return real(scenario, **kwargs)

    monkeypatch.setattr(reachable, "solve_reachable", spy)
    _run(capsys, "case3", "--starts", "3", *flags)
    assert seen["progress"] is progress
