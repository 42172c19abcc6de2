"""S_W of a family with no underactuated arm: an open region of the pose, shown non-empty by one interior point.

With every arm fully actuated, S_W of a family is {(theta, c): inner_i <= |R(theta) y_i + c - o_i| <= outer_i
for all i} (paper eq. (14) and (W_fa)): the theta for which the annuli, moved by -R(theta) y_i, meet in c.
It has dimension 3 in (theta, c) for the distance method and 2 in c for the displacement method (theta = 0),
wherever some pose puts every arm strictly inside its annulus. ``interior_point`` looks for such a pose on a
grid (each arm in turn placed at its mid radius, float screen) and proves it in arb: then S_W is non-empty and
full-dimensional around it. Its extent (the theta-intervals of a non-empty intersection) is not described.
"""

from __future__ import annotations

import math

import numpy as np

from flexform_drake.analysis.intervals import arb

GRID = 48  # theta values (distance) and placement angles tried


def _inside(points, sets, theta: float, c) -> bool:
    """Every arm's point R(theta) y_i + c provably strictly inside its annulus (arb, the doubles exact)."""
    t = arb(theta)
    ct, st = t.cos(), t.sin()
    cx, cy = arb(float(c[0])), arb(float(c[1]))
    for (yx, yy), s in zip(points, sets, strict=True):
        dx = ct * yx - st * yy + cx - s.centre[0]
        dy = st * yx + ct * yy + cy - s.centre[1]
        q = dx * dx + dy * dy
        if not (q > s.inner * s.inner and q < s.outer * s.outer):
            return False
    return True


def interior_point(template, sets, distance: bool):
    """(theta, c, margin) of a pose proved to put every arm strictly inside its annulus, or None (none found
    on the grid: nothing is claimed). margin: the float distance (m) of the nearest arm to its limits."""
    y = template.points_float
    centres = np.array([s.centre_float for s in sets])
    radii = np.array([s.radii_float for s in sets])
    mid = radii.mean(axis=1)
    thetas = np.linspace(-math.pi, math.pi, GRID, endpoint=False) if distance else np.zeros(1)
    alphas = np.linspace(-math.pi, math.pi, GRID, endpoint=False)
    best = None
    for theta in thetas:
        R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        ry = y @ R.T
        for i in range(len(sets)):  # arm i at its mid radius, at each angle alpha
            c = centres[i] + mid[i] * np.column_stack([np.cos(alphas), np.sin(alphas)]) - ry[i]
            rho = np.linalg.norm(ry[None, :, :] + c[:, None, :] - centres[None, :, :], axis=2)
            margin = np.min(np.minimum(rho - radii[:, 0], radii[:, 1] - rho), axis=1)
            k = int(np.argmax(margin))
            if margin[k] > 0 and (best is None or margin[k] > best[2]):
                best = (float(theta), c[k], float(margin[k]))
    if best is None or not _inside(template.points, sets, best[0], best[1]):
        return None
    return best


def open_reason(point, distance: bool) -> str:
    """The family's reason for a non-empty open S_W (``point`` from ``interior_point``) or for none found."""
    where = "dimension 3 in (theta, c)" if distance else "dimension 2 in c (theta = 0)"
    if point is None:
        return (f"no underactuated arm: S_W is a region of {where} wherever the annuli meet; no pose with every arm "
                "strictly inside was found on the grid, so neither emptiness nor a point is certified")
    theta, c, margin = point
    at = f"theta = {theta:.4g} rad, " if distance else ""
    return (f"no underactuated arm: S_W is a region of {where}; certified non-empty at {at}c = ({c[0]:.4g}, "
            f"{c[1]:.4g}) m (every arm strictly inside its annulus, by {margin:.3g} m), so it is open there; "
            "its extent (the theta-intervals where the annuli meet) is not described")


__all__ = ["GRID", "interior_point", "open_reason"]
