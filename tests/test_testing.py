"""flexform_drake.testing (assertions + pytest plugin), Drake-native default state, add_formation."""

import inspect
import re
import shutil
import types
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from flexform_drake.model import kinematics
from flexform_drake.sim.config import DEFAULT_MAX_STEP
from flexform_drake.sim.diagram import add_formation, build_formation_diagram
from flexform_drake.sim.simulation import simulate
from flexform_drake.testing import (
    assert_formation_reached,
    assert_lyapunov_nonincreasing,
    assert_passive_joints_at_rest,
    monitor_verdict,
)

EXAMPLES = Path(__file__).parent / "examples"


def _interpreted():
    """simulate() kwargs for the interpreted diagram (H1's compiled twin is the default once it lands)."""
    return {"compiled": False} if "compiled" in inspect.signature(simulate).parameters else {}


def _plant_states(handles, root):
    return np.array([p.GetOutputPort("state").Eval(p.GetMyContextFromRoot(root)) for p in handles.plants])


def _dissipated(handles, root):
    return np.array([c.GetOutputPort("dissipated_energy").Eval(c.GetMyContextFromRoot(root))[0]
                     for c in handles.controllers])


# --- Drake-native defaults: a fresh context is the scenario's initial state.

def test_fresh_context_simulates_to_simulates_final_state_bit_for_bit(case2):
    """Simulator(diagram) on a fresh context, no set_initial_state, same SimulatorConfig: the very same bits."""
    config = SimulatorConfig(integration_scheme="radau3", max_step_size=DEFAULT_MAX_STEP, accuracy=1e-2,
                             use_error_control=True)
    result = simulate(case2, config=config, **_interpreted())
    handles = build_formation_diagram(case2)
    simulator = Simulator(handles.diagram)
    ApplySimulatorConfig(config, simulator)
    simulator.AdvanceTo(case2.duration)
    root = simulator.get_context()
    assert root.get_time() == result.times[-1] == case2.duration
    np.testing.assert_array_equal(_plant_states(handles, root), result.states[-1])
    np.testing.assert_array_equal(_dissipated(handles, root), result.dissipated[-1])
    assert simulator.get_integrator().get_num_steps_taken() == result.steps


@pytest.mark.parametrize("implementation", ["symbolic", "python"])
def test_default_context_is_q0_v0_and_W_zero(random_scenario, implementation):
    sc = random_scenario(5)  # random q(0) and nonzero q̇(0)
    handles = build_formation_diagram(sc, implementation=implementation)
    expected = np.array([np.concatenate([m.q0, m.v0]) for m in sc.manipulators])
    context = handles.diagram.CreateDefaultContext()
    np.testing.assert_array_equal(_plant_states(handles, context), expected)
    np.testing.assert_array_equal(_dissipated(handles, context), np.zeros(sc.num_manipulators))
    # SetDefaultContext restores it; SetRandomContext keeps Drake's meaning (nothing random in a plant).
    context.SetContinuousState(np.zeros(context.num_continuous_states()))
    handles.diagram.SetDefaultContext(context)
    np.testing.assert_array_equal(_plant_states(handles, context), expected)
    from pydrake.common import RandomGenerator

    handles.diagram.SetRandomContext(context, RandomGenerator(7))
    np.testing.assert_array_equal(_plant_states(handles, context), expected)


def test_set_initial_state_agrees_with_the_default(case3):
    handles = build_formation_diagram(case3)
    fresh = handles.diagram.CreateDefaultContext()
    written = handles.diagram.CreateDefaultContext()
    written.SetContinuousState(np.full(written.num_continuous_states(), 0.25))
    handles.set_initial_state(written)
    np.testing.assert_array_equal(_plant_states(handles, written), _plant_states(handles, fresh))


# --- add_formation: the AddXxx(builder, ...) recipe.

def test_add_formation_leaves_the_builder_open_for_the_users_systems(case2):
    builder = DiagramBuilder()
    handles = add_formation(builder, case2)
    assert handles.diagram is None
    push = builder.AddNamedSystem("push", ConstantVectorSource(np.zeros(2)))  # a system of the user's own
    built = handles.build(builder)
    assert built is handles and handles.diagram.get_name() == case2.name
    names = {s.get_name() for s in handles.diagram.GetSystems()}
    assert {"push", "lyapunov", "manipulator_1", "controller_4"} <= names
    assert push.get_name() == "push"
    with pytest.raises(ValueError, match=r"^builder: .*already built"):
        handles.build(builder)


def test_add_formation_refuses_a_non_builder(case2):
    with pytest.raises(TypeError, match=r"^builder: expected a pydrake DiagramBuilder, got Scenario"):
        add_formation(case2, case2)


def test_controller_factory_none_keeps_the_default_for_the_other_arms(case2):
    import sys

    sys.path.insert(0, str(EXAMPLES))
    try:
        from my_controllers import MyController
    finally:
        sys.path.remove(str(EXAMPLES))
    handles = build_formation_diagram(case2, controller_factory=lambda local: MyController(local)
                                      if local.index == 2 else None)
    kinds = [type(c).__name__ for c in handles.controllers]
    assert kinds == ["SymbolicController", "SymbolicController", "MyController", "SymbolicController"]
    assert handles.controllers[2].get_name() == "controller_3"


# --- Assertions: pass on the paper's run, fail with messages that say what, when and how much.

def test_assertions_pass_on_case2(formation_run, paper_case):
    result = formation_run("case2")
    assert formation_run("case2") is result  # cached for the session
    assert formation_run("case2", duration=1.0) is not result
    short = formation_run(paper_case("case3"), duration=1.0)
    assert formation_run(paper_case("case3"), duration=1.0) is short  # equal scenarios share a run
    assert_lyapunov_nonincreasing(result)
    assert_formation_reached(result, 1e-6, velocity_tol=1e-6)
    assert_passive_joints_at_rest(result, 1e-6)


def _fake_run(scenario, U, times=None):
    states = np.tile(scenario.initial_state.reshape(scenario.num_manipulators, 4), (len(U), 1, 1))
    times = np.arange(len(U), dtype=float) if times is None else times
    return types.SimpleNamespace(scenario=scenario, times=times, states=states, U=np.asarray(U, float),
                                 accuracy=1e-8, monitor="ok")


def test_lyapunov_assertion_names_the_rise_its_time_and_size(case2):
    run = _fake_run(case2, [4.0, 3.0, 2.0, 2.5, 2.6, 1.0])
    with pytest.raises(AssertionError) as caught:
        assert_lyapunov_nonincreasing(run)
    message = str(caught.value)
    assert message.startswith("case2: U rose by 6.000e-01 J")
    assert "between t = 2 s (U = 2.000000e+00 J) and t = 4 s (U = 2.600000e+00 J)" in message
    assert "first beyond tolerance at t = 3 s" in message and "V(e) (virtual springs)" in message


def test_lyapunov_assertion_within_tolerance_passes_and_rtol_tightens_it(case2):
    run = _fake_run(case2, [4.0, 3.0, 3.0 + 3e-9, 2.0])
    assert_lyapunov_nonincreasing(run)  # 3e-9 J < DEFAULT_RTOL x 4 J
    with pytest.raises(AssertionError, match=r"U rose by 3\.000e-09 J \(tolerance 4\.0e-12 J = 1\.0e-12 x U\(0\)"):
        assert_lyapunov_nonincreasing(run, rtol=1e-12)


def test_lyapunov_assertion_says_when_the_samples_look_resampled(case2):
    run = _fake_run(case2, [4.0, 3.0, 3.5, 2.0], times=np.linspace(0.0, 3.0, 4))
    with pytest.raises(AssertionError, match=r"evenly spaced: a resampled result\?"):
        assert_lyapunov_nonincreasing(run)
    run = _fake_run(case2, [4.0, 3.0, 3.5, 2.0], times=np.array([0.0, 0.5, 1.7, 3.0]))
    with pytest.raises(AssertionError) as caught:
        assert_lyapunov_nonincreasing(run)
    assert "resampled" not in str(caught.value)


def test_lyapunov_assertion_reports_a_stopped_monitor(case2):
    run = _fake_run(case2, [4.0, 3.0])
    run.monitor = "Lyapunov function rose by 1e-3 J at t = 0.5 s"
    with pytest.raises(AssertionError, match=r"^case2: the Lyapunov monitor stopped the run: Lyapunov function rose"):
        assert_lyapunov_nonincreasing(run)


def test_lyapunov_assertion_refuses_a_non_result():
    with pytest.raises(TypeError, match=r"^result: expected a SimulationResult"):
        assert_lyapunov_nonincreasing([1.0, 2.0])


def test_monitor_verdict_reads_strings_and_verdict_objects():
    assert monitor_verdict(types.SimpleNamespace(monitor="ok"))[0] == "ok"
    assert monitor_verdict(types.SimpleNamespace(monitor="reported: U rose"))[:2] == ("reported", "U rose")
    assert monitor_verdict(types.SimpleNamespace(monitor="U is not finite at t = 1 s"))[0] == "diverged"
    verdict = types.SimpleNamespace(status="stopped", message="rose", time=2.5)
    assert monitor_verdict(types.SimpleNamespace(monitor=verdict)) == ("stopped", "rose", 2.5)


@pytest.fixture(scope="module")
def short_case2_run(case2):
    return simulate(case2, duration=2.0)


def test_formation_assertion_names_the_worst_edge_one_based(short_case2_run):
    with pytest.raises(AssertionError) as caught:
        assert_formation_reached(short_case2_run, tol=1e-6)
    message = str(caught.value)
    assert message.startswith("case2: formation not reached at t = 2 s: max |e| = ")
    e = np.abs(short_case2_run.formation_errors()[-1])
    k = int(np.argmax(e))
    i, j = short_case2_run.scenario.graph.edges[k]
    assert f"on edge {k + 1} (manipulator {i + 1} - manipulator {j + 1})" in message
    assert f"{e[k]:.3e}" in message


def test_passive_joint_assertion_names_each_joint(short_case2_run):
    with pytest.raises(AssertionError) as caught:
        assert_passive_joints_at_rest(short_case2_run, tol=1e-6)
    message = str(caught.value)
    assert "q_3,2 of manipulator_3 (AP)" in message and "q_4,1 of manipulator_4 (PA)" in message
    assert f"q = {short_case2_run.q[-1, 2, 1]:.3e} rad" in message


# --- The plugin: registered by entry point; a user's test file passes, and fails for a wrong controller.

def test_plugin_is_registered_by_the_pytest11_entry_point(pytestconfig):
    names = {e.name: e.value for e in entry_points(group="pytest11")}
    assert names.get("flexform") == "flexform_drake.testing.plugin"
    assert pytestconfig.pluginmanager.has_plugin("flexform")


def _user_project(pytester, test_text):
    for name in ("my_team.yaml", "my_controllers.py"):
        shutil.copy(EXAMPLES / name, pytester.path / name)
    pytester.makepyfile(test_user=test_text)
    pytester.syspathinsert()


def test_the_users_example_passes(pytester):
    _user_project(pytester, (EXAMPLES / "test_my_team.py").read_text())
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1)


def test_a_wrong_controller_fails_the_users_test_with_a_clear_message(pytester):
    text = (EXAMPLES / "test_my_team.py").read_text().replace(
        'formation_run("my_team.yaml")',
        'formation_run("my_team.yaml", implementation="python", controller_factory=pumping_controller)')
    _user_project(pytester, "from my_controllers import pumping_controller\n" + text)
    assert "pumping_controller)" in text
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*AssertionError: my_team: U rose by * J (tolerance *) between t = * s*"])


def test_marker_names_the_run_of_formation_result(pytester):
    shutil.copy(EXAMPLES / "my_team.yaml", pytester.path / "my_team.yaml")
    pytester.makepyfile(test_marked="""
        import pytest
        from flexform_drake.testing import assert_lyapunov_nonincreasing

        @pytest.mark.formation_scenario("my_team.yaml", duration=5.0)
        def test_marked(formation_result):
            assert formation_result.times[-1] == 5.0
            assert_lyapunov_nonincreasing(formation_result)

        def test_unmarked(formation_result):
            pass
    """)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*formation_result: mark the test with @pytest.mark.formation_scenario*"])


# --- Python edges are 0-based, the paper's and the files' 1-based: the difference cannot be missed.

def test_one_based_pairs_given_to_the_zero_based_constructor_are_refused_naming_the_base():
    from flexform_drake.model.graph import FormationGraph

    with pytest.raises(ValueError, match=r"^edges: edge 3 \(3, 4\) names node 4, but there are 4 nodes, 0-based "
                                         r"0\.\.3 \(FormationGraph takes 0-based indices; .*from_one_based\)$"):
        FormationGraph(4, [(1, 2), (2, 3), (3, 4), (4, 1)])
    with pytest.warns(UserWarning, match=r"no edge touches node 0 \(manipulator 1\).*were these edges 1-based"):
        FormationGraph(4, [(1, 2), (2, 3), (3, 1)])


def test_from_one_based_is_the_papers_numbering(case2):
    from flexform_drake.model.graph import FormationGraph

    g = FormationGraph.from_one_based(4, [(1, 2), (2, 3), (3, 4), (4, 1), (1, 3)])
    assert g.edges == case2.graph.edges == ((0, 1), (1, 2), (2, 3), (3, 0), (0, 2))
    assert g.one_based_edges == ((1, 2), (2, 3), (3, 4), (4, 1), (1, 3))
    assert eval(repr(g), {"FormationGraph": FormationGraph}).edges == g.edges
    with pytest.raises(ValueError, match=r"^edges: edge 1 \(0, 1\) names manipulator 0, but manipulators are "
                                         r"numbered 1\.\.4"):
        FormationGraph.from_one_based(4, [(0, 1)])


def test_fresh_context_with_a_sampled_delayed_camera_reproduces_simulate(case2):
    """The cameras' hold and delay line default to the initial measurement, so this holds with them too."""
    from flexform_drake.scenario.disturbances import Disturbances

    sc = case2.replace(disturbances=Disturbances(camera_rate=20.0, camera_delay=0.1))
    config = SimulatorConfig(integration_scheme="radau3", max_step_size=DEFAULT_MAX_STEP, accuracy=1e-2,
                             use_error_control=True)
    result = simulate(sc, duration=3.0, config=config, **_interpreted())
    handles = build_formation_diagram(sc)
    simulator = Simulator(handles.diagram)
    ApplySimulatorConfig(config, simulator)
    simulator.AdvanceTo(3.0)
    np.testing.assert_array_equal(_plant_states(handles, simulator.get_context()), result.states[-1])
    fresh = handles.diagram.CreateDefaultContext()
    for camera, m in zip(handles.cameras, sc.manipulators):
        seen = camera.GetOutputPort("measurement").Eval(camera.GetMyContextFromRoot(fresh))
        np.testing.assert_array_equal(seen, kinematics.camera_measurement(m, m.q0))


# --- What a failing user test prints: the arm that broke eq. (31), in a few lines.

USER_TEST = '''
from my_controllers import MyController

from flexform_drake.testing import assert_lyapunov_nonincreasing


def pump_arm_2(local):
    return MyController(local, damping=-1.0 if local.index == 1 else 1.0)


def test_my_team_dissipates(formation_run):  # a Python controller: the interpreted diagram (compiled=False)
    result = formation_run("my_team.yaml", duration=10.0, compiled=False, controller_factory=pump_arm_2)
    assert_lyapunov_nonincreasing(result)
'''


def test_a_failing_user_test_prints_at_most_15_lines_and_names_the_arm(tmp_path):
    import os
    import subprocess
    import sys

    for name in ("my_team.yaml", "my_controllers.py"):
        shutil.copy(EXAMPLES / name, tmp_path / name)
    (tmp_path / "test_user.py").write_text(USER_TEST)
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_user.py"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    report = proc.stdout.splitlines()
    assert len(report) <= 15, proc.stdout
    assert "assertions.py" not in proc.stdout  # the helpers' frames are hidden
    (error,) = [line for line in report if line.startswith("E ")]
    assert "Manipulator 2 (AP) broke eq. (31) first: its loop added" in error
    assert "The run was stopped early at t = " in error


def test_the_arm_note_names_the_broken_arm_with_when_and_how_much(case2):
    from broken_controllers import factory

    run = simulate(case2, duration=3.0, implementation="python", controller_factory=factory("flipped_kd_joint", only=0),
                   monitor_enforce=False)
    with pytest.raises(AssertionError) as caught:
        assert_lyapunov_nonincreasing(run)
    message = str(caught.value)
    found = re.search(r"Manipulator (\d) \(FA\) broke eq\. \(31\) first: its loop added ([0-9.e+-]+) J .* "
                      r"beyond tolerance from t = ([0-9.e+-]+) s", message)
    assert found, message
    assert found.group(1) == "1" and float(found.group(2)) > 0 and 0 < float(found.group(3)) <= 3.0
    assert "stopped early" not in message  # reported only: the run went on


def test_no_arm_is_named_for_the_papers_loop(case2):
    from flexform_drake.testing.power_balance import worst_arm

    run = simulate(case2, duration=3.0)
    assert worst_arm(run, 0, len(run.times) - 1, 1e-9 * run.U[0]) is None


def test_every_helper_says_the_run_was_stopped_early(short_case2_run):
    import dataclasses

    from flexform_drake.systems.lyapunov import MonitorVerdict

    stopped = dataclasses.replace(short_case2_run, monitor=MonitorVerdict("stopped", "identity", "eq. (31) violated",
                                                                          1.5, 2.0))
    for helper in (assert_formation_reached, assert_passive_joints_at_rest, assert_lyapunov_nonincreasing):
        with pytest.raises(AssertionError, match=r"stopped"):
            helper(stopped)
    for helper in (assert_formation_reached, assert_passive_joints_at_rest):
        with pytest.raises(AssertionError, match=r"The run was stopped early at t = 1\.5 s \(monitor: stopped\)"):
            helper(stopped)


def test_every_helper_hides_its_frame():
    import flexform_drake.testing.assertions as helpers

    for name in ("assert_formation_reached", "assert_lyapunov_nonincreasing", "assert_passive_joints_at_rest",
                 "monitor_verdict"):
        assert "__tracebackhide__" in getattr(helpers, name).__code__.co_varnames, name


def test_default_tol_is_the_results_convergence_threshold():
    from flexform_drake.sim.result import CONVERGED_FORMATION_ERROR
    from flexform_drake.testing import DEFAULT_TOL

    assert DEFAULT_TOL is CONVERGED_FORMATION_ERROR


def test_a_push_on_a_passive_joint_is_named_on_its_arm(case2):
    """A torque on manipulator 3's passive elbow (external_torque) is energy its loop adds beyond eq. (31)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    def build_pushed(scenario):
        builder = DiagramBuilder()
        handles = add_formation(builder, scenario)
        push = builder.AddNamedSystem("push", ConstantVectorSource([0.0, 0.3]))  # N m on q_3,2 (passive)
        builder.Connect(push.get_output_port(), handles.plants[2].GetInputPort("external_torque"))
        return handles.build(builder)

    run = simulate(case2, duration=2.0, build=build_pushed)
    with pytest.raises(AssertionError, match=r"Manipulator 3 \(AP\) broke eq\. \(31\) first: its loop added"):
        assert_lyapunov_nonincreasing(run)
