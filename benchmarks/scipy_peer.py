"""The yardstick: a vectorized numpy right-hand side of the closed loop, integrated by scipy.

Written from the paper's equations (1), (3), (16)-(21), (26), (27) and independent of the
library's code on purpose: it is what a user would write by hand instead of flexform-drake.
All manipulators are evaluated at once with array operations (no Python loop over arms).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp


class VectorizedFormation:
    """Closed-loop dynamics of a team, state y = [q (N,2), q̇ (N,2)] flattened."""

    def __init__(self, scenario):
        ms = scenario.manipulators
        self.n = len(ms)
        par = [m.params for m in ms]
        self.a1 = np.array([p.alpha1 for p in par])
        self.a2 = np.array([p.alpha2 for p in par])
        self.a3 = np.array([p.alpha3 for p in par])
        self.K = np.array([[p.K1, p.K2] for p in par])
        self.L1 = np.array([p.L1 for p in par])
        self.L2 = np.array([p.L2 for p in par])
        self.beta = np.array([m.beta for m in ms])
        self.base = np.array([m.base for m in ms])
        kinds = [m.kind.value for m in ms]
        self.fa = np.array([k == "fa" for k in kinds])
        self.ap = np.array([k == "ap" for k in kinds])
        self.pa = np.array([k == "pa" for k in kinds])
        # active[i, j] = 1 where joint j of arm i is actuated.
        self.active = np.array([[k in ("fa", "ap"), k in ("fa", "pa")] for k in kinds], dtype=float)
        self.tail = np.array([i for i, _ in scenario.graph.edges])
        self.head = np.array([j for _, j in scenario.graph.edges])
        self.B = scenario.graph.incidence_matrix()
        self.distance = scenario.method.value == "distance"
        xs = np.asarray(scenario.x_star)
        self.z_star = xs[self.tail] - xs[self.head]
        self.d2 = np.sum(self.z_star**2, axis=1)
        self.k_s = np.asarray(scenario.k_s)
        self.k_d = np.asarray(scenario.k_d)
        self.y0 = np.concatenate([np.array([m.q0 for m in ms]).ravel(), np.array([m.v0 for m in ms]).ravel()])
        self.evaluations = 0

    def end_effectors(self, q):
        t1 = q[:, 0] + self.beta
        t12 = t1 + q[:, 1]
        return self.base + np.stack([-self.L1 * np.sin(t1) - self.L2 * np.sin(t12),
                                     self.L1 * np.cos(t1) + self.L2 * np.cos(t12)], axis=1)

    def virtual(self, q):
        """x̂ (N, 2): passive joint angle set to zero."""
        q_hat = q * self.active
        return self.end_effectors(q_hat)

    def rhs(self, t, y):
        self.evaluations += 1
        n = self.n
        q = y[:2 * n].reshape(n, 2)
        v = y[2 * n:].reshape(n, 2)
        x_hat = self.virtual(q)
        z = x_hat[self.tail] - x_hat[self.head]
        if self.distance:
            force = (2.0 * self.k_s * (np.sum(z * z, axis=1) - self.d2))[:, None] * z
        else:
            force = self.k_s[:, None] * (z - self.z_star)
        e_hat = self.B @ force  # (N, 2), eq. (26)
        t1 = q[:, 0] + self.beta
        t12 = t1 + q[:, 1]
        c1, s1, c12, s12 = np.cos(t1), np.sin(t1), np.cos(t12), np.sin(t12)
        # Virtual Jacobian columns per joint (zero for passive joints), eq. (22).
        j1x = np.where(self.fa, -self.L1 * c1 - self.L2 * c12, -(self.L1 + self.L2) * c1)
        j1y = np.where(self.fa, -self.L1 * s1 - self.L2 * s12, -(self.L1 + self.L2) * s1)
        tb = q[:, 1] + self.beta
        j2x = np.where(self.fa, -self.L2 * c12, -self.L2 * np.cos(tb))
        j2y = np.where(self.fa, -self.L2 * s12, -self.L2 * np.sin(tb))
        u = np.stack([-(j1x * e_hat[:, 0] + j1y * e_hat[:, 1]), -(j2x * e_hat[:, 0] + j2y * e_hat[:, 1])], axis=1)
        u = (u - self.k_d[:, None] * v + self.K * q) * self.active  # eq. (27)
        c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
        m11 = self.a1 + self.a2 + 2 * self.a3 * c2
        m12 = self.a2 + self.a3 * c2
        m22 = self.a2
        h = self.a3 * s2
        r1 = u[:, 0] + h * (2 * v[:, 0] * v[:, 1] + v[:, 1] ** 2) - self.K[:, 0] * q[:, 0]
        r2 = u[:, 1] - h * v[:, 0] ** 2 - self.K[:, 1] * q[:, 1]
        det = m11 * m22 - m12 * m12
        acc = np.stack([(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det], axis=1)
        return np.concatenate([v.ravel(), acc.ravel()])

    def formation_error(self, q):
        x = self.end_effectors(q)
        z = x[self.tail] - x[self.head]
        if self.distance:
            return np.max(np.abs(np.sum(z * z, axis=1) - self.d2))
        return np.max(np.abs(z - self.z_star))


def run(scenario, duration=100.0, rtol=1e-10, atol=1e-12, method="RK45"):
    """Integrates and returns (final formation error, wall seconds, rhs evaluations, final q)."""
    peer = VectorizedFormation(scenario)
    start = time.perf_counter()
    sol = solve_ivp(peer.rhs, (0.0, duration), peer.y0, method=method, rtol=rtol, atol=atol)
    wall = time.perf_counter() - start
    q = sol.y[:2 * peer.n, -1].reshape(peer.n, 2)
    return peer.formation_error(q), wall, peer.evaluations, q
