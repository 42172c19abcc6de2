"""Deliberately wrong controllers with FormationController's ports: the monitor must be able to fail."""

import dataclasses

import numpy as np
from pydrake.systems.framework import LeafSystem

from flexform_drake.model import kinematics
from flexform_drake.model.state import positions, velocities
from flexform_drake.names import neighbour_port_name
from flexform_drake.systems.controller import control_torque, dissipation_rate, local_gradient

__test__ = False  # not a test module: pytest must not collect TestController


class TestController(LeafSystem):
    """Same ports as FormationController; ``variant`` selects a (possibly wrong) control law.

    Variants: "correct"; "no_spring_compensation"; "negative_damping" (k_D < 0 on every joint);
    "spring_short_1pct" (K^a q^a compensated 1 % short); "flipped_kd_joint" (the sign of k_D on the
    first active joint only); "flipped_edge" (the sign of the first incident edge's term of ê_i).
    The small variants are wired on one controller only (``factory(variant, only=i)``).
    """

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
        m = local.manipulator
        active = list(m.active_joints)
        gains = np.concatenate([[local.k_d], local.k_s])
        if self.variant == "negative_damping":
            gains[0] = -local.k_d
        u = control_torque(local, state, measurements, gains)
        if self.variant == "no_spring_compensation":
            u = u - m.params.stiffness[active] * state[active]
        elif self.variant == "spring_short_1pct":
            u = u - 0.01 * m.params.stiffness[active] * state[active]
        elif self.variant == "flipped_kd_joint":
            u[0] += 2 * local.k_d * velocities(state)[active[0]]
        elif self.variant == "flipped_edge":
            one = dataclasses.replace(local, edges=local.edges[:1], targets=local.targets[:1], k_s=local.k_s[:1])
            x_hat = {j: kinematics.virtual_end_effector_from_measurement(model, measurements[j])
                     for j, model in local.neighbours}
            e_one = local_gradient(one, kinematics.virtual_end_effector(m, positions(state)), x_hat, one.k_s)
            J = kinematics.virtual_jacobian(m, positions(state))
            u = u + 2 * np.array([J[0, c] * e_one[0] + J[1, c] * e_one[1] for c in range(len(active))])
        output.SetFromVector(u)


def factory(variant, only=None):
    return lambda local: TestController(local, variant if only in (None, local.index) else "correct")
