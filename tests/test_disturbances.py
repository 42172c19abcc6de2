"""Disturbances: friction in the plant (both implementations), model mismatch, the camera (noise,
sampling, delay), torque saturation, their validation, and what they do to the closed loop."""

import argparse
import pickle

import numpy as np
import pytest
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, Sine

from flexform_drake.analysis import stability
from flexform_drake.cli import disturbance_flags
from flexform_drake.model import kinematics
from flexform_drake.model.dynamics import JointFriction, acceleration, coriolis_matrix, friction_torque, mass_matrix
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems.camera import Camera
from flexform_drake.systems.controller import control_torque
from flexform_drake.systems.lyapunov import lyapunov_value
from flexform_drake.systems.plant import FlexibleJointManipulator, full_torque
from flexform_drake.systems.symbolic import SymbolicManipulator


def _system_names(handles):
    return sorted(s.get_name() for s in handles.diagram.GetSystems())


def _at_equilibrium(scenario):
    """``scenario`` started at rest on its final equilibrium (so only a disturbance moves it)."""
    eq = stability.polish_equilibrium(scenario, simulate(scenario, monitor=False).states[-1])
    return scenario.replace(manipulators=tuple(m.replace(q0=e[:2]) for m, e in zip(scenario.manipulators, eq)))


@pytest.fixture(scope="module")
def case2_at_rest():
    return _at_equilibrium(paper_case(2))


# --- Switched off -----------------------------------------------------------------------------


def test_default_is_off_and_the_diagram_is_the_papers(case2):
    assert case2.disturbances is None and Disturbances().is_off
    plain = build_formation_diagram(case2)
    off = build_formation_diagram(case2, disturbances=Disturbances())
    assert _system_names(plain) == _system_names(off)
    assert off.disturbances is None and off.cameras == [] and off.saturations == []
    assert plain.diagram.num_continuous_states() == off.diagram.num_continuous_states() == 20
    assert off.diagram.CreateDefaultContext().num_discrete_state_groups() == 0


def test_no_friction_leaves_the_symbolic_dynamics_unchanged():
    p = paper_case(2).manipulators[0].params
    x, u = MakeVectorVariable(4, "x"), MakeVectorVariable(2, "u")
    with np.errstate(invalid="ignore"):  # numpy probes object products of Expressions with isnan
        plain = acceleration(p, x[:2], x[2:], u)
        for friction in (None, JointFriction()):
            same = acceleration(p, x[:2], x[2:], u, friction)
            assert all(a.EqualTo(b) for a, b in zip(plain, same))


# --- Friction -----------------------------------------------------------------------------------


def test_friction_torque_only_removes_energy(rng):
    f = JointFriction(viscous=0.03, coulomb=0.05, smoothing=0.02)
    for _ in range(50):
        v = rng.uniform(-2, 2, 2)
        tau = friction_torque(f, v)
        assert v @ tau >= 0
        np.testing.assert_allclose(tau, 0.03 * v + 0.05 * np.tanh(v / 0.02), rtol=1e-14)
    np.testing.assert_array_equal(friction_torque(f, np.zeros(2)), 0.0)


def test_friction_is_in_both_plants_and_they_agree(random_manipulator, rng, kind):
    """q̈ = M^{-1}(u - C q̇ - K q - τ_f) with M, C from dynamics.py and τ_f by hand, on both plants."""
    m = random_manipulator(kind)
    f = JointFriction(viscous=0.04, coulomb=0.07, smoothing=0.05)
    plants = [FlexibleJointManipulator(m, friction=f), SymbolicManipulator(m, friction=f)]
    for _ in range(5):
        q, v = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-1, 1, 2)
        u = rng.uniform(-2, 2, m.num_active)
        p = m.params
        rhs = (np.array(full_torque(m, u)) - coriolis_matrix(p, q, v) @ v - p.stiffness * q
               - (0.04 * v + 0.07 * np.tanh(v / 0.05)))
        expected = np.linalg.solve(mass_matrix(p, q), rhs)
        for plant in plants:
            ctx = plant.CreateDefaultContext()
            plant.set_initial_state(ctx, q, v)
            plant.GetInputPort("actuation").FixValue(ctx, u)
            xdot = plant.EvalTimeDerivatives(ctx).CopyToVector()
            np.testing.assert_allclose(xdot, np.concatenate([v, expected]), rtol=1e-12, atol=1e-12)


def test_friction_survives_scalar_conversion():
    m = paper_case(2).manipulators[0]
    plant = FlexibleJointManipulator(m, friction=JointFriction(viscous=0.1))
    assert plant.ToAutoDiffXd().friction == plant.friction


def test_viscous_friction_keeps_U_non_increasing_and_converges():
    """Case 2 with B = 0.02 N m s/rad on every joint: the monitor stays 'ok', the formation is reached."""
    scenario = paper_case(2, disturbances=Disturbances(viscous_friction=0.02))
    result = simulate(scenario)
    summary = result.summary()
    assert result.monitor.status == "ok"
    assert summary["converged"], summary
    assert summary["max_formation_error"] < 1e-6 and summary["max_final_passive_angle"] < 1e-6
    U = result.U
    assert np.all(np.diff(U) <= 1e-9 * U[0])
    # Friction removes energy the controllers do not count: U + Σ W_i falls (it is constant without friction).
    balance = result.energy_balance
    assert balance[-1] < balance[0] - 1e-3 * balance[0]
    assert np.all(np.diff(balance) <= 1e-9 * balance[0])


def test_friction_dissipates_exactly_the_missing_energy():
    """U(0) - U(t) - Σ W_i(t) = ∫ q̇ · τ_f(q̇) dt (eq. (31) with friction), by trapezoid on a fine run."""
    b = 0.03
    scenario = paper_case(2, disturbances=Disturbances(viscous_friction=b))
    result = simulate(scenario, duration=10.0, integrator="runge_kutta5", accuracy=1e-10, monitor=False)
    v = result.v
    power = b * np.sum(v * v, axis=(1, 2))
    friction_work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(result.times))])
    missing = result.U[0] - result.energy_balance
    assert missing[-1] > 0.05  # friction took a visible share
    np.testing.assert_allclose(missing, friction_work, atol=1e-3 * missing[-1])


def test_coulomb_friction_keeps_U_non_increasing():
    scenario = paper_case(2, duration=30.0, disturbances=Disturbances(coulomb_friction=0.02, coulomb_smoothing=0.01))
    result = simulate(scenario)
    assert result.monitor.status == "ok"
    errors = np.max(np.abs(result.formation_errors()), axis=1)
    assert errors[-1] < 1e-2 * errors[0]


# --- Model mismatch -----------------------------------------------------------------------------


def test_stiffness_mismatch_changes_only_the_controllers_model(case2):
    d = Disturbances(stiffness_mismatch=0.1, length_mismatch=0.0)
    handles = build_formation_diagram(case2, disturbances=d, implementation="python")
    for plant, controller, m in zip(handles.plants, handles.controllers, case2.manipulators):
        assert plant.manipulator.params == m.params
        np.testing.assert_allclose(controller.local.manipulator.params.stiffness, 1.1 * m.params.stiffness)
    # The mismatched law differs from the exact one by f K^a q^a exactly (eq. (27)'s spring cancellation).
    exact = build_formation_diagram(case2, implementation="python")
    local, local_exact = handles.controllers[0].local, exact.controllers[0].local
    state = np.array([0.3, -0.4, 0.1, 0.2])
    meas = {j: kinematics.camera_measurement(mj, mj.q0) for j, mj in local.neighbours}
    diff = control_torque(local, state, meas) - control_torque(local_exact, state, meas)
    m = case2.manipulators[0]
    np.testing.assert_allclose(diff, 0.1 * m.params.stiffness[list(m.active_joints)] * state[:2][list(m.active_joints)],
                               rtol=1e-12)


def test_length_mismatch_scales_the_controllers_lengths(case2):
    handles = build_formation_diagram(case2, disturbances=Disturbances(length_mismatch=-0.05))
    for controller, m in zip(handles.controllers, case2.manipulators):
        p, c = m.params, controller.local.manipulator.params
        np.testing.assert_allclose([c.L1, c.L2, c.l1, c.l2], 0.95 * np.array([p.L1, p.L2, p.l1, p.l2]))
        assert (c.m1, c.I2, c.K1) == (p.m1, p.I2, p.K1)


def test_mismatch_and_explicit_controller_models_conflict(case2):
    with pytest.raises(ValueError, match="controller_models"):
        build_formation_diagram(case2, disturbances=Disturbances(stiffness_mismatch=0.1),
                                controller_models=list(case2.manipulators))


# --- Camera ---------------------------------------------------------------------------------------


def test_cameras_sit_between_each_plant_and_its_neighbours_only(case2):
    handles = build_formation_diagram(case2, disturbances=Disturbances(camera_noise=1e-3, camera_rate=50.0))
    names = _system_names(handles)
    assert [f"camera_{j}" for j in range(1, 5)] == [n for n in names if n.startswith("camera_")]
    cmap = handles.diagram.connection_map()
    for i, controller in enumerate(handles.controllers):
        fed = {}
        for (system, port), (source, _) in cmap.items():
            if system is controller and controller.get_input_port(port).get_name().startswith("neighbour_"):
                fed[controller.get_input_port(port).get_name()] = source.get_name()
        assert fed == {f"neighbour_{j + 1}": f"camera_{j + 1}" for j in case2.graph.neighbours(i)}
    for j, camera in enumerate(handles.cameras):
        (source, port), = [v for (s, _), v in cmap.items() if s is camera]
        assert source is handles.plants[j] and source.get_output_port(port).get_name() == "camera_measurement"


def _camera_log(d, signal, duration, seed=7):
    """Runs a lone Camera on ``signal`` (a System with one 4-vector output); returns (times, outputs)."""
    builder = DiagramBuilder()
    source = builder.AddSystem(signal)
    camera = builder.AddNamedSystem("camera_1", Camera(d, seed))
    builder.Connect(source.get_output_port(0), camera.GetInputPort("camera_measurement"))
    logger = LogVectorOutput(camera.GetOutputPort("measurement"), builder, publish_period=1e-3)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    initial = source.get_output_port(0).Eval(source.GetMyContextFromRoot(root))
    camera.set_initial_state(camera.GetMyMutableContextFromRoot(root), initial)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(root)
    return log.sample_times(), log.data().T


def test_camera_noise_has_the_requested_statistics():
    truth = np.array([1.0, -2.0, 0.5, 0.25])
    d = Disturbances(camera_noise=0.01, camera_rate=100.0)
    t, y = _camera_log(d, ConstantVectorSource(truth), 20.0)
    frames = y[np.searchsorted(t, np.arange(0.5, 20.0, 0.01) + 5e-4)] - truth  # one per frame, mid-frame
    assert frames.shape == (1950, 4)
    assert abs(frames.mean()) < 4 * 0.01 / np.sqrt(frames.size)
    assert abs(frames.std() / 0.01 - 1) < 0.05
    assert np.max(np.abs(np.corrcoef(frames.T) - np.eye(4))) < 0.1  # coordinates independent


def test_camera_noise_is_reproducible_for_a_seed(case2):
    runs = {}
    for seed in (3, 3, 4):
        sc = case2.replace(duration=2.0, disturbances=Disturbances(camera_noise=1e-3, noise_seed=seed))
        runs.setdefault(seed, []).append(simulate(sc, monitor=False).states)
    np.testing.assert_array_equal(runs[3][0], runs[3][1])
    assert not np.allclose(runs[3][0][-1], runs[4][0][-1])


def test_camera_seeds_differ_per_arm_and_follow_noise_seed():
    d = Disturbances(noise_seed=11)
    seeds = [d.camera_seed(j) for j in range(6)]
    assert len(set(seeds)) == 6
    assert seeds == [Disturbances(noise_seed=11).camera_seed(j) for j in range(6)]
    assert seeds != [Disturbances(noise_seed=12).camera_seed(j) for j in range(6)]


@pytest.mark.parametrize("delay", [0.0, 0.15])
def test_camera_holds_each_frame_and_delays_by_whole_frames(delay):
    """A sine seen at 20 Hz with a delay: the output at t is the sine at floor(20 t)/20 - delay,
    and the initial measurement before the first delayed frame arrives."""
    d = Disturbances(camera_rate=20.0, camera_delay=delay)
    assert d.delay_steps == round(delay * 20)
    amplitude, frequency = np.array([1.0, 2.0, 0.5, 1.5]), 0.7
    sine = Sine(amplitude, np.full(4, frequency), np.zeros(4))
    t, y = _camera_log(d, sine, 2.0)
    # Mid-frame only: a logger publishing at a frame time sees the value before that frame's update.
    checked = 0
    for k in range(0, len(t), 7):
        phase = (t[k] * 20.0) % 1.0
        if not 0.1 < phase < 0.9:
            continue
        sample = np.floor(t[k] * 20.0) / 20.0 - delay
        expected = amplitude * np.sin(frequency * max(sample, 0.0))
        np.testing.assert_allclose(y[k], expected, atol=1e-12, err_msg=f"t = {t[k]}")
        checked += 1
    assert checked > 200


def test_delay_needs_a_rate_and_whole_periods():
    with pytest.raises(ValueError, match="^camera_delay: needs camera_rate"):
        Disturbances(camera_delay=0.1)
    with pytest.raises(ValueError, match="^camera_delay: must be a whole number of camera periods"):
        Disturbances(camera_delay=0.11, camera_rate=20.0)


def test_neighbours_never_see_a_zero_measurement_at_start(case2):
    """The hold and the delay line start filled with the initial measurement (arms at rest before t = 0)."""
    handles = build_formation_diagram(case2, disturbances=Disturbances(camera_rate=10.0, camera_delay=0.3))
    context = handles.diagram.CreateDefaultContext()
    handles.set_initial_state(context)
    for camera, m in zip(handles.cameras, case2.manipulators):
        out = camera.GetOutputPort("measurement").Eval(camera.GetMyContextFromRoot(context))
        np.testing.assert_allclose(out, kinematics.camera_measurement(m, m.q0))


# --- Saturation ----------------------------------------------------------------------------------


def test_saturation_clips_the_torque_the_plant_receives(case2):
    limit = 0.3
    handles = build_formation_diagram(case2, disturbances=Disturbances(torque_limit=limit))
    assert [s.get_name() for s in handles.saturations] == [f"saturation_{i}" for i in range(1, 5)]
    context = handles.diagram.CreateDefaultContext()
    handles.set_initial_state(context)
    clipped = 0
    for plant, controller in zip(handles.plants, handles.controllers):
        wanted = controller.GetOutputPort("actuation").Eval(controller.GetMyContextFromRoot(context))
        got = plant.GetInputPort("actuation").Eval(plant.GetMyContextFromRoot(context))
        np.testing.assert_allclose(got, np.clip(wanted, -limit, limit))
        clipped += int(np.sum(np.abs(wanted) > limit))
    assert clipped > 0  # the limit is active at q(0), so the test sees the clipping


# --- Noise: the final error scales with the noise level ---------------------------------------------


def test_final_error_grows_in_proportion_to_camera_noise(case2_at_rest):
    from flexform_drake import sweep

    table = sweep.noise_scaling(case2_at_rest, [1e-4, 1e-3, 1e-2], seeds=[0], duration=5.0)
    tail = table["tail_formation_error"].to_numpy()
    assert np.all(np.diff(tail) > 0)
    assert 1e-6 < tail[0] and tail[-1] < 1e-1
    assert 0.8 < sweep.log_log_slope(table) < 1.2  # error ∝ noise std
    assert (table["monitor"] != "ok").all()  # noise makes U rise: reported, not enforced
    assert not table["diverged"].any()


def test_noise_scaling_plot_draws_every_level(case2_at_rest):
    import pandas as pd

    from flexform_drake import sweep

    table = pd.DataFrame({"camera_noise": [1e-4, 1e-4, 1e-3, 1e-3, 0.0],
                          "tail_formation_error": [1e-4, 2e-4, 1e-3, 2e-3, 1e-9]})
    ax = sweep.plot_noise_scaling(table)
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    samples, median, fit = ax.get_lines()[:3]
    assert len(samples.get_xdata()) == 4  # the noiseless row is left out
    np.testing.assert_allclose(median.get_ydata(), [1.5e-4, 1.5e-3])
    assert "slope 1.00" in fit.get_label()


# --- Plain data, validation, flags ------------------------------------------------------------------


@pytest.mark.parametrize("data, message", [
    ({"camera_noise": -0.1}, "disturbances.camera_noise: must be non-negative, got -0.1"),
    ({"camera_nosie": 0.1}, "disturbances.camera_nosie: unknown key 'camera_nosie' (did you mean 'camera_noise'?)"),
    ({"torque_limit": 0}, "disturbances.torque_limit: must be positive, got 0"),
    ({"stiffness_mismatch": -1.0}, "disturbances.stiffness_mismatch: must be > -1, got -1.0"),
    ({"viscous_friction": "a lot"}, "disturbances.viscous_friction: expected a number, got 'a lot'"),
    ({"noise_seed": 1.5}, "disturbances.noise_seed: expected an integer"),
    ({"camera_rate": float("inf")}, "disturbances.camera_rate: must be finite"),
])
def test_from_dict_errors_name_the_field(data, message):
    with pytest.raises(ValueError) as info:
        Disturbances.from_dict(data)
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


def test_from_dict_without_prefix_and_round_trip():
    d = Disturbances(viscous_friction=0.02, camera_noise=1e-3, noise_seed=5, camera_rate=30.0, camera_delay=0.1,
                     torque_limit=2.0, stiffness_mismatch=0.1)
    assert Disturbances.from_dict(d.to_dict()) == d
    assert Disturbances.from_dict(d.to_dict(full=True)) == d
    assert Disturbances.from_dict(None) == Disturbances() and Disturbances().to_dict() == {}
    with pytest.raises(ValueError, match="^camera_noise: must be non-negative"):
        Disturbances.from_dict({"camera_noise": -1}, where="")


def test_scenario_field_is_validated_and_pickles(case2):
    sc = case2.replace(disturbances={"camera_noise": 1e-3, "viscous_friction": 0.01})
    assert sc.disturbances == Disturbances(camera_noise=1e-3, viscous_friction=0.01)
    back = pickle.loads(pickle.dumps(sc))
    assert back.disturbances == sc.disturbances
    np.testing.assert_array_equal(back.x_star, sc.x_star)
    assert lyapunov_value(back, back.initial_state.reshape(4, 4)) == lyapunov_value(sc, sc.initial_state.reshape(4, 4))
    with pytest.raises(ValueError, match="^disturbances.camera_noise: must be non-negative"):
        case2.replace(disturbances={"camera_noise": -1})
    with pytest.raises(ValueError, match="^disturbances: expected Disturbances or a mapping"):
        case2.replace(disturbances=3)


def test_scenario_disturbances_are_what_the_diagram_builds(case2):
    sc = case2.replace(disturbances=Disturbances(torque_limit=1.0))
    assert len(build_formation_diagram(sc).saturations) == 4
    assert build_formation_diagram(sc, disturbances=Disturbances()).saturations == []


def test_command_line_flags_override_field_by_field():
    parser = argparse.ArgumentParser()
    disturbance_flags.add_disturbance_arguments(parser)
    base = Disturbances(viscous_friction=0.01, camera_rate=30.0)
    args = parser.parse_args(["--camera-noise", "0.002", "--noise-seed", "9", "--camera-delay", "0.1"])
    d = disturbance_flags.disturbances_from_args(args, base)
    assert d == Disturbances(viscous_friction=0.01, camera_rate=30.0, camera_noise=0.002, noise_seed=9,
                             camera_delay=0.1)
    assert disturbance_flags.disturbances_from_args(parser.parse_args([]), base) is base
    with pytest.raises(ValueError, match="^--torque-limit: must be positive"):
        disturbance_flags.disturbances_from_args(parser.parse_args(["--torque-limit", "-1"]))


def test_simulate_command_takes_the_disturbance_flags(capsys):
    import json

    from flexform_drake.cli import main

    base = ["simulate", "case2", "--duration", "5", "--starts", "0", "--no-figures", "--json"]
    main(base)
    plain = json.loads(capsys.readouterr().out)
    main(base + ["--viscous-friction", "0.05"])
    rubbed = json.loads(capsys.readouterr().out)
    expected = simulate(paper_case(2, duration=5.0, disturbances=Disturbances(viscous_friction=0.05))).summary()
    np.testing.assert_allclose(rubbed["final_q"], expected["final_q"], rtol=1e-12)
    assert not np.allclose(rubbed["final_q"], plain["final_q"], atol=1e-6)
    assert main(base + ["--camera-delay", "0.1"]) == 2
    assert "flexform simulate: error: --camera-delay: needs camera_rate" in capsys.readouterr().err
