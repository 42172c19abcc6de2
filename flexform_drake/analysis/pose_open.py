"""S_W of a family with no underactuated arm: the theta-intervals over which the moved annuli meet.

With every arm fully actuated, S_W of a family is {(theta, c): inner_i <= |R(theta) y_i + c - o_i| <= outer_i
for all i} (paper eq. (14) and (W_fa)): for each theta, the intersection in c of the annuli A_i - R(theta) y_i.
Where that intersection has a point strictly inside every annulus it is open, so S_W has dimension 3 in
(theta, c) for the distance method and 2 in c for the displacement method (theta = 0).

``open_pieces`` bisects theta (the displacement method: theta = 0 alone). A theta-box is

- "non-empty" when one c puts every arm strictly inside its annulus for every theta of the box (a float
  candidate: each arm in turn at its mid radius on a grid of angles, the template centred; proved in arb
  with theta a ball);
- "empty" when two arms i, j provably cannot keep their template distance: |R(theta)(y_i - y_j) - (o_i - o_j)|
  outside [max(0, inner_i - outer_j, inner_j - outer_i), outer_i + outer_j] for every theta of the box;
- else split, down to OPEN_WIDTH, below which it is "undecided" (a pair test cannot show that three or more
  annuli miss each other: such a range stays undecided, never guessed). Float screens pick the candidate c
  and the pairs worth testing; every verdict is proved in arb.
"""

from __future__ import annotations

import itertools
import math
from collections import deque

import numpy as np

from flexform_drake.analysis.circle_intervals import TWO_PI
from flexform_drake.analysis.intervals import arb, ball

GRID = 48  # placement angles tried per arm for a candidate c
OPEN_WIDTH = 1e-4  # rad: a theta-box this narrow that is not decided is "undecided"
OPEN_BOXES = 2_000  # theta-boxes per family (a work budget: what it leaves is "undecided")
MAX_PAIRS_ALL = 32  # up to this many arms every pair is tested for emptiness, else the graph's edges


def _centred(template):
    """Template points about their mean (arb balls and floats): a rotation moves them least."""
    y = template.points_float
    mean = y.mean(axis=0)
    mx, my = arb(float(mean[0])), arb(float(mean[1]))
    return [(p[0] - mx, p[1] - my) for p in template.points], y - mean


def _inside(points, sets, theta, c) -> bool:
    """Every arm's point R(theta) y_i + c provably strictly inside its annulus for every theta in the ball."""
    ct, st = theta.cos(), theta.sin()
    cx, cy = arb(float(c[0])), arb(float(c[1]))
    for (yx, yy), s in zip(points, sets, strict=True):
        dx = ct * yx - st * yy + cx - s.centre[0]
        dy = st * yx + ct * yy + cy - s.centre[1]
        q = dx * dx + dy * dy
        if not (q > s.inner * s.inner and q < s.outer * s.outer):
            return False
    return True


def _candidate(y, centres, radii, theta: float):
    """(c, margin): the grid candidate with the largest float margin (m) at ``theta``."""
    R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    ry = y @ R.T
    alphas = np.linspace(-math.pi, math.pi, GRID, endpoint=False)
    ring = np.column_stack([np.cos(alphas), np.sin(alphas)])
    best = (None, -math.inf)
    for i in range(len(y)):
        c = centres[i] + radii[i].mean() * ring - ry[i]
        rho = np.linalg.norm(ry[None, :, :] + c[:, None, :] - centres[None, :, :], axis=2)
        margin = np.min(np.minimum(rho - radii[:, 0], radii[:, 1] - rho), axis=1)
        k = int(np.argmax(margin))
        if margin[k] > best[1]:
            best = (c[k], float(margin[k]))
    return best


def _pair_empty(points, sets, pairs, theta) -> bool:
    """Some pair of ``pairs`` provably cannot keep its template distance for any theta in the ball."""
    ct, st = theta.cos(), theta.sin()
    for i, j in pairs:
        a, b = sets[i], sets[j]
        dx, dy = points[i][0] - points[j][0], points[i][1] - points[j][1]
        vx = ct * dx - st * dy - (a.centre[0] - b.centre[0])
        vy = st * dx + ct * dy - (a.centre[1] - b.centre[1])
        dist = (vx * vx + vy * vy).sqrt()
        low = arb(0).max(a.inner - b.outer).max(b.inner - a.outer)
        if dist < low or dist > a.outer + b.outer:
            return True
    return False


class _PairScreen:
    """The float screen of the pair test: at the box's mid theta, the pairs whose distance misses its range by
    more than a rotation of half the box can move it (the few most violated are then tested in arb)."""

    def __init__(self, y, centres, radii, pairs):
        self.i, self.j = np.array([p[0] for p in pairs], dtype=int), np.array([p[1] for p in pairs], dtype=int)
        self.dy = y[self.i] - y[self.j]
        self.do = centres[self.i] - centres[self.j]
        self.low = np.maximum(0.0, np.maximum(radii[self.i, 0] - radii[self.j, 1], radii[self.j, 0] - radii[self.i, 1]))
        self.high = radii[self.i, 1] + radii[self.j, 1]
        self.lever = np.linalg.norm(self.dy, axis=1)

    def promising(self, theta: float, half_width: float, count: int = 3) -> list:
        R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        d = np.linalg.norm(self.dy @ R.T - self.do, axis=1)
        miss = np.maximum(self.low - d, d - self.high) - self.lever * half_width
        order = np.argsort(-miss)[:count]
        return [(int(self.i[k]), int(self.j[k])) for k in order if miss[k] > 0]


def open_pieces(template, sets, edges, distance: bool, max_boxes: int = OPEN_BOXES) -> tuple[tuple, int, tuple]:
    """((lo, hi, "non-empty" | "empty" | "undecided") theta pieces, boxes, one certified pose (theta, c) or ()).
    theta-boxes are bisected breadth first, so a budget that runs out leaves the narrowest ranges undecided."""
    points, y = _centred(template)
    centres = np.array([s.centre_float for s in sets])
    radii = np.array([s.radii_float for s in sets])
    n = len(sets)
    pairs = list(itertools.combinations(range(n), 2)) if n <= MAX_PAIRS_ALL else [tuple(e) for e in edges]
    screen = _PairScreen(y, centres, radii, pairs)
    reach = float(np.max(np.linalg.norm(y, axis=1)))  # how far a rotation by 1 rad moves a point (m)
    if not distance:
        theta = arb(0)
        c, margin = _candidate(y, centres, radii, 0.0)
        if margin > 0 and _inside(points, sets, theta, c):
            return ((0.0, 0.0, "non-empty"),), 1, (0.0, c)
        empty = _pair_empty(points, sets, screen.promising(0.0, 0.0) or pairs, theta)
        return ((0.0, 0.0, "empty" if empty else "undecided"),), 1, ()
    queue, pieces, explored, witness = deque([(-math.pi, math.pi)]), [], 0, ()
    while queue:
        if explored >= max_boxes:
            pieces.extend((lo, hi, "undecided") for lo, hi in queue)
            break
        lo, hi = queue.popleft()
        explored += 1
        theta, mid, half = ball(lo, hi), 0.5 * (lo + hi), 0.5 * (hi - lo)
        c, margin = _candidate(y, centres, radii, mid)
        if margin > reach * half and _inside(points, sets, theta, c):
            pieces.append((lo, hi, "non-empty"))
            witness = witness or (mid, c)
            continue
        candidates = screen.promising(mid, half)
        if candidates and _pair_empty(points, sets, candidates, theta):
            pieces.append((lo, hi, "empty"))
        elif hi - lo <= OPEN_WIDTH:
            pieces.append((lo, hi, "undecided"))
        else:
            queue.extend([(lo, mid), (mid, hi)])
    return _joined(pieces), explored, witness


def _joined(pieces) -> tuple:
    """Sorted pieces with neighbours of the same verdict joined."""
    out = []
    for lo, hi, v in sorted(pieces):
        if out and out[-1][2] == v and out[-1][1] >= lo:
            out[-1] = (out[-1][0], hi, v)
        else:
            out.append((lo, hi, v))
    return tuple(out)


def open_reason(pieces, witness, distance: bool) -> str:
    """The family's reason: where S_W is certified non-empty (with one pose), empty, or undecided."""
    where = "dimension 3 in (theta, c)" if distance else "dimension 2 in c (theta = 0)"
    undecided = sum(hi - lo for lo, hi, v in pieces if v == "undecided")
    if not witness:
        if undecided:
            return (f"no underactuated arm: no pose with every arm strictly inside was found and emptiness is not "
                    f"proved over {undecided:.3g} rad of theta (a region of {where} wherever the annuli meet)")
        return "no underactuated arm: at every theta some pair of arms cannot keep its template distance (empty)"
    theta, c = witness
    at = f"theta = {theta:.4g} rad, " if distance else ""
    spans = sum(hi - lo for lo, hi, v in pieces if v == "non-empty")
    text = (f"no underactuated arm: S_W is an open region of {where}, certified non-empty (e.g. at {at}c = "
            f"({c[0]:.4g}, {c[1]:.4g}) m about the template's mean, every arm strictly inside its annulus)")
    if distance:
        text += f" over {spans:.4g} rad of theta, empty over {TWO_PI - spans - undecided:.4g} rad"
        if undecided:
            text += f", undecided over {undecided:.3g} rad (where the annuli stop meeting)"
    return text


__all__ = ["OPEN_BOXES", "OPEN_WIDTH", "open_pieces", "open_reason"]
