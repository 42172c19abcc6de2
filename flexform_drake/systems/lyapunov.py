"""The Lyapunov function U of eq. (29) as a system, its exact rate along the diagram, and the monitor's verdict.

U = V(e) + ½ q̇^T M(q) q̇ + ½ (q^u)^T K^u q^u, and along closed-loop trajectories of eq. (27)
U̇ = -Σ_i k_D ||q̇_i^a||^2 (eq. (31)); with joint friction τ_f (a disturbance), U̇ = -Σ_i k_D ||q̇_i^a||^2
- Σ_i q̇_i · τ_f(q̇_i) <= 0. ``lyapunov_rates`` evaluates both sides of that identity at a state of a
built diagram; ``systems.monitor.LyapunovMonitor`` checks it during a simulation and returns a
``MonitorVerdict``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.autodiffutils import InitializeAutoDiff
from pydrake.symbolic import Evaluate, Jacobian, MakeVectorVariable
from pydrake.systems.framework import LeafSystem_

from flexform_drake import checks
from flexform_drake.model import formation, kinematics
from flexform_drake.model.dynamics import friction_power, kinetic_energy
from flexform_drake.model.state import ARM_STATE_SIZE, StateLayout, positions, velocities
from flexform_drake.names import state_port_name
from flexform_drake.systems import templates
from flexform_drake.systems.controller import damping_power


def virtual_end_effectors(scenario, states) -> np.ndarray:
    """x̂^end of every manipulator from the stacked states (N, 4) -> (N, 2)."""
    return np.array([kinematics.virtual_end_effector(m, positions(s)) for m, s in zip(scenario.manipulators, states)])


def spring_energy(manipulator, state):
    """½ (q^u)^T K^u q^u of one arm (J): its passive spring's share of U, eq. (29); 0 for a fully actuated arm."""
    return sum(0.5 * manipulator.params.stiffness[j] * state[j] ** 2 for j in manipulator.passive_joints)


def arm_energy(manipulator, state):
    """½ q̇^T M(q) q̇ + ½ (q^u)^T K^u q^u: arm i's share of U (eq. (29)) from its state (q1, q2, v1, v2);
    U = V(e) + Σ_i arm_energy. Any scalar type, the arm's parameters included (the C generator
    passes an arm whose parameters are symbols)."""
    return kinetic_energy(manipulator.params, positions(state), velocities(state)) + spring_energy(manipulator, state)


def edge_energy(method, x_hat_tail, x_hat_head, target_k, k_s):
    """Edge k's share of V(e) (eq. (25)) from the virtual end-effectors x̂ of its tail and head
    (``formation.edge_potential`` at ẑ_k = x̂_tail - x̂_head): V = Σ_k edge_energy."""
    return formation.edge_potential(method, x_hat_tail - x_hat_head, target_k, k_s)


def spring_powers(stiffness, states) -> np.ndarray:
    """|q̇_j K_j q_j| per joint (W) of arm states stacked along the last axis ((..., 4), stiffness
    (..., 2)): the spring powers that U̇ cancels (part of ``LyapunovRates.scale``)."""
    return np.abs(velocities(states) * stiffness * positions(states))


def lyapunov_terms(scenario, states) -> tuple:
    """(V, kinetic energy, passive spring energy) of eq. (29) for states of shape (N, 4)."""
    x_hat = virtual_end_effectors(scenario, states)
    V = formation.potential(scenario.method, x_hat, scenario.graph.edges, scenario.target, scenario.k_s)
    T = sum(kinetic_energy(m.params, positions(s), velocities(s)) for m, s in zip(scenario.manipulators, states))
    P = sum(spring_energy(m, s) for m, s in zip(scenario.manipulators, states))
    return V, T, P


def lyapunov_value(scenario, states):
    """U of eq. (29) for states of shape (N, 4) (any scalar type: float, AutoDiffXd, Expression)."""
    V, T, P = lyapunov_terms(scenario, states)
    return V + T + P


def reference_energy(scenario) -> float:
    """E_ref = Σ_i ½ (K_i1 + K_i2) (1 rad)^2 (J): the springs' energy at 1 rad, a scale for U when U(0) = 0."""
    return float(sum(0.5 * (m.params.K1 + m.params.K2) for m in scenario.manipulators))


@templates.define("LyapunovFunction_", __name__)
def LyapunovFunction_(T):

    class Impl(LeafSystem_[T]):
        """U of eq. (29) from every manipulator's state (a global view, for monitoring only).

        Ports:
            manipulator_<i>_state (input, 4), one per manipulator, paper's 1-based index.
            U (output, 1, J): the Lyapunov function.
            V (output, 1, J): the virtual-spring potential V(e), eq. (25).

        Stateless and evaluated only on demand (by the monitor), so it costs nothing while
        the integrator evaluates derivatives.
        """

        def _construct(self, scenario, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.scenario = scenario
            self._ports = [self.DeclareVectorInputPort(state_port_name(i), ARM_STATE_SIZE)
                           for i in range(scenario.num_manipulators)]
            # Explicit prerequisites spare Drake a symbolic feedthrough analysis of U at Build().
            inputs = {self.all_input_ports_ticket()}
            self.DeclareVectorOutputPort("U", 1, self._calc_U, prerequisites_of_calc=inputs)
            self.DeclareVectorOutputPort("V", 1, self._calc_V, prerequisites_of_calc=inputs)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.scenario, converter=converter)

        def _states(self, context):
            return [port.Eval(context) for port in self._ports]

        def _calc_U(self, context, output):
            output.SetAtIndex(0, lyapunov_value(self.scenario, self._states(context)))

        def _calc_V(self, context, output):
            output.SetAtIndex(0, lyapunov_terms(self.scenario, self._states(context))[0])

    return Impl


LyapunovFunction = LyapunovFunction_[None]


# ---------------------------------------------------------------------------------------------
# The exact rate U̇ = ∂U/∂x · ẋ (eq. (31)) at a state of a built diagram.


class LyapunovRates(tuple):
    """(U, U̇, U̇_ideal) as a 3-tuple, with ``scale`` (W) as an attribute.

    U (J) of eq. (29); U̇ = ∂U/∂x · ẋ (W) with ẋ the diagram's own time derivatives; U̇_ideal =
    -Σ_i k_D ||q̇_i^a||^2 - friction power (W), the right-hand side of eq. (31). ``scale`` is the
    size of the terms that the floating-point evaluation of U̇ sums and cancels (Σ_k |∂U/∂x_k ẋ_k|
    plus the spring powers Σ |q̇ K q|, which the controllers' compensation K^a q^a cancels inside
    ẋ): rounding makes |U̇ - U̇_ideal| a few ulps of it, never of |U̇| itself. NaN when unknown.
    """

    def __new__(cls, U: float, U_dot: float, U_dot_ideal: float, scale: float = math.nan):
        self = super().__new__(cls, (float(U), float(U_dot), float(U_dot_ideal)))
        self.scale = float(scale)
        return self


def state_layout(handles, context=None) -> StateLayout:
    """Where each manipulator's plant state and controller's W sit in the diagram's continuous state.

    Found by writing each state's own index into a context and reading the plants' ``state``
    and the controllers' ``dissipated_energy`` outputs back, so no layout is assumed. The
    context is a copy of ``context`` (a root context holding the formation) if given, else a
    fresh context of ``handles.diagram``.
    """
    context = handles.diagram.CreateDefaultContext() if context is None else context.Clone()
    context.SetContinuousState(np.arange(context.num_continuous_states(), dtype=float))
    layout = []
    for plant, controller in zip(handles.plants, handles.controllers, strict=True):
        first = int(plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context))[0])
        w = int(controller.GetOutputPort("dissipated_energy").Eval(controller.GetMyContextFromRoot(context))[0])
        layout.append((first, w))
    return StateLayout(tuple(layout))


def ideal_rate(scenario, states, frictions=None) -> tuple[float, float]:
    """(U̇_ideal, Σ |terms|): -Σ_i k_D,i ||q̇_i^a||^2 (eq. (31)) - Σ_i q̇_i · τ_f,i(q̇_i) for states (N, 4).

    ``frictions``: the plants' JointFriction per manipulator (None entries: none). The gains and the
    active joints are the scenario's (the theorem's), not those of whatever controller is wired.
    """
    damping = sum(damping_power(m, s, float(scenario.k_d[i]))
                  for i, (m, s) in enumerate(zip(scenario.manipulators, states, strict=True)))
    power = 0.0
    for f, s in zip(frictions or [None] * len(states), states):
        if f is not None and not f.is_zero:
            power += float(friction_power(f, velocities(s)))
    return -(damping + power), damping + abs(power)


def rates_from_states(scenario, states, derivatives, frictions=None, gradient=None) -> LyapunovRates:
    """``LyapunovRates`` from the plants' states (N, 4) and their time derivatives (N, 4).

    ∂U/∂x by AutoDiff of ``lyapunov_value`` (the library's U, eq. (29)), or by ``gradient``: a
    callable states (N, 4) -> (U, ∂U/∂x flattened) such as ``SymbolicGradient``.
    """
    states = np.asarray(states, dtype=float)
    n = len(states)
    if gradient is None:
        U_ad = lyapunov_value(scenario, InitializeAutoDiff(states.reshape(-1)).reshape(n, 4))
        U, dU = U_ad.value(), np.asarray(U_ad.derivatives()).reshape(-1)
    else:
        U, dU = gradient(states)
    terms = dU * np.asarray(derivatives, dtype=float).reshape(-1)
    ideal, ideal_scale = ideal_rate(scenario, states, frictions)
    stiffness = np.array([m.params.stiffness for m in scenario.manipulators])
    spring_power = float(np.sum(spring_powers(stiffness, states)))
    scale = float(np.sum(np.abs(terms))) + spring_power + ideal_scale
    return LyapunovRates(U, float(np.sum(terms)), ideal, scale)


class SymbolicGradient:
    """states (N, 4) -> (U, ∂U/∂x): the library's U (``lyapunov_value``) built once over symbolic
    variables and differentiated symbolically (``pydrake.symbolic.Jacobian``), evaluated in C++.

    The same U as the AutoDiff path to rounding (tests/test_lyapunov.py), and cheaper per evaluation.
    """

    def __init__(self, scenario):
        n = scenario.num_manipulators
        self._x = MakeVectorVariable(4 * n, "x")
        with np.errstate(invalid="ignore"):  # numpy probes object arrays of Expressions with isnan
            U = lyapunov_value(scenario, self._x.reshape(n, 4))
        self._values = np.concatenate([[U], Jacobian([U], self._x)[0]]).reshape(-1, 1)

    def __call__(self, states):
        values = Evaluate(self._values, dict(zip(self._x, np.asarray(states, dtype=float).reshape(-1))))[:, 0]
        return float(values[0]), values[1:]


def lyapunov_rates(handles, root_context) -> LyapunovRates:
    """(U, U̇, U̇_ideal) of a built FormationDiagram at ``root_context`` (see ``LyapunovRates``).

    ẋ is ``handles.diagram.EvalTimeDerivatives``: whatever the wired controllers, cameras and
    saturations do enters U̇, while U̇_ideal is what eq. (31) says for the scenario's gains.
    """
    layout, gradient = handles.state_layout, handles.lyapunov_gradient  # built once per diagram
    x = root_context.get_continuous_state_vector().CopyToVector()
    xdot = handles.diagram.EvalTimeDerivatives(root_context).CopyToVector()
    states, derivatives = layout.states(x), layout.states(xdot)
    return rates_from_states(handles.scenario, states, derivatives, handles.frictions, gradient)


# ---------------------------------------------------------------------------------------------
# The verdict.

VERDICT_STATUSES = ("ok", "stopped", "reported", "diverged")
VERDICT_CHECKS = ("integrated", "identity", "finite", "bound")


@dataclasses.dataclass(frozen=True)
class MonitorVerdict:
    """What the Lyapunov monitor concluded about a run.

    Attributes:
        status: "ok" (every check passed); "stopped" (a check failed and the run was stopped there,
            the default for the paper's loop and under friction); "reported" (a check failed but the
            run went on: disturbances under which U need not decrease); "diverged" (stopped: the state
            or U became non-finite or U passed the divergence bound).
        check: which check tripped: "identity" (U̇ = U̇_ideal of eq. (31) at a check),
            "integrated" (U rose above its running minimum), "finite", "bound"; None when ok.
        message: one line for people.
        time: simulated time (s) of the violation (the largest one when reported); None when ok.
        max_violation: the largest violation of ``check`` in its own unit: |U̇ - U̇_ideal| (W) for
            "identity", the rise of U (J) for "integrated", U (J) for "bound"; 0 when ok.
    """

    status: str = "ok"
    check: str | None = None
    message: str = "ok"
    time: float | None = None
    max_violation: float = 0.0

    def __post_init__(self):
        checks.choice("status", self.status, VERDICT_STATUSES)
        if self.check is not None:
            checks.choice("check", self.check, VERDICT_CHECKS)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def stopped_run(self) -> bool:
        """True when the monitor ended the run early ("stopped" or "diverged")."""
        return self.status in ("stopped", "diverged")

    def to_dict(self) -> dict:
        """Plain data for JSON: the five fields."""
        return dataclasses.asdict(self)

    def __str__(self) -> str:
        if self.message.startswith(self.status):
            return self.message
        return f"{self.status}: {self.message}"
