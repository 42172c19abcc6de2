"""Joint angles of a certified shape: the closed-form two-link inverse kinematics in arb balls.

An AP arm at x reaches it with q_1 + beta = psi(x - x^base) (q_2 = 0); a PA arm with q_2 + beta =
psi(x - o), o its elbow at q_1 = 0 (q_1 = 0); a fully actuated arm with
cos q_2 = (|d|^2 - L1^2 - L2^2) / (2 L1 L2), q_2 = +-acos(.), q_1 = psi(d) - atan2(L2 sin q_2, L1 + L2 cos q_2) - beta,
d = x - x^base: two solutions strictly inside the annulus, none outside. psi(d) is the link angle of
``kinematics`` (d = |d| (-sin psi, cos psi), angles measured from the local +Y axis). This is the float
``scenario.teams.inverse_kinematics`` in interval arithmetic; tests check one against the other and against
the forward kinematics.

Angles are enclosed without the branch cut of atan2: the vector is first turned by its float angle, so
the remaining angle is near 0.
"""

from __future__ import annotations

import math

import numpy as np

from flexform_drake.analysis.boxsearch import DOMAIN
from flexform_drake.analysis.intervals import arb, lower, upper
from flexform_drake.model.parameters import Kind


def standard_angle(x, y):
    """atan2(y, x) as an arb ball, near the float angle (no branch cut inside the ball)."""
    a0 = math.atan2(float(y.mid()), float(x.mid()))
    c, s = arb(a0).cos(), arb(a0).sin()
    return arb(a0) + arb.atan2(c * y - s * x, c * x + s * y)


def link_angle(dx, dy):
    """psi with (dx, dy) = |d| (-sin psi, cos psi): the angle of ``kinematics`` links."""
    return standard_angle(dy, -dx)


def _interval(x) -> tuple[float, float]:
    if not x.is_finite():
        return -DOMAIN, DOMAIN
    return lower(x), upper(x)


def joint_options(manipulator, point, centre) -> list[np.ndarray]:
    """The active-angle solutions (num_active, 2) [lo, hi] (rad) that put the virtual end-effector of
    ``manipulator`` at ``point`` (two arb balls); ``centre``: the centre of its W_i (arb balls). A fully
    actuated arm gives two (elbow +, elbow -) when its cosine is provably inside (-1, 1), else one
    enclosure over both (on the annulus limit the two coincide)."""
    p, beta = manipulator.params, arb(float(manipulator.beta))
    dx, dy = point[0] - centre[0], point[1] - centre[1]
    if manipulator.kind is not Kind.FULLY_ACTUATED:
        return [np.array([_interval(link_angle(dx, dy) - beta)])]
    L1, L2 = arb(float(p.L1)), arb(float(p.L2))
    c2 = (dx * dx + dy * dy - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    psi = link_angle(dx, dy)
    inside = c2 > -1 and c2 < 1
    c2 = c2.min(arb(1)).max(arb(-1))
    branches = [c2.acos(), -c2.acos()] if inside else [arb(0, upper(c2.acos()))]  # [-a, a]: both at once
    out = []
    for q2 in branches:
        q1 = psi - standard_angle(L1 + L2 * q2.cos(), L2 * q2.sin()) - beta
        out.append(np.array([_interval(q1), _interval(q2)]))
    return out


__all__ = ["joint_options", "link_angle", "standard_angle"]
