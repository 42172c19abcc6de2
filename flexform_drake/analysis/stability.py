"""Local stability at the final equilibrium (Drake ``Linearize``); the region of attraction is ``sweep.attraction``.

The local picture. At an equilibrium of the closed loop (q̇ = 0, passive joints at 0,
x̂ in S_W) the linearization ẋ = A x has, in the state order of the diagram,
[q_i, q̇_i] for every arm and W_i (the dissipated energy) for every controller:

- W_i = ∫ k_D ||q̇_i^a||² dt is an integrator of the dissipated power that nothing reads, and its
  rate is quadratic in q̇: its row and its column of A vanish. These N states give N exact zero
  eigenvalues that say nothing about stability; they are split off.
- The mechanical block A_mm (4N x 4N) is that of M δq̈ + D δq̇ + S δq = 0, with S the Hessian of
  V(x̂(q)) + ½ Σ K^u (q^u)² (the controller cancels the active springs, eq. (27)) and D the damping
  k_D on the active joints. Every direction δq along the set of equilibria, i.e. tangent to S_W
  (eqs. (35)/(36)) with δq^u = 0, is in the null space of S and gives one zero eigenvalue with
  eigenvector (δq, 0). So the number of zero eigenvalues of A_mm must equal the local dimension of
  S_W, n - rank(de/dq^a) (Remarks 3.1/3.2): 1 for paper Case 2 (distance), 0 for Case 3.
- Every other eigenvalue must have a negative real part: then the equilibrium set is locally
  (exponentially) attractive: a point of a curve S_W is stable, the curve attracts.

``analyse`` simulates the scenario to its final state, polishes the equilibrium (least squares
on q̈(q, q̇ = 0)), linearizes the diagram with ``pydrake.systems.primitives.Linearize`` (both
implementations convert to AutoDiffXd: the Python systems are TemplateSystems, the symbolic ones
SymbolicVectorSystems), cross-checks A against central finite differences of the closed-loop
derivatives, and classifies the eigenvalues as above.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.framework import InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import Linearize

from flexform_drake.analysis import equations
from flexform_drake.analysis.dimension import rank_dimension
from flexform_drake.model.state import ArmState, positions, velocities
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.systems.lyapunov import state_layout

# An eigenvalue of A_mm counts as zero when |lambda| <= ZERO_RTOL * max |lambda|.
ZERO_RTOL = 1e-7
# The equilibrium check passed to Drake's Linearize (max |xdot|, SI units).
EQUILIBRIUM_TOL = 1e-6
FD_STEP = 1e-6  # rad, rad/s: central-difference step of the cross-check
TANGENT_TOL = 1e-5  # a zero mode is "along S_W" when its passive part and de/dq^a δq^a are below this


@dataclasses.dataclass
class ZeroMode:
    """A zero eigenvalue of the mechanical block and what its eigenvector does."""

    eigenvalue: complex
    q_direction: np.ndarray  # (N, 2) unit δq
    velocity_part: float  # ||δq̇|| / ||δq||
    passive_part: float  # max |δq^u|
    formation_rate: float  # ||de/dq^a δq^a|| / ||de/dq^a||: 0 along S_W

    @property
    def along_sw(self) -> bool:
        return max(self.velocity_part, self.passive_part, self.formation_rate) < TANGENT_TOL


@dataclasses.dataclass
class StabilityReport:
    """The linearization at an equilibrium and its eigenvalue classification (see the module doc)."""

    scenario: Scenario
    implementation: str
    equilibrium: np.ndarray  # (N, 4) [q, q̇]
    labels: list[str]  # the diagram's continuous states, in A's order
    A: np.ndarray
    derivative_residual: float  # max |xdot| at the equilibrium
    fd_difference: float  # max |A - A_fd| / max |A|
    dissipation_block: float  # max |entry| of the W rows and columns of A (0 exactly)
    mechanical_eigenvalues: np.ndarray  # of A_mm, sorted by real part, largest first
    zero_tol: float
    zero_modes: list[ZeroMode]
    sw_dimension: int  # n - rank(de/dq^a) at the equilibrium
    sw_regular: bool

    @property
    def eigenvalues(self) -> np.ndarray:
        """All eigenvalues of A: the mechanical ones and N zeros of the dissipated-energy states."""
        return np.concatenate([self.mechanical_eigenvalues, np.zeros(self.num_dissipation_states)])

    @property
    def num_dissipation_states(self) -> int:
        return sum(label.endswith(".W") for label in self.labels)

    @property
    def nonzero_eigenvalues(self) -> np.ndarray:
        ev = self.mechanical_eigenvalues
        return ev[np.abs(ev) > self.zero_tol]

    @property
    def max_real_nonzero(self) -> float:
        """The largest real part of the non-zero eigenvalues (< 0: they all decay)."""
        return float(np.max(self.nonzero_eigenvalues.real))

    @property
    def locally_asymptotically_stable(self) -> bool:
        """Every non-zero eigenvalue decays, and the zero ones are exactly the directions along S_W."""
        return (self.max_real_nonzero < 0 and len(self.zero_modes) == self.sw_dimension
                and all(z.along_sw for z in self.zero_modes))

    def to_dict(self) -> dict:
        ev = self.mechanical_eigenvalues
        return {
            "scenario": self.scenario.name, "implementation": self.implementation,
            "equilibrium_q": positions(self.equilibrium).tolist(),
            "derivative_residual": self.derivative_residual, "fd_difference": self.fd_difference,
            "dissipation_block": self.dissipation_block,
            "mechanical_eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
            "num_dissipation_states": self.num_dissipation_states,
            "zero_tol": self.zero_tol,
            "zero_modes": [{"eigenvalue": [float(z.eigenvalue.real), float(z.eigenvalue.imag)],
                            "q_direction": z.q_direction.tolist(), "velocity_part": z.velocity_part,
                            "passive_part": z.passive_part, "formation_rate": z.formation_rate,
                            "along_sw": z.along_sw} for z in self.zero_modes],
            "sw_dimension": self.sw_dimension, "sw_regular": self.sw_regular,
            "max_real_nonzero": self.max_real_nonzero,
            "locally_asymptotically_stable": self.locally_asymptotically_stable,
        }

    def describe(self) -> list[str]:
        n = self.scenario.num_manipulators
        ev = self.nonzero_eigenvalues
        slowest = ev[np.argmax(ev.real)]
        lines = [
            f"{self.scenario.name} ({self.scenario.method.value}): linearized at the final equilibrium "
            f"({self.implementation}, Drake Linearize; max |xdot| = {self.derivative_residual:.1e}, "
            f"A vs finite differences {self.fd_difference:.1e} relative)",
            f"A: {len(self.labels)} states = {4 * n} mechanical [q, q̇] + {self.num_dissipation_states} dissipated "
            f"energies W_i (their rows/columns of A are {self.dissipation_block:.1e}: {self.num_dissipation_states} "
            "zero eigenvalues that do not bear on stability)",
            f"mechanical block: {len(self.zero_modes)} zero eigenvalue(s) (|lambda| <= {self.zero_tol:.1e}); "
            f"S_W has local dimension {self.sw_dimension} here ({'regular' if self.sw_regular else 'singular'} point)",
        ]
        for z in self.zero_modes:
            lines.append(f"  zero mode lambda = {z.eigenvalue.real:.1e}: "
                         f"{'along S_W' if z.along_sw else 'NOT along S_W'} (|de/dq^a dq| / |de/dq^a| = "
                         f"{z.formation_rate:.1e}, passive part {z.passive_part:.1e}, velocity part "
                         f"{z.velocity_part:.1e})")
        lines.append(f"other {len(ev)} eigenvalues: max real part {self.max_real_nonzero:.4g} "
                     f"(slowest {slowest.real:.4g}{slowest.imag:+.4g}j), min real part {np.min(ev.real):.4g}")
        verdict = ("locally asymptotically stable (to S_W)" if self.locally_asymptotically_stable
                   else "NOT shown locally asymptotically stable")
        lines.append(f"verdict: {verdict}")
        return lines


def state_labels(handles, context) -> list[str]:
    """Names of the diagram's continuous states in order: manipulator_i.{q1,q2,v1,v2}, controller_i.W."""
    labels = [""] * context.num_continuous_states()
    for plant, controller, slot in zip(handles.plants, handles.controllers, state_layout(handles), strict=True):
        for index, name in zip(slot.indices, ArmState.get_fields(), strict=True):
            labels[index] = f"{plant.get_name()}.{name}"
        labels[slot.dissipated] = f"{controller.get_name()}.W"
    return labels


def _derivatives(diagram, context) -> np.ndarray:
    return diagram.EvalTimeDerivatives(context).CopyToVector()


def _set_states(handles, context, states) -> None:
    for plant, s in zip(handles.plants, states):
        plant.set_initial_state(plant.GetMyMutableContextFromRoot(context), positions(s), velocities(s))


def finite_difference_jacobian(diagram, context, step: float = FD_STEP) -> np.ndarray:
    """d xdot / d x by central differences at the context's state (an independent check of A)."""
    x0 = context.get_continuous_state_vector().CopyToVector()
    J = np.empty((x0.size, x0.size))
    for k in range(x0.size):
        for sign in (1, -1):
            x = x0.copy()
            x[k] += sign * step
            context.SetContinuousState(x)
            f = _derivatives(diagram, context)
            J[:, k] = f if sign == 1 else (J[:, k] - f) / (2 * step)
    context.SetContinuousState(x0)
    return J


def polish_equilibrium(scenario: Scenario, states, *, implementation: str = "symbolic") -> np.ndarray:
    """The equilibrium nearest ``states`` (N, 4): q solving q̈(q, q̇ = 0) = 0 by least squares."""
    from scipy.optimize import least_squares

    handles = build_formation_diagram(scenario, implementation=implementation, log=False)
    context = handles.diagram.CreateDefaultContext()
    states = np.array(states, dtype=float)
    n = scenario.num_manipulators

    labels = state_labels(handles, context)
    rows = [labels.index(f"{p.get_name()}.{v}") for p in handles.plants for v in ("v1", "v2")]

    def accelerations(q):
        _set_states(handles, context, np.hstack([q.reshape(n, 2), np.zeros((n, 2))]))
        return _derivatives(handles.diagram, context)[rows]

    sol = least_squares(accelerations, positions(states).reshape(-1), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return np.hstack([sol.x.reshape(n, 2), np.zeros((n, 2))])


def _active_part(scenario, dq) -> np.ndarray:
    return np.concatenate([dq[i, list(m.active_joints)] for i, m in enumerate(scenario.manipulators)])


def analyse(scenario: Scenario, *, states=None, duration: float | None = None, implementation: str = "symbolic",
            polish: bool = True, zero_rtol: float = ZERO_RTOL) -> StabilityReport:
    """Linearizes the closed loop at its final equilibrium and classifies the eigenvalues.

    Args:
        scenario: the scenario (friction and model mismatch allowed; camera sampling, delay and
            noise add discrete states, which ``Linearize`` cannot mix with continuous ones).
        states: (N, 4) equilibrium guess; default: the final state of ``simulate(scenario)``.
        duration: simulated time when ``states`` is None (default: the scenario's).
        implementation: "symbolic" or "python" (both convert to AutoDiffXd).
        polish: refine the equilibrium by least squares on the accelerations first.

    Returns:
        StabilityReport.
    """
    d = scenario.disturbances
    if d is not None and d.has_camera:
        raise ValueError("linearize: camera noise, rate or delay add discrete states; Linearize needs a "
                         "continuous-time closed loop (drop the camera disturbances)")
    if states is None:
        from flexform_drake.sim.simulation import simulate

        result = simulate(scenario, duration=duration, monitor=False, implementation=implementation)
        states = result.states[-1]
    states = np.array(states, dtype=float).reshape(scenario.num_manipulators, 4)
    if polish:
        states = polish_equilibrium(scenario, states, implementation=implementation)
    handles = build_formation_diagram(scenario, implementation=implementation, log=False)
    context = handles.diagram.CreateDefaultContext()
    _set_states(handles, context, states)
    labels = state_labels(handles, context)
    residual = float(np.max(np.abs(_derivatives(handles.diagram, context))))
    if residual > EQUILIBRIUM_TOL:
        raise ValueError(f"linearize: no equilibrium near the given state (max |xdot| = {residual:.2e} after "
                         "the least-squares polish); the run has not settled (try a longer --duration)")
    linear = Linearize(handles.diagram, context, InputPortSelection.kNoInput, OutputPortSelection.kNoOutput,
                       equilibrium_check_tolerance=EQUILIBRIUM_TOL)
    A = np.array(linear.A())
    A_fd = finite_difference_jacobian(handles.diagram, context)
    fd_difference = float(np.max(np.abs(A - A_fd)) / np.max(np.abs(A)))
    mech = [k for k, label in enumerate(labels) if not label.endswith(".W")]
    diss = [k for k, label in enumerate(labels) if label.endswith(".W")]
    dissipation_block = float(max(np.max(np.abs(A[diss, :])), np.max(np.abs(A[:, diss])))) if diss else 0.0
    A_mm = A[np.ix_(mech, mech)]
    values, vectors = np.linalg.eig(A_mm)
    order = np.argsort(-values.real)
    values, vectors = values[order], vectors[:, order]
    zero_tol = zero_rtol * float(np.max(np.abs(values)))
    mech_labels = [labels[k] for k in mech]
    q_index = [[mech_labels.index(f"{p.get_name()}.q{j}") for j in (1, 2)] for p in handles.plants]
    v_index = [[mech_labels.index(f"{p.get_name()}.v{j}") for j in (1, 2)] for p in handles.plants]
    q_active = np.concatenate([states[i, list(m.active_joints)] for i, m in enumerate(scenario.manipulators)])
    E = equations.residual_jacobian(scenario, q_active)
    zero_modes = []
    for value, vector in zip(values, vectors.T):
        if abs(value) > zero_tol:
            continue
        vector = np.real_if_close(vector * np.exp(-1j * np.angle(vector[np.argmax(np.abs(vector))])))
        vector = np.real(vector)
        dq = np.array([[vector[k] for k in row] for row in q_index])
        dv = np.array([[vector[k] for k in row] for row in v_index])
        norm = np.linalg.norm(dq)
        dq = dq / norm
        passive = [abs(dq[i, j]) for i, m in enumerate(scenario.manipulators) for j in m.passive_joints]
        zero_modes.append(ZeroMode(
            eigenvalue=complex(value), q_direction=dq, velocity_part=float(np.linalg.norm(dv) / norm),
            passive_part=float(max(passive, default=0.0)),
            formation_rate=float(np.linalg.norm(E @ _active_part(scenario, dq)) / np.linalg.norm(E, 2))))
    dimension, regular = rank_dimension(scenario, q_active)
    return StabilityReport(scenario=scenario, implementation=implementation, equilibrium=states, labels=labels, A=A,
                           derivative_residual=residual, fd_difference=fd_difference,
                           dissipation_block=dissipation_block, mechanical_eigenvalues=values, zero_tol=zero_tol,
                           zero_modes=zero_modes, sw_dimension=int(dimension), sw_regular=bool(regular))
