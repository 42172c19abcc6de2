"""The twin recalled from the scenario (``sim.recall``): the same run as the built diagram's, bit for bit,
without building the diagram; a stale record or a changed scenario never reuses the wrong library."""

import dataclasses
import json

import numpy as np
import pytest

import flexform_drake as ff
from flexform_drake.model.graph import FormationGraph
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim import compile as compile_module
from flexform_drake.sim import diagram as diagram_module
from flexform_drake.sim import recall, toolchain
from flexform_drake.sim.compile import compile_formation
from flexform_drake.sim.diagram import build_formation_diagram

DURATION = 2.0


def built(scenario, **kwargs):
    """The factory's diagram through a factory of the caller's: the recall never applies."""
    return build_formation_diagram(scenario, **kwargs)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))
    return tmp_path


@pytest.fixture
def work(monkeypatch):
    """Counts of interpreted diagrams built and of diagrams read for their twin."""
    counts = {"built": 0, "read": 0}
    add, read = diagram_module.add_formation, compile_module._read

    def counted_add(*args, **kwargs):
        counts["built"] += 1
        return add(*args, **kwargs)

    def counted_read(*args, **kwargs):
        counts["read"] += 1
        return read(*args, **kwargs)

    monkeypatch.setattr(diagram_module, "add_formation", counted_add)
    monkeypatch.setattr(compile_module, "_read", counted_read)
    return counts


def assert_same_run(a, b):
    for field in ("times", "states", "dissipated"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert a.monitor == b.monitor
    for field in ("steps", "derivative_evaluations", "integrator", "accuracy", "path", "state_slices"):
        assert getattr(a, field) == getattr(b, field), field
    for field in ("max_U_rise", "energy_drift"):
        assert np.array_equal(getattr(a, field), getattr(b, field), equal_nan=True), field
    summary_a, summary_b = a.summary(), b.summary()
    summary_a.pop("wall_seconds"), summary_b.pop("wall_seconds")
    assert json.dumps(summary_a) == json.dumps(summary_b)


SCENARIOS = {"case2": lambda: paper_case(2), "case3-displacement": lambda: paper_case(3, method="displacement"),
             "strip16": lambda: triangulated_strip(16, num_underactuated=3)}


@pytest.mark.parametrize("name", SCENARIOS)
def test_recalled_run_equals_the_built_one_bit_for_bit(name, cache, work):
    scenario = SCENARIOS[name]()
    first = ff.simulate(scenario, duration=DURATION)
    assert work == {"built": 1, "read": 1}
    again = ff.simulate(scenario, duration=DURATION)
    assert work == {"built": 1, "read": 1}  # recalled: no diagram built, none read
    reference = ff.simulate(scenario, duration=DURATION, build=built)
    assert work == {"built": 2, "read": 2}
    assert again.path == "discrete twin" and again.monitor.status == "ok"
    assert_same_run(first, again)
    assert_same_run(reference, again)


def test_recalled_continuous_twin_with_the_python_monitor(cache, work):
    scenario = paper_case(2)
    reference = ff.simulate(scenario, duration=DURATION, integrator="runge_kutta3", build=built)
    ff.simulate(scenario, duration=DURATION, integrator="runge_kutta3")  # remembers its twin
    recalled = ff.simulate(scenario, duration=DURATION, integrator="runge_kutta3")
    assert work["built"] == 2
    assert recalled.path == "continuous twin"
    assert_same_run(reference, recalled)


def test_the_initial_state_duration_and_name_reuse_the_library(cache, work):
    scenario = paper_case(2)
    ff.simulate(scenario, duration=DURATION)
    moved = scenario.replace(name="moved", duration=3.0, manipulators=tuple(
        m.replace(q0=m.q0 + 0.1, v0=m.v0 - 0.05) for m in scenario.manipulators))
    assert recall.scenario_key(moved, {}) == recall.scenario_key(scenario, {})
    recalled = ff.simulate(moved, duration=DURATION)
    assert work["built"] == 1
    assert recalled.scenario is moved and recalled.summary()["scenario"] == "moved"
    assert np.array_equal(recalled.states[0], moved.initial_state.reshape(-1, 4))
    assert_same_run(ff.simulate(moved, duration=DURATION, build=built), recalled)


def _changed(scenario):
    """Scenarios whose compiled equations differ from ``scenario``'s (Case 2: a square with a diagonal)."""
    first = scenario.manipulators[0]
    stiffer = first.replace(params=dataclasses.replace(first.params, m1=first.params.m1 * 1.01))
    other_graph = FormationGraph(4, [(0, 1), (1, 2), (2, 3), (3, 0), (1, 3)])  # the other diagonal
    return {"k_s": scenario.replace(k_s=np.asarray(scenario.k_s) * 1.5),
            "k_d": scenario.replace(k_d=0.41),
            "link": scenario.replace(manipulators=(stiffer, *scenario.manipulators[1:])),
            "base": scenario.replace(manipulators=(first.replace(base=first.base + 1e-9),
                                                   *scenario.manipulators[1:])),
            "graph": scenario.replace(graph=other_graph, k_s=0.5),
            "method": paper_case(2, method="displacement").replace(name=scenario.name),
            "friction": scenario.replace(disturbances={"viscous_friction": 0.01}),
            "torque_limit": scenario.replace(disturbances={"torque_limit": 5.0})}


def test_equal_link_parameters_in_distinct_objects_give_one_key():
    base = paper_case(2)
    copies = tuple(m.replace(params=dataclasses.replace(m.params)) for m in base.manipulators)
    assert all(c.params is not m.params for c, m in zip(copies, base.manipulators))
    assert recall.scenario_key(base.replace(manipulators=copies), {}) == recall.scenario_key(base, {})


def test_a_scenario_whose_equations_differ_never_reuses_the_library(cache, work):
    base = paper_case(2)
    ff.simulate(base, duration=DURATION)
    base_key = recall.scenario_key(base, {})
    keys = {base_key}
    for label, scenario in _changed(base).items():
        key = recall.scenario_key(scenario, {})
        assert key is not None and key not in keys, label
        keys.add(key)
        before = work["built"]
        result = ff.simulate(scenario, duration=DURATION)
        assert work["built"] == before + 1, label  # a miss: the diagram is built
        assert_same_run(ff.simulate(scenario, duration=DURATION, build=built), result)
    assert recall.scenario_key(base, {"implementation": "python"}) not in keys
    assert recall.scenario_key(base, {"disturbances": {"viscous_friction": 0.01}}) == \
        recall.scenario_key(_changed(base)["friction"].replace(disturbances=None),
                            {"disturbances": {"viscous_friction": 0.01}})


def _record_path(cache, key):
    return cache / f"flexform-scenario-{key[:32]}.json"


def test_a_stale_or_altered_record_is_a_miss_and_is_rewritten(cache, work):
    case2, other = paper_case(2), paper_case(2, k_d=0.5)
    ff.simulate(case2, duration=DURATION)
    key, other_key = recall.scenario_key(case2, {}), recall.scenario_key(other, {})
    path, other_path = _record_path(cache, key), _record_path(cache, other_key)
    # Case 2's record under the other scenario's name: a key mismatch, never Case 2's library.
    other_path.write_text(path.read_text())
    result = ff.simulate(other, duration=DURATION)
    assert work["built"] == 2
    assert json.loads(other_path.read_text())["scenario_key"] == other_key
    assert json.loads(other_path.read_text())["twin_key"] != json.loads(path.read_text())["twin_key"]
    assert_same_run(ff.simulate(other, duration=DURATION, build=built), result)
    built_count = work["built"]
    # An altered field (the checksum no longer matches), then a record that is not JSON.
    record = json.loads(path.read_text())
    record["num_states"] += 1
    for text in (json.dumps(record), "{not json", ""):
        path.write_text(text)
        ff.simulate(case2, duration=DURATION)
        built_count += 1
        assert work["built"] == built_count
        assert recall._read(key) is not None  # rewritten
    ff.simulate(case2, duration=DURATION)
    assert work["built"] == built_count  # and recalled again


def test_a_missing_library_is_a_miss(cache, work):
    scenario = paper_case(2)
    ff.simulate(scenario, duration=DURATION)
    for library in cache.glob("flexform-twin-*.so"):
        library.unlink()
    result = ff.simulate(scenario, duration=DURATION)
    assert work["built"] == 2 and result.path == "discrete twin"
    assert list(cache.glob("flexform-twin-*.so"))
    ff.simulate(scenario, duration=DURATION)
    assert work["built"] == 2


def test_what_the_key_cannot_cover_is_never_recalled(cache, work):
    scenario = paper_case(2)
    assert recall.scenario_key(scenario, {}) is not None
    assert recall.scenario_key(scenario, {"controller_factory": lambda local: None}) is None
    assert recall.scenario_key(scenario, {"log": True}) is None
    assert recall.scenario_key(scenario, {"disturbances": {"camera_rate": 50.0}}) is None
    assert recall.scenario_key(scenario.replace(disturbances={"camera_noise": 0.01}), {}) is None
    # A twin that keeps systems outside it is not remembered, whatever the key.
    camera = scenario.replace(disturbances={"camera_rate": 50.0})
    twin = compile_formation(build_formation_diagram(camera))
    assert twin.system.wiring.kept
    assert not recall.remember(recall.scenario_key(scenario, {}), twin)
    # compiled=False and a factory of the caller's build every time.
    ff.simulate(scenario, duration=DURATION)
    ff.simulate(scenario, duration=DURATION, compiled=False)
    ff.simulate(scenario, duration=DURATION, build=built)
    assert work["built"] == 4


def test_a_change_of_the_package_or_of_drake_is_a_miss(cache, work, monkeypatch):
    from flexform_drake.sim import fingerprint

    scenario = paper_case(2)
    ff.simulate(scenario, duration=DURATION)
    key = recall.scenario_key(scenario, {})
    monkeypatch.setattr(fingerprint, "package_fingerprint", lambda: "another revision of the code")
    assert recall.scenario_key(scenario, {}) != key
    ff.simulate(scenario, duration=DURATION)
    assert work["built"] == 2
