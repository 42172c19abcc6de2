"""The Lyapunov function U of eq. (29), the energy balance of eq. (31), and a monitor that can fail."""


import numpy as np
import pytest
from broken_controllers import factory
from pydrake.autodiffutils import InitializeAutoDiff
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import EventStatus

from flexform_drake.model import kinematics
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems import monitor as monitor_module
from flexform_drake.systems.lyapunov import (
    LyapunovFunction,
    LyapunovRates,
    MonitorVerdict,
    SymbolicGradient,
    arm_energy,
    edge_energy,
    lyapunov_terms,
    lyapunov_value,
    rates_from_states,
    state_layout,
    state_port_name,
    virtual_end_effectors,
)
from flexform_drake.systems.monitor import IDENTITY_RTOL, LyapunovMonitor


def _random_states(scenario, rng):
    return np.array([np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-2, 2, 2)])
                     for _ in scenario.manipulators])


def _U_by_hand(scenario, states):
    """eq. (29) written out: V(e) + ½ q̇ᵀ M q̇ + ½ (qᵘ)ᵀ Kᵘ qᵘ, with M from the alphas of eq. (1)."""
    x_hat = []
    for m, s in zip(scenario.manipulators, states, strict=True):
        q = s[:2].copy()
        q[list(m.passive_joints)] = 0.0  # eqs. (16), (17), (19)
        x_hat.append(kinematics.end_effector_position(m, q))
    V = 0.0
    for k, (i, j) in enumerate(scenario.graph.edges):
        z, z_star = x_hat[i] - x_hat[j], scenario.x_star[i] - scenario.x_star[j]
        e = [z @ z - z_star @ z_star] if scenario.method.value == "distance" else z - z_star
        V += 0.5 * scenario.k_s[k] * float(np.dot(e, e))
    T = P = 0.0
    for m, s in zip(scenario.manipulators, states, strict=True):
        a1, a2, a3 = m.params.alphas
        c = np.cos(s[1])
        M = np.array([[a1 + a2 + 2 * a3 * c, a2 + a3 * c], [a2 + a3 * c, a2]])
        T += 0.5 * s[2:] @ M @ s[2:]
        P += sum(0.5 * m.params.stiffness[j] * s[j] ** 2 for j in m.passive_joints)
    return V + T + P


@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_lyapunov_value_is_eq_29(method, rng):
    from flexform_drake.scenario.paper import paper_case

    sc = paper_case(2, method=method)
    for _ in range(10):
        states = _random_states(sc, rng)
        assert lyapunov_value(sc, states) == pytest.approx(_U_by_hand(sc, states), rel=1e-13)


def test_lyapunov_value_of_random_team_is_eq_29(random_scenario, rng):
    sc = random_scenario(6)
    states = _random_states(sc, rng)
    assert lyapunov_value(sc, states) == pytest.approx(_U_by_hand(sc, states), rel=1e-13)


@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_U_is_the_sum_of_the_arms_and_the_edges_shares(random_scenario, method, rng):
    """The split the compiled U is written from: U = Σ_i arm_energy + Σ_k edge_energy (to rounding)."""
    sc = random_scenario(6, method=method)
    states = _random_states(sc, rng)
    x_hat = virtual_end_effectors(sc, states)
    arms = sum(arm_energy(m, s) for m, s in zip(sc.manipulators, states, strict=True))
    edges = sum(edge_energy(sc.method, x_hat[i], x_hat[j], sc.target[k], sc.k_s[k])
                for k, (i, j) in enumerate(sc.graph.edges))
    assert arms + edges == pytest.approx(_U_by_hand(sc, states), rel=1e-13)
    assert edges == pytest.approx(lyapunov_terms(sc, states)[0], rel=1e-13)


def test_U_is_zero_only_at_rest_in_the_desired_shape_with_passive_joints_at_zero(case2, rng):
    states = np.zeros((4, 4))
    for i, m in enumerate(case2.manipulators):
        states[i, list(m.active_joints)] = rng.uniform(-1, 1, m.num_active)
    x_hat = [kinematics.virtual_end_effector(m, s[:2]) for m, s in zip(case2.manipulators, states, strict=True)]
    reached = case2.replace(x_star=np.array(x_hat) + [0.3, -0.2])  # a translated copy: same f_G(x*)
    assert lyapunov_value(reached, states) == pytest.approx(0.0, abs=1e-20)
    for index, value in (((0, 2), 0.1), ((2, 1), 0.05), ((3, 0), 0.05), ((1, 0), 0.2)):
        perturbed = states.copy()
        perturbed[index] += value  # a velocity, a passive angle (AP, PA), an active angle
        assert lyapunov_value(reached, perturbed) > 1e-6


def test_lyapunov_system_outputs_U_and_V(case2, rng):
    system = LyapunovFunction(case2)
    context = system.CreateDefaultContext()
    states = _random_states(case2, rng)
    for i in range(4):
        system.GetInputPort(state_port_name(i)).FixValue(context, states[i])
    assert system.GetOutputPort("U").Eval(context)[0] == pytest.approx(_U_by_hand(case2, states), rel=1e-12)
    at_rest = states.copy()
    at_rest[:, 2:] = 0.0
    V_only = _U_by_hand(case2, at_rest) - sum(0.5 * m.params.stiffness[j] * s[j] ** 2
                                              for m, s in zip(case2.manipulators, states, strict=True)
                                              for j in m.passive_joints)
    assert system.GetOutputPort("V").Eval(context)[0] == pytest.approx(V_only, rel=1e-12)
    assert lyapunov_terms(case2, states)[0] == pytest.approx(V_only, rel=1e-12)


def test_lyapunov_system_ports(case2):
    system = LyapunovFunction(case2)
    assert [system.get_input_port(k).get_name() for k in range(system.num_input_ports())] == [
        "manipulator_1_state", "manipulator_2_state", "manipulator_3_state", "manipulator_4_state"]
    assert system.num_continuous_states() == 0


@pytest.mark.parametrize("implementation, duration", [("symbolic", 3.0), ("python", 0.5)])
def test_energy_balance_holds_along_case2(case2, implementation, duration):
    """U(t) + Σ_i W_i(t) = U(0) (eq. (31)), within integrator error, along Case 2 (RK5, accuracy 1e-10)."""
    handles = build_formation_diagram(case2, implementation=implementation)
    simulator = Simulator(handles.diagram)
    root = simulator.get_mutable_context()
    handles.set_initial_state(root)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 0.5)
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    lyap_context = handles.lyapunov.GetMyContextFromRoot(root)
    U0 = handles.lyapunov.GetOutputPort("U").Eval(lyap_context)[0]
    simulator.AdvanceTo(duration)
    U = handles.lyapunov.GetOutputPort("U").Eval(lyap_context)[0]
    W = sum(c.GetOutputPort("dissipated_energy").Eval(c.GetMyContextFromRoot(root))[0] for c in handles.controllers)
    assert U < (0.9 if duration > 1 else 0.999) * U0  # the run did dissipate something
    assert abs(U + W - U0) < 1e-8 * U0
    # ... and at every logged step, from the loggers:
    states = np.stack([lg.FindLog(root).data().T for lg in handles.state_loggers], axis=1)
    dissipated = np.stack([lg.FindLog(root).data()[0] for lg in handles.dissipation_loggers], axis=1)
    U_t = np.array([lyapunov_value(case2, row) for row in states])
    assert np.max(np.abs(U_t + dissipated.sum(axis=1) - U0)) < 1e-8 * U0
    assert np.all(np.diff(U_t) <= 1e-10 * U0)  # non-increasing along the log


def test_simulation_result_energy_balance_is_what_the_monitor_measured(case2):
    """U + Σ W stays U(0) up to the integration error, and the monitor's energy_drift is that error."""
    result = simulate(case2, duration=10.0)
    assert result.monitor.status == "ok"
    drift = np.max(np.abs(result.energy_balance - result.U[0]))
    assert 0 < result.energy_drift <= drift  # the monitor sees a subset of the logged steps
    assert drift < 1e-2 * result.U[0]


# --- The exact rate of eq. (31) at states of the built diagram.


def _random_context(handles, rng):
    context = handles.diagram.CreateDefaultContext()
    context.SetContinuousState(rng.uniform(-2, 2, context.num_continuous_states()))
    return context


@pytest.mark.parametrize("implementation", ["symbolic", "python"])
@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_lyapunov_rates_satisfy_eq_31_to_rounding(method, implementation, rng):
    handles = build_formation_diagram(paper_case(2, method=method), implementation=implementation, log=False)
    worst = 0.0
    for _ in range(20):
        U, U_dot, ideal = rates = handles.lyapunov_rates(_random_context(handles, rng))
        worst = max(worst, abs(U_dot - ideal) / rates.scale)
    assert worst < 8 * np.finfo(float).eps  # measured: 2 ulps; the monitor allows IDENTITY_RTOL = 1e-12


def test_lyapunov_rates_with_friction_and_random_teams_satisfy_eq_31(random_scenario, rng):
    friction = Disturbances(viscous_friction=0.05, coulomb_friction=0.02)
    for sc in (paper_case(3, disturbances=friction), random_scenario(6), random_scenario(5, method="displacement")):
        handles = build_formation_diagram(sc, log=False)
        for _ in range(10):
            context = _random_context(handles, rng)
            U, U_dot, ideal = rates = handles.lyapunov_rates(context)
            assert abs(U_dot - ideal) <= 8 * np.finfo(float).eps * rates.scale
            assert U == pytest.approx(handles.lyapunov.GetOutputPort("U").Eval(
                handles.lyapunov.GetMyContextFromRoot(context))[0], rel=1e-14)
            # the symbolic gradient (lyapunov_rates) and the AutoDiff one (rates_from_states) agree
            x = context.get_continuous_state_vector().CopyToVector()
            xdot = handles.diagram.EvalTimeDerivatives(context).CopyToVector()
            layout = state_layout(handles)
            by_autodiff = rates_from_states(sc, np.array([x[i:i + 4] for i, _ in layout]),
                                            np.array([xdot[i:i + 4] for i, _ in layout]),
                                            [p.friction for p in handles.plants])
            np.testing.assert_allclose(by_autodiff, rates, rtol=1e-12, atol=1e-12 * rates.scale)
    assert ideal < 0  # friction and damping remove energy


def test_lyapunov_rate_is_the_time_derivative_of_U(case2, rng):
    """U̇ against a central difference of U along ẋ (an independent check of the AutoDiff gradient)."""
    handles = build_formation_diagram(case2, log=False)
    context = _random_context(handles, rng)
    x = context.get_continuous_state_vector().CopyToVector()
    xdot = handles.diagram.EvalTimeDerivatives(context).CopyToVector()
    h = 1e-6

    def U_at(y):
        context.SetContinuousState(y)
        return handles.lyapunov_rates(context)[0]

    central = (U_at(x + h * xdot) - U_at(x - h * xdot)) / (2 * h)
    context.SetContinuousState(x)
    assert handles.lyapunov_rates(context)[1] == pytest.approx(central, rel=1e-7)


@pytest.mark.parametrize("variant", ["no_spring_compensation", "negative_damping"])
def test_monitor_stops_a_wrong_controller_in_a_hand_built_simulator(case2, variant):
    """Drake's Simulator reports a failed monitor by raising from AdvanceTo (kEventHandlerFailed)."""
    handles = build_formation_diagram(case2, implementation="python", controller_factory=factory(variant))
    simulator = Simulator(handles.diagram)
    root = simulator.get_mutable_context()
    handles.set_initial_state(root)
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    monitor = LyapunovMonitor(rates=handles.lyapunov_rates)
    monitor.attach(simulator)
    simulator.Initialize()
    with pytest.raises(RuntimeError, match=r"System failed with message.*eq\. \(31\) violated"):
        simulator.AdvanceTo(20.0)
    assert root.get_time() < 1.0
    assert monitor.stopped.status == "stopped" and monitor.stopped.check == "identity"
    assert monitor.stopped.time == root.get_time()


@pytest.mark.parametrize("variant, only", [("spring_short_1pct", 2), ("flipped_kd_joint", 0), ("flipped_edge", 1),
                                           ("no_spring_compensation", None), ("negative_damping", None)])
def test_simulate_stops_a_wrong_controller_within_the_first_second(case2, variant, only):
    """Default settings (the scenario's 100 s, the default integrator, accuracy and check period)."""
    result = simulate(case2, controller_factory=factory(variant, only))
    verdict = result.monitor
    assert verdict.status == "stopped" and verdict.check == "identity", verdict
    assert 0 < verdict.time < 1.0 and result.times[-1] == pytest.approx(verdict.time)
    assert verdict.message.startswith(f"eq. (31) violated at t = {verdict.time:.6g} s")
    assert verdict.max_violation > 1e3 * IDENTITY_RTOL * abs(result.U[0])
    assert result.summary()["converged"] is False


def test_monitor_passes_the_correct_law_in_the_same_harness(case2):
    """Control experiment: the test controller with the right law is not stopped."""
    result = simulate(case2, duration=2.0, implementation="python", controller_factory=factory("correct"))
    assert result.monitor.status == "ok", result.monitor
    assert result.times[-1] == pytest.approx(2.0)
    assert result.U[-1] < 0.9 * result.U[0]


def test_monitor_reports_a_wrong_controller_when_not_enforcing(case2):
    result = simulate(case2, duration=1.0, monitor_enforce=False, controller_factory=factory("spring_short_1pct", 2))
    assert result.monitor.status == "reported" and result.monitor.check == "identity"
    assert result.times[-1] == pytest.approx(1.0)
    assert "reported, not enforced" in result.monitor.message


def test_divergence_is_a_verdict_not_a_hang(case2):
    """30 % stiffness mismatch: the arms spin up (330 rad/s by 2 s, then the integrator crawls)."""
    result = simulate(case2.replace(disturbances=Disturbances(stiffness_mismatch=0.3)), duration=30.0)
    verdict = result.monitor
    assert verdict.status == "diverged" and verdict.check == "bound"
    assert verdict.message.startswith(f"diverged at t = {verdict.time:.6g} s: U = ")
    assert 0.5 < verdict.time < 2.0 and result.times[-1] == pytest.approx(verdict.time)
    assert verdict.max_violation > monitor_module.DIVERGENCE_FACTOR * result.U[0]
    assert result.steps < 10_000  # stopped near 1.7 s, not crawling on towards 30 s


# --- The monitor's logic on given rates.


class _Context:
    """The few root-context methods the monitor calls."""

    def __init__(self, t, x=(0.0,)):
        self.t, self.x = t, np.asarray(x, float)

    def get_time(self):
        return self.t

    def get_continuous_state_vector(self):
        return type("V", (), {"CopyToVector": lambda _: self.x})()


def test_integrated_tolerance_comes_from_the_measured_energy_balance():
    U = {0.0: 2.0, 1.0: 1.5, 2.0: 1.5 + 1e-7}
    W = {0.0: 0.0, 1.0: 0.5 + 3e-7, 2.0: 0.5}  # balance error 3e-7 J at t = 1
    monitor = LyapunovMonitor(rates=lambda c: LyapunovRates(U[c.t], 0.0, 0.0, 1.0), dissipated=lambda c: W[c.t])
    for t in (0.0, 1.0, 2.0):
        assert monitor(_Context(t)).severity() != EventStatus.Severity.kFailed
    assert monitor.max_drift == pytest.approx(3e-7)
    assert monitor.integrated_tolerance == pytest.approx(2 * 3e-7 + monitor_module.ROUNDING_ULPS * 2.2e-16 * 2.0)
    assert monitor.max_rise == pytest.approx(1e-7) and monitor.verdict().status == "ok"
    balanced = {0.0: 0.0, 1.0: 0.5, 2.0: 0.5 - 1e-7}  # U + W = U(0) at every check: no error measured
    tight = LyapunovMonitor(rates=lambda c: LyapunovRates(U[c.t], 0.0, 0.0, 1.0), dissipated=lambda c: balanced[c.t])
    statuses = [tight(_Context(t)).severity() for t in (0.0, 1.0, 2.0)]
    assert statuses[-1] == EventStatus.Severity.kFailed  # then a 1e-7 J rise is too much
    assert tight.stopped.check == "integrated" and tight.stopped.time == 2.0


def test_identity_tolerance_is_relative_to_the_scale():
    def run(error, scale):
        m = LyapunovMonitor(rates=lambda c: LyapunovRates(1.0, -1.0 + error, -1.0, scale))
        return m.check(_Context(0.5)).severity(), m

    assert run(0.9e-12, 1.0)[0] != EventStatus.Severity.kFailed
    severity, m = run(1.1e-12, 1.0)
    assert severity == EventStatus.Severity.kFailed and m.stopped.check == "identity"
    assert m.stopped.max_violation == pytest.approx(1.1e-12)
    assert run(1e-9, 1e4)[0] != EventStatus.Severity.kFailed


def test_non_finite_state_and_speed_bound_diverge():
    m = LyapunovMonitor(rates=lambda c: LyapunovRates(1.0, 0.0, 0.0, 1.0))
    assert m(_Context(0.3, [1.0, np.nan])).severity() == EventStatus.Severity.kFailed
    assert m.stopped.status == "diverged" and m.stopped.check == "finite" and m.stopped.time == 0.3
    fast = LyapunovMonitor(rates=lambda c: LyapunovRates(1.0, 0.0, 0.0, 1.0), velocity_indices=[1])
    assert fast(_Context(0.1, [0.0, 2 * monitor_module.MAX_SPEED])).severity() == EventStatus.Severity.kFailed
    assert fast.stopped.check == "bound"


def test_verdict_is_typed_and_serialisable():
    verdict = MonitorVerdict("reported", "identity", "eq. (31) violated", 0.5, 2.0)
    assert verdict.to_dict() == {"status": "reported", "check": "identity", "message": "eq. (31) violated",
                                 "time": 0.5, "max_violation": 2.0}
    assert str(verdict) == "reported: eq. (31) violated" and not verdict.stopped_run and not verdict.ok
    assert MonitorVerdict("diverged", "bound", "diverged at t = 1 s", 1.0, 5.0).stopped_run
    with pytest.raises(ValueError, match="^status:"):
        MonitorVerdict("fine")
    with pytest.raises(ValueError, match="^check:"):
        MonitorVerdict("stopped", "vibes")


@pytest.mark.parametrize("case", [2, 3])
def test_symbolic_gradient_equals_autodiff_of_U(case, rng):
    sc = paper_case(case)
    states = _random_states(sc, rng)
    U_ad = lyapunov_value(sc, InitializeAutoDiff(states.reshape(-1)).reshape(-1, 4))
    U, dU = SymbolicGradient(sc)(states)
    assert U == pytest.approx(U_ad.value(), rel=1e-13)
    np.testing.assert_allclose(dU, np.asarray(U_ad.derivatives()).reshape(-1), rtol=1e-11, atol=1e-12)
