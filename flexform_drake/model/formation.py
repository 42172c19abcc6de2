"""The virtual-spring formation potential (paper eqs. (11)-(15), (23)-(26)).

Distance-based (p = 1): f_G(x) = col ||x_i - x_j||^2, D(ẑ) = blockdiag(2 ẑ_k).
Displacement-based (p = 2): f_G(x) = col (x_i - x_j), D(ẑ) = I.
Positions are arrays of shape (N, 2); an edge k = (i, j) is tail i, head j (b_ik = +1, b_jk = -1).
All functions accept float, AutoDiffXd and symbolic scalars.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

import numpy as np

from flexform_drake import checks


class Method(enum.Enum):
    DISTANCE = "distance"
    DISPLACEMENT = "displacement"

    @classmethod
    def _missing_(cls, value) -> "Method":
        """``Method("x")`` fails like ``Method.parse``: one line naming ``method``, with "did you mean"."""
        hint = checks.did_you_mean(value, [m.value for m in cls])
        raise ValueError(f"method: unknown method {checks.show(value)}{hint}; expected 'distance' or 'displacement'")

    @classmethod
    def parse(cls, value: "Method | str") -> "Method":
        if isinstance(value, Method):
            return value
        if isinstance(value, str) and value.strip().lower() in {m.value for m in cls}:
            return cls(value.strip().lower())
        return cls._missing_(value)

    @property
    def p(self) -> int:
        """Number of constraint entries per edge."""
        return 1 if self is Method.DISTANCE else 2


def edge_function(method: Method, z) -> np.ndarray:
    """The per-edge part of f_G for one relative position z_k (eq. (12) / (13))."""
    if method is Method.DISTANCE:
        return np.array([z[0] * z[0] + z[1] * z[1]])
    return np.array([z[0], z[1]])


def formation_function(method: Method, x, edges: Sequence[tuple[int, int]]) -> np.ndarray:
    """f_G(x) for positions x (N, 2), stacked over edges: size p |E|."""
    return np.concatenate([edge_function(method, x[i] - x[j]) for i, j in edges])


def edge_target(method: Method, x_star, edges) -> np.ndarray:
    """f_G(x*) arranged per edge, shape (|E|, p)."""
    return formation_function(method, np.asarray(x_star, dtype=float), edges).reshape(len(edges), method.p)


def edge_force(method: Method, z, target_k, k_s):
    """D_k(ẑ_k) k_S,k e_k for one edge: the edge's contribution to ê = B̄ D k_S e (eq. (26)), size 2.

    e_k = f_k(ẑ_k) - f_k(z*_k) is the edge error of eq. (24).
    """
    e = edge_function(method, z) - target_k
    if method is Method.DISTANCE:
        return 2.0 * k_s * e[0] * np.asarray(z)
    return k_s * e


def formation_error(method: Method, x, edges, target) -> np.ndarray:
    """e = f_G(x) - f_G(x*) (eq. (24)), size p |E|; ``target`` from ``edge_target``. ``x`` may also
    be (N, 2, T), T formations at once (e then (p |E|, T))."""
    f = formation_function(method, x, edges)
    return f - np.asarray(target).reshape((-1,) + (1,) * (np.ndim(f) - 1))


def edge_potential(method: Method, z, target_k, k_s):
    """½ k_S,k ||e_k||^2, edge k's share of V(e) (eq. (25)), e_k = f_k(ẑ_k) - f_k(z*_k) (eq. (24));
    any scalar type, k_S,k and f_k(z*_k) included (the C generator passes them as symbols)."""
    e = edge_function(method, z) - target_k
    return 0.5 * k_s * (e @ e)


def potential(method: Method, x, edges, target, k_s) -> object:
    """V(e) = ½ e^T k_S e (eq. (25)) = Σ_k ``edge_potential``; k_S per edge (applied to both components for p = 2)."""
    return sum(edge_potential(method, x[i] - x[j], target[k], k_s[k]) for k, (i, j) in enumerate(edges))


def gradient(method: Method, x, edges, target, k_s) -> np.ndarray:
    """ê = dV/dx̂ = B̄ D(ẑ) k_S e (eq. (26)), shape (N, 2)."""
    x = np.asarray(x)
    out = np.zeros(x.shape, dtype=x.dtype if x.dtype == object else float)
    for k, (i, j) in enumerate(edges):
        f = edge_force(method, x[i] - x[j], target[k], k_s[k])
        out[i] = out[i] + f
        out[j] = out[j] - f
    return out

