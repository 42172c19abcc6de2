"""The default factory's diagram is built only when it runs: ``simulate`` reads the twin from the
DiagramBuilder (``compile_parts(builder=)``, ``path.choose_unbuilt_path``), with the same C text,
layout, wiring and key as from the built diagram, and the same warnings when the twin cannot be made."""

import functools
import warnings

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

import flexform_drake as ff
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim import compile as compile_module
from flexform_drake.sim import diagram as diagram_module
from flexform_drake.sim import toolchain
from flexform_drake.sim.diagram import FormationDiagram, add_formation, add_loggers, build_formation_diagram
from flexform_drake.sim.reading import NotCompilable
from flexform_drake.warning_categories import TwinFallbackWarning

DURATION = 1.0
# The factory's diagram through a factory of the caller's: built, then read (never recalled).
BUILT = functools.partial(build_formation_diagram)


@pytest.fixture
def builds(tmp_path, monkeypatch):
    """An empty twin cache, and the scenarios whose interpreted root diagram was built
    (``FormationDiagram.build``), in order."""
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))
    counts = []
    build = FormationDiagram.build

    def counted(self, *args, **kwargs):
        counts.append(self.scenario.name)
        return build(self, *args, **kwargs)

    monkeypatch.setattr(FormationDiagram, "build", counted)
    return counts


READ = {
    "case1": (lambda: paper_case(1), {}),
    "case2-displacement": (lambda: paper_case(2, method="displacement"), {}),
    "case3": (lambda: paper_case(3), {}),
    "strip16": (lambda: triangulated_strip(16, num_underactuated=3), {}),
    "python": (lambda: paper_case(2), {"implementation": "python"}),
    "friction-mismatch-limit": (lambda: paper_case(3), {"disturbances": {
        "viscous_friction": 0.02, "coulomb_friction": 0.01, "stiffness_mismatch": 0.05, "length_mismatch": 0.02,
        "torque_limit": 5.0}}),
    "camera": (lambda: paper_case(2), {"disturbances": {"camera_rate": 50.0, "camera_noise": 0.001}}),
}


@pytest.mark.parametrize("name", READ)
def test_the_builder_reads_as_the_built_diagram(name):
    make, kwargs = READ[name]
    builder = DiagramBuilder()
    scenario = make()
    handles = add_formation(builder, scenario, **kwargs)
    unbuilt = compile_module._read(handles, builder)
    unbuilt_sources = unbuilt.sources()
    handles.build(builder)
    read = compile_module._read(handles)
    assert unbuilt.sources() == unbuilt_sources == read.sources()
    assert unbuilt.key == read.key
    assert unbuilt.layout == read.layout
    assert [leaf.path for leaf in unbuilt.reader.order] == \
        [leaf.path.removeprefix(f"::{scenario.name}") for leaf in read.reader.order]  # the same leaves, in order
    for field in ("inputs", "outputs", "signal_size"):
        assert getattr(unbuilt.wiring, field) == getattr(read.wiring, field), field
    assert [k.original for k in unbuilt.wiring.kept] == [k.original for k in read.wiring.kept]


def test_without_a_builder_an_unbuilt_formation_is_not_compilable():
    handles = add_formation(DiagramBuilder(), paper_case(2))
    with pytest.raises(NotCompilable, match="no built diagram"):
        compile_module._read(handles)
    with pytest.warns(TwinFallbackWarning, match="no built diagram"):
        assert compile_module.compile_parts(handles) is None


@pytest.mark.parametrize("integrator", [None, "runge_kutta3"], ids=["discrete", "continuous"])
def test_the_twin_runs_without_the_interpreted_diagram_built(builds, integrator):
    scenario = paper_case(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TwinFallbackWarning)
        result = ff.simulate(scenario, duration=DURATION, integrator=integrator)
    assert builds == []
    assert result.path == ("continuous twin" if integrator else "discrete twin")
    reference = ff.simulate(scenario, duration=DURATION, integrator=integrator, build=BUILT)
    assert builds == [scenario.name]
    np.testing.assert_array_equal(result.states, reference.states)
    assert result.summary()["final_q"] == reference.summary()["final_q"]


def _fallback_runs(scenario, **kwargs):
    """(result, warning messages) of the default call and of the built one, each with a fresh twin."""
    runs = []
    for build in (build_formation_diagram, BUILT):
        with pytest.warns(TwinFallbackWarning) as notices:
            result = ff.simulate(scenario, duration=0.2, build=build, **kwargs)
        runs.append((result, [str(n.message) for n in notices if n.category is TwinFallbackWarning]))
    return runs


def test_without_a_compiler_the_diagram_is_built_and_warns_as_the_built_path(builds, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    scenario = paper_case(2)
    (default, default_notices), (reference, reference_notices) = _fallback_runs(scenario)
    assert builds == [scenario.name, scenario.name]  # each built once, to run
    assert default.path == reference.path == "interpreted diagram"
    assert default_notices == reference_notices and len(default_notices) == 1
    assert "no C compiler found" in default_notices[0]
    np.testing.assert_array_equal(default.states, reference.states)


def test_a_twin_refused_on_reading_warns_with_the_built_diagrams_names(builds, monkeypatch):
    """A leaf the reader refuses: the warning names it with the root diagram's name, as when read built."""
    check = compile_module.check_expressions

    def refuse_the_second_controller(leaf):
        if "controller_2" in leaf.path:
            raise NotCompilable(f"{leaf.path}: refused")
        return check(leaf)

    monkeypatch.setattr(compile_module, "check_expressions", refuse_the_second_controller)
    scenario = paper_case(2)
    (default, default_notices), (reference, reference_notices) = _fallback_runs(scenario)
    assert default_notices == reference_notices and len(default_notices) == 1
    assert f"{scenario.name}::controller_2::law: refused" in default_notices[0]
    assert default.path == reference.path == "interpreted diagram"
    np.testing.assert_array_equal(default.states, reference.states)


def test_loggers_added_later_make_the_same_diagram():
    scenario = paper_case(3)
    builder = DiagramBuilder()
    handles = add_formation(builder, scenario, log=False)
    assert handles.state_loggers == [] and handles.dissipation_loggers == []
    later = add_loggers(builder, handles).build(builder).diagram
    at_once = build_formation_diagram(scenario).diagram
    assert [s.get_name() for s in later.GetSystems()] == [s.get_name() for s in at_once.GetSystems()]
    assert len(later.connection_map()) == len(at_once.connection_map())
    assert later.get_name() == at_once.get_name()
    with pytest.raises(ValueError, match="already built or logged"):
        add_loggers(DiagramBuilder(), handles)


def test_a_twin_run_adds_no_loggers_to_the_unbuilt_diagram(builds, monkeypatch):
    made = []
    log = diagram_module.LogVectorOutput

    def counted(*args, **kwargs):
        made.append(args)
        return log(*args, **kwargs)

    monkeypatch.setattr(diagram_module, "LogVectorOutput", counted)
    scenario = paper_case(2)
    result = ff.simulate(scenario, duration=DURATION)
    assert made == [] and builds == [] and result.path == "discrete twin"
    assert result.states.shape[1:] == (scenario.num_manipulators, 4)
    reference = ff.simulate(scenario, duration=DURATION, build=BUILT)
    assert len(made) == 2 * scenario.num_manipulators
    np.testing.assert_array_equal(result.states, reference.states)
    np.testing.assert_array_equal(result.dissipated, reference.dissipated)
