"""The shapes the distance equations admit: x* itself, its mirror image, and the flips of a Henneberg graph.

The distance equations f_G(x̂) = f_G(x*) (eq. (35)) hold on S (paper eq. (14)) but also on the mirror
image of x*, and, when the graph is rigid but not globally rigid, on other realizations of the edge
lengths ("flips"). A graph built by Henneberg type-1 steps (each new vertex joined to two placed ones:
the triangulated strips, the paper's square with one diagonal) has all its realizations placed vertex
by vertex: vertex v lies on one of the two intersections of the circles around its parents p, q with
radii |x*_v - x*_p|, |x*_v - x*_q|. A realization is a pattern of sides, one bit per vertex after the
first edge: 0 = the side x*_v is on (relative to the oriented line p -> q), 1 = the other. All zeros
is x* (family ``S``), all ones its mirror (``mirror``), every other pattern a ``flip k``.

``enumerate_families`` walks the patterns depth first and prunes a branch as soon as two of its
placed vertices i, j are further apart (or closer) than any point of W_i and any point of W_j can be
(``pose_geometry.distance_range``): within a family the template is rigid, so every pair counts,
edge or not. Every pruning is confirmed in arb balls. Templates are arb balls: S and the mirror exactly
(x* and (x, -y) are doubles), flips by the circle intersections, with a few more bits of working precision
per step after the first flipped vertex (the balls widen a few times per step).
"""

from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np

from flexform_drake.analysis.intervals import arb, precision
from flexform_drake.analysis.pose_geometry import distance_range, distance_range_float, float_sets
from flexform_drake.analysis.pose_pinning import (
    PIN_ARMS,
    Pruned,
    anchored,
    filter_poses,
    pin_poses,
)

PRUNE_SCREEN = 1e-9  # m: a float distance outside the range by more than this is confirmed in arb
MAX_NODES = 200_000  # placements of the pattern search (a work budget)


@dataclasses.dataclass(frozen=True)
class HennebergOrder:
    """The first edge (a, b), then steps (v, p, q): vertex v placed from its parents p and q; ``extra``:
    the other edges (v, u) to already placed u, checked on each pattern."""

    first: tuple
    steps: tuple
    extra: dict  # v -> tuple of placed u

    @property
    def minimally_rigid(self) -> bool:
        return not any(self.extra.values())


@dataclasses.dataclass(frozen=True)
class Template:
    """One family's shape y (N pairs of arb balls, m): S_W of the family is {R(theta) y + c} ∩ W.

    label: "S", "mirror" or "flip k". flipped: 0-based vertices on the other side than in x*.
    """

    label: str
    flipped: tuple
    points: tuple

    @property
    def points_float(self) -> np.ndarray:
        return np.array([[float(x.mid()), float(y.mid())] for x, y in self.points])


@dataclasses.dataclass(frozen=True)
class FamilySearch:
    templates: tuple  # surviving Templates (S first, then mirror, then flips)
    pruned: tuple  # Pruned entries (S and mirror by name; flips subtrees)
    order: HennebergOrder | None
    nodes: int
    exhausted: bool  # the node budget ran out: the flips not searched are not covered
    coverage: str

    @property
    def flips_searched(self) -> int:
        return self.nodes

    @property
    def flips_pruned(self) -> int:
        """Flip patterns shown empty by a pair of arms (a Python int: can be 2^k for large k)."""
        return sum(p.patterns for p in self.pruned if p.label.startswith("flip"))


def henneberg_order(num_nodes: int, edges, max_starts: int = 16) -> HennebergOrder | None:
    """A Henneberg type-1 construction of the graph (every vertex after the first edge has >= 2
    earlier neighbours), or None when the greedy construction from the first ``max_starts`` edges fails."""
    adjacency = [[] for _ in range(num_nodes)]
    for i, j in edges:
        adjacency[i].append(j)
        adjacency[j].append(i)
    for a, b in list(edges)[:max_starts]:
        placed = {a: 0, b: 1}
        count = [0] * num_nodes
        queue = deque()
        for u in (a, b):
            for w in adjacency[u]:
                if w not in placed:
                    count[w] += 1
                    if count[w] == 2:
                        queue.append(w)
        steps, extra = [], {}
        while queue:
            v = queue.popleft()
            back = sorted((u for u in adjacency[v] if u in placed), key=placed.get)
            placed[v] = len(placed)
            steps.append((v, back[0], back[1]))
            extra[v] = tuple(back[2:])
            for w in adjacency[v]:
                if w not in placed:
                    count[w] += 1
                    if count[w] == 2:
                        queue.append(w)
                elif w not in back:
                    extra[v] = extra[v] + (w,)  # placed after v became ready: a back edge of v
        if len(placed) == num_nodes:
            return HennebergOrder((a, b), tuple(steps), extra)
    return None


def _side(p, q, v) -> float:
    """Sign of the cross product (q - p) x (v - p): which side of the line p -> q v is on."""
    return float(np.sign((q[0] - p[0]) * (v[1] - p[1]) - (q[1] - p[1]) * (v[0] - p[0])))


def _place(yp, yq, dp2, dq2, side: float):
    """The intersection of the circles |y - yp|^2 = dp2, |y - yq|^2 = dq2 on ``side`` of yp -> yq (arb)."""
    wx, wy = yq[0] - yp[0], yq[1] - yp[1]
    L2 = wx * wx + wy * wy
    a = (dp2 - dq2 + L2) / (2 * L2)
    h2 = dp2 / L2 - a * a
    h = h2.nonnegative_part().sqrt() if h2.contains(0) else h2.sqrt()
    return yp[0] + a * wx - side * h * wy, yp[1] + a * wy + side * h * wx


def exact_templates(x_star) -> tuple[Template, Template]:
    """S (x* itself) and its mirror image (x, -y), exact."""
    pts = [(arb(float(x)), arb(float(y))) for x, y in np.asarray(x_star, dtype=float)]
    return Template("S", (), tuple(pts)), Template("mirror", (), tuple((x, -y) for x, y in pts))


def enumerate_families(x_star, edges, sets, *, distance: bool, max_nodes: int = MAX_NODES,
                       cache=None) -> FamilySearch:
    """The families of the distance (``distance``) or displacement method, with pruning.

    Displacement: S only (x̂_i - x̂_j = x*_i - x*_j on a connected graph is a translate of x*).
    Distance, Henneberg graph: every pattern (S, mirror, flips) searched with pruning; otherwise S and
    the mirror, and ``coverage`` says that other realizations are not covered.
    """
    x_star = np.asarray(x_star, dtype=float)
    n = len(x_star)
    s_template, mirror = exact_templates(x_star)
    if not distance:
        pruned = _prune_exact(s_template, sets)
        return FamilySearch(() if pruned else (s_template,), (pruned,) if pruned else (), None, 0, False,
                            "S (displacement: every solution is a translate of x*)")
    order = henneberg_order(n, edges)
    if order is None:
        kept, pruned = [], []
        for t in (s_template, mirror):
            p = _prune_exact(t, sets)
            (pruned.append(p) if p else kept.append(t))
        return FamilySearch(tuple(kept), tuple(pruned), None, 0, False,
                            "S and mirror only: the graph is not built by Henneberg type-1 steps, so realizations "
                            "of its edge lengths that are not congruent to x* are not covered")
    return _search_patterns(x_star, order, sets, s_template, mirror, max_nodes, cache)


def _prune_exact(t: Template, sets) -> Pruned | None:
    y = t.points_float
    for v in range(1, len(y)):
        hit = _pair_violation(v, y, t.points, sets, range(v))
        if hit is not None:
            return dataclasses.replace(hit, label=t.label, patterns=1)
    return None


def _pair_violation(v, y, arb_points, sets, others, floats=None) -> Pruned | None:
    """The first pair (v, u) whose template distance is provably outside the W_v x W_u range (``floats``:
    ``float_sets(sets)``, computed once by the caller)."""
    others = np.asarray(list(others), dtype=int)
    if not len(others):
        return None
    gap = y[others] - y[v]
    d = np.sqrt((gap * gap).sum(axis=1))  # |y_u - y_v|, as np.linalg.norm computes it
    lo, hi = distance_range_float(floats if floats is not None else float_sets(sets), v, others)
    for k in np.flatnonzero((d < lo - PRUNE_SCREEN) | (d > hi + PRUNE_SCREEN)):
        u = int(others[k])
        dx, dy = arb_points[v][0] - arb_points[u][0], arb_points[v][1] - arb_points[u][1]
        dist = (dx * dx + dy * dy).sqrt()
        alo, ahi = distance_range(sets[v], sets[u])
        if dist < alo or dist > ahi:  # arb comparisons are True only when proved
            return Pruned("", (min(u, v), max(u, v)), float(d[k]), float(lo[k]), float(hi[k]), 1)
    return None


def _subtree_labels(bits, remaining: int, flip_no: int) -> list[tuple[str, int]]:
    """(label, patterns) of a pruned subtree: S or mirror when its prefix is all 0 or all 1, and the
    flips it holds, numbered on from ``flip_no`` in search order ("flip k" or "flips k-l")."""
    out = []
    if not any(bits):
        out.append(("S", 1))
    if all(bits):
        out.append(("mirror", 1))
    flips = 2 ** remaining - (not any(bits)) - all(bits)
    if flips == 1:
        out.append((f"flip {flip_no + 1}", 1))
    elif flips > 1:
        out.append((f"flips {flip_no + 1}-{flip_no + flips}", flips))
    return out


def _first_deviation(bits) -> int:
    """The depth from which the pattern is neither all 0 nor all 1."""
    try:
        return bits.index(1 - bits[0], 1)
    except ValueError:
        return len(bits)


def _search_patterns(x_star, order, sets, s_template, mirror, max_nodes, cache) -> FamilySearch:
    steps = order.steps
    targets = []  # exact squared parent distances and the side of x*
    with precision(256):  # sums of squares of differences of doubles: exact
        for v, p, q in steps:
            dp2 = sum((arb(float(x_star[v, c])) - arb(float(x_star[p, c]))) ** 2 for c in range(2))
            dq2 = sum((arb(float(x_star[v, c])) - arb(float(x_star[q, c]))) ** 2 for c in range(2))
            targets.append((dp2, dq2, _side(x_star[p], x_star[q], x_star[v])))
        mirrored = _mirror_points(x_star, *order.first)
    return _dfs(x_star, order, sets, s_template, mirror, targets, mirrored, max_nodes, cache)


def _mirror_points(x_star, a, b) -> list:
    """x* reflected in the line through x*_a and x*_b (arb; the reflection's coefficients are rational in
    the doubles, so at a high working precision the points are exact or nearly): the all-ones pattern."""
    pa = [arb(float(v)) for v in x_star[a]]
    wx, wy = arb(float(x_star[b, 0])) - pa[0], arb(float(x_star[b, 1])) - pa[1]
    w2 = wx * wx + wy * wy
    c2, s2 = (wx * wx - wy * wy) / w2, 2 * wx * wy / w2
    out = []
    for x, y in x_star:
        dx, dy = arb(float(x)) - pa[0], arb(float(y)) - pa[1]
        out.append((pa[0] + c2 * dx + s2 * dy, pa[1] + s2 * dx - c2 * dy))
    return out


def _dfs(x_star, order, sets, s_template, mirror, targets, mirrored, max_nodes, cache) -> FamilySearch:
    n, steps = len(x_star), order.steps
    a, b = order.first
    y = np.zeros((n, 2))
    pts: list = [None] * n
    for u in (a, b):
        y[u] = x_star[u]
        pts[u] = (arb(float(x_star[u, 0])), arb(float(x_star[u, 1])))
    placed_order = [a, b]
    kept, pruned, nodes, flip_no = [], [], 0, 0
    floats = float_sets(sets)
    exhausted = False
    # Stack of (depth, bit, bits so far); depth = index into steps. inherited[depth]: the poses pinned
    # by the parent node (None: not pinned yet); siblings share it, and a deeper write never outlives
    # the subtree that made it (depth-first order).
    stack = [(0, 1, ()), (0, 0, ())]
    inherited: list = [None] * (len(steps) + 1)
    while stack:
        depth, bit, bits = stack.pop()
        if nodes >= max_nodes:
            exhausted = True
            break
        nodes += 1
        v, p, q = steps[depth]
        dp2, dq2, side = targets[depth]
        del placed_order[2 + depth:]
        sign = side if side != 0 else 1.0
        if side == 0 and bit == 1:
            continue  # x*_v on its parents' line: both sides are the same point
        bits = bits + (bit,)
        if not any(bits):  # the prefix of S: x* itself, exactly
            pts[v] = s_template.points[v]
        elif all(bits):  # the prefix of the mirror: x* reflected in the first edge's line
            pts[v] = mirrored[v]
        else:  # the balls widen a few times per step after the first deviation: a few more bits per step
            with precision(64 + 4 * (depth - _first_deviation(bits) + 1)):
                pts[v] = _place(pts[p], pts[q], dp2, dq2, -sign if bit else sign)
        y[v] = [float(pts[v][0].mid()), float(pts[v][1].mid())]
        remaining = len(steps) - depth - 1
        pinned = inherited[depth]  # (anchor, poses) or None
        hit = _pair_violation(v, y, pts, sets, placed_order, floats) if pinned is None else None
        if hit is None and pinned is None and sets[v].is_circle:
            circles = anchored([u for u in placed_order if sets[u].is_circle] + [v])
            if len(circles) == PIN_ARMS:  # the underactuated arms placed so far pin the pose: a finite set
                poses = pin_poses(sets, pts, circles, cache)
                if poses is not None:
                    for u in placed_order:
                        poses, hit = filter_poses(poses, sets, pts, circles[0], u)
                        if hit is not None:
                            break
                    pinned = (circles[0], poses)
        elif hit is None and pinned is not None:
            poses, hit = filter_poses(pinned[1], sets, pts, pinned[0], v)
            pinned = (pinned[0], poses)
        if hit is None:
            for u in order.extra.get(v, ()):
                dx, dy = pts[v][0] - pts[u][0], pts[v][1] - pts[u][1]
                target = sum((arb(float(x_star[v, c])) - arb(float(x_star[u, c]))) ** 2 for c in range(2))
                if not (dx * dx + dy * dy - target).contains(0):
                    hit = Pruned("", (min(u, v), max(u, v)), float("nan"), float("nan"), float("nan"), 1)
                    break
        if hit is not None:
            for label, count in _subtree_labels(bits, remaining, flip_no):
                pruned.append(dataclasses.replace(hit, label=label, patterns=count))
            flip_no += 2 ** remaining - (not any(bits)) - all(bits)
            continue
        placed_order.append(v)
        if remaining:
            inherited[depth + 1] = pinned
            stack.append((depth + 1, 1, bits))
            stack.append((depth + 1, 0, bits))
            continue
        if not any(bits):
            kept.append(s_template)
        elif all(bits):
            kept.append(mirror)
        else:
            flip_no += 1
            flipped = tuple(sorted(s for (s, _, _), bit_ in zip(steps, bits) if bit_))
            kept.append(Template(f"flip {flip_no}", flipped, tuple(pts)))
    order_key = {"S": 0, "mirror": 1}
    kept.sort(key=lambda t: order_key.get(t.label, 2))
    coverage = ("every realization of the edge lengths (Henneberg type-1 graph: S, mirror and "
                f"2^{len(steps)} - 2 flip patterns, searched with pruning)")
    if exhausted:
        coverage += (f"; the pattern search stopped after {max_nodes} placements: the patterns not reached "
                     "are not covered")
    return FamilySearch(tuple(kept), tuple(pruned), order, nodes, exhausted, coverage)


__all__ = ["FamilySearch", "HennebergOrder", "Template", "enumerate_families", "exact_templates", "henneberg_order"]
