"""The controller is distributed: it sees its own state and its neighbours' cameras only (eq. (27))."""

import numpy as np
import pytest

from flexform_drake.model import formation, kinematics
from flexform_drake.names import neighbour_port_name
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.systems.controller import FormationController, LocalFormation, control_torque
from flexform_drake.systems.lyapunov import virtual_end_effectors
from flexform_drake.systems.symbolic import SymbolicController

IMPLEMENTATIONS = {"python": FormationController, "symbolic": SymbolicController}


@pytest.fixture(params=list(IMPLEMENTATIONS), ids=list(IMPLEMENTATIONS))
def implementation(request):
    return request.param


def _random_states(scenario, rng):
    return np.array([np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-2, 2, 2)])
                     for _ in scenario.manipulators])


def _global_torque(scenario, states, i):
    """ū_i of eq. (27) with ê from the global gradient of V over all virtual end-effectors, eq. (26)."""
    m = scenario.manipulators[i]
    x_hat = virtual_end_effectors(scenario, states)
    e_hat = formation.gradient(scenario.method, x_hat, scenario.graph.edges, scenario.target, scenario.k_s)[i]
    q, v = states[i, :2], states[i, 2:]
    J = kinematics.virtual_jacobian(m, q)
    active = list(m.active_joints)
    return -J.T @ e_hat - scenario.k_d[i] * v[active] + m.params.stiffness[active] * q[active]


def _controller_output(system, scenario, i, states):
    context = system.CreateDefaultContext()
    system.GetInputPort("state").FixValue(context, states[i])
    for j in scenario.graph.neighbours(i):
        measurement = kinematics.camera_measurement(scenario.manipulators[j], states[j, :2])
        system.GetInputPort(neighbour_port_name(j)).FixValue(context, measurement)
    return system.GetOutputPort("actuation").Eval(context)


def _input_ports(system):
    return {system.get_input_port(k).get_name(): system.get_input_port(k).size()
            for k in range(system.num_input_ports())}


@pytest.fixture(params=["case2", "random-distance", "random-displacement"])
def scenario(request, case2, random_scenario):
    if request.param == "case2":
        return case2
    return random_scenario(6, method=request.param.split("-")[1])


def test_input_ports_are_own_state_and_one_per_neighbour(scenario, implementation):
    for i in range(scenario.num_manipulators):
        system = IMPLEMENTATIONS[implementation](LocalFormation.from_scenario(scenario, i))
        expected = {"state": 4} | {f"neighbour_{j + 1}": 4 for j in scenario.graph.neighbours(i)}
        assert _input_ports(system) == expected


def test_paper_graph_ports_by_name(case2, implementation):
    system = IMPLEMENTATIONS[implementation](LocalFormation.from_scenario(case2, 1))  # manipulator 2
    assert set(_input_ports(system)) == {"state", "neighbour_1", "neighbour_3"}
    assert not system.HasInputPort("neighbour_4")


def test_actuation_has_one_entry_per_active_joint(scenario, implementation):
    for i, m in enumerate(scenario.manipulators):
        system = IMPLEMENTATIONS[implementation](LocalFormation.from_scenario(scenario, i))
        assert system.GetOutputPort("actuation").size() == len(m.active_joints)
        assert system.GetOutputPort("dissipated_energy").size() == 1


def test_local_torque_equals_global_formula(scenario, implementation, rng):
    """ê_i from ports (own state + neighbours' cameras) equals the global ∂V/∂x̂_i (eq. (26))."""
    for _ in range(5):
        states = _random_states(scenario, rng)
        for i in range(scenario.num_manipulators):
            system = IMPLEMENTATIONS[implementation](LocalFormation.from_scenario(scenario, i))
            np.testing.assert_allclose(_controller_output(system, scenario, i, states),
                                       _global_torque(scenario, states, i), rtol=1e-10, atol=1e-10)


def test_local_gradient_matches_autodiff_of_potential(scenario, rng):
    """The global reference itself: formation.gradient is the derivative of V (eq. (25)-(26))."""
    from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

    x = rng.normal(size=(scenario.num_manipulators, 2))
    xa = InitializeAutoDiff(x.reshape(-1)).reshape(-1, 2)
    V = formation.potential(scenario.method, xa, scenario.graph.edges, scenario.target, scenario.k_s)
    grad = ExtractGradient(np.array([V])).reshape(-1, 2)
    np.testing.assert_allclose(formation.gradient(scenario.method, x, scenario.graph.edges, scenario.target,
                                                  scenario.k_s), grad, rtol=1e-12, atol=1e-12)


def test_controller_in_diagram_ignores_non_neighbours(random_scenario, implementation, rng):
    """In the wired diagram, moving a non-neighbour does not change controller i's torque."""
    scenario = random_scenario(6)
    handles = build_formation_diagram(scenario, implementation=implementation, log=False)
    root = handles.diagram.CreateDefaultContext()
    states = _random_states(scenario, rng)
    for plant, s in zip(handles.plants, states, strict=True):
        plant.set_initial_state(plant.GetMyMutableContextFromRoot(root), q=s[:2], v=s[2:])
    checked = 0
    for i, controller in enumerate(handles.controllers):
        port = controller.GetOutputPort("actuation")
        before = port.Eval(controller.GetMyContextFromRoot(root)).copy()
        np.testing.assert_allclose(before, _global_torque(scenario, states, i), rtol=1e-10, atol=1e-10)
        others = set(range(6)) - {i} - set(scenario.graph.neighbours(i))
        for k in others:
            moved = states[k] + np.concatenate([rng.uniform(0.5, 1.0, 2), rng.uniform(-1, 1, 2)])
            plant = handles.plants[k]
            plant.set_initial_state(plant.GetMyMutableContextFromRoot(root), q=moved[:2], v=moved[2:])
            np.testing.assert_array_equal(port.Eval(controller.GetMyContextFromRoot(root)), before)
            plant.set_initial_state(plant.GetMyMutableContextFromRoot(root), q=states[k, :2], v=states[k, 2:])
            checked += 1
        for j in scenario.graph.neighbours(i):  # ... while moving a neighbour does change it
            moved = states[j] + np.array([0.7, -0.4, 0.0, 0.0])
            plant = handles.plants[j]
            plant.set_initial_state(plant.GetMyMutableContextFromRoot(root), q=moved[:2], v=moved[2:])
            assert np.max(np.abs(port.Eval(controller.GetMyContextFromRoot(root)) - before)) > 1e-6
            plant.set_initial_state(plant.GetMyMutableContextFromRoot(root), q=states[j, :2], v=states[j, 2:])
    assert checked > 0  # the random graph has non-neighbours


def _sources(diagram):
    """{(input system name, input port name): (output system name, output port name)} of a diagram."""
    out = {}
    for (dst, dst_index), (src, src_index) in diagram.connection_map().items():
        key = (dst.get_name(), dst.get_input_port(dst_index).get_name())
        out[key] = (src.get_name(), src.get_output_port(src_index).get_name())
    return out


def test_neighbour_ports_are_wired_from_the_neighbours_camera(case2, implementation):
    sources = _sources(build_formation_diagram(case2, implementation=implementation, log=False).diagram)
    for i in range(4):
        for j in case2.graph.neighbours(i):
            assert sources[(f"controller_{i + 1}", f"neighbour_{j + 1}")] == (f"manipulator_{j + 1}",
                                                                              "camera_measurement")
        assert sources[(f"controller_{i + 1}", "state")] == (f"manipulator_{i + 1}", "state")
        assert sources[(f"manipulator_{i + 1}", "actuation")] == (f"controller_{i + 1}", "actuation")
    controller_inputs = {key for key in sources if key[0].startswith("controller_")}
    assert len(controller_inputs) == 4 + 2 * case2.graph.num_edges  # nothing else reaches a controller


def test_torque_is_eq_27_written_out_for_each_kind(case2, rng):
    """u = -r J̄^T ê - k_D q̇^a + K^a q^a for AP (manipulator 3) and PA (manipulator 4), eq. (27)."""
    states = _random_states(case2, rng)
    for i, (r, joint) in ((2, (0.8, 0)), (3, (0.5, 1))):
        m = case2.manipulators[i]
        x_hat = virtual_end_effectors(case2, states)
        e_hat = formation.gradient(case2.method, x_hat, case2.graph.edges, case2.target, case2.k_s)[i]
        s = states[i, joint]
        J_bar = np.array([-np.cos(s), -np.sin(s)])  # beta = 0
        expected = -r * J_bar @ e_hat - case2.k_d[i] * states[i, 2 + joint] + m.params.stiffness[joint] * s
        measurements = {j: kinematics.camera_measurement(case2.manipulators[j], states[j, :2])
                        for j in case2.graph.neighbours(i)}
        got = control_torque(LocalFormation.from_scenario(case2, i), states[i], measurements)
        assert got.shape == (1,)
        assert got[0] == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_dissipated_energy_rate_is_kd_times_active_speed_squared(case2, implementation, rng):
    states = _random_states(case2, rng)
    for i, m in enumerate(case2.manipulators):
        system = IMPLEMENTATIONS[implementation](LocalFormation.from_scenario(case2, i))
        context = system.CreateDefaultContext()
        system.GetInputPort("state").FixValue(context, states[i])
        for j in case2.graph.neighbours(i):
            system.GetInputPort(neighbour_port_name(j)).FixValue(context, np.zeros(4))
        rate = system.EvalTimeDerivatives(context).CopyToVector()
        assert rate.shape == (1,)
        expected = case2.k_d[i] * sum(states[i, 2 + j] ** 2 for j in m.active_joints)
        assert rate[0] == pytest.approx(expected, rel=1e-14)


def test_gains_live_in_the_context(case2, rng):
    """The Python controller's gains are a numeric parameter: changing it changes the torque like eq. (27)."""
    i = 0
    system = FormationController(LocalFormation.from_scenario(case2, i))
    states = _random_states(case2, rng)
    context = system.CreateDefaultContext()
    system.GetInputPort("state").FixValue(context, states[i])
    for j in case2.graph.neighbours(i):
        system.GetInputPort(neighbour_port_name(j)).FixValue(
            context, kinematics.camera_measurement(case2.manipulators[j], states[j, :2]))
    new_kd, new_ks = 1.3, np.array([0.1, 0.9, 0.25, 0.6, 0.35])
    local_edges = [k for k, _, _ in case2.graph.incident_edges(i)]
    context.get_mutable_numeric_parameter(0).SetFromVector(np.concatenate([[new_kd], new_ks[local_edges]]))
    changed = case2.replace(k_d=[new_kd, 0.4, 0.4, 0.4], k_s=new_ks)
    np.testing.assert_allclose(system.GetOutputPort("actuation").Eval(context), _global_torque(changed, states, i),
                               rtol=1e-12, atol=1e-12)


def test_controller_of_mismatched_model_uses_its_own_model(case2):
    """controller_models: LocalFormation carries the controller's model, not the plant's."""
    m = case2.manipulators[0]
    other = m.replace(params=m.params.replace(K1=7.0))
    local = LocalFormation.from_scenario(case2, 0, manipulator=other)
    assert local.manipulator.params.K1 == 7.0
    assert [j for j, _ in local.neighbours] == list(case2.graph.neighbours(0))
