"""Bad scenario files: each gives one line naming the file, the field and the bad value — from
``load_scenario`` (ValueError) and from the CLI (non-zero exit, one stderr line, no traceback)."""

import subprocess
import sys
from pathlib import Path

import pytest

from flexform_drake.cli import main
from flexform_drake.scenario.files import load_scenario

GOOD = """\
name: good
method: distance
manipulators:
  - {kind: fa, base: [0, 0], q0: [-pi/2, pi/3]}
  - {kind: fa, base: [3, 0], q0: [pi/3, -pi/3], v0: [0, 0]}
  - {kind: ap, base: [3, 2], beta: 0.0, q0: [pi/3, -pi/3]}
  - {kind: pa, base: [0, 2], q0: [-pi/6, -pi/3]}
graph:
  edges: [[1, 2], [2, 3], [3, 4], [4, 1], [1, 3]]
shape:
  x_star: [[0, 0], [2, 0], [2, 2], [0, 2]]
gains: {k_s: 0.5, k_d: 0.4}
duration: 1.0
"""
EDGES = "edges: [[1, 2], [2, 3], [3, 4], [4, 1], [1, 3]]"
M1 = "{kind: fa, base: [0, 0], q0: [-pi/2, pi/3]}"
M2 = "{kind: fa, base: [3, 0], q0: [pi/3, -pi/3], v0: [0, 0]}"
M3 = "{kind: ap, base: [3, 2], beta: 0.0, q0: [pi/3, -pi/3]}"
M4 = "{kind: pa, base: [0, 2], q0: [-pi/6, -pi/3]}"
X_STAR = "x_star: [[0, 0], [2, 0], [2, 2], [0, 2]]"


def edit(old, new):
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


# (id, file text, fragments the one-line message must contain: the field path and the bad value)
BAD = [
    ("unknown-top-level-key", GOOD + "durration: 5\n", ["durration", "unknown key", "did you mean 'duration'"]),
    ("unknown-manipulator-key", edit(M2, M2.replace("q0:", "qo:")), ["manipulators[2].qo", "did you mean 'q0'"]),
    ("unknown-parameter", edit(M1, M1.replace("q0:", "params: {mass1: 2}, q0:")), ["manipulators[1].params.mass1"]),
    ("wrong-type-gain", edit("k_d: 0.4", "k_d: fast"), ["gains.k_d", "expected a number", "'fast'"]),
    ("wrong-type-boolean", edit("beta: 0.0", "beta: true"), ["manipulators[3].beta", "expected a number", "True"]),
    ("non-list-base", edit("base: [3, 0]", "base: 3"), ["manipulators[2].base", "expected a list", "got 3"]),
    ("short-q0", edit("q0: [-pi/6, -pi/3]", "q0: [0.1]"), ["manipulators[4].q0", "expected 2", "got 1"]),
    ("N-mismatch-x_star", edit(X_STAR, "x_star: [[0, 0], [2, 0], [2, 2]]"),
     ["shape.x_star", "expected 4 positions", "got 3"]),
    ("N-mismatch-incidence", edit(EDGES, "incidence: [[1, 0], [-1, 1], [0, -1]]"),
     ["graph.incidence", "3 rows", "4 manipulators"]),
    ("non-rigid-graph-distance", edit(EDGES, "edges: [[1, 2], [2, 3], [3, 4], [4, 1]]"),
     ["graph", "not infinitesimally rigid", "2N-3 = 5"]),
    ("disconnected-graph-displacement",
     edit("method: distance", "method: displacement").replace(EDGES, "edges: [[1, 2], [3, 4]]"),
     ["graph", "not connected", "displacement"]),
    ("negative-mass", edit(M3, M3.replace("q0:", "params: {m1: -1}, q0:")),
     ["manipulators[3].params.m1", "must be positive", "got -1"]),
    ("nan", edit("beta: 0.0", "beta: .nan"), ["manipulators[3].beta", "must be finite", "nan"]),
    ("infinite-position", edit(X_STAR, "x_star: [[0, 0], [2, .inf], [2, 2], [0, 2]]"),
     ["shape.x_star[2][2]", "must be finite", "inf"]),
    # alpha2 = m2 l2^2 + I2 = 0.06 = m2 L1 l2 = alpha3 (Lemma 2.2 fails for a PA arm)
    ("PA-alpha2-equals-alpha3", edit(M4, M4.replace("q0:", "params: {m2: 1.0, l2: 0.2, L1: 0.3, I2: 0.02}, q0:")),
     ["manipulators[4].params", "alpha2 = alpha3"]),
    ("CoM-outside-link", edit(M1, M1.replace("q0:", "params: {l1: 0.5}, q0:")),
     ["manipulators[1].params.l1", "0.5"]),
    ("missing-q0", edit(M2, "{kind: fa, base: [3, 0]}"), ["manipulators[2].q0", "missing"]),
    ("missing-shape", GOOD.replace(X_STAR, "").replace("shape:\n", ""), ["shape", "missing"]),
    ("duplicate-edge", edit(EDGES, "edges: [[1, 2], [2, 3], [3, 4], [4, 1], [1, 3], [3, 1]]"),
     ["graph.edges", "edge 6 (3, 1)", "duplicate"]),
    ("self-loop", edit(EDGES, "edges: [[1, 2], [2, 2], [3, 4], [4, 1], [1, 3]]"),
     ["graph.edges", "edge 2", "self-loop"]),
    ("bad-kind", edit("kind: ap", "kind: xa"), ["manipulators[3].kind", "'xa'"]),
    ("edge-index-out-of-range", edit(EDGES, "edges: [[1, 2], [2, 3], [3, 4], [4, 1], [1, 5]]"),
     ["graph.edges[5]", "manipulator 5", "1 to 4"]),
    ("edge-index-zero-based", edit(EDGES, "edges: [[0, 1], [1, 2], [2, 3], [3, 0], [0, 2]]"),
     ["graph.edges[1]", "manipulator 0"]),
    ("non-integer-edge", edit(EDGES, "edges: [[1, 2.5], [2, 3], [3, 4], [4, 1], [1, 3]]"),
     ["graph.edges[1]", "expected an integer", "2.5"]),
    ("both-edges-and-incidence", edit(EDGES, EDGES + "\n  incidence: [[1], [-1], [0], [0]]"),
     ["graph", "exactly one of 'edges'"]),
    ("empty-manipulators", edit(f"  - {M1}\n  - {M2}\n  - {M3}\n  - {M4}\n", "  []\n"),
     ["manipulators", "got none"]),
    ("one-manipulator", edit(f"  - {M2}\n  - {M3}\n  - {M4}\n", ""), ["manipulators", "at least two", "got 1"]),
    ("params-not-a-mapping", edit(M1, M1.replace("q0:", "params: [1, 2], q0:")),
     ["manipulators[1].params", "expected a mapping", "[1, 2]"]),
    ("yaml-syntax-error", edit("gains: {k_s: 0.5, k_d: 0.4}", "gains: {k_s: 0.5, k_d: 0.4"),
     ["YAML syntax error", "line"]),
    ("repeated-key", GOOD + "duration: 2.0\n", ["repeated key 'duration'", "line"]),
    ("negative-duration", edit("duration: 1.0", "duration: -5"), ["duration", "must be positive", "-5"]),
    ("bad-method", edit("method: distance", "method: distanse"), ["method", "'distanse'"]),
    ("k_s-wrong-length", edit("k_s: 0.5", "k_s: [0.5, 0.5, 0.5]"), ["gains.k_s", "1 or 5", "got 3"]),
    ("negative-gain", edit("k_s: 0.5", "k_s: -0.5"), ["gains.k_s", "positive", "-0.5"]),
    ("edge-lengths-with-displacement",
     edit("method: distance", "method: displacement").replace(X_STAR, "edge_lengths: 2.0"),
     ["shape.edge_lengths", "displacement method needs x_star"]),
    ("not-a-mapping", "- kind: fa\n- kind: ap\n", ["expected a mapping"]),
    ("empty-file", "", ["is empty"]),
]
IDS = [case[0] for case in BAD]


def test_the_table_has_at_least_15_distinct_cases():
    assert len(set(IDS)) == len(BAD) >= 15


def test_the_good_file_loads(tmp_path):
    """The table's base text is valid, so every error below comes from its one edit."""
    path = tmp_path / "good.yaml"
    path.write_text(GOOD)
    assert load_scenario(path).num_manipulators == 4


def _write(tmp_path, case_id, text):
    path = tmp_path / f"bad-{case_id}.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("case_id, text, fragments", BAD, ids=IDS)
def test_load_scenario_names_file_field_and_value(tmp_path, case_id, text, fragments):
    path = _write(tmp_path, case_id, text)
    with pytest.raises(ValueError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def _assert_one_line_error(rc, err, command, path):
    assert rc == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"flexform {command}: error: {path}: ")


@pytest.mark.parametrize("case_id, text, fragments", BAD, ids=IDS)
def test_cli_simulate_gives_one_line_and_exit_2(tmp_path, capsys, case_id, text, fragments):
    path = _write(tmp_path, case_id, text)
    rc = main(["simulate", str(path)])
    _assert_one_line_error(rc, capsys.readouterr().err, "simulate", path)


@pytest.mark.parametrize("command", [["diagram", "--out", "x.dot"], ["draw", "--out", "x.png"]])
@pytest.mark.parametrize("case_id, text, fragments", BAD[:6], ids=IDS[:6])
def test_cli_diagram_and_draw_give_one_line_and_exit_2(tmp_path, capsys, monkeypatch, command, case_id, text,
                                                      fragments):
    monkeypatch.chdir(tmp_path)
    path = _write(tmp_path, case_id, text)
    rc = main([command[0], str(path), *command[1:]])
    _assert_one_line_error(rc, capsys.readouterr().err, command[0], path)
    assert not (tmp_path / command[2]).exists()


@pytest.mark.parametrize("case_id", ["negative-mass", "yaml-syntax-error"])
def test_installed_command_prints_no_traceback(tmp_path, case_id):
    """Through the real entry point, in a fresh process."""
    text = dict((c[0], c[1]) for c in BAD)[case_id]
    path = _write(tmp_path, case_id, text)
    flexform = Path(sys.executable).with_name("flexform")
    proc = subprocess.run([str(flexform), "simulate", str(path)], capture_output=True, text=True, timeout=120)
    _assert_one_line_error(proc.returncode, proc.stderr, "simulate", path)
