"""Dynamics of one flexible-joint two-link arm: M(q) q̈ + C(q, q̇) q̇ + K q = u, paper eq. (1).

Written once for float, AutoDiffXd and symbolic.Expression scalars (``pydrake.math`` functions).
Optional joint friction τ_f(q̇) (not in the paper: a disturbance, see ``disturbances.py``) enters as
M q̈ + C q̇ + K q + τ_f(q̇) = u; without it the expressions are exactly those of eq. (1).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pydrake.math as dm

from flexform_drake import checks
from flexform_drake.model.parameters import LinkParameters


def mass_matrix(params: LinkParameters, q) -> np.ndarray:
    """M_i(q_i) of eq. (1), 2x2, kg m^2."""
    a1, a2, a3 = params.alphas
    c2 = dm.cos(q[1])
    return np.array([[a1 + a2 + 2.0 * a3 * c2, a2 + a3 * c2],
                     [a2 + a3 * c2, a2 + 0.0 * c2]])


def coriolis_matrix(params: LinkParameters, q, v) -> np.ndarray:
    """C_i(q_i, q̇_i) of eq. (1), 2x2: alpha3 sin(q2) [[-q̇2, -q̇1 - q̇2], [q̇1, 0]]."""
    s = params.alpha3 * dm.sin(q[1])
    return np.array([[-s * v[1], -s * (v[0] + v[1])],
                     [s * v[0], 0.0 * s]])


def spring_torque(params: LinkParameters, q) -> np.ndarray:
    """K_i q_i, the torque of the torsional springs (N m)."""
    return np.array([params.K1 * q[0], params.K2 * q[1]])


@dataclasses.dataclass(frozen=True)
class JointFriction:
    """Friction torque on both joints of an arm, passive ones included (a disturbance).

    τ_f(q̇) = B q̇ + F tanh(q̇ / v_eps) per joint: viscous friction B (N m s/rad) plus Coulomb
    friction of magnitude F (N m), smoothed by tanh with velocity scale v_eps (rad/s) so that
    the dynamics stay smooth (|τ_f| reaches 76 % of F at |q̇| = v_eps, 99.5 % at 3 v_eps). Both
    terms satisfy q̇ τ_f(q̇) >= 0: friction only removes energy. The smoothed Coulomb term is 0 at
    q̇ = 0, so it has no stiction and does not move the equilibria.
    """

    viscous: float = 0.0
    coulomb: float = 0.0
    smoothing: float = 0.01

    def __post_init__(self):
        object.__setattr__(self, "viscous", checks.non_negative("viscous", self.viscous))
        object.__setattr__(self, "coulomb", checks.non_negative("coulomb", self.coulomb))
        object.__setattr__(self, "smoothing", checks.positive("smoothing", self.smoothing))

    @property
    def is_zero(self) -> bool:
        return self.viscous == 0.0 and self.coulomb == 0.0


def friction_torque(friction: JointFriction, v) -> np.ndarray:
    """τ_f(q̇) = B q̇ + F tanh(q̇ / v_eps), both joints (N m); terms with a zero coefficient are left out."""
    terms = []
    for vj in v:
        t = 0.0
        if friction.viscous:
            t = friction.viscous * vj
        if friction.coulomb:
            t = t + friction.coulomb * dm.tanh(vj / friction.smoothing)
        terms.append(t)
    return np.array(terms)


def friction_power(friction: JointFriction, v):
    """q̇ · τ_f(q̇) (W), the power the friction removes (>= 0); any scalar type."""
    return np.dot(v, friction_torque(friction, v))


def acceleration(params: LinkParameters, q, v, u, friction: JointFriction | None = None) -> np.ndarray:
    """q̈ = M^{-1}(q) (u - C(q, q̇) q̇ - K q - τ_f(q̇)), eq. (5); u has both joints (zero where passive).

    ``friction`` None (the paper's model) or zero adds no term at all. The 2x2 inverse is
    written out so that symbolic expressions stay small.
    """
    m = mass_matrix(params, q)
    rhs = np.asarray(u) - coriolis_matrix(params, q, v) @ np.asarray(v) - spring_torque(params, q)
    if friction is not None and not friction.is_zero:
        rhs = rhs - friction_torque(friction, v)
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return np.array([(m[1, 1] * rhs[0] - m[0, 1] * rhs[1]) / det,
                     (m[0, 0] * rhs[1] - m[1, 0] * rhs[0]) / det])


def kinetic_energy(params: LinkParameters, q, v):
    """½ q̇^T M(q) q̇ (J)."""
    v = np.asarray(v)
    return 0.5 * v @ mass_matrix(params, q) @ v
