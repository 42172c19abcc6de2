"""What the S_W multistart returns: distinct solutions, the classification of S_W, a reference shape."""

from __future__ import annotations

import dataclasses

import numpy as np

from flexform_drake import checks
from flexform_drake.analysis.dimension import RESIDUAL_TOL
from flexform_drake.analysis.equations import (
    RANK_RTOL,
    SINGULAR_TOL,
    AssumptionCheck,
    full_joint_angles,
    independent_equations,
    num_variables,
)
from flexform_drake.scenario.scenario import Scenario

DEDUP_TOL = 1e-6  # two solutions are one when max |x̂ - x̂'| < DEDUP_TOL (m)


@dataclasses.dataclass(frozen=True)
class Tolerances:
    """How the multistart's answers are read (all stated in every result).

    Attributes:
        residual: accept a start's answer when max |e_k| < residual (m^2 distance, m displacement).
        dedup: answers whose x̂ agree to this in every coordinate are one solution (m).
        rank_rtol: singular values of de/dq^a below rank_rtol * sigma_max do not count towards the rank.
        singular: an A1-A3 margin at or below this (rad) is reported as a failure.
    """

    residual: float = RESIDUAL_TOL
    dedup: float = DEDUP_TOL
    rank_rtol: float = RANK_RTOL
    singular: float = SINGULAR_TOL

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, checks.positive(f"tolerances.{f.name}", getattr(self, f.name)))

    def to_dict(self) -> dict:
        return {"residual": self.residual, "dedup": self.dedup, "rank_rtol": self.rank_rtol,
                "singular": self.singular}


@dataclasses.dataclass(frozen=True)
class Solution:
    """One distinct element of S_W.

    Attributes:
        x_hat: (N, 2) virtual end-effector positions (m), computed from ``q_active`` with the kinematics.
        q_active: (N + N1,) active joint angles (rad), wrapped to (-pi, pi]. Among the joint
            configurations that give this x̂ (e.g. elbow up/down), the one with the largest A1-A3 margin.
        residual: max |e_k| at ``q_active``.
        dimension: local dimension of S_W at ``q_active``; dimension_source says how it was found:
            "rank" (n - rank(de/dq^a) at a regular solution: exact), "probe" (measured by
            ``probe_dimension`` at a rank-deficient solution) or "rank-bound" (rank-deficient and not
            probed, MAX_PROBES reached: an upper bound).
        found_by: how many starts converged to this x̂. first_start: 0-based index of the first one.
        joint_configurations: how many distinct q^a (on the torus) gave this x̂.
        assumptions: A1-A3 checks, one per manipulator.
    """

    x_hat: np.ndarray
    q_active: np.ndarray
    residual: float
    dimension: int
    dimension_source: str
    found_by: int
    first_start: int
    joint_configurations: int
    assumptions: tuple[AssumptionCheck, ...]

    @property
    def margin(self) -> float:
        """Smallest A1-A3 margin over the manipulators (rad)."""
        return min(c.margin for c in self.assumptions)

    @property
    def assumptions_hold(self) -> bool:
        return all(c.holds for c in self.assumptions)

    @property
    def failing(self) -> tuple[str, ...]:
        """E.g. ("A2 (manipulator 3)",) for the checks that fail."""
        return tuple(f"{c.assumption} (manipulator {c.manipulator})" for c in self.assumptions if not c.holds)

    def to_dict(self) -> dict:
        return {"x_hat": self.x_hat.tolist(), "q_active": self.q_active.tolist(), "residual": self.residual,
                "dimension": self.dimension,
                "dimension_source": self.dimension_source, "found_by": self.found_by, "first_start": self.first_start,
                "joint_configurations": self.joint_configurations, "margin": self.margin,
                "assumptions_hold": self.assumptions_hold, "failing": list(self.failing),
                "assumptions": [c.to_dict() for c in self.assumptions]}


@dataclasses.dataclass(frozen=True)
class Classification:
    """What the multistart says about S_W.

    Attributes:
        kind: "empty", "finite" or "d-dimensional".
        dimension: None (empty), 0 (finite) or d >= 1: the most common local dimension over the solutions.
        num_solutions: distinct solutions found.
        expected_dimension: n - (independent equations) of Remarks 3.1/3.2 (negative: overdetermined).
        dimension_counts: {local dimension: number of solutions}.
        starts_since_last_new: starts run after the one that found the last new solution.
        possibly_incomplete: a finite set with a solution found by one start only (False otherwise;
            "empty" is always only "none found in K starts").
        text: "empty (none found in K starts)", "finite: M isolated solutions" or "d-dimensional".
    """

    kind: str
    dimension: int | None
    num_solutions: int
    expected_dimension: int
    dimension_counts: dict
    starts_since_last_new: int
    possibly_incomplete: bool
    text: str

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["dimension_counts"] = {str(k): v for k, v in self.dimension_counts.items()}
        return d


@dataclasses.dataclass(frozen=True)
class ReferenceShape:
    """A reference point of S_W where A1-A3 hold with the largest margin (Section 3.4).

    Attributes:
        x_hat: (N, 2) desired/reachable virtual end-effector positions (m).
        q_active: (N + N1,) active angles (rad). q: (N, 2) joint angles with passive joints at 0.
        margin: smallest A1-A3 margin (rad). solution_index: index into ``ReachableResult.solutions``.
    """

    x_hat: np.ndarray
    q_active: np.ndarray
    q: np.ndarray
    margin: float
    solution_index: int

    def to_dict(self) -> dict:
        return {"x_hat": self.x_hat.tolist(), "q_active": self.q_active.tolist(), "q": self.q.tolist(),
                "margin": self.margin, "solution_index": self.solution_index}


@dataclasses.dataclass(frozen=True)
class ReachableResult:
    """The multistart's findings. ``solutions`` are ordered by the start that first found them."""

    scenario: Scenario
    num_starts: int
    seed: int
    solver: str
    formulation: str
    workers: int
    num_converged: int
    best_residual: float
    solutions: tuple[Solution, ...]
    classification: Classification
    tolerances: Tolerances
    wall_seconds: float

    @property
    def num_solutions(self) -> int:
        return len(self.solutions)

    @property
    def x1_projection(self) -> np.ndarray:
        """(M, 2) x̂_1 of every distinct solution: the points of Fig. 2."""
        return np.array([s.x_hat[0] for s in self.solutions]).reshape(-1, 2)

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``flexform reachable --json`` object)."""
        ref = reference_shape(self)
        sc = self.scenario
        return {
            "scenario": sc.name, "method": sc.method.value,
            "num_variables": num_variables(sc), "num_equations": sc.method.p * sc.graph.num_edges,
            "independent_equations": independent_equations(sc),
            "num_starts": self.num_starts, "seed": self.seed, "solver": self.solver,
            "formulation": self.formulation, "workers": self.workers,
            "num_converged": self.num_converged, "best_residual": self.best_residual,
            "num_solutions": self.num_solutions,
            "classification": self.classification.to_dict(),
            "solutions": [s.to_dict() for s in self.solutions] if self.classification.kind == "finite" else [],
            "x1_projection": self.x1_projection.tolist(),
            "reference_shape": ref.to_dict() if ref is not None else None,
            "tolerances": self.tolerances.to_dict(),
            "wall_seconds": self.wall_seconds,
        }


def reference_shape(result: ReachableResult) -> ReferenceShape | None:
    """The solution where A1-A3 hold with the largest margin; None if S_W was found empty or every
    solution found violates A1-A3."""
    good = [(s.margin, -k, k) for k, s in enumerate(result.solutions) if s.assumptions_hold]
    if not good:
        return None
    k = max(good)[2]
    s = result.solutions[k]
    return ReferenceShape(x_hat=s.x_hat.copy(), q_active=s.q_active.copy(),
                          q=full_joint_angles(result.scenario, s.q_active), margin=s.margin, solution_index=k)
