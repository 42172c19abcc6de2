"""The Lyapunov function U of eq. (29) as a system, and a Simulator monitor that checks U̇ <= 0.

U = V(e) + ½ q̇^T M(q) q̇ + ½ (q^u)^T K^u q^u, and along closed-loop trajectories
U̇ = -k_D ||q̇^a||^2 (eq. (31)), so U must never rise beyond integration error.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from flexform_drake.model import formation, kinematics
from flexform_drake.model.dynamics import kinetic_energy


def virtual_end_effectors(scenario, states) -> np.ndarray:
    """x̂^end of every manipulator from the stacked states (N, 4) -> (N, 2)."""
    return np.array([kinematics.virtual_end_effector(m, s[:2]) for m, s in zip(scenario.manipulators, states)])


def lyapunov_terms(scenario, states) -> tuple:
    """(V, kinetic energy, passive spring energy) of eq. (29) for states of shape (N, 4)."""
    x_hat = virtual_end_effectors(scenario, states)
    V = formation.potential(scenario.method, x_hat, scenario.graph.edges, scenario.target, scenario.k_s)
    T = sum(kinetic_energy(m.params, s[:2], s[2:4]) for m, s in zip(scenario.manipulators, states))
    P = sum(0.5 * m.params.stiffness[j] * s[j] ** 2
            for m, s in zip(scenario.manipulators, states) for j in m.passive_joints)
    return V, T, P


def lyapunov_value(scenario, states):
    """U of eq. (29) for states of shape (N, 4)."""
    V, T, P = lyapunov_terms(scenario, states)
    return V + T + P


def state_port_name(i: int) -> str:
    return f"manipulator_{i + 1}_state"


@TemplateSystem.define("LyapunovFunction_")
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
            self._ports = [self.DeclareVectorInputPort(state_port_name(i), 4)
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


@dataclasses.dataclass
class LyapunovMonitor:
    """A ``Simulator.set_monitor`` callback that fails the run when U rises.

    U (eq. (29)) is evaluated whenever at least ``period`` simulated seconds have passed since
    the last check (``period=0``: after every step), so the cost is bounded by the number of
    checks, not of steps; a rise that lasts longer than ``period`` is always caught. A rise is U
    minus the smallest U seen so far; it may not exceed ``tolerance = rtol * U(0) + atol``, with
    ``rtol`` defaulting to the integrator's target accuracy: an error-controlled integrator keeps
    each step's relative error near it, and the honest drift measured in the tests is far below.

    With ``enforce=False`` (the verdict is *reported*, e.g. under camera noise, where U need not
    decrease) a rise is recorded in ``failure`` but the run goes on; a non-finite U always stops it.

    Attributes after a run: ``max_rise`` (J), ``U_initial``, ``U_last``, ``checks``, ``failure``.
    """

    port: object  # the LyapunovFunction's U output port
    subcontext_of: object  # callable: root context -> the LyapunovFunction's context
    accuracy: float = 1e-8
    rtol: float | None = None
    atol: float = 1e-14
    period: float = 0.0
    enforce: bool = True
    max_rise: float = 0.0
    U_initial: float | None = None
    U_min: float = np.inf
    U_last: float | None = None
    checks: int = 0
    failure: str | None = None
    _next_check: float = -np.inf

    @property
    def tolerance(self) -> float:
        rtol = self.accuracy if self.rtol is None else self.rtol
        return rtol * (self.U_initial or 0.0) + self.atol

    def __call__(self, root_context):
        if root_context.get_time() < self._next_check:
            return EventStatus.DidNothing()
        return self.check(root_context)

    def check(self, root_context):
        """Evaluates U now; returns EventStatus.Failed on a rise beyond the tolerance."""
        t = root_context.get_time()
        self._next_check = t + self.period
        U = float(self.port.Eval(self.subcontext_of(root_context))[0])
        self.checks += 1
        self.U_last = U
        if self.U_initial is None:
            self.U_initial = U
        if not np.isfinite(U):
            self.failure = f"U is not finite at t = {t:.6g} s"
            return EventStatus.Failed(None, self.failure)
        rise = U - self.U_min
        if rise > self.max_rise:
            self.max_rise = rise
        if rise > self.tolerance and (self.enforce or self.failure is None):
            self.failure = (f"Lyapunov function rose by {rise:.3e} J (tolerance {self.tolerance:.1e} J) "
                            f"at t = {t:.6g} s: U = {U:.6e} J")
            if self.enforce:
                return EventStatus.Failed(None, self.failure)
        self.U_min = min(self.U_min, U)
        return EventStatus.Succeeded()

    def attach(self, simulator: Simulator) -> None:
        simulator.set_monitor(self)
