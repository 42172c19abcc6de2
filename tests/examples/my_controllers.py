"""A user's own controllers for tests/examples: the paper's law with a damping gain of one's choice.

``MyController(local, damping=2.0)`` doubles k_D: still passive, U still decreases.
``MyController(local, damping=-1.0)`` is a deliberately wrong controller: negative damping pumps
energy into the arm, so U rises and the U-decrease test must fail.
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

from flexform_drake.names import neighbour_port_name
from flexform_drake.systems.controller import control_torque, dissipation_rate


class MyController(LeafSystem):
    """Ports as FormationController: inputs state (4), neighbour_<j> (4, m); outputs actuation
    (active joints, N m) and dissipated_energy (1, J, the state W_i)."""

    def __init__(self, local, damping: float = 2.0):
        LeafSystem.__init__(self)
        self.local, self.damping = local, damping
        self._state = self.DeclareVectorInputPort("state", 4)
        self._neighbours = {j: self.DeclareVectorInputPort(neighbour_port_name(j), 4) for j, _ in local.neighbours}
        self.DeclareVectorOutputPort("actuation", local.manipulator.num_active, self._calc_actuation)
        self.DeclareStateOutputPort("dissipated_energy", self.DeclareContinuousState(1))

    def _gains(self):
        return np.concatenate([[self.damping * self.local.k_d], self.local.k_s])

    def DoCalcTimeDerivatives(self, context, derivatives):
        rate = self.damping * dissipation_rate(self.local, self._state.Eval(context))  # k_D |q̇^a|²
        derivatives.get_mutable_vector().SetAtIndex(0, rate)

    def _calc_actuation(self, context, output):
        measurements = {j: port.Eval(context) for j, port in self._neighbours.items()}
        output.SetFromVector(control_torque(self.local, self._state.Eval(context), measurements, self._gains()))


def pumping_controller(local):
    """The deliberately wrong controller: negative damping on every arm."""
    return MyController(local, damping=-1.0)
