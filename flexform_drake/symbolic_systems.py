"""The fast evaluation path: the same equations as Drake symbolic systems evaluated in C++.

``plant.py`` and ``controller.py`` are the reference Python LeafSystems. Each callback of a
Python system crosses into the interpreter; a formation diagram spends nearly all its time there.
Here the very same functions (``dynamics.acceleration``, ``controller.control_torque``) are called
once with ``pydrake.symbolic`` variables, and the resulting expressions become
``SymbolicVectorSystem``s, which Drake evaluates without Python. Each is wrapped in a small Diagram
that exports the same named ports as its reference twin, so the formation diagram keeps its shape:
one ``manipulator_i`` and one ``controller_i`` per arm, wired along the graph edges. (The Lyapunov
function stays a Python system in both paths: it is evaluated only when the monitor asks.)

Why the wrappers: Drake 1.51 aborts when a *stateless* SymbolicVectorSystem sits in a continuous
diagram (``DoCalcTimeDerivatives``: 'dynamics_.size() > 0'), and a SymbolicVectorSystem has one
unnamed port each way. So each controller carries one meaningful state, the energy W_i its damping
removed, and a Multiplexer / Demultiplexer give the named ports.
"""

from __future__ import annotations

import functools

import numpy as np
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, Multiplexer, SymbolicVectorSystem

from flexform_drake import kinematics
from flexform_drake.controller import LocalFormation, control_torque, dissipation_rate, neighbour_port_name
from flexform_drake.dynamics import JointFriction, acceleration
from flexform_drake.parameters import Manipulator
from flexform_drake.plant import full_torque


def _quiet_numpy(build):
    """numpy warns "invalid value" when it multiplies object arrays of Expressions (it probes the
    result with isnan); the expressions are fine, so the warning is silenced while building."""

    @functools.wraps(build)
    def wrapped(*args, **kwargs):
        with np.errstate(invalid="ignore"):
            return build(*args, **kwargs)

    return wrapped


class SymbolicManipulator(Diagram):
    """The flexible-joint arm of ``plant.FlexibleJointManipulator``, evaluated in C++.

    Same ports as the reference plant: input ``actuation`` (active joints, N m); outputs
    ``state`` (4), ``end_effector_position`` (2, m), ``mid_joint_position`` (2, m),
    ``camera_measurement`` (4, m). Inside: a SymbolicVectorSystem ``dynamics`` whose output is
    [state, x_end, x_mid], and demultiplexers that split it. ``friction``: optional
    JointFriction, as in the reference plant.
    """

    @_quiet_numpy
    def __init__(self, manipulator: Manipulator, friction: JointFriction | None = None):
        Diagram.__init__(self)
        self.manipulator = manipulator
        self.friction = friction
        x = MakeVectorVariable(4, "x")
        u = MakeVectorVariable(manipulator.num_active, "u")
        q, v = x[:2], x[2:]
        vdot = acceleration(manipulator.params, q, v, full_torque(manipulator, u), friction)  # eq. (5)
        output = np.concatenate([x, kinematics.camera_measurement(manipulator, q)])
        builder = DiagramBuilder()
        dynamics = builder.AddNamedSystem("dynamics", SymbolicVectorSystem(
            state=x, input=u, dynamics=np.concatenate([v, vdot]), output=output))
        split = builder.AddNamedSystem("split", Demultiplexer([4, 4]))
        camera = builder.AddNamedSystem("camera", Demultiplexer([2, 2]))
        builder.Connect(dynamics.get_output_port(), split.get_input_port())
        builder.Connect(split.get_output_port(1), camera.get_input_port())
        builder.ExportInput(dynamics.get_input_port(), "actuation")
        builder.ExportOutput(split.get_output_port(0), "state")
        builder.ExportOutput(camera.get_output_port(0), "end_effector_position")
        builder.ExportOutput(camera.get_output_port(1), "mid_joint_position")
        builder.ExportOutput(split.get_output_port(1), "camera_measurement")
        builder.BuildInto(self)
        self._dynamics = dynamics

    def set_initial_state(self, context, q=None, v=None):
        """Writes (q, q̇) into this system's ``context``; defaults to q(0), q̇(0)."""
        m = self.manipulator
        x = np.concatenate([m.q0 if q is None else q, m.v0 if v is None else v])
        self.GetMutableSubsystemContext(self._dynamics, context).SetContinuousState(x)


class SymbolicController(Diagram):
    """The distributed controller of ``controller.FormationController``, evaluated in C++.

    Same ports: inputs ``state`` (4) and ``neighbour_<j>`` (4, m) per neighbour; outputs
    ``actuation`` (active joints, N m) and ``dissipated_energy`` (1, J). Inside: a Multiplexer
    gathering the inputs and a SymbolicVectorSystem ``law`` computing eq. (27), with the gains
    as constants; its state is the dissipated energy W_i, as in the reference controller.
    """

    @_quiet_numpy
    def __init__(self, local: LocalFormation):
        Diagram.__init__(self)
        self.local = local
        neighbours = [j for j, _ in local.neighbours]
        y = MakeVectorVariable(4 + 4 * len(neighbours), "y")
        measurements = {j: y[4 + 4 * slot: 8 + 4 * slot] for slot, j in enumerate(neighbours)}
        w = MakeVectorVariable(1, "W")
        torque = control_torque(local, y[:4], measurements)
        builder = DiagramBuilder()
        mux = builder.AddNamedSystem("inputs", Multiplexer([4] * (1 + len(neighbours))))
        law = builder.AddNamedSystem("law", SymbolicVectorSystem(
            state=w, input=y, dynamics=[dissipation_rate(local, y[:4])], output=np.concatenate([torque, w])))
        split = builder.AddNamedSystem("split", Demultiplexer([len(torque), 1]))
        builder.Connect(mux.get_output_port(0), law.get_input_port())
        builder.Connect(law.get_output_port(), split.get_input_port())
        builder.ExportInput(mux.get_input_port(0), "state")
        for slot, j in enumerate(neighbours):
            builder.ExportInput(mux.get_input_port(1 + slot), neighbour_port_name(j))
        builder.ExportOutput(split.get_output_port(0), "actuation")
        builder.ExportOutput(split.get_output_port(1), "dissipated_energy")
        builder.BuildInto(self)
