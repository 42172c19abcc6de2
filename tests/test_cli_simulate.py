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

from flexform_drake.cli import main, sw_check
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
    assert data["monitor"]["status"] == "ok" and data["monitor"]["check"] is None
    assert data["max_formation_error"] < 1e-6
    assert data["U_final"] < 1e-10 * data["U_initial"]
    initial = paper_case(2).initial_state.reshape(4, 4)  # rows (q_i, q̇_i)
    assert data["U_initial"] == pytest.approx(lyapunov_value(paper_case(2), initial), rel=1e-12)
    assert 0 <= data["max_U_rise"] <= 2 * data["energy_drift"] + 1e-12 * data["U_initial"]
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
        main(["simulate", "case2", "--duration", "1", "--accuracy", "1e-9", "--implementation", impl, "--no-figures",
              "--json"])
        data = json.loads(capsys.readouterr().out)
        assert data["implementation"] == impl
        finals[impl] = np.array(data["final_q"])
    # Same equations, same integrator; the step sequences differ only by round-off, which error
    # control turns into differences of order the accuracy A (measured: 15 A here, 8 A at RK5's
    # default 5e-7), hence a tight A and a bound of 100 A.
    np.testing.assert_allclose(finals["python"], finals["symbolic"], rtol=0, atol=1e-7)


# --- bad input: exit 2, one line, no traceback ----------------------------------------------------


@pytest.mark.parametrize("args, fragment", [
    (["case9"], "scenario: 'case9' is neither a paper case"),
    (["case2", "--duration", "-1"], "--duration: must be positive"),
    (["case2", "--accuracy", "2"], "--accuracy: must lie in (0, 1)"),
], ids=["unknown-case", "negative-duration", "accuracy-2"])
def test_installed_command_rejects_bad_input_with_one_line(args, fragment, tmp_path):
    proc = _run(*args, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == ""
    _one_line_error(proc.stderr, fragment)
    assert proc.stderr.startswith(f"flexform simulate: error: {fragment}")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, fragment", [
    (["case2", "--duration", "abc"], "--duration: expected a number, got 'abc'"),
    (["case2", "--duration", "inf"], "--duration: must be positive and finite"),
    (["case2", "--accuracy", "0"], "--accuracy: must lie in (0, 1)"),
    (["case2", "--integrator", "explicit_euler"], "--integrator: 'explicit_euler' is fixed-step"),
    (["case2", "--integrator", "cenic"], "--integrator: 'cenic' needs a MultibodyPlant"),
    (["case2", "--integrator", "rk45"], "--integrator: unknown choice 'rk45'"),
    (["case2", "--duration", "1e308"], "--duration: must be at most MAX_DURATION"),
    (["case2", "--animate", "movie.mp4"], "--animate: expected a .html"),
    (["case2", "--no-figures", "--out", "figs"], "--out: give either --out or --no-figures"),
    (["case2", "--starts", "-1"], "--starts: must be at least 0"),
    (["case2", "--seed", "x"], "--seed: expected an integer"),
    (["nowhere.yaml"], "nowhere.yaml"),
])
def test_bad_options_exit_2_with_one_line(args, fragment, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    _one_line_error(captured.err, fragment)
    assert captured.err.startswith(f"flexform simulate: error: {fragment}")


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
    _one_line_error(captured.err, "S_W is certified empty (interval branch-and-bound")
    assert "use --force" in captured.err


def test_an_uncertified_empty_sample_says_it_is_not_a_proof(capsys, monkeypatch):
    """Without a certificate (budget spent, no python-flint) the refusal rests on the sample and says so."""
    from flexform_drake.analysis import certify
    from flexform_drake.cli import sw_check

    monkeypatch.setattr(sw_check, "precheck", lambda scenario: None)
    monkeypatch.setattr(certify, "certified_empty", lambda scenario, budget, max_boxes: None)
    assert main(["simulate", "case4", "--json"]) == 1
    _one_line_error(capsys.readouterr().err, "S_W is empty as far as 500 starts show (not certified")


def test_the_fallback_certificate_of_a_refusal_counts_boxes_not_seconds():
    """When the sample finds nothing, the joint-space certifier decides within a box budget: the same answer
    on any machine (Case 4: empty; Case 3: not empty)."""
    from flexform_drake.cli import sw_check

    assert sw_check._certified_empty(paper_case(4)) is True
    assert sw_check._certified_empty(paper_case(3)) is False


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
    scenario, record, reach = sw_check.use_reference_shape(paper_case(3), starts=200, seed=0)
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
    _one_line_error(capsys.readouterr().err, "S_W is certified empty")


# --- a failing monitor is reported, not hidden ------------------------------------------------


def _negative_damping(local):
    return FormationController(dataclasses.replace(local, k_d=-local.k_d))


def test_monitor_failure_exits_1_and_names_the_check(monkeypatch, capsys):
    real = simulation.simulate
    monkeypatch.setattr(cli_simulate, "simulate",
                        lambda scenario, **kw: real(scenario, controller_factory=_negative_damping, **kw))
    rc = main(["simulate", "case2", "--duration", "20", "--no-figures"])
    captured = capsys.readouterr()
    assert rc == 1
    assert "Traceback" not in captured.err
    last = captured.out.strip().splitlines()[-1]
    assert last.startswith("formation NOT reached: the Lyapunov monitor stopped the run at t = ")
    assert "(identity check): eq. (31) violated" in last


def _monitor(status, check=None, message="m", time=None):
    return {"status": status, "check": check, "message": message, "time": time, "max_violation": 0.0}


def test_verdict_lists_every_reason():
    summary = {"converged": False, "monitor": _monitor("stopped", "integrated", "U rose by 1 J", 3.0),
               "duration": 3.0, "max_formation_error": 0.5, "max_final_velocity": 2.0,
               "reachable": {"found": False, "starts": 7}}
    text = cli_simulate.verdict(summary)
    assert text.startswith("formation NOT reached: the Lyapunov monitor stopped the run at t = 3 s "
                           "(integrated check): U rose by 1 J")
    assert "max |e_k| = 0.5" in text and "max |q̇| = 2 rad/s" in text and "S_W found empty in 7 starts" in text


def test_verdict_of_a_reported_violation_does_not_say_stopped():
    summary = {"converged": False, "monitor": _monitor("reported", "identity", "eq. (31) violated at 9 checks"),
               "duration": 5.0, "max_formation_error": 0.5, "max_final_velocity": 2.0}
    text = cli_simulate.verdict(summary)
    assert "stopped" not in text and "the Lyapunov monitor reported: eq. (31) violated at 9 checks" in text
    summary.update(converged=True)
    assert cli_simulate.verdict(summary).startswith("formation reached; the Lyapunov monitor reported: ")


def _assumption(manipulator, holds, angle=0.0):
    return {"manipulator": manipulator, "assumption": "A1", "angle_name": f"q_{manipulator},2 + beta_{manipulator}",
            "angle": angle, "spacing": np.pi, "margin": abs(angle), "holds": holds}


def test_verdict_says_when_the_formation_stalled_at_a_singular_configuration():
    summary = {"converged": False, "monitor": _monitor("ok"), "duration": 100.0, "max_formation_error": 6e-3,
               "max_final_velocity": 1e-5, "final_assumptions": [_assumption(1, True, 0.5), _assumption(2, False)]}
    text = cli_simulate.verdict(summary)
    assert ("the formation stalled at a singular configuration: A1 of manipulator 2 (q_2,2 + beta_2 = 0 rad) "
            "fails (Assumption 3.1)") in text
    summary["max_final_velocity"] = 0.5  # still moving: singular, not stalled
    assert "a singular configuration at the final state: A1 of manipulator 2" in cli_simulate.verdict(summary)
    summary["final_assumptions"] = [_assumption(1, True, 0.5)]
    assert "singular" not in cli_simulate.verdict(summary)


def test_a_team_that_stalls_stretched_out_is_told_so():
    """Two fully actuated arms facing each other along the X axis, told to come closer: both end
    fully stretched (q_i,2 = 0, where A1 fails) with the formation far off and U no longer falling."""
    from flexform_drake.model.graph import FormationGraph
    from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
    from flexform_drake.scenario.scenario import Scenario

    arms = tuple(Manipulator(kind=Kind.FULLY_ACTUATED, base=np.array([x, 0.0]), beta=0.0, params=LinkParameters(),
                             q0=np.array([q1, 0.0])) for x, q1 in ((0.0, 0.0), (5.0, np.pi)))
    sc = Scenario(manipulators=arms, graph=FormationGraph(2, [(0, 1)]), method="distance",
                  x_star=np.array([[0.0, 0.0], [0.5, 0.0]]), k_s=0.5, k_d=0.4, duration=20.0, name="stretched")
    result = simulation.simulate(sc)
    summary = result.summary()
    summary["final_assumptions"] = cli_simulate.final_assumptions(result)
    assert result.monitor.status == "ok" and summary["max_formation_error"] > 1
    text = cli_simulate.verdict(summary)
    assert "the formation stalled at a singular configuration: A1 of manipulator 1 (q_1,2 + beta_1 = " in text
    assert "A1 of manipulator 2" in text and text.endswith("fail (Assumption 3.1)")


def test_final_assumptions_are_checked_at_the_last_state():
    """Arm 2 (fully actuated) at full stretch, q_2,2 = 0: A1 fails there; the others hold."""
    sc = paper_case(2)
    states = np.array([[0.3, 0.7, 0, 0], [0.4, 0.0, 0, 0], [0.5, 0.0, 0, 0], [0.0, 0.6, 0, 0]])[None]
    checks = cli_simulate.final_assumptions(type("Result", (), {"scenario": sc, "states": states})())
    assert [(c["manipulator"], c["assumption"], c["holds"]) for c in checks] == [
        (1, "A1", True), (2, "A1", False), (3, "A2", True), (4, "A3", True)]


# --- the monitor's verdict under disturbances: reported, not stopped -----------------------------


def test_camera_noise_run_prints_reported_not_stopped(monkeypatch, tmp_path, capsys):
    """Camera noise on Case 2: the monitor reports (noise voids eq. (31)) and does not stop the run, which goes
    the full 5 s."""
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "case2", "--camera-noise", "0.02", "--duration", "5", "--accuracy", "1e-4", "--json",
                 "--no-figures"]) == 1
    data = json.loads(capsys.readouterr().out)
    monitor = data["monitor"]
    assert set(monitor) == {"status", "check", "message", "time", "max_violation"}
    assert monitor["status"] == "reported" and monitor["check"] == "identity"
    assert 0 < monitor["time"] <= 5 and monitor["max_violation"] > 1e-6
    assert data["duration"] == pytest.approx(5.0)
    # the last line printed without --json
    assert "stopped" not in data["verdict"]
    assert re.search(r"the Lyapunov monitor reported: eq. \(31\) violated at \d+ of \d+ checks", data["verdict"])


def test_one_percent_stiffness_mismatch_is_reported(monkeypatch, tmp_path, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "case2", "--stiffness-mismatch", "0.01", "--duration", "5", "--json",
                 "--no-figures"]) == 1
    monitor = json.loads(capsys.readouterr().out)["monitor"]
    assert monitor["status"] == "reported" and monitor["check"] == "identity"
    assert monitor["max_violation"] > 1e-4  # W; the identity's tolerance is ~1e-10 W here


def test_a_diverging_run_ends_quickly_with_diverged_at_t(monkeypatch, tmp_path, capsys):
    """Case 2 with a 30 % stiffness mismatch spins up (330 rad/s by 2 s); the bound stops it before."""
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "case2", "--stiffness-mismatch", "0.3", "--duration", "30", "--no-figures"]) == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    t = float(re.search(r"the run diverged at t = ([0-9.]+) s: U = ", last).group(1))
    assert 0.5 < t < 2.0


def test_header_comes_before_the_work_and_quiet_silences_it(monkeypatch, capsys):
    def refuse(*args, **kwargs):
        raise cli_simulate.CommandError("stop here", 1)

    monkeypatch.setattr(cli_simulate, "check_reachable", refuse)
    assert main(["simulate", "case2", "--no-figures"]) == 1
    captured = capsys.readouterr()
    assert captured.out.startswith("case2: distance-based, 4 manipulators (FA FA AP PA), 5 edges; symbolic")
    assert main(["simulate", "case2", "--no-figures", "--quiet"]) == 1
    assert capsys.readouterr().out == ""


def test_progress_bar_on_stderr_for_runs_longer_than_the_delay(monkeypatch, capsys):
    monkeypatch.setattr(simulation, "PROGRESS_DELAY", 0.0)
    assert main(["simulate", "case2", "--duration", "1", "--no-figures", "--starts", "0"]) == 1
    captured = capsys.readouterr()
    assert "case2 (simulated s)" in captured.err and "/1 s" in captured.err
    assert "simulated s" not in captured.out
    for flag in ("--quiet", "--json"):
        main(["simulate", "case2", "--duration", "1", "--no-figures", "--starts", "0", flag])
        assert "simulated s" not in capsys.readouterr().err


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


def test_a_library_warning_is_one_line_on_the_cli(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("FLEXFORM_CACHE_DIR", str(tmp_path))  # empty: nothing cached
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert main(["simulate", "case2", "--duration", "0.5", "--no-figures", "--quiet"]) in (0, 1)
    warnings_shown = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warnings_shown and all(line.startswith("flexform simulate: warning: ") for line in warnings_shown)
    assert any("no C compiler found" in line for line in warnings_shown)
