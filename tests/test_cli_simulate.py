"""``flexform simulate``: the installed command, its JSON, its figures, its exit codes and its refusals."""

import base64
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest

from flexform_drake.cli import main
from flexform_drake.cli import simulate as cli_simulate
from flexform_drake.model import kinematics
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim import simulation
from flexform_drake.systems.controller import FormationController
from flexform_drake.systems.lyapunov import lyapunov_value

FLEXFORM = Path(sys.executable).with_name("flexform")
REQUIRED = ("final_q", "final_x_end", "max_formation_error", "U_initial", "U_final", "max_U_rise", "monitor",
            "wall_seconds", "steps", "figures")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _run(*args, cwd=None, timeout=180):
    return subprocess.run([str(FLEXFORM), "simulate", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


def _one_line_error(err: str, fragment: str):
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("flexform simulate: error: ")
    assert fragment in lines[0]


@pytest.fixture(scope="module")
def case2_json(tmp_path_factory):
    """``flexform simulate case2 --json`` through the installed entry point, figures into a temp dir."""
    out = tmp_path_factory.mktemp("case2")
    proc = _run("case2", "--json", "--out", str(out / "figs"), cwd=out)
    return proc, out


# --- the installed command ----------------------------------------------------------------------


def test_console_script_is_installed_next_to_the_interpreter():
    assert FLEXFORM.is_file()


def test_case2_json_is_one_object_and_nothing_else(case2_json):
    proc, _ = case2_json
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.endswith("\n") and proc.stdout.count("\n") == 1
    data = json.loads(proc.stdout)
    assert isinstance(data, dict)
    for key in REQUIRED:
        assert key in data


def test_case2_json_reports_the_paper_result(case2_json):
    data = json.loads(case2_json[0].stdout)
    assert data["converged"] is True and data["verdict"] == "formation reached"
    assert data["monitor"] == "ok"
    assert data["max_formation_error"] < 1e-6
    assert data["U_final"] < 1e-10 * data["U_initial"]
    initial = paper_case(2).initial_state.reshape(4, 4)  # rows (q_i, q̇_i)
    assert data["U_initial"] == pytest.approx(lyapunov_value(paper_case(2), initial), rel=1e-12)
    assert 0 <= data["max_U_rise"] <= data["accuracy"] * data["U_initial"]
    assert data["steps"] > 10 and data["wall_seconds"] > 0
    assert data["duration"] == pytest.approx(100.0)
    # the passive joints q_3,2 and q_4,1 go to zero (Lemmas 2.1, 2.2)
    assert abs(data["final_q"][2][1]) < 1e-6 and abs(data["final_q"][3][0]) < 1e-6


def test_case2_json_end_effectors_follow_from_the_joint_angles(case2_json):
    data = json.loads(case2_json[0].stdout)
    sc = paper_case(2)
    x = np.array([kinematics.end_effector_position(m, q) for m, q in zip(sc.manipulators, data["final_q"])])
    np.testing.assert_allclose(data["final_x_end"], x, atol=1e-12)
    lengths = [np.linalg.norm(x[i] - x[j]) for i, j in sc.graph.edges]
    np.testing.assert_allclose(lengths, [2, 2, 2, 2, 2 * np.sqrt(2)], atol=1e-6)  # the square of side 2 m


def test_case2_json_lists_the_written_figures(case2_json):
    data = json.loads(case2_json[0].stdout)
    names = [Path(p).name for p in data["figures"]]
    assert names == ["case2_trajectories.png", "case2_distance_errors.png", "case2_joints.png",
                     "case2_lyapunov.png"]
    for p in data["figures"]:
        path = Path(p) if Path(p).is_absolute() else case2_json[1] / p
        assert path.read_bytes()[:8] == PNG_SIGNATURE
        assert path.stat().st_size > 30_000


# --- exit codes and text output ---------------------------------------------------------------


def test_text_summary_says_formation_reached(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "case2", "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1] == "formation reached"
    assert "q_1 (rad)" in out and "U(0) -> U(t_f)" in out
    assert not (tmp_path / "out").exists()  # --no-figures


def test_too_short_a_run_exits_1_and_says_why(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "case2", "--duration", "5", "--no-figures"]) == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("formation NOT reached: max |e_k| = ")
    assert "at t = 5 s" in last


def test_default_figure_directory_is_out_slash_scenario(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "case2", "--duration", "2", "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert [Path(p).parent for p in data["figures"]] == [Path("out/case2")] * 4
    assert all((tmp_path / p).is_file() for p in data["figures"])


def test_integrator_and_accuracy_are_passed_to_the_simulator(capsys):
    assert main(["simulate", "case2", "--duration", "2", "--integrator", "runge_kutta3", "--accuracy", "1e-5",
                 "--no-figures", "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["integrator"] == "runge_kutta3" and data["accuracy"] == 1e-5
    assert data["duration"] == pytest.approx(2.0)


def test_python_implementation_gives_the_symbolic_trajectory(capsys):
    finals = {}
    for impl in ("symbolic", "python"):
        main(["simulate", "case2", "--duration", "2", "--implementation", impl, "--no-figures", "--json"])
        data = json.loads(capsys.readouterr().out)
        assert data["implementation"] == impl
        finals[impl] = np.array(data["final_q"])
    # Same equations, same integrator; the step sequences differ only by round-off.
    np.testing.assert_allclose(finals["python"], finals["symbolic"], atol=1e-6)


# --- bad input: exit 2, one line, no traceback ----------------------------------------------------


@pytest.mark.parametrize("args, fragment", [
    (["case9"], "scenario: 'case9' is neither a paper case"),
    (["case2", "--duration", "-1"], "duration: must be positive"),
    (["case2", "--accuracy", "2"], "accuracy: must lie in (0, 1)"),
], ids=["unknown-case", "negative-duration", "accuracy-2"])
def test_installed_command_rejects_bad_input_with_one_line(args, fragment, tmp_path):
    proc = _run(*args, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == ""
    _one_line_error(proc.stderr, fragment)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, fragment", [
    (["case2", "--duration", "abc"], "duration: expected a number, got 'abc'"),
    (["case2", "--duration", "inf"], "duration: must be positive and finite"),
    (["case2", "--accuracy", "0"], "accuracy: must lie in (0, 1)"),
    (["case2", "--integrator", "explicit_euler"], "'explicit_euler' is fixed-step"),
    (["case2", "--integrator", "cenic"], "'cenic' cannot integrate these systems"),
    (["case2", "--integrator", "rk45"], "integrator: unknown scheme 'rk45'"),
    (["case2", "--animate", "movie.mp4"], "animate: expected a .html file"),
    (["case2", "--no-figures", "--out", "figs"], "give either --out or --no-figures"),
    (["case2", "--starts", "-1"], "starts: must be at least 0"),
    (["case2", "--seed", "x"], "seed: expected an integer"),
    (["nowhere.yaml"], "nowhere.yaml"),
])
def test_bad_options_exit_2_with_one_line(args, fragment, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    _one_line_error(captured.err, fragment)


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("x")
    assert main(["simulate", "case2", "--out", str(taken)]) == 2
    _one_line_error(capsys.readouterr().err, "is not a directory")


# --- S_W: refusal without --force, honest report with it ------------------------------------------


def test_case4_distance_is_refused_because_S_W_is_empty(capsys):
    assert main(["simulate", "case4", "--json"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    _one_line_error(captured.err, "S_W is empty: no reachable desired shape found in 500 starts")
    assert "use --force" in captured.err


def test_case4_forced_runs_and_reports_not_reached(capsys):
    assert main(["simulate", "case4", "--force", "--duration", "20", "--no-figures", "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["converged"] is False
    assert data["max_formation_error"] > 1e-3
    assert data["reachable"]["found"] is False and data["reachable"]["starts"] == 500
    assert data["verdict"].startswith("formation NOT reached: ")
    assert "S_W found empty in 500 starts" in data["verdict"]


def test_reachable_case_records_the_point_of_S_W_it_found(capsys):
    main(["simulate", "case2", "--duration", "1", "--no-figures", "--json"])
    reach = json.loads(capsys.readouterr().out)["reachable"]
    assert reach["found"] is True
    sc = paper_case(2)
    x_hat = np.array(reach["x_hat"])
    lengths = [np.linalg.norm(x_hat[i] - x_hat[j]) for i, j in sc.graph.edges]
    np.testing.assert_allclose(lengths, sc.desired_lengths, atol=1e-8)  # it is a desired shape


def test_starts_0_skips_the_check(capsys):
    assert main(["simulate", "case4", "--starts", "0", "--duration", "1", "--no-figures", "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["reachable"] is None


def test_reference_shape_replaces_x_star_without_changing_the_targets():
    scenario, record, reach = cli_simulate.use_reference_shape(paper_case(3), starts=200, seed=0)
    np.testing.assert_array_equal(scenario.x_star, record["x_hat"])
    np.testing.assert_allclose(scenario.desired_lengths, paper_case(3).desired_lengths, atol=1e-8)
    assert record["margin"] > 0 and reach["found"] and reach["assumptions_hold"]


def test_case3_converges_onto_its_reference_shape(capsys):
    """Case 3's S_W is finite, and the run ends at the reference solution (the final x̂ is in S_W)."""
    assert main(["simulate", "case3", "--reference-shape", "--starts", "200", "--no-figures", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    ref = data["reference_shape"]
    assert ref["classification"].startswith("finite")
    assert ref["final_distance"] == pytest.approx(
        np.max(np.abs(np.array(data["final_x_hat"]) - np.array(ref["x_hat"]))), abs=1e-15)
    assert ref["final_distance"] < 1e-6


def test_reference_shape_of_an_empty_S_W_is_refused(capsys):
    assert main(["simulate", "case4", "--reference-shape", "--starts", "50", "--no-figures"]) == 1
    _one_line_error(capsys.readouterr().err, "S_W is empty")


# --- a failing monitor is reported, not hidden ------------------------------------------------


def _negative_damping(local):
    return FormationController(dataclasses.replace(local, k_d=-local.k_d))


def test_monitor_failure_exits_1_and_names_the_rise(monkeypatch, capsys):
    real = simulation.simulate
    monkeypatch.setattr(simulation, "simulate",
                        lambda scenario, **kw: real(scenario, controller_factory=_negative_damping, **kw))
    rc = main(["simulate", "case2", "--duration", "20", "--no-figures"])
    captured = capsys.readouterr()
    assert rc == 1
    assert "Traceback" not in captured.err
    assert "formation NOT reached" in captured.out + captured.err
    assert "Lyapunov function rose by" in captured.out + captured.err


def test_verdict_lists_every_reason():
    summary = {"converged": False, "monitor": "Lyapunov function rose by 1 J", "duration": 3.0,
               "max_formation_error": 0.5, "max_final_velocity": 2.0,
               "reachable": {"found": False, "starts": 7}}
    text = cli_simulate.verdict(summary)
    assert text.startswith("formation NOT reached: the Lyapunov monitor stopped the run at t = 3 s")
    assert "max |e_k| = 0.5" in text and "max |q̇| = 2 rad/s" in text and "S_W found empty in 7 starts" in text


# --- animation ----------------------------------------------------------------------------------


def test_animate_writes_the_html_and_keeps_stdout_json(tmp_path):
    target = tmp_path / "anim" / "case2.html"
    proc = _run("case2", "--duration", "2", "--no-figures", "--json", "--animate", str(target), cwd=tmp_path)
    assert proc.returncode == 1  # 2 s is too short to converge
    data = json.loads(proc.stdout)
    assert data["animation"] == str(target)
    text = target.read_text()
    assert text.lstrip().startswith("<!DOCTYPE html>")
    # Meshcat's static HTML embeds its commands as base64 msgpack; one of them is the recording.
    commands = [msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False) for blob in
                re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', text)]
    (recording,) = [c for c in commands if c.get("type") == "set_animation"]
    paths = {a["path"].split("/")[2] for a in recording["animations"] if a["path"].count("/") >= 2}
    assert {f"manipulator_{i}" for i in range(1, 5)} <= paths
