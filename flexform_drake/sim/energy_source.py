"""The C of U (eq. (29)), its exact rate and the monitor's powers for the compiled twin, written
once per kind of term, not once per term.

U = Σ_i ``lyapunov.arm_energy`` + Σ_k ``lyapunov.edge_energy``: an arm's share is a function of its
state (q1, q2, v1, v2) and its parameters, an edge's share a function of the virtual end-effectors
x̂ (eqs. (16), (17), (19)) of its tail and head, its target f_k(z*_k) and k_S,k. Each *kind* gets one
C kernel: an arm kind is the arm's ``Kind`` and which friction terms its plant has, an edge kind is
the formation method. A kernel is written from the library's own expressions (``systems/lyapunov.py``,
``systems/controller.py: damping_power``, ``model/dynamics.py: friction_power``, ``model/kinematics.py``)
evaluated on symbols, both for the state and for the parameters (an arm whose parameters are
``Variable``s), so one text serves every instance; the instances are a loop over an index table and
a parameter table. Generation and compilation grow with the number of kinds, the tables with N.

C functions (x: the twin's continuous state, ``layout.num_states`` doubles; SI units):

- ``flexform_energy_rate(x, xdot, out)``, out of size 5: out[0] = U (J); out[1] = U̇ = ∂U/∂x · xdot
  (W); out[2] = U̇_ideal = -Σ_i k_D,i ||q̇_i^a||² - Σ_i q̇_i · τ_f,i(q̇_i) (W, eq. (31) with the plants'
  friction); out[3] = scale (W, ``LyapunovRates.scale``: Σ_k |∂U/∂x_k xdot_k| + Σ |q̇ K q| + the
  damping + |friction power|); out[4] = the friction power Σ_i q̇_i · τ_f,i(q̇_i) (W).
- ``flexform_energy(x, e, out)``: the same at xdot = f(x, e) (``flexform_eval`` of ``rhs.c``).

∂U/∂x is the chain rule in two stages: an arm kernel writes x̂_i, ∂x̂_i/∂q_i (2 × 2) and ∂(its share)/∂x_i;
an edge kernel ∂(its share)/∂x̂ of both ends; then ∂U/∂q_i += (∂x̂_i/∂q_i)^T Σ_k ∂(edge k)/∂x̂_i, and
U̇ sums ∂U/∂x_k xdot_k over the arms' states (U does not depend on the controllers' W_i).
The derivatives inside a kernel are reverse mode over its own expression (``codegen.Emitter.gradient``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import numpy as np
from pydrake.symbolic import MakeVectorVariable, Variable

from flexform_drake.model import kinematics
from flexform_drake.model.dynamics import friction_power
from flexform_drake.model.formation import Method
from flexform_drake.model.parameters import Kind
from flexform_drake.model.state import ARM_STATE_SIZE, positions, velocities
from flexform_drake.sim.codegen import Emitter, array, literal
from flexform_drake.systems import lyapunov
from flexform_drake.systems.controller import damping_power

__all__ = ["energy_source", "kinds"]

# An arm kernel's parameters p[k], in this order: name -> its value for a Manipulator; then k_D, then
# (with friction) the JointFriction's coefficients.
_ARM_VALUES = {
    "alpha1": lambda m: m.params.alpha1, "alpha2": lambda m: m.params.alpha2, "alpha3": lambda m: m.params.alpha3,
    "L1": lambda m: m.params.L1, "L2": lambda m: m.params.L2, "K1": lambda m: m.params.K1,
    "K2": lambda m: m.params.K2, "beta": lambda m: m.beta, "base_x": lambda m: m.base[0],
    "base_y": lambda m: m.base[1],
}
ARM_PARAMETERS = (*_ARM_VALUES, "k_d")
FRICTION_PARAMETERS = ("viscous", "coulomb", "smoothing")


def _arm_values(manipulator, k_d: float, friction) -> list[float]:
    """The values of ``ARM_PARAMETERS`` (and, with ``friction``, ``FRICTION_PARAMETERS``) for one arm."""
    values = [get(manipulator) for get in _ARM_VALUES.values()] + [k_d]
    if friction is not None:
        values += [getattr(friction, name) for name in FRICTION_PARAMETERS]
    return values


@dataclasses.dataclass(frozen=True)
class _SymbolicLinks:
    """The ``LinkParameters`` that U, the damping and the spring powers read, as symbols."""

    alphas: tuple
    L1: Variable
    L2: Variable
    K1: Variable
    K2: Variable

    @property
    def alpha3(self):
        return self.alphas[2]

    @property
    def stiffness(self) -> np.ndarray:
        return np.array([self.K1, self.K2])


@dataclasses.dataclass(frozen=True)
class _SymbolicArm:
    """A ``Manipulator`` of a given kind whose parameters are symbols (``ARM_PARAMETERS``)."""

    kind: Kind
    base: np.ndarray
    beta: Variable
    params: _SymbolicLinks
    active_joints: tuple[int, ...]
    passive_joints: tuple[int, ...]


class _SymbolicFriction(NamedTuple):
    """A ``JointFriction`` whose nonzero coefficients are symbols (a zero one stays 0.0: no term)."""

    viscous: object
    coulomb: object
    smoothing: Variable


class ArmKind(NamedTuple):
    """An arm kernel's kind: the arm's Kind and which friction terms (viscous, Coulomb) its plant has."""

    kind: Kind
    friction: tuple[bool, bool] | None


def _arm_kind(manipulator, friction) -> ArmKind:
    if friction is None or friction.is_zero:
        return ArmKind(manipulator.kind, None)
    return ArmKind(manipulator.kind, (friction.viscous != 0.0, friction.coulomb != 0.0))


def _body(emit: Emitter, statements: list[str]) -> str:
    return "\n  ".join(emit.lines + statements)


def _gradient(emit: Emitter, value: str, targets: dict[str, str]) -> list[str]:
    """Statements adding ∂value/∂v to ``targets[v]`` for the operands v in ``targets``, in a block
    of their own (each reverse sweep names its adjoints alike)."""
    return ["{", *emit.gradient(value, targets.get), "}"]


@functools.cache
def arm_kernel(kind: ArmKind) -> str:
    """C of ``static void KERNEL(s, p, xh, jx, g, acc)`` (KERNEL: a placeholder for its name) for one
    arm of ``kind``: its state s (4), its parameters p (``ARM_PARAMETERS``, then ``FRICTION_PARAMETERS``
    with friction). Writes x̂ to xh (2), ∂x̂/∂q to jx (row-major 2 × 2), adds ∂(arm_energy)/∂s to g (4),
    and adds to acc[0..3] the arm's share of U (J), its damping power k_D ||q̇^a||² (W), its friction
    power (W) and Σ_j |q̇_j K_j q_j| (W)."""
    names = ARM_PARAMETERS + (FRICTION_PARAMETERS if kind.friction is not None else ())
    p = {n: Variable(n) for n in names}
    s = MakeVectorVariable(ARM_STATE_SIZE, "s")
    links = _SymbolicLinks((p["alpha1"], p["alpha2"], p["alpha3"]), p["L1"], p["L2"], p["K1"], p["K2"])
    arm = _SymbolicArm(kind.kind, np.array([p["base_x"], p["base_y"]]), p["beta"], links,
                       kind.kind.active_joints, kind.kind.passive_joints)
    emit = Emitter({**{v.get_id(): f"s[{k}]" for k, v in enumerate(s)},
                    **{p[n].get_id(): f"p[{k}]" for k, n in enumerate(names)}})
    q, v = positions(s), velocities(s)
    with np.errstate(invalid="ignore"):  # numpy probes object arrays of Expressions with isnan
        x_hat = kinematics.virtual_end_effector(arm, q)
        share = lyapunov.arm_energy(arm, s)
        damping = damping_power(arm, s, p["k_d"])
        power = 0.0
        if kind.friction is not None:
            viscous, coulomb = kind.friction
            friction = _SymbolicFriction(p["viscous"] if viscous else 0.0, p["coulomb"] if coulomb else 0.0,
                                         p["smoothing"])
            power = friction_power(friction, v)
        springs = sum(lyapunov.spring_powers(arm.params.stiffness, s))
    statements = []
    for c in range(2):
        value = emit(x_hat[c])
        statements += [f"xh[{c}] = {value};", *(f"jx[{2 * c + j}] = 0.0;" for j in range(2))]
        statements += _gradient(emit, value, {f"s[{j}]": f"jx[{2 * c + j}]" for j in range(2)})
    value = emit(share)
    statements += _gradient(emit, value, {f"s[{j}]": f"g[{j}]" for j in range(ARM_STATE_SIZE)})
    statements.append(f"acc[0] += {value};")
    statements += [f"acc[{k}] += {emit(e)};" for k, e in ((1, damping), (2, power), (3, springs))]
    return ("static void KERNEL(const double *restrict s, const double *restrict p, double *restrict xh,\n"
            f"    double *restrict jx, double *restrict g, double *restrict acc) {{\n  (void)p;\n"
            f"  {_body(emit, statements)}\n}}\n")


@functools.cache
def edge_kernel(method: Method) -> str:
    """C of ``static void KERNEL(a, b, p, ga, gb, acc)`` (KERNEL: a placeholder for its name) for one
    edge: x̂ of its tail a (2) and head b (2), its parameters p = [f_k(z*_k) (``method.p`` values),
    k_S,k]. Adds its share of V (J) to acc[0] and ∂(share)/∂a, ∂(share)/∂b to ga, gb (2 each)."""
    a, b = MakeVectorVariable(2, "a"), MakeVectorVariable(2, "b")
    target, k_s = MakeVectorVariable(method.p, "target"), Variable("k_s")
    names = {v.get_id(): f"a[{k}]" for k, v in enumerate(a)}
    names.update({v.get_id(): f"b[{k}]" for k, v in enumerate(b)})
    names.update({v.get_id(): f"p[{k}]" for k, v in enumerate([*target, k_s])})
    emit = Emitter(names)
    with np.errstate(invalid="ignore"):
        value = emit(lyapunov.edge_energy(method, a, b, target, k_s))
    targets = {f"a[{k}]": f"ga[{k}]" for k in range(2)} | {f"b[{k}]": f"gb[{k}]" for k in range(2)}
    statements = _gradient(emit, value, targets) + [f"acc[0] += {value};"]
    return ("static void KERNEL(const double *restrict a, const double *restrict b, const double *restrict p,\n"
            f"    double *restrict ga, double *restrict gb, double *restrict acc) {{\n"
            f"  {_body(emit, statements)}\n}}\n")


def kinds(scenario, frictions) -> list[ArmKind]:
    """The arm kinds of a team (``frictions``: the plants' JointFriction or None, per arm), in order
    of first appearance."""
    return list(dict.fromkeys(_arm_kind(m, f) for m, f in zip(scenario.manipulators, frictions, strict=True)))


_DRIVER = """\
void flexform_energy_rate(const double *restrict x, const double *restrict xdot, double *restrict out) {{
  double g[{g}] = {{0}}, xh[{xh}], jx[{g}], gx[{xh}] = {{0}}, acc[4] = {{0}};
  {arms}
  for (int k = 0; k < {m}; ++k)
    {edge}(xh + 2 * TAIL[k], xh + 2 * HEAD[k], EP + {np_edge} * k, gx + 2 * TAIL[k], gx + 2 * HEAD[k], acc);
  double rate = 0.0, scale = 0.0;
  for (int a = 0; a < {N}; ++a) {{
    const double *J = jx + 4 * a, *w = gx + 2 * a, *d = xdot + FIRST[a];
    double *ga = g + 4 * a;
    ga[0] += J[0] * w[0] + J[2] * w[1];  /* dU/dq_i += (dxh_i/dq_i)^T dV/dxh_i */
    ga[1] += J[1] * w[0] + J[3] * w[1];
    for (int j = 0; j < 4; ++j) {{ const double term = ga[j] * d[j]; rate += term; scale += fabs(term); }}
  }}
  out[0] = acc[0]; out[1] = rate; out[2] = -(acc[1] + acc[2]);
  out[3] = scale + acc[3] + acc[1] + fabs(acc[2]); out[4] = acc[2];
}}
void flexform_energy(const double *restrict x, const double *restrict e, double *restrict out) {{
  double xdot[{n}];
  flexform_eval(x, e, xdot, 0);
  flexform_energy_rate(x, xdot, out);
}}
"""

_ARM_LOOP = ("for (int i = 0; i < {count}; ++i) {{ const int a = ARMS{c}[i]; "
             "{name}(x + FIRST[a], P{c} + {size} * i, xh + 2 * a, jx + 4 * a, g + 4 * a, acc); }}")


def energy_source(scenario, frictions, layout) -> str:
    """C of ``flexform_energy_rate`` and ``flexform_energy`` (see the module) for ``scenario`` with the
    plants' ``frictions`` (JointFriction or None per arm) over the twin's state ``layout``
    (``num_states``; ``state_slices``: per arm its ``ArmSlot``)."""
    manipulators = scenario.manipulators
    n_arms = len(manipulators)
    first = [slot.state for slot in layout.state_slices]
    arm_kinds = [_arm_kind(m, f) for m, f in zip(manipulators, frictions, strict=True)]
    kernels, tables, loops = [], [], []
    for c, kind in enumerate(kinds(scenario, frictions)):
        name = f"arm{c}"
        kernels.append(arm_kernel(kind).replace("KERNEL", name, 1))
        members = [i for i in range(n_arms) if arm_kinds[i] == kind]
        values = [_arm_values(manipulators[i], float(scenario.k_d[i]), frictions[i] if kind.friction else None)
                  for i in members]
        tables += [array("int", f"ARMS{c}", members, str),
                   array("double", f"P{c}", [v for row in values for v in row], literal)]
        loops.append(_ARM_LOOP.format(count=len(members), c=c, name=name, size=len(values[0])))
    method = scenario.method
    kernels.append(edge_kernel(method).replace("KERNEL", "edge", 1))
    edges = scenario.graph.edges
    target, k_s = np.asarray(scenario.target, dtype=float), np.asarray(scenario.k_s, dtype=float)
    edge_values = [v for k in range(len(edges)) for v in (*target[k], k_s[k])]
    tables += [array("int", "FIRST", first, str), array("int", "TAIL", [i for i, _ in edges], str),
               array("int", "HEAD", [j for _, j in edges], str), array("double", "EP", edge_values, literal)]
    driver = _DRIVER.format(n=layout.num_states, xh=2 * n_arms, g=4 * n_arms, N=n_arms, m=len(edges),
                            edge="edge", np_edge=method.p + 1, arms="\n  ".join(loops))
    return ("#include <math.h>\n"
            "void flexform_eval(const double *restrict x, const double *restrict e, double *restrict xdot,\n"
            "                   double *restrict sig_out);\n"
            + "".join(kernels) + "".join(tables) + driver)
