"""The formation graph G = (V, E): edges, incidence matrix B, neighbours, rigidity (paper Section 2.2).

Two numberings, never mixed silently: ``FormationGraph(N, edges)`` takes **0-based** node indices
0..N-1 (Python's), while the paper, scenario files, system and port names and every error message
number manipulators **1..N**. ``FormationGraph.from_one_based(N, edges)`` takes the paper's pairs;
``one_based_edges`` gives them back. A 0-based graph that leaves node 0 without an edge while
using node N-1 (the mark of 1-based pairs given to the 0-based constructor) warns.
Edge k = (tail, head) gives b_tail,k = +1 and b_head,k = -1 (eq. (9)).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from flexform_drake import checks


def _num_nodes(num_nodes) -> int:
    if isinstance(num_nodes, bool) or not isinstance(num_nodes, (int, np.integer)) or num_nodes < 2:
        raise ValueError(f"graph: number of nodes must be an integer >= 2, got {checks.show(num_nodes)}")
    if num_nodes > checks.MAX_MANIPULATORS:
        raise ValueError(f"graph: number of nodes must be at most MAX_MANIPULATORS = {checks.MAX_MANIPULATORS}, "
                         f"got {checks.show(num_nodes)}")
    return int(num_nodes)


class FormationGraph:
    """An undirected formation graph with an ordered edge list.

    Args:
        num_nodes: N, the number of manipulators.
        edges: sequence of (tail, head) pairs of **0-based** node indices 0..N-1 (manipulator 1 is
            node 0). For the paper's 1-based pairs use ``FormationGraph.from_one_based``.

    Raises:
        ValueError: on self-loops, repeated edges (in either direction), indices out of range,
            or N < 2.
    """

    def __init__(self, num_nodes: int, edges: Sequence[Sequence[int]]):
        self.num_nodes = _num_nodes(num_nodes)
        checked: list[tuple[int, int]] = []
        seen: set[frozenset[int]] = set()
        for k, edge in enumerate(edges):
            try:
                i, j = (int(v) for v in edge)
                if any(float(v) != int(v) for v in edge):
                    raise ValueError
            except (TypeError, ValueError):
                raise ValueError(f"graph: edge {k + 1} must be a pair of node indices, "
                                 f"got {checks.show(edge)}") from None
            for v in (i, j):
                if not 0 <= v < self.num_nodes:
                    raise ValueError(f"graph: edge {k + 1} ({i}, {j}) names node {v}, but there are {self.num_nodes} "
                                     f"nodes, 0-based 0..{self.num_nodes - 1} (FormationGraph takes 0-based indices; "
                                     "for the paper's 1-based pairs use FormationGraph.from_one_based)")
            if i == j:
                raise ValueError(f"graph: edge {k + 1} is a self-loop on manipulator {i + 1} (0-based node {i})")
            key = frozenset((i, j))
            if key in seen:
                raise ValueError(f"graph: edge {k + 1} ({i + 1}, {j + 1}) is a duplicate "
                                 f"(manipulators numbered from 1; 0-based nodes {i}, {j})")
            seen.add(key)
            checked.append((i, j))
        if not checked:
            raise ValueError("graph: needs at least one edge")
        used = {v for edge in checked for v in edge}
        if 0 not in used and self.num_nodes - 1 in used:
            warnings.warn(f"graph: no edge touches node 0 (manipulator 1) but node {self.num_nodes - 1} is used: "
                          "FormationGraph takes 0-based indices; were these edges 1-based? "
                          "Use FormationGraph.from_one_based for the paper's numbering", UserWarning, stacklevel=2)
        self.edges: tuple[tuple[int, int], ...] = tuple(checked)  # 0-based; one_based_edges for the paper's
        self._incident: list[list[tuple[int, int, int]]] = [[] for _ in range(self.num_nodes)]
        for k, (i, j) in enumerate(self.edges):
            self._incident[i].append((k, j, +1))
            self._incident[j].append((k, i, -1))

    @classmethod
    def from_one_based(cls, num_nodes: int, edges: Sequence[Sequence[int]]) -> "FormationGraph":
        """The graph of the paper's 1-based (tail, head) manipulator pairs, as in scenario files."""
        num_nodes, shifted = _num_nodes(num_nodes), []
        for k, edge in enumerate(edges):
            try:
                pair = tuple(int(v) for v in edge)
                if len(pair) != 2 or any(float(v) != int(v) for v in edge):
                    raise ValueError
            except (TypeError, ValueError):
                raise ValueError(f"graph: edge {k + 1} must be a pair of manipulator numbers, "
                                 f"got {checks.show(edge)}") from None
            for v in pair:
                if not 1 <= v <= num_nodes:
                    raise ValueError(f"graph: edge {k + 1} {pair} names manipulator {v}, but manipulators are "
                                     f"numbered 1..{num_nodes} (from_one_based takes the paper's 1-based numbers)")
            shifted.append((pair[0] - 1, pair[1] - 1))
        return cls(num_nodes, shifted)

    @property
    def one_based_edges(self) -> tuple[tuple[int, int], ...]:
        """The edges as the paper's 1-based (tail, head) manipulator pairs (``edges`` is 0-based)."""
        return tuple((i + 1, j + 1) for i, j in self.edges)

    @classmethod
    def from_incidence(cls, B) -> "FormationGraph":
        """Builds the graph from an N x |E| incidence matrix (each column one +1 and one -1)."""
        try:
            B = np.asarray(B, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("graph: incidence matrix must be numeric") from None
        if B.ndim != 2 or B.shape[0] < 2 or B.shape[1] < 1:
            raise ValueError(f"graph: incidence matrix must be N x |E| with N >= 2, got shape {B.shape}")
        edges = []
        for k in range(B.shape[1]):
            col = B[:, k]
            tails, heads = np.flatnonzero(col == 1.0), np.flatnonzero(col == -1.0)
            if len(tails) != 1 or len(heads) != 1 or np.count_nonzero(col) != 2:
                raise ValueError(f"graph: incidence column {k + 1} must hold exactly one +1 and one -1, "
                                 f"got {col.tolist()}")
            edges.append((int(tails[0]), int(heads[0])))
        return cls(B.shape[0], edges)

    @property
    def num_edges(self) -> int:
        return len(self.edges)

    def incidence_matrix(self) -> np.ndarray:
        """B, N x |E| (eq. (9))."""
        B = np.zeros((self.num_nodes, self.num_edges))
        for k, (i, j) in enumerate(self.edges):
            B[i, k], B[j, k] = 1.0, -1.0
        return B

    def neighbours(self, i: int) -> tuple[int, ...]:
        """N_i: the nodes sharing an edge with node i, in increasing order."""
        return tuple(sorted({j for _, j, _ in self._incident[i]}))

    def incident_edges(self, i: int) -> tuple[tuple[int, int, int], ...]:
        """(k, other, sign) for every edge k touching node i, in edge order; sign = b_ik."""
        return tuple(self._incident[i])

    def is_connected(self) -> bool:
        reached, frontier = {0}, [0]
        while frontier:
            i = frontier.pop()
            for j in self.neighbours(i):
                if j not in reached:
                    reached.add(j)
                    frontier.append(j)
        return len(reached) == self.num_nodes

    def rigidity_matrix(self, x) -> np.ndarray:
        """R(x) = ∂f_G^distance/∂x, |E| x 2N, for positions x of shape (N, 2)."""
        x = np.asarray(x, dtype=float).reshape(self.num_nodes, 2)
        R = np.zeros((self.num_edges, 2 * self.num_nodes))
        for k, (i, j) in enumerate(self.edges):
            z = x[i] - x[j]
            R[k, 2 * i:2 * i + 2] = 2.0 * z
            R[k, 2 * j:2 * j + 2] = -2.0 * z
        return R

    def is_infinitesimally_rigid(self, x, tol: float = 1e-9) -> bool:
        """rank R(x*) = 2N - 3 (Section 2.2); ``tol`` is relative to the largest singular value."""
        R = self.rigidity_matrix(x)
        s = np.linalg.svd(R, compute_uv=False)
        rank = int(np.sum(s > tol * max(s[0], 1.0)))
        return rank == 2 * self.num_nodes - 3

    def __repr__(self) -> str:
        # Evaluates back to an equal graph, and says which numbering its pairs use.
        return f"FormationGraph.from_one_based({self.num_nodes}, {list(self.one_based_edges)})"
