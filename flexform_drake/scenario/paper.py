"""The paper's Section 4 set-up: Cases 1-4 as Scenarios."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from flexform_drake.model.formation import Method
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
from flexform_drake.scenario.scenario import Scenario

PAPER_BASES = ((0.0, 0.0), (3.0, 0.0), (3.0, 2.0), (0.0, 2.0))
PAPER_Q0 = ((-math.pi / 2, math.pi / 3), (math.pi / 3, -math.pi / 3),
            (math.pi / 3, -math.pi / 3), (-math.pi / 6, -math.pi / 3))
# The incidence matrix B of Section 4 (edges 1-2, 2-3, 3-4, 4-1 and the diagonal 1-3).
PAPER_INCIDENCE = ((1, 0, 0, -1, 1),
                   (-1, 1, 0, 0, 0),
                   (0, -1, 1, 0, -1),
                   (0, 0, -1, 1, 0))
# A square of side 2 m, manipulator i at the corner nearest its base. The paper gives only the
# side, which is all the distance method needs.
PAPER_X_STAR = ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0))
# For the displacement method the orientation of x* matters too (S_W only translates x*), and
# the paper simulates no displacement case. With the axis-aligned square, Case 2's S_W holds
# only configurations with arm 2 fully stretched (q_2,2 = 0: A1 fails, convergence is slow and
# algebraic). We rotate the square by the angle in [-45, 45] deg (0.1 deg grid) that maximises
# the smallest A1-A3 margin over Case 2's S_W: 1 deg, margin 0.49 rad.
PAPER_DISPLACEMENT_ROTATION_DEG = 1.0
# With the paper's gains the displacement law's slowest mode decays with a time constant of
# about 45 s in Case 2 (the distance law's virtual springs are stiffer by ~2 |z| ~ 4 m), so its
# variants simulate 1000 s by default.
DISPLACEMENT_DURATION = 1000.0
PAPER_KINDS = {
    1: ("fa", "fa", "fa", "ap"),
    2: ("fa", "fa", "ap", "pa"),
    3: ("fa", "ap", "ap", "pa"),
    4: ("ap", "ap", "ap", "pa"),
}
# Gains of Section 4.2 (Case 2: k_S = 0.5, k_D = 0.4; Case 3: k_S = 0.4, k_D = 0.5). The paper
# gives none for Cases 1 and 4; we use Case 2's.
PAPER_GAINS = {1: (0.5, 0.4), 2: (0.5, 0.4), 3: (0.4, 0.5), 4: (0.5, 0.4)}


def paper_case(case: int | str, method: Method | str = Method.DISTANCE, **overrides) -> Scenario:
    """Paper Case 1-4 of Section 4 as a Scenario; ``overrides`` replace Scenario fields.

    ``case`` may be 1..4 or 'case1'..'case4'.
    """
    number = case
    if isinstance(case, str):
        key = case.strip().lower().removeprefix("case")
        number = int(key) if key.isdigit() else None
    if number not in PAPER_KINDS:
        raise ValueError(f"case: unknown paper case {case!r} (expected case1..case4)")
    method = Method.parse(method)
    kinds = PAPER_KINDS[number]
    manipulators = tuple(
        Manipulator(kind=Kind.parse(k), base=b, beta=0.0, params=LinkParameters(), q0=q0)
        for k, b, q0 in zip(kinds, PAPER_BASES, PAPER_Q0))
    k_s, k_d = PAPER_GAINS[number]
    suffix = "" if method is Method.DISTANCE else "-displacement"
    x_star = np.array(PAPER_X_STAR)
    if method is Method.DISPLACEMENT:
        c, s = np.cos(np.radians(PAPER_DISPLACEMENT_ROTATION_DEG)), np.sin(np.radians(PAPER_DISPLACEMENT_ROTATION_DEG))
        x_star = x_star @ np.array([[c, s], [-s, c]])  # rows rotated counter-clockwise
    fields = dict(manipulators=manipulators, graph=FormationGraph.from_incidence(PAPER_INCIDENCE),
                  method=method, x_star=x_star, k_s=k_s, k_d=k_d,
                  duration=100.0 if method is Method.DISTANCE else DISPLACEMENT_DURATION, name=f"case{number}{suffix}")
    fields.update(overrides)
    return Scenario(**fields)


def paper_cases() -> Sequence[str]:
    return tuple(f"case{n}" for n in PAPER_KINDS)
