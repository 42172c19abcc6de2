"""Kinematics of the two-link arm and the virtual end-effector (paper eqs. (3), (4), (16)-(21)).

Every function here except the inverse kinematics is written once for float, AutoDiffXd and
symbolic.Expression scalars: it uses ``pydrake.math`` functions and numpy object arrays, never
``math`` or float casts. Arrays returned for non-float inputs have ``dtype=object``.

Angles: q_i,1 is link 1's angle from the arm's local +Y axis, counter-clockwise positive; the local
frame is the world frame rotated by beta_i; q_i,2 is link 2's angle relative to link 1. So q = 0
points the straight arm along +Y (for beta_i = 0): x_i^end = x_i^base + [0, L1 + L2].
"""

from __future__ import annotations

import math

import numpy as np
import pydrake.math as dm

from flexform_drake import checks
from flexform_drake.model.parameters import Kind, Manipulator
from flexform_drake.model.state import measured_end, measured_mid


def _array(values) -> np.ndarray:
    """A 1-D array: float for float input, object dtype for AutoDiff/symbolic scalars."""
    try:
        return np.array(values, dtype=float)
    except (TypeError, ValueError, RuntimeError):
        return np.array(values, dtype=object)


def _link_direction(angle, beta) -> np.ndarray:
    """Unit vector along a link at absolute angle ``angle + beta``, measured from the local y-axis.

    ``angle`` a scalar (float, AutoDiff, Expression), or a float array of angles (then the result
    is (2, *angle.shape): one vector per angle)."""
    a = angle + beta
    if isinstance(a, np.ndarray) and a.dtype.kind == "f":
        return np.stack([-np.sin(a), np.cos(a)])
    return _array([-dm.sin(a), dm.cos(a)])


def h(manipulator: Manipulator, q1, q2) -> np.ndarray:
    """Forward kinematics h_i(q1, q2) of eq. (3): end-effector relative to the base (m)."""
    p, beta = manipulator.params, manipulator.beta
    return p.L1 * _link_direction(q1, beta) + p.L2 * _link_direction(q1 + q2, beta)


def end_effector_position(manipulator: Manipulator, q) -> np.ndarray:
    """x_i^end = h_i(q) + x_i^base, eq. (3) (m). ``q``: (2,), or float (2, T) for T configurations
    at once (result (2, T))."""
    return h(manipulator, q[0], q[1]) + np.reshape(manipulator.base, (2,) + (1,) * (np.ndim(q) - 1))


def mid_joint_position(manipulator: Manipulator, q) -> np.ndarray:
    """x_i^mid, the elbow: x_i^base + L1 [-sin(q1 + beta), cos(q1 + beta)] (m)."""
    return manipulator.params.L1 * _link_direction(q[0], manipulator.beta) + manipulator.base


def camera_measurement(manipulator: Manipulator, q) -> np.ndarray:
    """What a motion-tracking camera sees of the arm: [x_end, x_mid] (size 4, m)."""
    return np.concatenate([end_effector_position(manipulator, q), mid_joint_position(manipulator, q)])


def jacobian(manipulator: Manipulator, q) -> np.ndarray:
    """J_i(q) = dh_i/dq of eq. (4), 2x2."""
    p, beta = manipulator.params, manipulator.beta
    a1, a12 = q[0] + beta, q[0] + q[1] + beta
    c1, s1, c12, s12 = dm.cos(a1), dm.sin(a1), dm.cos(a12), dm.sin(a12)
    return np.array([[-p.L1 * c1 - p.L2 * c12, -p.L2 * c12],
                     [-p.L1 * s1 - p.L2 * s12, -p.L2 * s12]])


def virtual_end_effector(manipulator: Manipulator, q) -> np.ndarray:
    """x̂_i^end from the arm's own joint angles: eq. (16) fa, (17) AP, (19) PA (m).

    The passive joint angle is set to zero; the active ones keep their value.
    """
    return virtual_end_effector_of_active(manipulator, [q[j] for j in manipulator.active_joints])


def elbow_angle_from_measurement(manipulator: Manipulator, measurement) -> object:
    """q_i,2 = atan2(a x b, a . b) with a = x_mid - x_base, b = x_end - x_mid, eq. (20)."""
    x_end, x_mid = measured_end(measurement), measured_mid(measurement)
    a = x_mid - manipulator.base
    b = x_end - x_mid
    return dm.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])


def virtual_end_effector_from_measurement(manipulator: Manipulator, measurement) -> np.ndarray:
    """x̂_j^end of a neighbour from its camera measurement [x_end, x_mid]: eq. (16), (18), (21) (m)."""
    kind = manipulator.kind
    x_end, x_mid = measured_end(measurement), measured_mid(measurement)
    if kind is Kind.FULLY_ACTUATED:
        return _array(x_end)
    if kind is Kind.AP:
        p = manipulator.params
        return (p.L1 + p.L2) / p.L1 * (x_mid - manipulator.base) + manipulator.base  # eq. (18)
    return h(manipulator, 0.0, elbow_angle_from_measurement(manipulator, measurement)) + manipulator.base


def virtual_jacobian(manipulator: Manipulator, q) -> np.ndarray:
    """d x̂_i^end / d q_i^a, 2 x (number of active joints), eq. (22).

    Fully actuated: J_i(q_i). AP: r_i J̄_i(q_i,1), r_i = L1 + L2. PA: r_i J̄_i(q_i,2), r_i = L2,
    with J̄_i(s) = [-cos(s + beta), -sin(s + beta)]^T.
    """
    kind, p, beta = manipulator.kind, manipulator.params, manipulator.beta
    if kind is Kind.FULLY_ACTUATED:
        return jacobian(manipulator, q)
    if kind is Kind.AP:
        r, s = p.L1 + p.L2, q[0]
    else:
        r, s = p.L2, q[1]
    return np.array([[-r * dm.cos(s + beta)], [-r * dm.sin(s + beta)]])


def virtual_end_effector_of_active(manipulator: Manipulator, q_active) -> np.ndarray:
    """x̂_i^end as a function of the active joint angles only (the reachable set W_i, eqs. (32)-(34))."""
    kind = manipulator.kind
    if kind is Kind.FULLY_ACTUATED:
        return end_effector_position(manipulator, q_active)
    if kind is Kind.AP:
        return h(manipulator, q_active[0], 0.0) + manipulator.base
    return h(manipulator, 0.0, q_active[0]) + manipulator.base


# ---------------------------------------------------------------------------------------------
# Inverse kinematics (float only): the joint angles that put x_i^end at a point.

ELBOWS = ("positive", "negative")  # the sign of q_2 (q_2 in [0, π] or in (-π, 0])
REACH_SLACK = 1e-12  # m: points this close outside the reach count as on its boundary


def _wrap(angle: float) -> float:
    """``angle`` wrapped to (-π, π]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def inverse_kinematics_solutions(manipulator: Manipulator, point) -> list[np.ndarray]:
    """Every q = [q1, q2] (rad, wrapped to (-π, π]) with x_i^end(q) = ``point`` (m), eq. (3) inverted.

    Two solutions, elbow "positive" (q2 >= 0) first, then "negative"; one where they coincide (the
    point on the outer or inner edge of the reach). Raises a one-line ValueError naming the point and
    the reach [|L1 - L2|, L1 + L2] when the point is out of reach.
    """
    p, beta = manipulator.params, manipulator.beta
    point = checks.vector("point", point, 2, high=checks.MAX_POSITION, unit="m")
    x, y = point - manipulator.base
    r = math.hypot(x, y)
    inner, outer = abs(p.L1 - p.L2), p.L1 + p.L2
    if not inner - REACH_SLACK <= r <= outer + REACH_SLACK:
        raise ValueError(f"point: [{point[0]:.6g}, {point[1]:.6g}] is {r:.6g} m from the base, outside the arm's "
                         f"reach [{inner:.6g}, {outer:.6g}] m")
    cos_q2 = min(1.0, max(-1.0, (r * r - p.L1 ** 2 - p.L2 ** 2) / (2.0 * p.L1 * p.L2)))
    q2s = [math.acos(cos_q2)]
    if q2s[0] not in (0.0, math.pi):
        q2s.append(-q2s[0])
    # Angles count from the local +Y axis (``_link_direction``): the point lies at atan2(-x, y) from it,
    # the end-effector at atan2(L2 sin q2, L1 + L2 cos q2) from link 1.
    heading = math.atan2(-x, y) if r > 0 else 0.0
    return [np.array([_wrap(heading - math.atan2(p.L2 * math.sin(q2), p.L1 + p.L2 * math.cos(q2)) - beta), q2])
            for q2 in q2s]


def inverse_kinematics(manipulator: Manipulator, point, elbow: str = "positive") -> np.ndarray:
    """q = [q1, q2] (rad, in (-π, π]) with x_i^end(q) = ``point`` (m): the two-link arm's closed-form IK.

    Args:
        manipulator: the arm (its base, beta, L1 and L2).
        point: [x, y] in the world frame (m), within [|L1 - L2|, L1 + L2] of the base.
        elbow: "positive" (q2 in [0, π]) or "negative" (q2 in [-π, 0]).

    Raises:
        ValueError: one line, for a point out of reach or an unknown ``elbow``.
    """
    elbow = checks.choice("elbow", elbow, ELBOWS)
    solutions = inverse_kinematics_solutions(manipulator, point)
    return solutions[0] if elbow == "positive" or len(solutions) == 1 else solutions[1]


def start_pose(manipulator: Manipulator, point) -> np.ndarray:
    """The joint angles a scenario's ``q0: auto`` gives an arm: x_i^end(q) = ``point`` (its desired position).

    Of the IK solutions (``inverse_kinematics_solutions``), the one whose virtual end-effector x̂_i
    (eqs. (16), (17), (19)) lies nearest ``point``: for an AP or PA arm, the one nearest its own
    virtual shape. Ties (always for a fully actuated arm, where x̂_i = x_i^end) go to elbow "positive".
    """
    solutions = inverse_kinematics_solutions(manipulator, point)
    target = np.asarray(point, dtype=float)
    distances = [float(np.linalg.norm(virtual_end_effector(manipulator, q) - target)) for q in solutions]
    return solutions[int(np.argmin(np.round(distances, 12)))]
