"""What the certifier proved about S_W: ``Certificate`` and its ``CertifiedSolution`` entries (JSON-ready).

The statuses and what each proves are described in ``analysis.certify`` and docs/reachable.md.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MAX_LISTED_BOXES = 200  # unresolved boxes listed in the JSON (all are counted)
METHOD = "krawczyk-arb"


@dataclasses.dataclass(frozen=True)
class CertifiedSolution:
    """One certified point of S_W.

    box: (n, 2) [lo, hi] per active angle (rad): the box in which it is the only solution.
    enclosure: (n, 2) a tight box holding it. x_hat: (N, 2, 2) enclosure of its x̂ (m), [lo, hi] per
    coordinate. x_hat_box: (N, 2, 2) enclosure of x̂ over the whole ``box`` (for drawing).
    shape: index of its virtual end-effector shape. assumptions: one dict per manipulator
    (A1-A3 with the margin as an interval; holds True / False / None = on the edge, undecided).
    """

    box: np.ndarray
    enclosure: np.ndarray
    x_hat: np.ndarray
    x_hat_box: np.ndarray
    shape: int
    assumptions: tuple

    def to_dict(self) -> dict:
        return {"box": self.box.tolist(), "enclosure": self.enclosure.tolist(), "x_hat": self.x_hat.tolist(),
                "x_hat_box": self.x_hat_box.tolist(), "shape": self.shape, "assumptions": list(self.assumptions)}


@dataclasses.dataclass(frozen=True)
class Certificate:
    """What the interval search proved about S_W (see the module docstring for each status)."""

    scenario: str
    status: str
    dimension: int | None
    num_variables: int
    num_equations: int
    solutions: tuple
    num_shapes: int
    slice_fixed: dict
    slice_points: tuple
    slice_complete: bool
    boxes_explored: int
    boxes_excluded: int
    boxes_regular: int
    unresolved: tuple  # ((lo, hi) arrays, reason)
    seconds: float
    budget_seconds: float
    notes: tuple
    wall_seconds: float = math.nan
    edges: tuple = ()  # the (0-based) edges whose equations were certified

    @property
    def num_joint_solutions(self) -> int:
        return len(self.solutions)

    @property
    def certified(self) -> bool:
        return self.status != "unresolved"

    @property
    def unresolved_fraction(self) -> float:
        """Share of the torus volume (2 pi)^n that the unresolved boxes cover (0 when certified)."""
        total = 0.0
        for (lo, hi), _ in self.unresolved:
            total += float(np.prod(np.minimum(hi - lo, 2 * math.pi)))
        return min(1.0, total / (2 * math.pi) ** self.num_variables)

    def to_dict(self) -> dict:
        reasons: dict[str, int] = {}
        for _, reason in self.unresolved:
            reasons[reason] = reasons.get(reason, 0) + 1
        return {
            "status": self.status, "dimension": self.dimension, "method": METHOD,
            "num_variables": self.num_variables, "num_equations": self.num_equations,
            "edges": [list(e) for e in self.edges],
            "joint_solutions": [s.box.tolist() for s in self.solutions],
            "num_joint_solutions": self.num_joint_solutions, "num_shapes": self.num_shapes,
            "solutions": [s.to_dict() for s in self.solutions],
            "slice": {"fixed": {str(k): v for k, v in self.slice_fixed.items()},
                      "points": [s.to_dict() for s in self.slice_points], "complete": self.slice_complete},
            "boxes_explored": self.boxes_explored, "boxes_excluded": self.boxes_excluded,
            "boxes_regular": self.boxes_regular, "boxes_unresolved": len(self.unresolved),
            "unresolved_reasons": reasons, "unresolved_fraction": self.unresolved_fraction,
            "unresolved_boxes": [np.column_stack(b).tolist() for b, _ in self.unresolved[:MAX_LISTED_BOXES]],
            "seconds": self.seconds, "wall_seconds": self.wall_seconds, "budget_seconds": self.budget_seconds,
            "notes": list(self.notes),
        }

    def summary(self) -> str:
        """One line; says "certified" only for a certified status."""
        left = (f"{len(self.unresolved)} boxes unresolved ({100 * self.unresolved_fraction:.3g} % of the torus) "
                f"after {self.boxes_explored} boxes, {self.seconds:.1f} s")
        if self.status == "empty":
            return f"certified empty ({self.boxes_explored} boxes excluded, {self.seconds:.1f} s)"
        if self.status == "finite":
            return (f"certified finite: exactly {self.num_joint_solutions} joint-angle solution"
                    f"{'s' if self.num_joint_solutions != 1 else ''}, {self.num_shapes} shape"
                    f"{'s' if self.num_shapes != 1 else ''} ({self.boxes_explored} boxes, {self.seconds:.1f} s)")
        if self.status in ("curve", "manifold"):
            return (f"certified {self.status} (dimension {self.dimension}, smooth and compact, "
                    f"{len(self.slice_points)} certified slice points; {self.boxes_explored} boxes, "
                    f"{self.seconds:.1f} s)")
        found = []
        if self.solutions:
            found.append(f"{self.num_joint_solutions} certified solutions so far")
        if self.slice_points:
            found.append(f"{len(self.slice_points)} certified slice points"
                         f"{' (all of the slice)' if self.slice_complete else ''}: S_W is not empty")
        return "not certified (unresolved: " + "; ".join(found + [left]) + ")"


__all__ = ["METHOD", "Certificate", "CertifiedSolution"]
