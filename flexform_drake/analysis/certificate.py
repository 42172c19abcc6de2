"""What the certifier proved about S_W: ``Certificate`` and its ``CertifiedSolution`` entries (JSON-ready).

The statuses and what each proves are described in ``analysis.certify`` and docs/reachable.md.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MAX_LISTED_BOXES = 200  # unresolved boxes, shapes, families listed in the JSON (all are counted)
MAX_LISTED_SOLUTIONS = 64  # joint solutions enumerated in ``Certificate.solutions`` (all are counted)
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
    family: str = "S"

    def to_dict(self) -> dict:
        return {"box": self.box.tolist(), "enclosure": self.enclosure.tolist(), "x_hat": self.x_hat.tolist(),
                "x_hat_box": self.x_hat_box.tolist(), "shape": self.shape, "family": self.family,
                "assumptions": list(self.assumptions)}


@dataclasses.dataclass(frozen=True)
class CertifiedShape:
    """One certified shape of a finite S_W, found in pose space (``analysis.pose``).

    family: "S", "mirror" or "flip k". pose: (3, 2) enclosure [lo, hi] of (theta (rad), c_X, c_Y (m)) with
    x̂_i = R(theta) y_i + c, y the family's template. pose_box: (k, 2) the box of the pose unknowns
    (theta, phi) or (phi,) in which it is the only solution. x_hat: (N, 2, 2) enclosure of x̂ (m).
    joint_options: per manipulator, its joint-angle solutions as (num_active, 2) enclosures (rad): two for a
    fully actuated arm strictly inside its annulus (elbow up / down), one for an AP or PA arm.
    num_joint_solutions: the product of the option counts. admissible_joint_solutions: how many of them have
    A1-A3 proved (interval bounds, every arm; ``analysis.certify.assumption_check``).
    """

    family: str
    pose: np.ndarray
    pose_box: np.ndarray
    x_hat: np.ndarray
    joint_options: tuple
    num_joint_solutions: int
    admissible_joint_solutions: int = 0

    def to_dict(self, boxes: bool = False) -> dict:
        out = {"family": self.family, "pose": self.pose.tolist(), "x_hat_1": self.x_hat[0].tolist(),
               "num_joint_solutions": self.num_joint_solutions,
               "admissible_joint_solutions": self.admissible_joint_solutions}
        if boxes:
            out.update(pose_box=self.pose_box.tolist(), x_hat=self.x_hat.tolist(),
                       joint_options=[[o.tolist() for o in opts] for opts in self.joint_options])
        return out


@dataclasses.dataclass(frozen=True)
class CertifiedFamily:
    """What the pose certifier proved about one family of shapes (``analysis.pose``).

    label: "S", "mirror", "flip k". flipped: 1-based vertices placed on the other side of their parents'
    line than in x* (flips). status: "empty", "finite", "curve", "manifold", "unresolved", or "pruned"
    (shown empty by one pair of arms before any search: ``reason`` names it). num_shapes: certified shapes.
    branches: for a curve or a region, ((lo, hi), count) per interval of the sweep angle (theta; phi, the
    anchor arm's angle on its circle, for the displacement method): over the open interval S_W of the family
    has ``count`` branches (a curve) or arcs of c (a region); lo and hi are [lo, hi] enclosures of the
    certified ends. boxes_explored: boxes of its searches. assumptions: for a curve or a region, (lo, hi, verdict)
    pieces of every interval in the sweep variable: "hold" (A1-A3 proved at every point of S_W over it) or
    "undecided" (``pose_assumptions``; they enclose wherever an assumption fails). pieces: for a family with
    no underactuated arm, (lo, hi, verdict) theta pieces (rad): "non-empty" (one c holds every arm strictly
    inside for every theta of the piece), "empty" or "undecided" (``pose_open``).
    """

    label: str
    flipped: tuple
    status: str
    num_shapes: int = 0
    num_joint_solutions: int = 0
    reason: str = ""
    branches: tuple = ()
    boxes_explored: int = 0
    sweep_variable: str = "theta"  # "phi" for the displacement method (theta = 0): arcs of the anchor's angle
    assumptions: tuple = ()
    pieces: tuple = ()

    def to_dict(self) -> dict:
        return {"label": self.label, "flipped": list(self.flipped), "status": self.status,
                "num_shapes": self.num_shapes, "num_joint_solutions": self.num_joint_solutions,
                "reason": self.reason, "boxes_explored": self.boxes_explored,
                "branches": [{self.sweep_variable: [list(lo), list(hi)], "count": c} for (lo, hi), c in self.branches],
                "assumptions": [{self.sweep_variable: [lo, hi], "A1-A3": v} for lo, hi, v in self.assumptions],
                "pieces": [{"theta": [lo, hi], "S_W": v} for lo, hi, v in self.pieces]}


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
    formulation: str = "joint"  # "joint": q^a torus (analysis.certify); "pose": (theta, c) (analysis.pose)
    families: tuple = ()  # CertifiedFamily entries (pose)
    coverage: str = ""  # which families the pose certificate covers
    flips_searched: int = 0
    flips_pruned: int = 0
    joint_count: int | None = None  # the exact joint-solution count when ``solutions`` does not list them all
    shapes: tuple = ()  # CertifiedShape entries (pose)
    diagnosis: tuple = ()  # why S_W is empty: one line per arm or edge that cannot be met

    @property
    def num_joint_solutions(self) -> int:
        return self.joint_count if self.joint_count is not None else len(self.solutions)

    @property
    def certified(self) -> bool:
        return self.status != "unresolved"

    @property
    def unresolved_fraction(self) -> float:
        """Share of the searched torus that the unresolved boxes cover (0 when certified): each box's
        volume over (2 pi)^k, k its own number of sides, as a product of ratios (no overflow for any k)."""
        total = 0.0
        for (lo, hi), _ in self.unresolved:
            total += float(np.prod(np.minimum(np.asarray(hi) - np.asarray(lo), 2 * math.pi) / (2 * math.pi)))
        return min(1.0, total)

    def to_dict(self, boxes: bool = False) -> dict:
        """JSON-ready; counts only unless ``boxes`` (then every box, joint enclosure and certified edge is
        listed): no list that grows with the team unless asked for."""
        reasons: dict[str, int] = {}
        for _, reason in self.unresolved:
            reasons[reason] = reasons.get(reason, 0) + 1
        listed = self.solutions if boxes else ()
        return {
            "status": self.status, "dimension": self.dimension, "method": METHOD, "formulation": self.formulation,
            "num_variables": self.num_variables, "num_equations": self.num_equations,
            "num_edges": len(self.edges), "edges": [list(e) for e in self.edges] if boxes else [],
            "joint_solutions": [s.box.tolist() for s in listed],
            "num_joint_solutions": self.num_joint_solutions, "num_shapes": self.num_shapes,
            "solutions": [s.to_dict() for s in listed],
            "shapes": [s.to_dict(boxes) for s in self.shapes[:MAX_LISTED_BOXES]],
            "families": [f.to_dict() for f in self._listed_families(boxes)], "num_families": len(self.families),
            "coverage": self.coverage,
            "flips_searched": self.flips_searched, "flips_pruned": self.flips_pruned,
            "diagnosis": list(self.diagnosis),
            "slice": {"fixed": {str(k): v for k, v in self.slice_fixed.items()},
                      "points": [s.to_dict() for s in self.slice_points] if boxes else [],
                      "num_points": len(self.slice_points), "complete": self.slice_complete},
            "boxes_explored": self.boxes_explored, "boxes_excluded": self.boxes_excluded,
            "boxes_regular": self.boxes_regular, "boxes_unresolved": len(self.unresolved),
            "unresolved_reasons": reasons, "unresolved_fraction": self.unresolved_fraction,
            "unresolved_boxes": ([np.column_stack(b).tolist() for b, _ in self.unresolved[:MAX_LISTED_BOXES]]
                                 if boxes else []),
            "seconds": self.seconds, "wall_seconds": self.wall_seconds,
            "budget_seconds": self.budget_seconds if math.isfinite(self.budget_seconds) else None,
            "notes": list(self.notes),
        }

    def _listed_families(self, boxes: bool) -> list:
        """S, the mirror and every family not pruned; with ``boxes`` the pruned ones too (up to MAX_LISTED_BOXES)."""
        keep = [f for f in self.families if boxes or f.status != "pruned" or f.label in ("S", "mirror")]
        return keep[:MAX_LISTED_BOXES]

    def summary(self) -> str:
        """One line; says "certified" only for a certified status."""
        left = (f"{len(self.unresolved)} boxes unresolved ({100 * self.unresolved_fraction:.3g} % of the torus) "
                f"after {self.boxes_explored} boxes, {self.seconds:.1f} s")
        if self.formulation == "pose" and self.status != "unresolved":
            return self._pose_summary()
        if self.status == "empty":
            return f"certified empty ({self.boxes_explored} boxes excluded, {self.seconds:.1f} s)"
        if self.status == "finite":
            return self._finite_text(f"{self.boxes_explored} boxes, {self.seconds:.1f} s")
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
        if self.formulation == "pose":
            reasons = sorted({r for _, r in self.unresolved} | {f.reason for f in self.families
                                                                if f.status == "unresolved" and f.reason})
            found.append("; ".join(reasons[:3]) or "the families do not cover S_W")
            return (f"not certified (unresolved: {'; '.join(found)}; {len(self.unresolved)} boxes left after "
                    f"{self.boxes_explored}, {self.seconds:.2f} s)")
        return "not certified (unresolved: " + "; ".join(found + [left]) + ")"

    def _finite_text(self, work: str) -> str:
        return (f"certified finite: exactly {self.num_joint_solutions} joint-angle solution"
                f"{'s' if self.num_joint_solutions != 1 else ''}, {self.num_shapes} shape"
                f"{'s' if self.num_shapes != 1 else ''} ({work})")

    def _pose_summary(self) -> str:
        work = f"{self.boxes_explored} boxes, {len(self.families)} families, {self.seconds:.2f} s"
        if self.status == "empty":
            return f"certified empty ({work})"
        if self.status == "finite":
            return self._finite_text(work)
        intervals = sum(len(f.branches) for f in self.families)
        if not intervals:  # no underactuated arm (analysis.pose_open)
            pieces = [p for f in self.families for p in f.pieces]
            undecided = sum(v == "undecided" for *_, v in pieces)
            return (f"certified non-empty open region (dimension {self.dimension}): every arm strictly inside its "
                    f"annulus over {sum(v == 'non-empty' for *_, v in pieces)} theta piece(s), "
                    f"{sum(v == 'empty' for *_, v in pieces)} empty, {undecided} undecided ({work})")
        kind = "branches" if self.dimension == 1 else "arcs of c"
        return (f"certified {self.status} (dimension {self.dimension}): {kind} over {intervals} certified angle "
                f"interval{'s' if intervals != 1 else ''} ({work})")


__all__ = ["MAX_LISTED_SOLUTIONS", "METHOD", "Certificate", "CertifiedFamily", "CertifiedShape", "CertifiedSolution"]
