"""How far a shape x̂ is from the S_W a pose certificate describes (m): the check that samples lie on it.

For a finite S_W the distance is to the nearest certified shape. For a curve or a region the shape's pose
is recovered from x̂ (theta from the template, the anchor's angle phi on its circle), the certificate must
cover that theta (phi for the displacement method) with one of its intervals, and the distance is to the
certified set's point(s) there: the branch points of the curve at that theta (``pose_critical.level_phis``),
or the pose (theta, phi) itself for a region, whose fully actuated arms must then be inside their annuli.
Each distance is max |x̂_i - x_i| over the arms (m); infinity when the certificate does not cover x̂.
"""

from __future__ import annotations

import math

import numpy as np

from flexform_drake.analysis.intervals import precision
from flexform_drake.analysis.pose_critical import level_phis
from flexform_drake.analysis.pose_equations import arm_terms, positions_float
from flexform_drake.analysis.pose_families import enumerate_families
from flexform_drake.analysis.pose_geometry import reachable_sets
from flexform_drake.analysis.pose_pinning import anchored
from flexform_drake.model.formation import Method

PAD = 1e-9  # rad: a sample on a certified interval end (enclosed to ~1e-14) still counts as covered


class CertifiedSet:
    """The S_W of ``certificate`` (a pose certificate of ``scenario``) as a distance function of shapes."""

    def __init__(self, scenario, certificate):
        self.certificate = certificate
        with precision(128):
            self.sets = reachable_sets(scenario)
        circles = [i for i, s in enumerate(self.sets) if s.is_circle]
        self.under = anchored(circles) if circles else []
        self.fa = [i for i, s in enumerate(self.sets) if not s.is_circle]
        search = enumerate_families(scenario.x_star, scenario.graph.edges, self.sets,
                                    distance=scenario.method is Method.DISTANCE)
        templates = {t.label: t for t in search.templates}
        self.families = [(f, templates[f.label]) for f in certificate.families if f.branches]

    def distance(self, x_hat) -> float:
        """max |x̂_i - x_i| (m) to the nearest point of the certified set; inf when none covers x̂."""
        x_hat = np.asarray(x_hat, dtype=float)
        if self.certificate.status == "finite":
            return min((float(np.max(np.abs(x_hat - s.x_hat.mean(axis=2)))) for s in self.certificate.shapes),
                       default=math.inf)
        return min((self._to_family(f, t, x_hat) for f, t in self.families), default=math.inf)

    def _to_family(self, family, template, x_hat) -> float:
        y, a = template.points_float, self.under[0]
        j = int(np.argmax(np.linalg.norm(y - y[a], axis=1)))  # the arm farthest from the anchor: theta well posed
        theta = 0.0
        if family.sweep_variable == "theta":
            theta = math.atan2(*(x_hat[j] - x_hat[a])[::-1]) - math.atan2(*(y[j] - y[a])[::-1])
        o = self.sets[a].centre_float
        phi = math.atan2(*(x_hat[a] - o)[::-1])
        swept = theta if family.sweep_variable == "theta" else phi
        if not _covered(swept, family.branches):
            return math.inf
        if len(self.under) == 2:  # a curve: its branch points at theta
            terms = arm_terms(template.points, self.sets, a)
            u = self.under[1]
            roots = level_phis(terms[u], self.sets[u].outer * self.sets[u].outer, theta)
            if not roots:
                return math.inf
            phis = [0.5 * (r[0][0] + r[0][1]) for r in roots]
        else:
            phis = [phi]
        best = math.inf
        for p in phis:
            x = positions_float(y, self.sets, a, theta, p)
            if all(_in_annulus(x[i], self.sets[i]) for i in self.fa):
                best = min(best, float(np.max(np.abs(x - x_hat))))
        return best


def _covered(value: float, branches) -> bool:
    for (lo, hi), _ in branches:
        for shift in (-2 * math.pi, 0.0, 2 * math.pi):
            if lo[0] - PAD <= value + shift <= hi[1] + PAD:
                return True
    return False


def _in_annulus(x, s, tol: float = 1e-9) -> bool:
    rho = float(np.linalg.norm(x - s.centre_float))
    lo, hi = s.radii_float
    return lo - tol <= rho <= hi + tol


__all__ = ["CertifiedSet"]
