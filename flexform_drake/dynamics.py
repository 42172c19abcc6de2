"""Dynamics of one flexible-joint two-link arm: M(q) q̈ + C(q, q̇) q̇ + K q = u, paper eq. (1).

Written once for float, AutoDiffXd and symbolic.Expression scalars (``pydrake.math`` functions).
"""

from __future__ import annotations

import numpy as np
import pydrake.math as dm

from flexform_drake.parameters import LinkParameters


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


def acceleration(params: LinkParameters, q, v, u) -> np.ndarray:
    """q̈ = M^{-1}(q) (u - C(q, q̇) q̇ - K q), eq. (5); u has both joints (zero where passive).

    The 2x2 inverse is written out so that symbolic expressions stay small.
    """
    m = mass_matrix(params, q)
    rhs = np.asarray(u) - coriolis_matrix(params, q, v) @ np.asarray(v) - spring_torque(params, q)
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return np.array([(m[1, 1] * rhs[0] - m[0, 1] * rhs[1]) / det,
                     (m[0, 0] * rhs[1] - m[1, 0] * rhs[0]) / det])


def kinetic_energy(params: LinkParameters, q, v):
    """½ q̇^T M(q) q̇ (J)."""
    v = np.asarray(v)
    return 0.5 * v @ mass_matrix(params, q) @ v
