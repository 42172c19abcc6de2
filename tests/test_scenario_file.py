"""Scenario files: YAML round trips, the committed diagrams/*.yaml, and files simulating like built-in cases."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexform_drake.cli import main
from flexform_drake.cli.common import resolve_scenario
from flexform_drake.model.formation import Method
from flexform_drake.model.parameters import LinkParameters
from flexform_drake.scenario.files import (
    dumps_scenario,
    load_scenario,
    loads_scenario,
    paper_scenarios,
    save_scenario,
    scenario_differences,
    scenario_to_dict,
)
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim.simulation import simulate

DIAGRAMS = Path(__file__).resolve().parent.parent / "diagrams"
PAPER_NAMES = sorted(paper_scenarios())

MINIMAL = """
manipulators:
  - {kind: fa, base: [0, 0], q0: [-pi/2, pi/3]}
  - {kind: fa, base: [3, 0], q0: [pi/3, -pi/3]}
  - {kind: ap, base: [3, 2], q0: [pi/3, -pi/3]}
  - {kind: pa, base: [0, 2], q0: [-pi/6, -pi/3]}
graph:
  edges: [[1, 2], [2, 3], [3, 4], [4, 1], [1, 3]]
shape:
  x_star: [[0, 0], [2, 0], [2, 2], [0, 2]]
gains: {k_s: 0.5, k_d: 0.4}
"""


def test_every_paper_scenario_has_a_file_in_diagrams():
    assert sorted(p.stem for p in DIAGRAMS.glob("*.yaml")) == PAPER_NAMES
    assert {"case1", "case2", "case3", "case4", "case1-displacement", "case2-displacement"} <= set(PAPER_NAMES)


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_committed_file_loads_to_the_built_in_scenario(name):
    assert scenario_differences(load_scenario(DIAGRAMS / f"{name}.yaml"), paper_scenarios()[name]) == []


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_committed_file_is_what_the_generator_writes_now(name):
    """Regenerate with `python diagrams/regenerate.py` when paper_case changes."""
    header = (DIAGRAMS / f"{name}.yaml").read_text().split("\nname:")[0]
    header = "\n".join(line.removeprefix("# ").removeprefix("#") for line in header.splitlines())
    assert (DIAGRAMS / f"{name}.yaml").read_text() == dumps_scenario(paper_scenarios()[name], header)


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_committed_file_simulates(name):
    result = simulate(load_scenario(DIAGRAMS / f"{name}.yaml"), duration=0.5)
    assert result.times[-1] == pytest.approx(0.5)
    assert np.all(np.isfinite(result.states))
    assert result.monitor.status == "ok"


@pytest.mark.parametrize("name", ["case2", "case3"])
def test_file_gives_the_same_summary_as_the_built_in_name(name):
    from_file = simulate(resolve_scenario(str(DIAGRAMS / f"{name}.yaml"))).summary()
    built_in = simulate(resolve_scenario(name)).summary()
    for summary in (from_file, built_in):
        summary.pop("wall_seconds")
    assert from_file["duration"] == 100.0
    assert from_file == built_in


def test_paper_case_round_trips_field_by_field(tmp_path):
    for name, scenario in paper_scenarios().items():
        loaded = load_scenario(save_scenario(scenario, tmp_path / f"{name}.yaml"))
        assert scenario_differences(loaded, scenario) == [], name


def test_random_team_round_trips_field_by_field(tmp_path, random_scenario, rng):
    """Non-default parameters, beta, v0, per-edge k_s and per-manipulator k_d survive save/load exactly."""
    scenario = random_scenario(num_nodes=6).replace(accuracy=3e-9, duration=7.25, name="random-team")
    loaded = load_scenario(save_scenario(scenario, tmp_path / "team.yaml"))
    assert scenario_differences(loaded, scenario) == []
    assert len(set(loaded.k_s.tolist())) > 1 and any(m.params != LinkParameters() for m in loaded.manipulators)


def test_edge_lengths_scenario_round_trips(tmp_path):
    scenario = paper_case(2, x_star=None, edge_lengths=[2, 2, 2, 2, 2 * math.sqrt(2)])
    text = (save_scenario(scenario, tmp_path / "lengths.yaml")).read_text()
    assert "edge_lengths" in text and "x_star" not in text
    assert scenario_differences(load_scenario(tmp_path / "lengths.yaml"), scenario) == []


def test_scenario_differences_sees_a_changed_field():
    a = paper_case(2)
    b = a.replace(manipulators=a.manipulators[:2] + (a.manipulators[2].replace(beta=0.1),) + a.manipulators[3:])
    assert scenario_differences(a, b) == ["manipulators[3].beta"]
    assert scenario_differences(a, a.replace(k_d=0.41)) == ["k_d"]


def test_to_dict_is_plain_data():
    data = scenario_to_dict(paper_case(3))
    allowed = (str, float, int, list, dict)

    def walk(x):
        assert isinstance(x, allowed), type(x)
        for v in (x.values() if isinstance(x, dict) else x if isinstance(x, list) else []):
            walk(v)

    walk(data)
    assert data["graph"]["edges"][4] == [1, 3]  # 1-based, the paper's diagonal edge


def test_hand_written_file_with_pi_expressions_equals_case2():
    loaded = loads_scenario(MINIMAL, "minimal", default_name="case2")
    assert loaded.manipulators[0].q0[0] == -math.pi / 2
    assert loaded.manipulators[3].q0[0] == -math.pi / 6
    assert scenario_differences(loaded, paper_case(2)) == []


def test_incidence_matrix_gives_the_same_graph_as_edges():
    text = MINIMAL.replace("edges: [[1, 2], [2, 3], [3, 4], [4, 1], [1, 3]]",
                           "incidence: [[1, 0, 0, -1, 1], [-1, 1, 0, 0, 0], [0, -1, 1, 0, -1], [0, 0, -1, 1, 0]]")
    assert loads_scenario(text).graph.edges == paper_case(2).graph.edges


def test_exponent_without_dot_is_a_float():
    """PyYAML alone reads '1e-8' as a string; the loader reads it as a number."""
    assert loads_scenario(MINIMAL + "accuracy: 1e-8\n").accuracy == 1e-8


def test_defaults_for_optional_fields():
    s = loads_scenario(MINIMAL, default_name="mine")
    assert s.name == "mine" and s.method is Method.DISTANCE and s.duration == 100.0 and s.accuracy is None
    np.testing.assert_array_equal(s.manipulators[1].v0, [0.0, 0.0])
    assert s.manipulators[1].beta == 0.0 and s.manipulators[1].params == LinkParameters()


def test_params_override_only_the_given_fields():
    s = loads_scenario(MINIMAL.replace("{kind: ap, base: [3, 2],", "{kind: ap, base: [3, 2], params: {m2: 2.5},"))
    assert s.manipulators[2].params == LinkParameters(m2=2.5)


def test_file_name_is_the_default_name(tmp_path):
    path = tmp_path / "my-team.yaml"
    path.write_text(MINIMAL)
    assert load_scenario(path).name == "my-team"


def test_resolve_scenario_routes_yaml_and_applies_the_method_override():
    s = resolve_scenario(str(DIAGRAMS / "case2.yaml"), "displacement")
    assert s.method is Method.DISPLACEMENT and s.name == "case2-displacement"
    assert isinstance(s, Scenario)


def test_cli_diagram_accepts_a_scenario_file(tmp_path):
    out = tmp_path / "c2.dot"
    assert main(["diagram", str(DIAGRAMS / "case2.yaml"), "--out", str(out)]) == 0
    assert 'digraph "case2"' in out.read_text()  # the formation view, named after the scenario


@pytest.mark.parametrize("name", ["case2", "case3"])
def test_cli_simulate_of_the_file_prints_what_the_case_name_prints(name, capsys):
    """`flexform simulate diagrams/case2.yaml` works like `flexform simulate case2` (full 100 s)."""

    def run(spec):
        assert main(["simulate", spec, "--json", "--no-figures", "--starts", "0"]) == 0
        out = json.loads(capsys.readouterr().out)
        out.pop("wall_seconds")
        return out

    from_file = run(str(DIAGRAMS / f"{name}.yaml"))
    assert from_file["converged"] and from_file["duration"] == 100.0
    assert from_file == run(name)


def test_disturbances_section_round_trips():
    from flexform_drake.scenario.disturbances import Disturbances

    scenario = paper_case(2, disturbances=Disturbances(viscous_friction=0.02, camera_noise=0.01, camera_rate=50.0,
                                                       noise_seed=3))
    again = loads_scenario(dumps_scenario(scenario))
    assert scenario_differences(scenario, again) == []
    assert again.disturbances.to_dict() == scenario.disturbances.to_dict()


def test_disturbances_section_rejects_a_misspelt_key():
    text = dumps_scenario(paper_case(2)) + "disturbances: {viscous_frcition: 0.02}\n"
    expected = r"disturbances\.viscous_frcition: unknown key .*did you mean 'viscous_friction'"
    with pytest.raises(ValueError, match=expected):
        loads_scenario(text)
