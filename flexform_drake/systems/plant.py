"""The flexible-joint two-link manipulator as a Drake LeafSystem (paper eq. (1)).

Scalar-type templated (float, AutoDiffXd, Expression) so that Drake's ``Linearize`` and
symbolic analysis work on diagrams that contain it.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector_, LeafSystem_

from flexform_drake.model import kinematics
from flexform_drake.model.dynamics import JointFriction, acceleration
from flexform_drake.model.parameters import Manipulator
from flexform_drake.model.state import MEASUREMENT_SIZE, positions, velocities
from flexform_drake.systems import templates
from flexform_drake.systems.optional_input import value_or_zero

# The plants' optional input: a torque on both joints from outside the paper's loop (N m).
EXTERNAL_TORQUE = "external_torque"


def full_torque(manipulator: Manipulator, active_torque) -> list:
    """Torque on both joints from the active-joint torques (zero at the passive joint)."""
    u = [0.0, 0.0]
    for slot, joint in enumerate(manipulator.active_joints):
        u[joint] = active_torque[slot]
    return u


def applied_torque(manipulator: Manipulator, active_torque, external_torque) -> list:
    """u + τ_ext on both joints: the controller's torque (zero at the passive joint, eq. (1)) plus
    an external torque, which acts on every joint, passive ones included."""
    return [u + tau for u, tau in zip(full_torque(manipulator, active_torque), external_torque, strict=True)]


def default_state(manipulator: Manipulator, T=float) -> list:
    """[q(0) (rad), q̇(0) (rad/s)] of ``manipulator`` as scalars of type ``T``: the plants' default state."""
    return [T(float(v)) for v in np.concatenate([manipulator.q0, manipulator.v0])]


@templates.define("FlexibleJointManipulator_", __name__)
def FlexibleJointManipulator_(T):

    class Impl(LeafSystem_[T]):
        """A planar two-link arm with torsional springs at both joints, M q̈ + C q̇ + K q = u + τ_ext.

        .. pydrake_system::

            name: FlexibleJointManipulator
            input_ports:
            - actuation
            - external_torque
            output_ports:
            - state
            - end_effector_position
            - mid_joint_position
            - camera_measurement

        Ports:
            actuation (input, size = number of active joints, N m): torques of the active
                joints only, in joint order; a passive joint cannot receive torque.
            external_torque (input, 2, N m): τ_ext on [joint 1, joint 2], passive joints
                included: a disturbance from outside the paper's loop (a push). Optional: zero
                while unconnected. With it eq. (31) need not hold (it injects energy).
            state (output, 4): [q1, q2 (rad), q̇1, q̇2 (rad/s)].
            end_effector_position (output, 2, m): x_i^end, world frame.
            mid_joint_position (output, 2, m): x_i^mid, world frame.
            camera_measurement (output, 4, m): [x_end, x_mid], what a motion-tracking camera
                sees; neighbours' controllers read this port.

        No output depends on the input (no direct feedthrough). The default state (what
        ``CreateDefaultContext``, ``SetDefaultContext`` and ``SetRandomContext`` write) is the
        manipulator's [q(0), q̇(0)], so ``Simulator(diagram)`` starts where the scenario says.

        Args:
            manipulator: the arm (kind, base, beta, link parameters, q(0), q̇(0)).
            friction: optional JointFriction on both joints (a disturbance; None: eq. (1) exactly).
        """

        def _construct(self, manipulator: Manipulator, friction: JointFriction | None = None, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.manipulator = manipulator
            self.friction = friction
            # Four plain state variables, as in SymbolicManipulator: Drake's error control weighs
            # declared (q, v) pairs differently from plain ones, and both twins must step alike.
            # The default state is the scenario's [q(0), q̇(0)]: a fresh context is ready to simulate.
            self._state_index = self.DeclareContinuousState(BasicVector_[T](default_state(manipulator, T)))
            self._actuation_port = self.DeclareVectorInputPort("actuation", manipulator.num_active)
            self._external_port = self.DeclareVectorInputPort(EXTERNAL_TORQUE, 2)
            self.optional_inputs = (EXTERNAL_TORQUE,)
            self.DeclareStateOutputPort("state", self._state_index)
            state_only = {self.all_state_ticket()}
            self.DeclareVectorOutputPort("end_effector_position", 2, self._calc_end_effector,
                                         prerequisites_of_calc=state_only)
            self.DeclareVectorOutputPort("mid_joint_position", 2, self._calc_mid_joint,
                                         prerequisites_of_calc=state_only)
            self.DeclareVectorOutputPort("camera_measurement", MEASUREMENT_SIZE, self._calc_camera,
                                         prerequisites_of_calc=state_only)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.manipulator, other.friction, converter=converter)

        def set_initial_state(self, context, q=None, v=None):
            """Writes (q, q̇) into ``context``; defaults to the manipulator's q(0), q̇(0).

            Without arguments this is what ``SetDefaultContext`` already does (q(0), q̇(0) are
            the default state); it stays for callers that set a state explicitly.
            """
            m = self.manipulator
            x = np.concatenate([m.q0 if q is None else q, m.v0 if v is None else v])
            context.SetContinuousState(x)

        def _q(self, context):
            return positions(context.get_continuous_state_vector().CopyToVector())

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            q, v = positions(x), velocities(x)
            u = applied_torque(self.manipulator, self._actuation_port.Eval(context),
                               value_or_zero(self._external_port, context))
            vdot = acceleration(self.manipulator.params, q, v, u, self.friction)  # eq. (5) with u + τ_ext
            derivatives.get_mutable_vector().SetFromVector(np.concatenate([v, vdot]))

        def _calc_end_effector(self, context, output):
            output.SetFromVector(kinematics.end_effector_position(self.manipulator, self._q(context)))

        def _calc_mid_joint(self, context, output):
            output.SetFromVector(kinematics.mid_joint_position(self.manipulator, self._q(context)))

        def _calc_camera(self, context, output):
            output.SetFromVector(kinematics.camera_measurement(self.manipulator, self._q(context)))

    return Impl


FlexibleJointManipulator = FlexibleJointManipulator_[None]
