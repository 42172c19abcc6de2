"""Generated teams of any size: a rigid triangulated strip whose desired shape is reachable.

Used for scaling studies and sweeps over team size. The desired end-effector positions x*
form a strip of equilateral triangles (side ``spacing``), edges (i, i+1) and (i, i+2), which is
infinitesimally rigid and connected. Every base is placed so that x*_i is in W_i, the reachable
set of manipulator i (eqs. (32)-(34)): so x* itself is in S_W, by construction.
"""

from __future__ import annotations

import math

import numpy as np

from flexform_drake import checks
from flexform_drake.model.formation import Method
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
from flexform_drake.scenario.scenario import Scenario


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _absolute_angle(d: np.ndarray) -> float:
    """Angle theta of a vector d = |d| [-sin theta, cos theta] (links point along local +y)."""
    return math.atan2(-d[0], d[1])


def inverse_kinematics(kind: Kind, params: LinkParameters, base, beta: float, target, elbow: int = 1) -> np.ndarray:
    """Joint angles q with x̂_i^end(q) = target and the passive joint at 0 (the steady state).

    Fully actuated: the two-link inverse kinematics with the elbow sign ``elbow`` (+1 or -1).
    AP: requires |target - base| = L1 + L2. PA: requires |target - base - L1 u(beta)| = L2.

    Raises:
        ValueError: target is not in W_i.
    """
    L1, L2 = params.L1, params.L2
    d = np.asarray(target, float) - np.asarray(base, float)
    r = float(np.linalg.norm(d))
    if kind is Kind.FULLY_ACTUATED:
        c2 = (r * r - L1 * L1 - L2 * L2) / (2 * L1 * L2)
        if not -1.0 <= c2 <= 1.0:
            raise ValueError(f"target {target} is out of reach of the arm at {base}")
        q2 = elbow * math.acos(c2)
        phi = _absolute_angle(d)
        q1 = phi - math.atan2(L2 * math.sin(q2), L1 + L2 * math.cos(q2)) - beta
        return np.array([_wrap(q1), q2])
    if kind is Kind.AP:
        if not math.isclose(r, L1 + L2, rel_tol=1e-9):
            raise ValueError(f"target {target} is not on the AP circle of radius {L1 + L2} around {base}")
        return np.array([_wrap(_absolute_angle(d) - beta), 0.0])
    elbow_point = np.array([-math.sin(beta), math.cos(beta)]) * L1
    d2 = d - elbow_point
    if not math.isclose(float(np.linalg.norm(d2)), L2, rel_tol=1e-9):
        raise ValueError(f"target {target} is not on the PA circle of radius {L2}")
    return np.array([0.0, _wrap(_absolute_angle(d2) - beta)])


def strip_positions(n: int, spacing: float = 1.0) -> np.ndarray:
    """x* of a strip of equilateral triangles: node i at (i * spacing / 2, (i % 2) * height)."""
    height = spacing * math.sqrt(3) / 2
    return np.array([[i * spacing / 2, (i % 2) * height] for i in range(n)])


def strip_edges(n: int) -> list[tuple[int, int]]:
    return [(i, i + 1) for i in range(n - 1)] + [(i, i + 2) for i in range(n - 2)]


def triangulated_strip(n: int, *, kinds=None, num_underactuated: int = 0, method: Method | str = Method.DISTANCE,
                       perturbation: float = 0.2, seed: int = 0, k_s: float = 0.5, k_d: float = 0.4,
                       duration: float = 10.0, accuracy: float | None = None, spacing: float = 1.0) -> Scenario:
    """A team of ``n`` manipulators on a rigid triangulated strip.

    Args:
        n: team size (>= 3).
        kinds: one kind per manipulator; default: fully actuated except ``num_underactuated``
            arms spread along the strip, alternating AP and PA.
        perturbation: q(0) is the steady configuration at x* plus uniform noise of this size (rad).
        seed: random seed for the bases' directions and q(0).
    """
    n = checks.integer("n", n, high=checks.MAX_MANIPULATORS)
    if n < 3:
        raise ValueError(f"n: a triangulated strip needs at least 3 manipulators, got {n}")
    if kinds is None:
        kinds = ["fa"] * n
        if num_underactuated:
            if num_underactuated > n:
                raise ValueError(f"num_underactuated: at most {n}, got {num_underactuated}")
            slots = list(dict.fromkeys(np.linspace(0, n - 1, num_underactuated + 2)[1:-1].round().astype(int)))
            slots += [i for i in range(n - 1, -1, -1) if i not in slots][:num_underactuated - len(slots)]
            for c, i in enumerate(sorted(slots)):
                kinds[i] = "ap" if c % 2 == 0 else "pa"
    kinds = [Kind.parse(k) for k in kinds]
    if len(kinds) != n:
        raise ValueError(f"kinds: expected {n}, got {len(kinds)}")
    rng = np.random.default_rng(seed)
    params = LinkParameters()
    x_star = strip_positions(n, spacing)
    manipulators = []
    for i, kind in enumerate(kinds):
        # Bases point away from the strip (below the lower row, above the upper row).
        away = -1.0 if i % 2 == 0 else 1.0
        angle = rng.uniform(-0.5, 0.5)
        if kind is Kind.FULLY_ACTUATED:
            reach = 0.6
        elif kind is Kind.AP:
            reach = params.L1 + params.L2
        else:
            reach = None
        if reach is not None:
            direction = np.array([math.sin(angle), away * math.cos(angle)])
            base = x_star[i] + reach * direction
        else:  # PA: x* on the circle of radius L2 around base + L1 u(beta), beta = 0.
            direction = np.array([math.sin(angle), away * math.cos(angle)])
            elbow = x_star[i] + params.L2 * direction
            base = elbow - np.array([0.0, params.L1])
        q_ref = inverse_kinematics(kind, params, base, 0.0, x_star[i], elbow=1 if i % 2 else -1)
        q0 = q_ref + rng.uniform(-perturbation, perturbation, 2)
        manipulators.append(Manipulator(kind=kind, base=base, beta=0.0, params=params, q0=q0))
    return Scenario(manipulators=tuple(manipulators), graph=FormationGraph(n, strip_edges(n)), method=method,
                    x_star=x_star, k_s=k_s, k_d=k_d, duration=duration, accuracy=accuracy,
                    name=f"strip{n}-{sum(k is not Kind.FULLY_ACTUATED for k in kinds)}u")
