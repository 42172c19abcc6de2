"""What a speed-minded user would write: the closed loop as a numba-compiled right-hand side, integrated
either by scipy's ``solve_ivp`` or by an adaptive Dormand-Prince 5(4) loop that is itself compiled by numba.

Written from the paper's equations, like ``scipy_peer.py``, and independent of the library's code: only the
scenario's data (parameters, bases, graph, gains, x*, q(0)) is read, by ``scipy_peer.VectorizedFormation``.
The state layout is the numpy peer's: y = [q (N, 2), q̇ (N, 2)] flattened.

- ``NumbaFormation.rhs(t, y)``: the compiled right-hand side, a loop over arms and edges (no temporaries).
- ``run_solve_ivp(scenario, ...)``: that right-hand side with ``scipy.integrate.solve_ivp``.
- ``run_loop(scenario, ...)``: the whole integration in one compiled loop (``dopri5``), the practical limit
  of an adaptive explicit integrator on this machine; at rtol 1e-12 it is the tight reference of
  tests/test_fidelity.py and benchmarks/bench_fidelity.py.

numba is a dev extra (pyproject.toml): importing this module without numba raises ImportError.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numba
import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scipy_peer import VectorizedFormation  # noqa: E402

FA, AP, PA = 0, 1, 2


@numba.njit(cache=True, fastmath=False)
def _rhs(y, out, a1, a2, a3, K1, K2, L1, L2, beta, bx, by, kind, tail, head, zsx, zsy, d2, ks, kd, distance,
         ex, ey, xh, yh):
    """ẏ of the closed loop, written into ``out``; ex, ey, xh, yh are (N,) work arrays."""
    n = a1.shape[0]
    for i in range(n):
        # Virtual end-effector, eqs. (16)-(19): the passive joint angle set to zero.
        qa1 = 0.0 if kind[i] == PA else y[2 * i]
        qa2 = 0.0 if kind[i] == AP else y[2 * i + 1]
        t1 = qa1 + beta[i]
        t12 = t1 + qa2
        xh[i] = bx[i] - L1[i] * math.sin(t1) - L2[i] * math.sin(t12)
        yh[i] = by[i] + L1[i] * math.cos(t1) + L2[i] * math.cos(t12)
        ex[i] = 0.0
        ey[i] = 0.0
    for k in range(tail.shape[0]):
        a, b = tail[k], head[k]
        zx = xh[a] - xh[b]
        zy = yh[a] - yh[b]
        if distance:  # ∂V/∂ẑ_k = 2 k_S,k (|ẑ_k|² - d_k²) ẑ_k, eqs. (25)-(26)
            f = 2.0 * ks[k] * (zx * zx + zy * zy - d2[k])
            fx, fy = f * zx, f * zy
        else:  # displacement: k_S,k (ẑ_k - z*_k)
            fx, fy = ks[k] * (zx - zsx[k]), ks[k] * (zy - zsy[k])
        ex[a] += fx
        ey[a] += fy
        ex[b] -= fx
        ey[b] -= fy
    m = 2 * n
    for i in range(n):
        q1, q2 = y[2 * i], y[2 * i + 1]
        v1, v2 = y[m + 2 * i], y[m + 2 * i + 1]
        t1 = q1 + beta[i]
        t12 = t1 + q2
        # Controller, eq. (27): u = -J^T ê - k_D q̇ + K q on the active joints (J of the virtual end-effector).
        if kind[i] == FA:
            c1, s1, c12, s12 = math.cos(t1), math.sin(t1), math.cos(t12), math.sin(t12)
            j1x, j1y = -L1[i] * c1 - L2[i] * c12, -L1[i] * s1 - L2[i] * s12
            j2x, j2y = -L2[i] * c12, -L2[i] * s12
            u1 = -(j1x * ex[i] + j1y * ey[i]) - kd[i] * v1 + K1[i] * q1
            u2 = -(j2x * ex[i] + j2y * ey[i]) - kd[i] * v2 + K2[i] * q2
        elif kind[i] == AP:
            r = L1[i] + L2[i]
            u1 = -(-r * math.cos(t1) * ex[i] - r * math.sin(t1) * ey[i]) - kd[i] * v1 + K1[i] * q1
            u2 = 0.0
        else:
            tb = q2 + beta[i]
            u1 = 0.0
            u2 = -(-L2[i] * math.cos(tb) * ex[i] - L2[i] * math.sin(tb) * ey[i]) - kd[i] * v2 + K2[i] * q2
        # Plant, eq. (1): M(q) q̈ + C(q, q̇) q̇ + K q = u.
        c2, s2 = math.cos(q2), math.sin(q2)
        m11 = a1[i] + a2[i] + 2.0 * a3[i] * c2
        m12 = a2[i] + a3[i] * c2
        m22 = a2[i]
        h = a3[i] * s2
        r1 = u1 + h * (2.0 * v1 * v2 + v2 * v2) - K1[i] * q1
        r2 = u2 - h * v1 * v1 - K2[i] * q2
        det = m11 * m22 - m12 * m12
        out[2 * i] = v1
        out[2 * i + 1] = v2
        out[m + 2 * i] = (m22 * r1 - m12 * r2) / det
        out[m + 2 * i + 1] = (m11 * r2 - m12 * r1) / det


# Dormand-Prince 5(4) tableau (the pair of scipy's RK45), FSAL.
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = np.array([[0, 0, 0, 0, 0],
               [1 / 5, 0, 0, 0, 0],
               [3 / 40, 9 / 40, 0, 0, 0],
               [44 / 45, -56 / 15, 32 / 9, 0, 0],
               [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0],
               [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]])
_B = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
_E = np.array([71 / 57600, 0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])  # b - b_hat


@numba.njit(cache=True)
def _dopri5(y0, t_end, rtol, atol, max_step, a1, a2, a3, K1, K2, L1, L2, beta, bx, by, kind, tail, head,
            zsx, zsy, d2, ks, kd, distance, C, A, B, E):
    """Integrates to ``t_end`` with scipy's RK45 error control (RMS norm, safety 0.9, factors [0.2, 10]).

    Returns (y(t_end), derivative evaluations, accepted steps).
    """
    n = a1.shape[0]
    dim = y0.shape[0]
    ex, ey, xh, yh = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    k = np.empty((7, dim))
    y = y0.copy()
    y_new = np.empty(dim)
    tmp = np.empty(dim)
    _rhs(y, k[0], a1, a2, a3, K1, K2, L1, L2, beta, bx, by, kind, tail, head, zsx, zsy, d2, ks, kd, distance,
         ex, ey, xh, yh)
    evals = 1
    # Initial step (Hairer, Norsett & Wanner, as scipy's select_initial_step).
    d0 = 0.0
    d1 = 0.0
    for j in range(dim):
        sc = atol + rtol * abs(y[j])
        d0 += (y[j] / sc) ** 2
        d1 += (k[0, j] / sc) ** 2
    d0, d1 = math.sqrt(d0 / dim), math.sqrt(d1 / dim)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, t_end)
    for j in range(dim):
        tmp[j] = y[j] + h0 * k[0, j]
    _rhs(tmp, k[1], a1, a2, a3, K1, K2, L1, L2, beta, bx, by, kind, tail, head, zsx, zsy, d2, ks, kd, distance,
         ex, ey, xh, yh)
    evals += 1
    d2n = 0.0
    for j in range(dim):
        d2n += ((k[1, j] - k[0, j]) / (atol + rtol * abs(y[j]))) ** 2
    d2n = math.sqrt(d2n / dim) / h0
    if d1 <= 1e-15 and d2n <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2n)) ** (1 / 5)
    h = min(100 * h0, h1, max_step)
    t = 0.0
    steps = 0
    rejected = False
    while t < t_end:
        h = min(h, max_step)
        if t + h > t_end:
            h = t_end - t
        for s in range(1, 6):
            for j in range(dim):
                acc = y[j]
                for r in range(s):
                    acc += h * A[s, r] * k[r, j]
                tmp[j] = acc
            _rhs(tmp, k[s], a1, a2, a3, K1, K2, L1, L2, beta, bx, by, kind, tail, head, zsx, zsy, d2, ks, kd,
                 distance, ex, ey, xh, yh)
        for j in range(dim):
            acc = y[j]
            for r in range(6):
                acc += h * B[r] * k[r, j]
            y_new[j] = acc
        _rhs(y_new, k[6], a1, a2, a3, K1, K2, L1, L2, beta, bx, by, kind, tail, head, zsx, zsy, d2, ks, kd,
             distance, ex, ey, xh, yh)
        evals += 6
        err = 0.0
        for j in range(dim):
            e = 0.0
            for r in range(7):
                e += E[r] * k[r, j]
            sc = atol + rtol * max(abs(y[j]), abs(y_new[j]))
            err += (h * e / sc) ** 2
        err = math.sqrt(err / dim)
        if err < 1.0:
            t = t_end if t + h >= t_end else t + h
            y[:] = y_new
            k[0, :] = k[6]
            steps += 1
            factor = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** (-1 / 5))
            if rejected:
                factor = min(1.0, factor)
            h *= factor
            rejected = False
        else:
            h *= max(0.2, 0.9 * err ** (-1 / 5))
            rejected = True
    return y, evals, steps


class NumbaFormation:
    """The numpy peer's data as flat arrays, with the compiled right-hand side."""

    def __init__(self, scenario):
        d = getattr(scenario, "disturbances", None)
        if d is not None and not d.is_off:
            raise ValueError(f"scenario: the peers model the paper's ideal loop only, not {d.describe()}")
        p = VectorizedFormation(scenario)
        self.peer = p
        self.n = p.n
        kind = np.where(p.fa, FA, np.where(p.ap, AP, PA)).astype(np.int64)
        ks = np.broadcast_to(np.asarray(p.k_s, float), (len(p.tail),)).copy()
        kd = np.broadcast_to(np.asarray(p.k_d, float), (p.n,)).copy()
        self.args = (p.a1.astype(float), p.a2.astype(float), p.a3.astype(float), p.K[:, 0].copy(), p.K[:, 1].copy(),
                     p.L1.astype(float), p.L2.astype(float), p.beta.astype(float), p.base[:, 0].astype(float).copy(),
                     p.base[:, 1].astype(float).copy(), kind, p.tail.astype(np.int64), p.head.astype(np.int64),
                     p.z_star[:, 0].copy(), p.z_star[:, 1].copy(), p.d2.astype(float), ks, kd, bool(p.distance))
        self.y0 = p.y0.astype(float)
        self._work = tuple(np.empty(p.n) for _ in range(4))
        self.evaluations = 0

    def rhs(self, t, y):
        self.evaluations += 1
        out = np.empty_like(y)
        _rhs(y, out, *self.args, *self._work)
        return out

    def integrate(self, t_end, rtol, atol, max_step=np.inf):
        """(y(t_end), evaluations, steps) by the compiled Dormand-Prince loop."""
        return _dopri5(self.y0, float(t_end), float(rtol), float(atol), float(max_step), *self.args,
                       _C, _A, _B, _E)

    def final_q(self, y):
        return y[:2 * self.n].reshape(self.n, 2)


def warm_up(scenario) -> None:
    """Compiles (or loads from numba's cache) both kernels, so timings exclude JIT compilation."""
    f = NumbaFormation(scenario)
    f.rhs(0.0, f.y0)
    f.integrate(1e-3, 1e-6, 1e-9)


def run_solve_ivp(scenario, duration=None, rtol=1e-10, atol=1e-12, method="RK45"):
    """numba RHS + solve_ivp. Returns (wall seconds, rhs evaluations, final q (N, 2))."""
    f = NumbaFormation(scenario)
    duration = scenario.duration if duration is None else duration
    start = time.perf_counter()
    sol = solve_ivp(f.rhs, (0.0, duration), f.y0, method=method, rtol=rtol, atol=atol)
    wall = time.perf_counter() - start
    return wall, f.evaluations, f.final_q(sol.y[:, -1])


def run_loop(scenario, duration=None, rtol=1e-10, atol=1e-12, max_step=np.inf):
    """numba Dormand-Prince loop. Returns (wall seconds, rhs evaluations, final q (N, 2))."""
    f = NumbaFormation(scenario)
    duration = scenario.duration if duration is None else duration
    start = time.perf_counter()
    y, evals, _ = f.integrate(duration, rtol, atol, max_step)
    wall = time.perf_counter() - start
    return wall, int(evals), f.final_q(y)


def reference_state(scenario, duration=None, rtol=1e-12, atol=1e-14) -> tuple[np.ndarray, np.ndarray]:
    """The tight reference: final q (N, 2) and q̇ (N, 2) of the compiled loop at rtol 1e-12, atol 1e-14."""
    f = NumbaFormation(scenario)
    y, _, _ = f.integrate(scenario.duration if duration is None else duration, rtol, atol)
    n = f.n
    return y[:2 * n].reshape(n, 2), y[2 * n:].reshape(n, 2)


def reference_q(scenario, duration=None, rtol=1e-12, atol=1e-14) -> np.ndarray:
    """The tight reference's final q (N, 2)."""
    return reference_state(scenario, duration, rtol, atol)[0]
