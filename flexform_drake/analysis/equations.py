"""The equations of S_W (paper Section 3.3, eqs. (32)-(36)) and Assumption 3.1 (A1-A3).

The unknowns are the active joint angles q^a of eq. (10), N + N1 of them, ordered manipulator by
manipulator (fully actuated: [q_i,1, q_i,2], AP: [q_i,1], PA: [q_i,2]). A point of S_W is a q^a whose
virtual end-effectors x̂(q^a) (eqs. (32)-(34), the reachable sets W_i) satisfy f_G(x̂(q^a)) = f_G(x*)
(eq. (35) distance, eq. (36) displacement).

The equations are written once, from ``kinematics.virtual_end_effector_of_active`` and
``formation.formation_error`` (the functions the plant and the controllers use), and are generic in
the scalar type: floats to check, AutoDiffXd for the Jacobian, ``pydrake.symbolic`` for the
MathematicalProgram (``analysis.program``) and the certifier (``analysis.certify``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from flexform_drake.model import formation, kinematics
from flexform_drake.model.parameters import Kind
from flexform_drake.scenario.scenario import Scenario

RANK_RTOL = 1e-4  # singular values below RANK_RTOL * sigma_max do not count towards the rank
# An A1-A3 margin at or below this (rad) counts as a failure. At a singular configuration (a fold
# of q^a -> x̂, e.g. a fully stretched arm) e grows with the square of the angle error, so a
# solution with max|e| < 1e-9 places the angle only to ~1e-4 rad: a smaller tolerance could not
# tell a singular solution from a regular one.
SINGULAR_TOL = 1e-3


def active_slices(scenario: Scenario) -> tuple[slice, ...]:
    """Where each manipulator's active joint angles sit in q^a (eq. (10))."""
    out, k = [], 0
    for m in scenario.manipulators:
        out.append(slice(k, k + m.num_active))
        k += m.num_active
    return tuple(out)


def num_variables(scenario: Scenario) -> int:
    """N + N1, the number of active joints (the degrees of freedom of x̂ in W)."""
    return sum(m.num_active for m in scenario.manipulators)


def active_end_effectors(scenario: Scenario, q_active) -> np.ndarray:
    """x̂(q^a), shape (N, 2) (m): eqs. (32)-(34) through ``kinematics.virtual_end_effector_of_active``."""
    rows = [kinematics.virtual_end_effector_of_active(m, q_active[s])
            for m, s in zip(scenario.manipulators, active_slices(scenario), strict=True)]
    return np.array(rows, dtype=object if any(r.dtype == object for r in rows) else float)


def residual(scenario: Scenario, q_active) -> np.ndarray:
    """e(q^a) = f_G(x̂(q^a)) - f_G(x*) (eqs. (24), (35)/(36)), size p |E|."""
    x = active_end_effectors(scenario, q_active)
    return formation.formation_error(scenario.method, x, scenario.graph.edges, scenario.target)


def residual_jacobian(scenario: Scenario, q_active) -> np.ndarray:
    """de/dq^a, shape (p |E|, N + N1), by AutoDiff through the same functions."""
    q = InitializeAutoDiff(np.asarray(q_active, dtype=float)).reshape(-1)
    return ExtractGradient(residual(scenario, q))


def independent_equations(scenario: Scenario) -> int:
    """Rank of df_G/dx at x*: 2N - 3 for an infinitesimally rigid framework (distance), 2N - 2 for a
    connected graph (displacement) — the count of independent defining equations of Remarks 3.1/3.2."""
    x = InitializeAutoDiff(np.asarray(scenario.x_star, dtype=float).reshape(-1)).reshape(-1, 2)
    J = ExtractGradient(formation.formation_function(scenario.method, x, scenario.graph.edges))
    return numerical_rank(J, RANK_RTOL)


def numerical_rank(J: np.ndarray, rtol: float) -> int:
    if J.size == 0:
        return 0
    s = np.linalg.svd(J, compute_uv=False)
    return int(np.sum(s > rtol * max(s[0], 1e-300))) if s[0] > 0 else 0



def wrap_angles(q) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(q, dtype=float), 2.0 * np.pi)


def full_joint_angles(scenario: Scenario, q_active) -> np.ndarray:
    """q (N, 2) with the active angles of q^a and the passive ones at 0 (their steady state)."""
    q = np.zeros((scenario.num_manipulators, 2))
    for i, (m, s) in enumerate(zip(scenario.manipulators, active_slices(scenario), strict=True)):
        q[i, list(m.active_joints)] = np.asarray(q_active, dtype=float)[s]
    return q


# ---------------------------------------------------------------------------------------------
# Assumption 3.1 (A1-A3).


@dataclasses.dataclass(frozen=True)
class AssumptionCheck:
    """One manipulator's singularity condition of Assumption 3.1.

    Attributes:
        manipulator: 1-based index i. assumption: "A1" (fully actuated), "A2" (AP), "A3" (PA).
        angle_name: the angle that must avoid multiples, e.g. "q_2,1 + beta_2".
        angle: its value (rad), wrapped to (-pi, pi]. spacing: pi (A1) or pi/2 (A2, A3).
        margin: distance of ``angle`` to the nearest multiple of ``spacing`` (rad).
        holds: margin > SINGULAR_TOL (or the tolerance given).
    """

    manipulator: int
    assumption: str
    angle_name: str
    angle: float
    spacing: float
    margin: float
    holds: bool

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def check_assumptions(scenario: Scenario, q_active, singular_tol: float = SINGULAR_TOL) -> tuple[AssumptionCheck, ...]:
    """A1-A3 of Assumption 3.1 at q^a, one check per manipulator."""
    q = full_joint_angles(scenario, q_active)
    checks = []
    for i, m in enumerate(scenario.manipulators):
        if m.kind is Kind.FULLY_ACTUATED:
            name, joint, spacing = "A1", 1, math.pi
        elif m.kind is Kind.AP:
            name, joint, spacing = "A2", 0, math.pi / 2
        else:
            name, joint, spacing = "A3", 1, math.pi / 2
        angle = float(wrap_angles(q[i, joint] + m.beta))  # reported in (-pi, pi]; the margin is mod spacing
        margin = abs(angle - spacing * round(angle / spacing))
        checks.append(AssumptionCheck(manipulator=i + 1, assumption=name,
                                      angle_name=f"q_{i + 1},{joint + 1} + beta_{i + 1}", angle=angle,
                                      spacing=spacing, margin=margin, holds=margin > singular_tol))
    return tuple(checks)
