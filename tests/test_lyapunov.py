"""The Lyapunov function U of eq. (29), the energy balance of eq. (31), and a monitor that can fail."""

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import LeafSystem

from flexform_drake.model import kinematics
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems.controller import control_torque, dissipation_rate, neighbour_port_name
from flexform_drake.systems.lyapunov import (
    LyapunovFunction,
    LyapunovMonitor,
    lyapunov_terms,
    lyapunov_value,
    state_port_name,
)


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


def test_simulation_result_energy_balance_is_constant(case2):
    """With the default integrator (and its accuracy), U + Σ W drifts by less than the monitor tolerance."""
    result = simulate(case2, duration=10.0)
    assert result.monitor == "ok"
    drift = np.max(np.abs(result.energy_balance - result.U[0]))
    assert drift < result.accuracy * result.U[0]


# --- The monitor must be able to fail: deliberately wrong controllers with FormationController's ports.

class _TestController(LeafSystem):
    """Same ports as FormationController; ``variant`` selects a (possibly wrong) control law."""

    def __init__(self, local, variant):
        LeafSystem.__init__(self)
        self.local, self.variant = local, variant
        self._state = self.DeclareVectorInputPort("state", 4)
        self._neighbours = {j: self.DeclareVectorInputPort(neighbour_port_name(j), 4) for j, _ in local.neighbours}
        self.DeclareVectorOutputPort("actuation", local.manipulator.num_active, self._calc_actuation)
        self.DeclareStateOutputPort("dissipated_energy", self.DeclareContinuousState(1))

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetAtIndex(0, dissipation_rate(self.local, self._state.Eval(context)))

    def _calc_actuation(self, context, output):
        state = self._state.Eval(context)
        measurements = {j: port.Eval(context) for j, port in self._neighbours.items()}
        local = self.local
        gains = np.concatenate([[local.k_d], local.k_s])
        if self.variant == "negative_damping":
            gains[0] = -local.k_d
        u = control_torque(local, state, measurements, gains)
        if self.variant == "no_spring_compensation":
            active = list(local.manipulator.active_joints)
            u = u - local.manipulator.params.stiffness[active] * state[active]
        output.SetFromVector(u)


def _factory(variant):
    return lambda local: _TestController(local, variant)


@pytest.mark.parametrize("variant", ["no_spring_compensation", "negative_damping"])
def test_monitor_stops_a_wrong_controller(case2, variant):
    """Drake's Simulator reports a failed monitor by raising from AdvanceTo (kEventHandlerFailed)."""
    handles = build_formation_diagram(case2, implementation="python", controller_factory=_factory(variant))
    simulator = Simulator(handles.diagram)
    root = simulator.get_mutable_context()
    handles.set_initial_state(root)
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    monitor = LyapunovMonitor(port=handles.lyapunov.GetOutputPort("U"),
                              subcontext_of=handles.lyapunov.GetMyContextFromRoot, accuracy=1e-8)
    monitor.attach(simulator)
    simulator.Initialize()
    with pytest.raises(RuntimeError, match=r"System failed with message.*Lyapunov function rose by"):
        simulator.AdvanceTo(20.0)
    assert root.get_time() < 1.0
    assert monitor.failure is not None and monitor.failure.startswith("Lyapunov function rose by")
    assert monitor.max_rise > monitor.tolerance


@pytest.mark.parametrize("variant", ["no_spring_compensation", "negative_damping"])
def test_simulate_reports_the_monitor_failure(case2, variant):
    result = simulate(case2, duration=20.0, implementation="python", controller_factory=_factory(variant))
    assert result.monitor.startswith("Lyapunov function rose by")
    assert result.times[-1] < 20.0
    assert result.summary()["converged"] is False


def test_monitor_passes_the_correct_law_in_the_same_harness(case2):
    """Control experiment: the test controller with the right law is not stopped."""
    result = simulate(case2, duration=2.0, implementation="python", controller_factory=_factory("correct"))
    assert result.monitor == "ok"
    assert result.times[-1] == pytest.approx(2.0)
    assert result.U[-1] < 0.9 * result.U[0]
    assert result.max_U_rise <= result.accuracy * result.U[0]


def test_monitor_tolerance_is_tied_to_accuracy():
    monitor = LyapunovMonitor(port=None, subcontext_of=None, accuracy=1e-6, U_initial=2.0)
    assert monitor.tolerance == pytest.approx(1e-6 * 2.0 + monitor.atol)
    explicit = LyapunovMonitor(port=None, subcontext_of=None, accuracy=1e-6, rtol=1e-3, U_initial=2.0)
    assert explicit.tolerance == pytest.approx(2e-3 + explicit.atol)
