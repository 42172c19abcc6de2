"""What every picture of a formation agrees on: arm polylines, the fitted desired shape, W_i outlines, labels.

The matplotlib figures (``figures``, ``drawing``, ``reachable_figure``) and the Meshcat
visualizer (``visualizer``) all draw through these functions, so two pictures of one run can
never disagree about where an arm is or where the desired shape sits.

The desired shape x* is defined up to the motions the control law leaves free: for the distance
method the set S of eq. (14), x* moved by a rotation in SO(2) and a translation (no reflection:
S uses SO(2)); for the displacement method a translation only. ``desired_shape`` places x* by
the least-squares fit over those motions (Kabsch with det R = +1, or centroids matched).
"""

from __future__ import annotations

import numpy as np

from flexform_drake.model import kinematics
from flexform_drake.model.formation import Method
from flexform_drake.model.parameters import Kind, Manipulator

OUTLINE_SAMPLES = 181  # points per W_i boundary curve


def kind_label(kind) -> str:
    """The short label of a manipulator kind used in every figure: "FA", "AP" or "PA"."""
    return Kind.parse(kind).value.upper()


def manipulator_label(i: int, manipulator: Manipulator) -> str:
    """``"manipulator 3 (AP)"``: the paper's 1-based number and the kind."""
    return f"manipulator {i + 1} ({kind_label(manipulator.kind)})"


def arm_points(manipulator: Manipulator, q) -> np.ndarray:
    """(3, 2) base, elbow x^mid and end-effector x^end of an arm at joint angles q (eq. (3)), m."""
    q = np.asarray(q, dtype=float)
    return np.array([manipulator.base, kinematics.mid_joint_position(manipulator, q),
                     kinematics.end_effector_position(manipulator, q)], dtype=float)


def rigid_fit(reference, points, rotate: bool = True) -> np.ndarray:
    """``reference`` (N, 2) moved to best match ``points`` (N, 2) in least squares.

    With ``rotate`` the motion is a rotation in SO(2) plus a translation (Kabsch; a reflection is
    never used, even when it would fit better); without, a translation only (centroids matched).
    """
    reference, points = np.asarray(reference, dtype=float), np.asarray(points, dtype=float)
    if reference.shape != points.shape or reference.ndim != 2 or reference.shape[1] != 2:
        raise ValueError(f"points: expected shape {reference.shape} like the reference, got {points.shape}")
    a, b = reference - reference.mean(axis=0), points - points.mean(axis=0)
    R = np.eye(2)
    if rotate:
        # R = argmin sum |R a_k - b_k|^2 over SO(2): the SVD of the covariance with det fixed to +1.
        U, _, Vt = np.linalg.svd(a.T @ b)
        D = np.diag([1.0, 1.0 if np.linalg.det(U @ Vt) >= 0 else -1.0])
        R = (U @ D @ Vt).T
    return a @ R.T + points.mean(axis=0)


def desired_shape(scenario, x_end) -> np.ndarray:
    """x* placed onto the end-effectors ``x_end`` (N, 2) by the motions the method leaves free, m."""
    return rigid_fit(scenario.x_star, x_end, rotate=scenario.method is Method.DISTANCE)


def reachable_outline(manipulator: Manipulator, samples: int = OUTLINE_SAMPLES) -> list[np.ndarray]:
    """Boundary curves of W_i, traced with the virtual end-effector of the active angles: the circles
    q_2 = 0 and q_2 = pi of a fully actuated arm (the annulus of eq. (32)), the circle of an AP / PA
    arm (eqs. (33), (34)). Each curve is (samples, 2), m."""
    theta = np.linspace(-np.pi, np.pi, samples)
    curve = kinematics.virtual_end_effector_of_active
    if manipulator.kind is Kind.FULLY_ACTUATED:
        return [np.array([curve(manipulator, [t, q2]) for t in theta], dtype=float) for q2 in (0.0, np.pi)]
    return [np.array([curve(manipulator, [t]) for t in theta], dtype=float)]
