"""S_W of one family in pose coordinates: the equations in (theta, phi), as interval functions (arb balls).

A family with template y (``pose_families``) has its points x_i = R(theta) y_i + c (paper eq. (14)).
The first underactuated arm a (the anchor) confines c to a circle: x_a = o_a + r_a u(phi),
u(phi) = (cos phi, sin phi), so c = o_a + r_a u(phi) - R(theta) y_a and every arm's point is

    x_i - o_i = R(theta) d_i + e_i + r_a u(phi),   d_i = y_i - y_a,  e_i = o_a - o_i,

with o_i the centre of W_i (``pose_geometry``). Its squared distance to o_i is

    q_i(theta, phi) = K_i + 2 (A_i cos theta + B_i sin theta) + 2 r_a (d_x cos(phi - theta) + d_y sin(phi - theta))
                      + 2 r_a (e_x cos phi + e_y sin phi),

K_i = |d_i|^2 + |e_i|^2 + r_a^2, A_i = d_i . e_i, B_i = d_i x e_i: each term a sinusoid of one angle, so its
interval extension is tight. An underactuated arm i != a gives the equation q_i = r_i^2; a fully actuated
arm the inequality inner_i^2 <= q_i <= outer_i^2. The unknowns are (theta, phi) on the torus for the
distance method and phi alone for the displacement method (theta = 0). Whatever N is, there are at most
two unknowns: the work of a search is constant, and checking the fully actuated arms on its answers is
linear in N.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flexform_drake.analysis.intervals import precision


@dataclasses.dataclass(frozen=True)
class ArmTerm:
    """q_i(theta, phi) = |x_i - o_i|^2 of one arm (see the module docstring); all fields arb balls."""

    index: int
    K: object
    A: object
    B: object
    dx: object
    dy: object
    ex: object
    ey: object
    two_r: object  # 2 r_a

    def parts(self, theta, phi):
        """(q, dq/dtheta, dq/dphi, d2q/dtheta dphi, d2q/dphi2) on the arb balls theta, phi."""
        return self.parts_at(trig(theta, phi))

    def parts_at(self, t):
        """``parts`` from ``trig(theta, phi)`` (computed once for every arm on the same box)."""
        ct, st, cp, sp, cd, sd = t
        a = self.dx * cd + self.dy * sd  # (R d) . u
        b = self.dy * cd - self.dx * sd  # d/dphi of a
        c = self.ex * cp + self.ey * sp
        dc = self.ey * cp - self.ex * sp
        q = self.K + 2 * (self.A * ct + self.B * st) + self.two_r * (a + c)
        q_t = 2 * (self.B * ct - self.A * st) - self.two_r * b
        q_p = self.two_r * (b + dc)
        q_tp = self.two_r * a
        q_pp = -self.two_r * (a + c)
        return q, q_t, q_p, q_tp, q_pp

    def value_at(self, t):
        """q alone (the first of ``parts_at``, the same arithmetic)."""
        ct, st, cp, sp, cd, sd = t
        return self.K + 2 * (self.A * ct + self.B * st) + self.two_r * ((self.dx * cd + self.dy * sd)
                                                                        + (self.ex * cp + self.ey * sp))

    def slope_at(self, t):
        """dq/dphi alone (the third of ``parts_at``, the same arithmetic)."""
        ct, st, cp, sp, cd, sd = t
        return self.two_r * ((self.dy * cd - self.dx * sd) + (self.ey * cp - self.ex * sp))


@dataclasses.dataclass(frozen=True)
class ReducedTerm:
    """q_i - r_a^2 divided by 2 sin((theta - theta0)/2), for an arm whose circle about o_i is the anchor's
    circle at theta = theta0 (|d_i| = |e_i| and the limit equals r_a exactly: R(theta0) d_i = -e_i).

    Then R(theta) d_i + e_i = 2 sin(delta/2) J R(mu) d_i (delta = theta - theta0, mu = (theta + theta0)/2) and
    q_i - r_a^2 = 2 sin(delta/2) f_i with f_i = 2 r_a (d_x sin(phi - mu) - d_y cos(phi - mu)) + 2 |d_i|^2 sin(delta/2):
    the zero set of q_i - r_a^2 is the line theta = theta0 and the smooth curve f_i = 0.
    """

    index: int
    dx: object
    dy: object
    d2: object
    two_r: object
    theta0: object

    def parts(self, theta, phi):
        half = (theta - self.theta0) / 2
        mu = (theta + self.theta0) / 2
        c, s = (phi - mu).cos(), (phi - mu).sin()
        a = self.two_r * (self.dx * s - self.dy * c)
        a_p = self.two_r * (self.dx * c + self.dy * s)
        f = a + 2 * self.d2 * half.sin()
        f_t = -a_p / 2 + self.d2 * half.cos()
        return f, f_t, a_p, a / 2, -a


def concentric(term: ArmTerm, target, r_anchor):
    """A ReducedTerm when q_i = ``target`` holds on a whole line theta = theta0 (the circle of W_i, moved
    by the shape, is the anchor's: proved with exact arithmetic), else None."""
    with precision(256):
        if not (term.dx * term.dx + term.dy * term.dy - term.ex * term.ex - term.ey * term.ey).is_zero():
            return None
        if not (target - r_anchor * r_anchor).is_zero():
            return None
    from flexform_drake.analysis.pose_joints import standard_angle

    theta0 = standard_angle(-term.ex, -term.ey) - standard_angle(term.dx, term.dy)
    return ReducedTerm(term.index, term.dx, term.dy, term.dx * term.dx + term.dy * term.dy, 2 * r_anchor, theta0)


def arm_terms(points, sets, anchor: int) -> tuple[ArmTerm, ...]:
    """One ArmTerm per arm (the anchor's own is identically r_a^2 and is kept for uniformity)."""
    ya, oa, ra = points[anchor], sets[anchor].centre, sets[anchor].outer
    out = []
    with precision(128):  # differences of doubles exact: ``concentric`` can prove an exact coincidence
        for i, (y, s) in enumerate(zip(points, sets, strict=True)):
            dx, dy = y[0] - ya[0], y[1] - ya[1]
            ex, ey = oa[0] - s.centre[0], oa[1] - s.centre[1]
            out.append(ArmTerm(i, dx * dx + dy * dy + ex * ex + ey * ey + ra * ra, dx * ex + dy * ey,
                               dx * ey - dy * ex, dx, dy, ex, ey, 2 * ra))
    return tuple(out)


def trig(theta, phi):
    """(cos theta, sin theta, cos phi, sin phi, cos(phi - theta), sin(phi - theta)) for arb balls."""
    delta = phi - theta
    return theta.cos(), theta.sin(), phi.cos(), phi.sin(), delta.cos(), delta.sin()


@dataclasses.dataclass(frozen=True)
class Row:
    """One equation of a search: ``kind`` "level" (q_i - target = 0) or "fold" (dq_i/dphi = 0)."""

    term: ArmTerm
    kind: str = "level"
    target: object = None


class PoseEquations:
    """A list of Rows as the interval functions ``boxsearch.System`` expects, in (theta, phi).

    residual_at([theta, phi]) -> m balls; jacobian_at -> m x 2, flat (row-major).
    """

    def __init__(self, rows):
        self.rows = tuple(rows)
        self._shared = any(isinstance(r.term, ArmTerm) for r in self.rows)  # trig once per box for them all

    @property
    def num_equations(self) -> int:
        return len(self.rows)

    def residual_at(self, X) -> list:
        t = trig(X[0], X[1]) if self._shared else None
        out = []
        for r in self.rows:
            if isinstance(r.term, ArmTerm):
                out.append(r.term.value_at(t) - r.target if r.kind == "level" else r.term.slope_at(t))
            else:
                q, _, q_p, _, _ = r.term.parts(X[0], X[1])
                out.append(q - r.target if r.kind == "level" else q_p)
        return out

    def jacobian_at(self, X) -> list:
        t = trig(X[0], X[1]) if self._shared else None
        out = []
        for r in self.rows:
            _, q_t, q_p, q_tp, q_pp = r.term.parts_at(t) if isinstance(r.term, ArmTerm) else r.term.parts(X[0], X[1])
            out.extend((q_t, q_p) if r.kind == "level" else (q_tp, q_pp))
        return out


def positions(points, sets, anchor: int, theta, phi) -> list:
    """x_i = R(theta) (y_i - y_a) + o_a + r_a u(phi) for every arm, as arb ball pairs (m)."""
    ct, st = theta.cos(), theta.sin()
    ya, oa, ra = points[anchor], sets[anchor].centre, sets[anchor].outer
    px, py = oa[0] + ra * phi.cos(), oa[1] + ra * phi.sin()
    out = []
    for y in points:
        dx, dy = y[0] - ya[0], y[1] - ya[1]
        out.append((ct * dx - st * dy + px, st * dx + ct * dy + py))
    return out


def positions_float(points_float: np.ndarray, sets, anchor: int, theta, phi) -> np.ndarray:
    """The float counterpart of ``positions`` for arrays of (theta, phi): shape (..., N, 2)."""
    theta, phi = np.asarray(theta, dtype=float)[..., None], np.asarray(phi, dtype=float)[..., None]
    d = points_float - points_float[anchor]
    oa, ra = sets[anchor].centre_float, sets[anchor].radii_float[1]
    x = np.cos(theta) * d[:, 0] - np.sin(theta) * d[:, 1] + oa[0] + ra * np.cos(phi)
    y = np.sin(theta) * d[:, 0] + np.cos(theta) * d[:, 1] + oa[1] + ra * np.sin(phi)
    return np.stack([x, y], axis=-1)


def fa_verdict(x, sets, indices) -> tuple[str, int | None]:
    """("inside" | "outside" | "boundary", arm) of the fully actuated arms ``indices`` at the points x."""
    worst = ("inside", None)
    for j in indices:
        s = sets[j]
        dx, dy = x[j][0] - s.centre[0], x[j][1] - s.centre[1]
        q = dx * dx + dy * dy
        lo, hi = target_squares(s)
        if q < lo or q > hi:
            return "outside", j
        if not (q > lo and q < hi):
            worst = ("boundary", j)
    return worst


def target_squares(s) -> tuple:
    """(inner^2, outer^2) of a ReachableSet."""
    return s.inner * s.inner, s.outer * s.outer


__all__ = ["ArmTerm", "PoseEquations", "ReducedTerm", "Row", "arm_terms", "concentric", "fa_verdict", "positions",
           "positions_float", "target_squares", "trig"]
