"""The critical values of a sweep (``pose_sweep``) in closed form, and the crossing of two limits as one equation.

For one arm, with w(theta) = R(theta) d + e (``pose_equations``: x - o = w + r u(phi), r the anchor's radius),

    q(theta, phi) = |w|^2 + 2 r w . u(phi) + r^2,   |w|^2 = |d|^2 + |e|^2 + 2 (A cos theta + B sin theta).

- **Roots at a fixed theta.** q = L where |w| cos(phi - psi) = (L - r^2 - |w|^2) / (2 r), psi the angle of w:
  phi = psi +- acos(.), two simple roots when the cosine is provably inside (-1, 1), none when provably outside.
  Over a theta-box the same cosine, clipped to [-1, 1], gives one or two windows of phi that hold every root.
- **Folds.** For a fixed theta, phi -> q is stationary exactly where u(phi) = +-w / |w| (or w = 0), with
  q = (|w| +- r)^2. So {q = L, dq/dphi = 0} holds at the theta where |w(theta)| = r + sqrt(L) or |r - sqrt(L)|,
  a sinusoid equal to a constant: theta = atan2(B, A) +- acos(k / |A + iB|), k = (rho^2 - |d|^2 - |e|^2) / 2.
  A cosine that touches +-1 within its ball is a tangency: its enclosure, a few 1e-8 rad wide, is returned
  marked singular (the box search cannot do better there: the system is singular).
- **Crossings of two limits** q_i = L_i, q_j = L_j. With p = r u(phi) both read 2 w . p = alpha = L - r^2 - |w|^2,
  a linear system in p; for D = w_i x w_j, 2 D p = P = (w_jy alpha_i - w_iy alpha_j, w_ix alpha_j - w_jx alpha_i),
  and |p| = r becomes F(theta) = 4 r^2 D^2 - |P|^2 = 0. The theta of every crossing is a root of F, and a
  root of F with D != 0 is a crossing (one phi, the angle of P / D); where D = 0 a root of F may be spurious,
  an extra critical value, which only splits an interval in two. ``CrossingEquation`` gives F and dF/dtheta
  to ``boxsearch`` (one unknown: interval Newton). Where the two limits are one curve at theta0
  (``coincidence``) F has the factor sin^2((theta - theta0)/2), which is divided out.

These are the same sets of theta that the two-unknown systems of ``pose_sweep`` have (eliminating phi exactly),
each found with constant work.
"""

from __future__ import annotations

import numpy as np

from flexform_drake.analysis.boxsearch import System
from flexform_drake.analysis.intervals import arb, lower, precision, square, upper
from flexform_drake.analysis.pose_equations import ArmTerm, PoseEquations
from flexform_drake.analysis.pose_joints import standard_angle


def _w(term, ct, st):
    """(w_x, w_y, dw_x/dtheta, dw_y/dtheta) of an ArmTerm at cos theta, sin theta (arb balls)."""
    rx, ry = ct * term.dx - st * term.dy, st * term.dx + ct * term.dy
    return rx + term.ex, ry + term.ey, -ry, rx


def _interval(x) -> tuple[float, float]:
    return lower(x), upper(x)


def _cosine(term, target, ct, st, w2=None):
    """((w_x, w_y), cos(phi - psi)) where q = ``target`` (module docstring; psi the angle of w) at cos theta,
    sin theta (arb balls), or None when |w| is not provably > 0; ``w2``: how |w|^2 is enclosed from (w_x, w_y)."""
    wx, wy, _, _ = _w(term, ct, st)
    w2 = wx * wx + wy * wy if w2 is None else w2(wx, wy)
    if not w2 > 0:
        return None
    r = term.two_r / 2
    return (wx, wy), (target - r * r - w2) / (term.two_r * w2.sqrt())


def level_phis(term, target, theta) -> list | None:
    """(1, 2) enclosures [lo, hi] of the phi where q = ``target`` at ``theta`` (a float or an arb ball; none, or
    two simple roots), or None when this cannot be decided in closed form (|w| not provably > 0, or a tangency)."""
    t = theta if isinstance(theta, arb) else arb(theta)
    found = _cosine(term, target, t.cos(), t.sin())
    if found is None:
        return None
    w, c = found
    if c > 1 or c < -1:
        return []
    if not (c > -1 and c < 1):
        return None
    psi, a = standard_angle(*w), c.acos()
    return [np.array([_interval(psi - a)]), np.array([_interval(psi + a)])]


def level_windows(term, target, ct, st) -> list | None:
    """Intervals (lo, hi) of phi (mod 2 pi) outside which q != ``target`` for every theta of a box (ct, st: its
    cos and sin, arb balls): [] when q = ``target`` has no root over the box, two windows psi +- acos(c) (one
    where they meet, at a tangency), or None when they cannot localize phi (|w| not provably > 0)."""
    found = _cosine(term, target, ct, st, lambda wx, wy: square(wx) + square(wy))
    if found is None:
        return None
    w, c = found
    if c > 1 or c < -1:
        return []
    psi = standard_angle(*w)
    if not (psi.is_finite() and c.is_finite()):
        return None
    # acos is decreasing: phi - psi = +-acos(c) lies in +-[acos(min(c, 1)), acos(max(c, -1))].
    spread = arb(min(upper(c), 1.0)).acos().union(arb(max(lower(c), -1.0)).acos())
    minus, plus = _interval(psi - spread), _interval(psi + spread)
    if plus[1] - minus[0] >= 2 * np.pi:
        return None
    return [(minus[0], plus[1])] if plus[0] <= minus[1] else [minus, plus]  # one where they meet (a tangency)


def sinusoid_roots(A, B, k) -> list | None:
    """(enclosure (lo, hi), singular) of each theta with A cos theta + B sin theta = k (arb balls), or None when
    |A + iB| is not provably > 0. A cosine k / |A + iB| whose ball touches +-1 is a tangency: one cluster,
    marked singular (both roots in it, or none)."""
    R = (A * A + B * B).sqrt()
    if not R > 0:
        return None
    c = k / R
    if c > 1 or c < -1:
        return []
    theta0 = standard_angle(A, B)
    if c > -1 and c < 1:
        a = c.acos()
        return [(_interval(theta0 - a), False), (_interval(theta0 + a), False)]
    if c.contains(1) and c.contains(-1):
        return None
    # The roots theta0 +- a, a = acos(c) with c clipped to [-1, 1]: one cluster around theta0 (c near 1)
    # or around theta0 + pi (c near -1), as wide as a (or pi - a) can be.
    if c.contains(1):
        centre, spread = theta0, upper(arb(max(lower(c), -1.0)).acos())
    else:
        centre, spread = theta0 + arb.pi(), upper(arb.pi() - arb(min(upper(c), 1.0)).acos())
    return [((lower(centre) - spread, upper(centre) + spread), True)]


def fold_thetas(term, target) -> list | None:
    """(enclosure (lo, hi), singular) of each theta where q = ``target`` has a fold (module docstring), or None
    when |d| |e| is not provably > 0 (|w| constant: not a sinusoid)."""
    K = term.dx * term.dx + term.dy * term.dy + term.ex * term.ex + term.ey * term.ey
    r, s = term.two_r / 2, target.nonnegative_part().sqrt()
    out = []
    for rho in (r + s, r - s):
        found = sinusoid_roots(term.A, term.B, (rho * rho - K) / 2)
        if found is None:
            return None
        out.extend(found)
    return out


class CrossingEquation:
    """F(theta) = 4 r^2 D^2 - |P|^2 of the limits ``a`` and ``b`` (two level Rows of ArmTerms with the same
    anchor; module docstring), as the interval function ``boxsearch.System`` takes (one unknown, theta).

    ``theta0`` (from ``coincidence``): the two limits are one curve at theta0 (w_a(theta0) = w_b(theta0), equal
    targets). Then w_b = w_a - 2 s v with s = sin((theta - theta0)/2), v = J R((theta + theta0)/2)(d_a - d_b),
    D = -2 s (w_a x v), P = 2 s P~, and F = 4 s^2 F~: the factor s^2 (a double root at theta0, which joins the
    critical values on its own) is divided out and F~ = 4 r^2 (w_a x v)^2 - |P~|^2 is searched."""

    num_equations = 1

    def __init__(self, a, b, theta0=None):
        self.a, self.b, self.theta0 = a, b, theta0
        r = a.term.two_r / 2
        self.r2 = r * r
        self.ddx, self.ddy = a.term.dx - b.term.dx, a.term.dy - b.term.dy

    def _parts(self, theta):
        if self.theta0 is not None:
            return self._reduced(theta)
        ct, st = theta.cos(), theta.sin()
        ax, ay, dax, day = _w(self.a.term, ct, st)
        bx, by, dbx, dby = _w(self.b.term, ct, st)
        al, dal = self.a.target - self.r2 - (square(ax) + square(ay)), -2 * (ax * dax + ay * day)
        be, dbe = self.b.target - self.r2 - (square(bx) + square(by)), -2 * (bx * dbx + by * dby)
        D, dD = ax * by - ay * bx, dax * by + ax * dby - day * bx - ay * dbx
        Px, dPx = by * al - ay * be, dby * al + by * dal - day * be - ay * dbe
        Py, dPy = ax * be - bx * al, dax * be + ax * dbe - dbx * al - bx * dal
        return 4 * self.r2 * square(D) - (square(Px) + square(Py)), 8 * self.r2 * D * dD - 2 * (Px * dPx + Py * dPy)

    def _reduced(self, theta):
        """(F~, dF~/dtheta) (class docstring)."""
        ax, ay, dax, day = _w(self.a.term, theta.cos(), theta.sin())
        half, mu = (theta - self.theta0) / 2, (theta + self.theta0) / 2
        s, ds = half.sin(), half.cos() / 2
        cm, sm = mu.cos(), mu.sin()
        ux, uy = cm * self.ddx - sm * self.ddy, sm * self.ddx + cm * self.ddy  # R(mu)(d_a - d_b)
        vx, vy, dvx, dvy = -uy, ux, -ux / 2, -uy / 2
        al, dal = self.a.target - self.r2 - (square(ax) + square(ay)), -2 * (ax * dax + ay * day)
        v2 = square(vx) + square(vy)
        bt = -2 * (ax * vx + ay * vy) + 2 * s * v2
        dbt = -2 * (dax * vx + day * vy + ax * dvx + ay * dvy) + 2 * (ds * v2 + s * 2 * (vx * dvx + vy * dvy))
        Dt, dDt = -(ax * vy - ay * vx), -(dax * vy + ax * dvy - day * vx - ay * dvx)
        Px, dPx = ay * bt - vy * al, day * bt + ay * dbt - dvy * al - vy * dal
        Py, dPy = vx * al - ax * bt, dvx * al + vx * dal - dax * bt - ax * dbt
        return 4 * self.r2 * square(Dt) - (square(Px) + square(Py)), 8 * self.r2 * Dt * dDt - 2 * (Px * dPx + Py * dPy)

    def residual_at(self, X) -> list:
        return [self._parts(X[0])[0]]

    def jacobian_at(self, X) -> list:
        return [self._parts(X[0])[1]]


def coincidence(a, b):
    """theta0 (an arb ball) where the limits ``a`` and ``b`` are one curve (w_a(theta0) = w_b(theta0) and equal
    targets, proved with exact arithmetic: |d_a - d_b| = |e_a - e_b|), else None."""
    ta, tb = a.term, b.term
    with precision(256):
        ddx, ddy, dex, dey = ta.dx - tb.dx, ta.dy - tb.dy, ta.ex - tb.ex, ta.ey - tb.ey
        if not (a.target - b.target).is_zero() or not (ddx * ddx + ddy * ddy - dex * dex - dey * dey).is_zero():
            return None
        if (ddx * ddx + ddy * ddy).is_zero():
            return None  # the same point and centre: the two rows are one for every theta
    return standard_angle(-dex, -dey) - standard_angle(ddx, ddy)  # R(theta0)(d_a - d_b) = -(e_a - e_b)


def search_system(rows, theta=None) -> System:
    """The search system of ``rows``: in (theta, phi), in phi at the float ``theta``, or, for the crossing of two
    limits, the one equation in theta of ``CrossingEquation``."""
    if theta is not None:
        return System(PoseEquations(rows), 2, free=(1,), fixed={0: float(theta)})
    if len(rows) == 2 and all(r.kind == "level" and isinstance(r.term, ArmTerm) for r in rows):
        return System(CrossingEquation(*rows, theta0=coincidence(*rows)), 1)
    return System(PoseEquations(rows), 2)


def closed_level(rows, theta):
    """The roots of one level row at the float ``theta`` in closed form, or None (not one ArmTerm level row,
    or not decided in closed form)."""
    if len(rows) == 1 and rows[0].kind == "level" and isinstance(rows[0].term, ArmTerm):
        return level_phis(rows[0].term, rows[0].target, theta)
    return None


def closed_folds(rows):
    """The folds of a level row {q = L, dq/dphi = 0} in closed form, or None (not that system of an ArmTerm)."""
    if (len(rows) == 2 and (rows[0].kind, rows[1].kind) == ("level", "fold") and rows[0].term is rows[1].term
            and isinstance(rows[0].term, ArmTerm)):
        return fold_thetas(rows[0].term, rows[0].target)
    return None


__all__ = ["CrossingEquation", "closed_folds", "closed_level", "coincidence", "fold_thetas", "level_phis",
           "level_windows",
           "search_system", "sinusoid_roots"]
