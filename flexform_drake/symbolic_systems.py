"""The fast evaluation path: the same equations as Drake symbolic systems evaluated in C++.

``plant.py``, ``controller.py`` and ``lyapunov.py`` are the reference Python LeafSystems. Each
callback of a Python system crosses into the interpreter; a formation diagram spends nearly all
its time there. Here the very same functions (``dynamics.acceleration``,
``controller.control_torque``, ``lyapunov.lyapunov_value``) are called once with
``pydrake.symbolic`` variables, and the resulting expressions become ``SymbolicVectorSystem``s,
which Drake evaluates without Python. Each is wrapped in a small Diagram that exports the same
named ports as its reference twin, so the formation diagram keeps its shape: one
``manipulator_i`` and one ``controller_i`` per arm, wired along the graph edges.
"""

from __future__ import annotations

import numpy as np
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, Multiplexer, SymbolicVectorSystem

from flexform_drake import kinematics
from flexform_drake.controller import LocalFormation, control_torque, neighbour_port_name
from flexform_drake.controller import dissipation_rate as local_dissipation_rate
from flexform_drake.dynamics import acceleration
from flexform_drake.lyapunov import dissipation_rate, lyapunov_value, state_port_name
from flexform_drake.parameters import Manipulator
from flexform_drake.plant import full_torque


class SymbolicManipulator(Diagram):
    """The flexible-joint arm of ``plant.FlexibleJointManipulator``, evaluated in C++.

    Same ports as the reference plant: input ``actuation`` (active joints, N m); outputs
    ``state`` (4), ``end_effector_position`` (2, m), ``mid_joint_position`` (2, m),
    ``camera_measurement`` (4, m). Inside: a SymbolicVectorSystem ``dynamics`` whose output is
    [state, x_end, x_mid], and demultiplexers that split it.
    """

    def __init__(self, manipulator: Manipulator):
        Diagram.__init__(self)
        self.manipulator = manipulator
        x = MakeVectorVariable(4, "x")
        u = MakeVectorVariable(manipulator.num_active, "u")
        q, v = x[:2], x[2:]
        vdot = acceleration(manipulator.params, q, v, full_torque(manipulator, u))  # eq. (5)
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
            state=w, input=y, dynamics=[local_dissipation_rate(local, y[:4])], output=np.concatenate([torque, w])))
        split = builder.AddNamedSystem("split", Demultiplexer([len(torque), 1]))
        builder.Connect(mux.get_output_port(0), law.get_input_port())
        builder.Connect(law.get_output_port(), split.get_input_port())
        builder.ExportInput(mux.get_input_port(0), "state")
        for slot, j in enumerate(neighbours):
            builder.ExportInput(mux.get_input_port(1 + slot), neighbour_port_name(j))
        builder.ExportOutput(split.get_output_port(0), "actuation")
        builder.ExportOutput(split.get_output_port(1), "dissipated_energy")
        builder.BuildInto(self)


class SymbolicLyapunovFunction(Diagram):
    """U of eq. (29) as ``lyapunov.LyapunovFunction``, evaluated in C++.

    Inputs ``manipulator_<i>_state`` (4) per manipulator; outputs ``U`` and ``energy_balance``
    (1, J), with the same continuous state D (integrated dissipation) as the reference.
    """

    def __init__(self, scenario):
        Diagram.__init__(self)
        self.scenario = scenario
        n = scenario.num_manipulators
        s = MakeVectorVariable(4 * n, "s")
        d = MakeVectorVariable(1, "D")
        states = s.reshape(n, 4)
        U = lyapunov_value(scenario, states)
        builder = DiagramBuilder()
        mux = builder.AddNamedSystem("inputs", Multiplexer([4] * n))
        values = builder.AddNamedSystem("values", SymbolicVectorSystem(
            state=d, input=s, dynamics=[dissipation_rate(scenario, states)], output=[U, U + d[0]]))
        split = builder.AddNamedSystem("split", Demultiplexer([1, 1]))
        builder.Connect(mux.get_output_port(0), values.get_input_port())
        builder.Connect(values.get_output_port(), split.get_input_port())
        for i in range(n):
            builder.ExportInput(mux.get_input_port(i), state_port_name(i))
        builder.ExportOutput(split.get_output_port(0), "U")
        builder.ExportOutput(split.get_output_port(1), "energy_balance")
        builder.BuildInto(self)
