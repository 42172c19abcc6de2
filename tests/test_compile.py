"""The compiled twin (sim/compile.py) is the formation diagram, evaluated as one C function.

Derivatives are compared with the interpreted diagram's at random states (every kind mix, both
methods, friction on and off, random teams); trajectories with one fixed-step integrator (the same
arithmetic map, so rounding-level differences stay rounding-level); U, U̇ and U̇_ideal with the
interpreted ``lyapunov_rates``; cameras and saturations kept as they are (partial compilation);
the fallback when a system can be neither compiled nor kept, or no compiler works. With an
error-controlled integrator the twin takes the same steps up to the rounding of the step-size
controller (sample times within ~1e-11 s, measured on Case 2 at RK5 1e-6), so that comparison
is short.
"""

import json
import re

import numpy as np
import pytest
from fixed_step import fixed_step_logs
from pydrake.systems.framework import LeafSystem
from twin_checks import assert_derivatives_equal as _assert_derivatives_equal
from twin_checks import random_state as _random_state
from twin_checks import twin_of as _twin

from flexform_drake.names import neighbour_port_name
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim import compile as twin_module
from flexform_drake.sim import csources, toolchain
from flexform_drake.sim import path as path_module
from flexform_drake.sim.compile import compile_formation
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems.controller import control_torque, dissipation_rate
from flexform_drake.systems.lyapunov import lyapunov_rates, lyapunov_value
from flexform_drake.warning_categories import TwinFallbackWarning

FRICTION = {"viscous_friction": 0.05, "coulomb_friction": 0.03}


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    """Every test compiles into one session-wide temporary cache (not the user's)."""
    directory = tmp_path_factory.getbasetemp() / "twin-cache"
    monkeypatch.setenv(toolchain.CACHE_ENV, str(directory))
    return directory


SCENARIOS = {
    "case2": lambda: paper_case(2),
    "case3-displacement": lambda: paper_case(3, "displacement"),
    "case4": lambda: paper_case(4),
    "strip9-mixed": lambda: triangulated_strip(9, num_underactuated=5, seed=4),
    "strip7-displacement": lambda: triangulated_strip(7, num_underactuated=3, method="displacement", seed=2),
}


@pytest.mark.parametrize("friction", [False, True], ids=["ideal", "friction"])
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_twin_derivatives_equal_the_diagram(name, friction, rng):
    handles = build_formation_diagram(SCENARIOS[name](), disturbances=FRICTION if friction else None)
    _assert_derivatives_equal(handles, rng)


@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_twin_of_a_random_team(random_scenario, method, rng):
    """Random kinds, link parameters, β and bases: nothing in the twin assumes the paper's arms."""
    _assert_derivatives_equal(build_formation_diagram(random_scenario(6, method=method)), rng)


def test_twin_has_the_layout_and_ports_of_the_diagram(case2):
    handles = build_formation_diagram(case2)
    twin = _twin(handles)
    system = twin.system
    assert system.get_name() == "compiled_formation"
    assert system.num_input_ports() == 0
    assert twin.diagram.CreateDefaultContext().num_continuous_states() == \
        handles.diagram.CreateDefaultContext().num_continuous_states()
    for i in range(case2.num_manipulators):
        assert system.GetOutputPort(f"manipulator_{i + 1}_state").size() == 4
        assert system.GetOutputPort(f"controller_{i + 1}_dissipated_energy").size() == 1
    assert system.GetOutputPort("U").size() == 1
    # the same slices as the interpreted diagram's, and the same initial state
    context = handles.diagram.CreateDefaultContext()
    handles.set_initial_state(context)
    np.testing.assert_array_equal(twin.initial_state(), context.get_continuous_state_vector().CopyToVector())
    x = context.get_continuous_state_vector().CopyToVector()
    for plant, controller, (first, w) in zip(handles.plants, handles.controllers, twin.state_slices):
        np.testing.assert_array_equal(plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context)),
                                      x[first:first + 4])
        W = controller.GetOutputPort("dissipated_energy").Eval(controller.GetMyContextFromRoot(context))
        np.testing.assert_array_equal(W, x[w:w + 1])


def test_arms_and_controllers_of_one_shape_share_kernels():
    """A 12-arm strip has 24 symbolic leaves but only a few distinct shapes: one C kernel per shape."""
    handles = build_formation_diagram(triangulated_strip(12, num_underactuated=2, seed=1))
    sources, _, _ = twin_module.generate_sources(handles)
    kernels = sources["rhs.c"].count("static void k")
    assert 0 < kernels < 24, kernels


def test_a_large_twins_kernels_compile_in_units_of_their_own(tmp_path):
    """Above STRAIGHT_CALLS calls the kernels are spread over KERNEL_UNITS units (each defined once,
    hidden, declared in rhs.c); the library computes what the one-unit source computes."""
    handles = build_formation_diagram(triangulated_strip(40, num_underactuated=3))
    sources, layout, wiring = twin_module.generate_sources(handles)
    units = [name for name in sources if name.startswith("rhs_kernels_")]
    assert units == [f"rhs_kernels_{k}.c" for k in range(csources.KERNEL_UNITS)]
    defined = [name for unit in units
               for name in re.findall(r"\) void (k\d+)\(const double \*restrict s", sources[unit])]
    declared = re.findall(r"\) void (k\d+)\(const double \*, ", sources["rhs.c"])
    assert sorted(defined) == sorted(declared) and len(set(defined)) == len(defined) > 1
    assert "static void k" not in sources["rhs.c"]
    reading = twin_module._read(handles)
    one_unit = {"advance.c": sources["advance.c"], "energy.c": sources["energy.c"],
                "rhs.c": csources.rhs_source(reading.reader.order, layout.num_states)[0]}

    def rhs(library_sources, name):
        path = toolchain.build_library(library_sources, tmp_path / name)[0]
        return twin_module.CompiledLibrary(path, layout.num_states, 0, wiring.signal_size)

    x = np.random.default_rng(3).uniform(-1.0, 1.0, layout.num_states)
    np.testing.assert_array_equal(rhs(sources, "split").rhs(x).copy(), rhs(one_unit, "whole").rhs(x).copy())


@pytest.mark.parametrize("n", [12, 40], ids=["calls written out", "table of calls"])
def test_each_sine_and_cosine_of_the_joint_angles_is_computed_once_per_evaluation(n):
    """A fully actuated arm's plant computes sin and cos of q1 and q1 + q2 for its camera output and
    of q2 for its dynamics; its controller reads the first four (its x̂ needs the same): 6 per arm."""
    import re

    handles = build_formation_diagram(triangulated_strip(n, num_underactuated=0, seed=1))
    sources = twin_module.generate_sources(handles)[0]
    rhs = "".join(text for name, text in sources.items() if name.startswith("rhs"))  # rhs.c and its kernel units
    kernels = dict(re.findall(r"void (k\d+)\(const double \*restrict s.*?\n(.*?)\n}\n", rhs, flags=re.S))
    call = r"{{{}, " if "const struct call *c = &CALLS[i]" in rhs else r"\b{}\(x \+"  # a table, or calls
    runs = {name: len(re.findall(call.format(name), rhs)) for name in kernels}
    computed = sum(runs[name] * len(re.findall(r"\b(?:sin|cos)\(", text)) for name, text in kernels.items())
    assert computed == 6 * n


@pytest.mark.parametrize("name, friction", [("case2", False), ("case2", True), ("strip7-displacement", True)])
def test_trajectories_equal_with_one_integrator(name, friction):
    handles = build_formation_diagram(SCENARIOS[name](), disturbances=FRICTION if friction else None)
    t_diagram, x_diagram, w_diagram = fixed_step_logs(handles, 2.0)
    t_twin, x_twin, w_twin = fixed_step_logs(_twin(handles), 2.0)
    np.testing.assert_array_equal(t_twin, t_diagram)
    np.testing.assert_allclose(x_twin, x_diagram, rtol=0, atol=1e-9)
    np.testing.assert_allclose(w_twin, w_diagram, rtol=0, atol=1e-9)


def test_simulate_takes_the_same_steps_compiled_or_not(case2):
    """Same integrator and error control: the same step sequence, up to the rounding of the step-size
    controller (measured over 0.5 s: sample times within 5e-12 s, states within 6e-10)."""
    runs = [simulate(case2, duration=0.5, integrator="runge_kutta5", accuracy=1e-6, compiled=c) for c in (True, False)]
    compiled, interpreted = runs
    assert compiled.steps == interpreted.steps
    np.testing.assert_allclose(compiled.times, interpreted.times, rtol=0, atol=1e-10)
    np.testing.assert_allclose(compiled.states, interpreted.states, rtol=0, atol=1e-8)
    assert compiled.monitor.status == interpreted.monitor.status == "ok"


def test_cli_interpreted_runs_the_diagram_itself(monkeypatch, capsys):
    from flexform_drake.cli import main

    finals = {}
    for flags in ([], ["--interpreted"]):
        main(["simulate", "case2", "--duration", "1", "--no-figures", "--json", *flags])
        finals[bool(flags)] = np.array(json.loads(capsys.readouterr().out)["final_q"])
    np.testing.assert_allclose(finals[True], finals[False], rtol=0, atol=1e-7)

    def refuse(handles, **kwargs):
        raise AssertionError("--interpreted compiled the diagram")

    monkeypatch.setattr(path_module, "compile_parts", refuse)
    main(["simulate", "case2", "--duration", "0.2", "--no-figures", "--json", "--interpreted"])


@pytest.mark.parametrize("friction", [False, True], ids=["ideal", "friction"])
def test_lyapunov_rates_equal_the_interpreted_ones(random_scenario, friction, rng):
    handles = build_formation_diagram(random_scenario(5), disturbances=FRICTION if friction else None)
    twin = _twin(handles)
    context = handles.diagram.CreateDefaultContext()
    twin_context = twin.diagram.CreateDefaultContext()
    for _ in range(4):
        x = _random_state(context.num_continuous_states(), rng)
        context.SetContinuousState(x)
        twin.system.GetMyMutableContextFromRoot(twin_context).SetContinuousState(x)
        expected = lyapunov_rates(handles, context)
        actual = twin.lyapunov_rates(twin_context)
        for a, e in zip(actual, expected):
            assert a == pytest.approx(e, rel=1e-12, abs=1e-12 * expected.scale)
        assert actual.scale == pytest.approx(expected.scale, rel=1e-12)
        U_port = twin.system.GetOutputPort("U").Eval(twin.system.GetMyContextFromRoot(twin_context))[0]
        states = np.array([x[first:first + 4] for first, _ in twin.state_slices])
        assert U_port == pytest.approx(lyapunov_value(handles.scenario, states), rel=1e-13)


def test_a_second_build_does_not_invoke_the_compiler(case2, monkeypatch, tmp_path):
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))
    first = _twin(build_formation_diagram(case2))
    assert not first.cached

    def no_compiler(*args, **kwargs):
        raise AssertionError("the compiler was invoked for a cached library")

    monkeypatch.setattr(toolchain.subprocess, "Popen", no_compiler)
    monkeypatch.setattr(toolchain.subprocess, "run", no_compiler)
    second = _twin(build_formation_diagram(case2))
    assert second.cached
    assert second.library.path == first.library.path


def test_without_a_compiler_simulate_runs_the_diagram(case2, monkeypatch, tmp_path):
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))  # empty: nothing cached
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.warns(TwinFallbackWarning) as notices:
        assert compile_formation(build_formation_diagram(case2)) is None
    assert len(notices) == 1 and "no C compiler found" in str(notices[0].message)
    with pytest.warns(TwinFallbackWarning, match="interpreted"):
        result = simulate(case2, duration=0.2)
    assert result.monitor.status == "ok" and result.states.shape[1] == 4


def test_a_failing_compiler_falls_back(case2, monkeypatch, tmp_path):
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(toolchain, "CFLAGS", (*toolchain.CFLAGS, "-fno-such-flag-anywhere"))
    with pytest.warns(TwinFallbackWarning, match="failed"):
        assert compile_formation(build_formation_diagram(case2)) is None


class _UserController(LeafSystem):
    """A controller a user wrote: the law of eq. (27) in Python, W_i as continuous state."""

    def __init__(self, local):
        LeafSystem.__init__(self)
        self.local = local
        self._state = self.DeclareVectorInputPort("state", 4)
        self._neighbours = {j: self.DeclareVectorInputPort(neighbour_port_name(j), 4) for j, _ in local.neighbours}
        self.DeclareVectorOutputPort("actuation", local.manipulator.num_active, self._calc)
        self.DeclareStateOutputPort("dissipated_energy", self.DeclareContinuousState(1))

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetAtIndex(0, dissipation_rate(self.local, self._state.Eval(context)))

    def _calc(self, context, output):
        measurements = {j: port.Eval(context) for j, port in self._neighbours.items()}
        output.SetFromVector(control_torque(self.local, self._state.Eval(context), measurements))


def test_a_user_controller_without_symbolic_support_falls_back_with_the_reason(case2):
    factory = lambda local: _UserController(local) if local.index == 1 else None  # noqa: E731
    with pytest.warns(TwinFallbackWarning) as notices:
        assert compile_formation(build_formation_diagram(case2, controller_factory=factory)) is None
    notice = str(notices[0].message)
    assert len(notices) == 1 and "controller_2 (_UserController)" in notice and "continuous state" in notice


@pytest.mark.parametrize("friction", [False, True], ids=["ideal", "friction"])
def test_the_python_implementation_compiles_from_its_own_symbolic_conversion(case2, friction, rng):
    """The reference LeafSystems are templated on the scalar type: Drake's symbolic conversion of
    each gives its equations, and the twin of the Python diagram equals that diagram."""
    handles = build_formation_diagram(case2, implementation="python", disturbances=FRICTION if friction else None)
    twin = _assert_derivatives_equal(handles, rng)
    assert not twin.system.wiring.kept


KEPT = {
    "saturation": {"torque_limit": 1.0},
    "noise": {"camera_noise": 0.001},
    "sampling": {"camera_rate": 50.0},
    "noise-sampling-delay-friction": {"camera_noise": 0.002, "camera_rate": 40.0, "camera_delay": 0.05,
                                      "viscous_friction": 0.02},
}


@pytest.mark.parametrize("name", sorted(KEPT))
def test_cameras_are_kept_and_saturations_compiled(case2, name, rng):
    """Partial compilation: the symbolic part and the saturations (stateless: their equations from
    Drake's symbolic conversion) compiled, copies of the cameras (noise, sampling, delay) wired as
    in the diagram (seeded and filled alike): same derivatives, rates and trajectories."""
    handles = build_formation_diagram(case2, disturbances=KEPT[name])
    twin = _twin(handles)
    kept = {k.original.get_name() for k in twin.system.wiring.kept}
    assert kept == {camera.get_name() for camera in handles.cameras if camera is not None}
    context = handles.diagram.CreateDefaultContext()
    handles.set_initial_state(context)
    twin_context = twin.diagram.CreateDefaultContext()
    twin.set_initial_state(twin_context)
    for _ in range(3):
        x = _random_state(context.num_continuous_states(), rng)
        context.SetContinuousState(x)
        twin.system.GetMyMutableContextFromRoot(twin_context).SetContinuousState(x)
        expected = handles.diagram.EvalTimeDerivatives(context).CopyToVector()
        actual = twin.diagram.EvalTimeDerivatives(twin_context).CopyToVector()
        np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-12 * max(1.0, float(np.max(np.abs(expected)))))
        rates, twin_rates = lyapunov_rates(handles, context), twin.lyapunov_rates(twin_context)
        np.testing.assert_allclose(twin_rates, rates, rtol=0, atol=1e-12 * rates.scale)
    t_diagram, x_diagram, _ = fixed_step_logs(handles, 1.0)
    t_twin, x_twin, _ = fixed_step_logs(twin, 1.0)
    np.testing.assert_array_equal(t_twin, t_diagram)
    np.testing.assert_allclose(x_twin, x_diagram, rtol=0, atol=1e-9)
