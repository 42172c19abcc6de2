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
from typing import TYPE_CHECKING

import numpy as np

from flexform_drake import checks

if TYPE_CHECKING:
    from scipy import sparse

# Up to this many columns (2N: 16 arms) rigidity is decided by a dense SVD; above it, by the sparse test
# (a sparse LU and a few Lanczos steps: linear in N for strips and other banded graphs, where the
# SVD is cubic).
DENSE_RIGIDITY_COLUMNS = 32
RIGIDITY_SOLVERS = ("auto", "dense", "sparse")


def _num_nodes(num_nodes) -> int:
    return checks.integer("num_nodes", num_nodes, low=2, high=checks.MAX_MANIPULATORS)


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
                raise ValueError(f"edges: edge {k + 1} must be a pair of node indices, "
                                 f"got {checks.show(edge)}") from None
            for v in (i, j):
                if not 0 <= v < self.num_nodes:
                    raise ValueError(f"edges: edge {k + 1} ({i}, {j}) names node {v}, but there are {self.num_nodes} "
                                     f"nodes, 0-based 0..{self.num_nodes - 1} (FormationGraph takes 0-based indices; "
                                     "for the paper's 1-based pairs use FormationGraph.from_one_based)")
            if i == j:
                raise ValueError(f"edges: edge {k + 1} is a self-loop on manipulator {i + 1} (0-based node {i})")
            key = frozenset((i, j))
            if key in seen:
                raise ValueError(f"edges: edge {k + 1} ({i + 1}, {j + 1}) is a duplicate "
                                 f"(manipulators numbered from 1; 0-based nodes {i}, {j})")
            seen.add(key)
            checked.append((i, j))
        if not checked:
            raise ValueError("edges: needs at least one edge, got none")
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
        self._neighbours = tuple(tuple(sorted({j for _, j, _ in incident})) for incident in self._incident)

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
                raise ValueError(f"edges: edge {k + 1} must be a pair of manipulator numbers, "
                                 f"got {checks.show(edge)}") from None
            for v in pair:
                if not 1 <= v <= num_nodes:
                    raise ValueError(f"edges: edge {k + 1} {pair} names manipulator {v}, but manipulators are "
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
            raise ValueError(f"B: the incidence matrix must be numeric, got {checks.show(B)}") from None
        if B.ndim != 2 or B.shape[0] < 2 or B.shape[1] < 1:
            raise ValueError(f"B: the incidence matrix must be N x |E| with N >= 2, got shape {B.shape}")
        edges = []
        for k in range(B.shape[1]):
            col = B[:, k]
            tails, heads = np.flatnonzero(col == 1.0), np.flatnonzero(col == -1.0)
            if len(tails) != 1 or len(heads) != 1 or np.count_nonzero(col) != 2:
                raise ValueError(f"B: incidence column {k + 1} must hold exactly one +1 and one -1, "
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
        return self._neighbours[i]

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

    def _rigidity_entries(self, x) -> tuple:
        """R(x)'s nonzero entries (values, (rows, columns)): row k holds 2 z_k at node tail's columns
        and -2 z_k at head's."""
        x = np.asarray(x, dtype=float).reshape(self.num_nodes, 2)
        edges = np.array(self.edges, dtype=int).reshape(-1, 2)
        z = 2.0 * (x[edges[:, 0]] - x[edges[:, 1]])
        rows = np.repeat(np.arange(self.num_edges), 4)
        cols = np.stack([2 * edges[:, 0], 2 * edges[:, 0] + 1, 2 * edges[:, 1], 2 * edges[:, 1] + 1], axis=1)
        return np.concatenate([z, -z], axis=1).reshape(-1), (rows, cols.reshape(-1))

    def rigidity_matrix(self, x) -> np.ndarray:
        """R(x) = ∂f_G^distance/∂x, |E| x 2N, for positions x of shape (N, 2)."""
        values, (rows, cols) = self._rigidity_entries(x)
        R = np.zeros((self.num_edges, 2 * self.num_nodes))
        R[rows, cols] = values  # the entries of one row are in distinct columns (no self-loops)
        return R

    def sparse_rigidity_matrix(self, x) -> sparse.csr_matrix:
        """R(x) as a scipy sparse matrix (scipy.sparse is loaded here: only large teams need it)."""
        from scipy import sparse

        return sparse.csr_matrix(self._rigidity_entries(x), shape=(self.num_edges, 2 * self.num_nodes))

    def is_infinitesimally_rigid(self, x, tol: float = 1e-9, *, solver: str = "auto") -> bool:
        """rank R(x*) = 2N - 3 (Section 2.2): R's singular values but the three of the rigid motions
        exceed ``tol`` times the largest (at least 1).

        ``solver``: "dense" (an SVD), "sparse" (``sparse_rank_deficient``) or "auto" (dense up to
        DENSE_RIGIDITY_COLUMNS columns 2N).
        """
        solver = checks.choice("solver", solver, RIGIDITY_SOLVERS)
        if self.num_edges < 2 * self.num_nodes - 3:
            return False  # rank R <= |E|
        if solver == "dense" or (solver == "auto" and 2 * self.num_nodes <= DENSE_RIGIDITY_COLUMNS):
            s = np.linalg.svd(self.rigidity_matrix(x), compute_uv=False)
            rank = int(np.sum(s > tol * max(s[0], 1.0)))
            return rank == 2 * self.num_nodes - 3
        return not sparse_rank_deficient(self.sparse_rigidity_matrix(x), np.asarray(x, dtype=float), tol)

    def __repr__(self) -> str:
        # Evaluates back to an equal graph, and says which numbering its pairs use.
        return f"FormationGraph.from_one_based({self.num_nodes}, {list(self.one_based_edges)})"


def _rigid_motions(x: np.ndarray) -> np.ndarray | None:
    """Orthonormal columns (2N, 3) spanning the planar rigid motions at positions x (N, 2): the two
    translations and the rotation about the centroid; None if all points coincide."""
    n = len(x)
    c = x - x.mean(axis=0)
    rotation = np.stack([-c[:, 1], c[:, 0]], axis=1).reshape(-1)
    norm = float(np.linalg.norm(rotation))
    if norm <= 1e-12 * max(1.0, float(np.max(np.abs(x)))):
        return None
    tx, ty = np.tile([1.0, 0.0], n), np.tile([0.0, 1.0], n)
    return np.stack([tx / np.sqrt(n), ty / np.sqrt(n), rotation / norm], axis=1)


def sparse_rank_deficient(R: sparse.spmatrix, x: np.ndarray, tol: float) -> bool:
    """Whether R (|E| x 2N, a rigidity matrix at positions x) has a singular value <= t = tol·max(σ_max, 1)
    besides the three of the rigid motions.

    R is read through the augmented system K = [[t I, R], [Rᵀ, 0]] (sparse, quasi-definite after
    a small shift): a singular value s of R gives the eigenvalues (t ± sqrt(t² + 4 s²)) / 2, a null
    vector v the eigenvalue 0 (eigenvector [0; v]), a left null vector the eigenvalue t. The rigid
    motions T are null vectors that every framework has; they are projected out. Then s <= t
    exactly when K has another eigenvalue in (-0.62 t, t/2), and that eigenvalue is the one
    nearest the shift 0.05 t: shift-invert Lanczos with a sparse LU of K - 0.05 t I finds it to
    about 1e-16 σ_max, since the singular values are not squared (as they are in RᵀR).
    """
    from scipy import sparse  # only large teams come here
    from scipy.sparse import linalg as sparse_linalg

    motions = _rigid_motions(x.reshape(-1, 2))
    if motions is None:
        return True  # every point in one place: R = 0
    m, n = R.shape
    normal = (R.T @ R).tocsc()
    sigma_max = float(np.sqrt(sparse_linalg.eigsh(normal, k=1, which="LA", tol=1e-3, return_eigenvectors=False)[0]))
    t = tol * max(sigma_max, 1.0)
    K = sparse.bmat([[t * sparse.identity(m), R], [R.T, None]], format="csc")
    shift = 0.05 * t
    solve = sparse_linalg.splu((K - shift * sparse.identity(m + n, format="csc")).tocsc()).solve
    known = np.vstack([np.zeros((m, 3)), motions])  # the rigid motions [0; T], orthonormal

    def project(v):
        return v - known @ (known.T @ v)

    inverse = sparse_linalg.LinearOperator((m + n, m + n), matvec=lambda v: project(solve(project(v))),
                                           dtype=float)
    mu = float(sparse_linalg.eigsh(inverse, k=1, which="LM", return_eigenvectors=False)[0])
    nearest = shift + 1.0 / mu
    if nearest >= 0.5 * t:
        return False  # the left null space (t) or the + branch of a singular value: nothing small
    s = np.sqrt(max(nearest * nearest - t * nearest, 0.0))  # invert λ² - t λ = s²
    return bool(s <= t)
