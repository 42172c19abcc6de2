"""The distributed formation controller of one manipulator (paper Theorem 3.1, eq. (27)).

Controller i sees only its own state and, for each neighbour j in N_i, the camera
measurement (x_j^end, x_j^mid). It knows the static models of its neighbours (base, beta,
link lengths, kind), which are needed to turn a measurement into x̂_j^end (eqs. (18), (21)).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_

from flexform_drake.model import kinematics
from flexform_drake.model.formation import Method, edge_force
from flexform_drake.model.parameters import Manipulator
from flexform_drake.model.state import ARM_STATE_SIZE, MEASUREMENT_SIZE, positions, velocities
from flexform_drake.names import neighbour_port_name
from flexform_drake.systems import templates


@dataclasses.dataclass(frozen=True)
class LocalFormation:
    """Everything controller ``index`` knows: no other manipulator's state is in here.

    Attributes:
        index: 0-based node of this manipulator.
        manipulator: the controller's model of its own arm (may differ from the plant's).
        neighbours: (j, model of j) for j in N_i, in increasing j.
        edges: (k, j, sign) for each incident edge k with the other end j and sign b_ik.
        method: distance or displacement.
        targets: f_k(z*_k) for each incident edge (rows in ``edges`` order), z*_k = x*_tail - x*_head.
        k_s: spring stiffness per incident edge. k_d: damping gain of this manipulator.
    """

    index: int
    manipulator: Manipulator
    neighbours: tuple[tuple[int, Manipulator], ...]
    edges: tuple[tuple[int, int, int], ...]
    method: Method
    targets: np.ndarray
    k_s: np.ndarray
    k_d: float

    @classmethod
    def from_scenario(cls, scenario, index: int, manipulator: Manipulator | None = None) -> "LocalFormation":
        """Controller ``index``'s share of a Scenario; ``manipulator`` overrides its own model."""
        graph = scenario.graph
        edges = graph.incident_edges(index)
        target = scenario.target
        return cls(index=index,
                   manipulator=scenario.manipulators[index] if manipulator is None else manipulator,
                   neighbours=tuple((j, scenario.manipulators[j]) for j in graph.neighbours(index)),
                   edges=edges, method=scenario.method,
                   targets=np.array([target[k] for k, _, _ in edges]),
                   k_s=np.array([scenario.k_s[k] for k, _, _ in edges]),
                   k_d=float(scenario.k_d[index]))


def local_gradient(local: LocalFormation, x_hat_self, x_hat_neighbours: dict, k_s) -> np.ndarray:
    """ê_i = Σ_k b_ik D_k k_S,k e_k over the incident edges (eq. (26)), size 2."""
    e_hat = 0.0 * np.asarray(x_hat_self)
    for (_, j, sign), target, ks in zip(local.edges, local.targets, k_s):
        z = sign * (x_hat_self - x_hat_neighbours[j])  # ẑ_k = x̂_tail - x̂_head
        e_hat = e_hat + sign * edge_force(local.method, z, target, ks)
    return e_hat


def damping_power(manipulator, state, k_d):
    """k_D ||q̇^a||^2 (W) of an arm at ``state`` (its active joints' speeds); any scalar type, k_D included."""
    v = velocities(state)
    return k_d * sum(v[j] * v[j] for j in manipulator.active_joints)


def dissipation_rate(local: LocalFormation, state, k_d=None):
    """k_D ||q̇_i^a||^2: the power removed by the damping injection; Σ_i of it is -U̇ (eq. (31))."""
    return damping_power(local.manipulator, state, local.k_d if k_d is None else k_d)


def control_torque(local: LocalFormation, state, measurements: dict, gains=None) -> np.ndarray:
    """The active-joint torques ū_i of eq. (27) from own state and neighbour measurements.

    u = -J^T ê_i - k_D q̇^a + K^a q^a, with J = J_i (fully actuated) or r_i J̄_i (AP, PA).
    ``gains`` = [k_D, k_S per incident edge] overrides ``local``'s gains.
    """
    m = local.manipulator
    q, v = positions(state), velocities(state)
    k_d, k_s = (local.k_d, local.k_s) if gains is None else (gains[0], gains[1:])
    x_hat = kinematics.virtual_end_effector(m, q)
    x_hat_neighbours = {j: kinematics.virtual_end_effector_from_measurement(model, measurements[j])
                        for j, model in local.neighbours}
    e_hat = local_gradient(local, x_hat, x_hat_neighbours, k_s)
    J = kinematics.virtual_jacobian(m, q)
    stiffness = m.params.stiffness
    active = list(m.active_joints)
    return np.array([-(J[0, c] * e_hat[0] + J[1, c] * e_hat[1]) - k_d * v[j] + stiffness[j] * q[j]
                     for c, j in enumerate(active)])


@templates.define("FormationController_", __name__)
def FormationController_(T):

    class Impl(LeafSystem_[T]):
        """Distributed end-effector formation controller of manipulator i, eq. (27).

        .. pydrake_system::

            name: FormationController
            input_ports:
            - state
            - neighbour_j (one per neighbour j)
            output_ports:
            - actuation
            - dissipated_energy

        Ports:
            state (input, 4): this manipulator's [q (rad), q̇ (rad/s)].
            neighbour_<j> (input, 4, m): neighbour j's camera measurement [x_end, x_mid],
                one port per j in N_i, named with the paper's 1-based index.
            actuation (output, number of active joints, N m): ū_i.
            dissipated_energy (output, 1, J): the continuous state W_i = ∫ k_D ||q̇_i^a||^2 dt,
                the energy removed by this controller's damping. By eq. (31),
                U(t) + Σ_i W_i(t) = U(0) along closed-loop trajectories.

        Numeric parameter 0 holds the gains [k_D, k_S of each incident edge], so that they can be
        changed in a context without rebuilding the diagram (Drake's idiom for per-run parameters).
        """

        def _construct(self, local: LocalFormation, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.local = local
            self._state_port = self.DeclareVectorInputPort("state", ARM_STATE_SIZE)
            self._neighbour_ports = {
                j: self.DeclareVectorInputPort(neighbour_port_name(j), MEASUREMENT_SIZE) for j, _ in local.neighbours}
            self._gains_index = self.DeclareNumericParameter(
                BasicVector_[T](np.concatenate([[local.k_d], local.k_s])))
            self.DeclareVectorOutputPort(
                "actuation", local.manipulator.num_active, self._calc_actuation,
                prerequisites_of_calc={self.all_input_ports_ticket(), self.all_parameters_ticket()})
            self.DeclareStateOutputPort("dissipated_energy", self.DeclareContinuousState(1))

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.local, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            k_d = context.get_numeric_parameter(self._gains_index).GetAtIndex(0)
            derivatives.get_mutable_vector().SetAtIndex(
                0, dissipation_rate(self.local, self._state_port.Eval(context), k_d))

        def _calc_actuation(self, context, output):
            state = self._state_port.Eval(context)
            measurements = {j: port.Eval(context) for j, port in self._neighbour_ports.items()}
            gains = context.get_numeric_parameter(self._gains_index).CopyToVector()
            output.SetFromVector(control_torque(self.local, state, measurements, gains))

    return Impl


FormationController = FormationController_[None]
