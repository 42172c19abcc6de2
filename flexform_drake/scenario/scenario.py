"""A formation scenario as plain data (the paper's Cases 1-4 are in ``scenario.paper``).

A Scenario holds everything needed to build and simulate a diagram: the manipulators
(kind, base, beta, parameters, q(0), q̇(0)), the formation graph, the desired shape (x* or
edge lengths), the method, the gains and the simulation settings. It is validated on
construction, so a diagram is never built from an inconsistent scenario.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from flexform_drake import checks
from flexform_drake.model.formation import Method, edge_target
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Kind, Manipulator
from flexform_drake.scenario.disturbances import Disturbances, as_disturbances


def realize_edge_lengths(graph: FormationGraph, lengths: np.ndarray, seed: int = 0) -> np.ndarray:
    """Positions x* (N, 2) whose edge lengths are ``lengths``; raises if none is found."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(seed)
    best = None
    for _ in range(20):
        x0 = rng.uniform(-1, 1, 2 * graph.num_nodes) * float(np.max(lengths))
        sol = least_squares(
            lambda x: np.array([np.sum((x[2 * i:2 * i + 2] - x[2 * j:2 * j + 2]) ** 2) for i, j in graph.edges])
            - lengths**2, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        if best is None or sol.cost < best.cost:
            best = sol
        if sol.cost < 1e-20 and graph.is_infinitesimally_rigid(sol.x.reshape(-1, 2)):
            break
    if best.cost > 1e-16 * max(1.0, float(np.max(lengths)) ** 4):
        raise ValueError("edge_lengths: no planar framework has these edge lengths")
    return best.x.reshape(-1, 2)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A team of manipulators, its formation graph, the desired shape and the controller gains.

    Args:
        manipulators: one Manipulator per node (0-based order = paper's 1..N).
        graph: FormationGraph over the manipulators.
        method: Method.DISTANCE or Method.DISPLACEMENT (or their names).
        x_star: desired end-effector positions x* (N, 2), m. For the distance method,
            ``edge_lengths`` (|E|, m) may be given instead.
        k_s: virtual spring stiffness per edge (one value or |E| values), k_S of eq. (25).
        k_d: damping gain per manipulator (one value or N values), k_D of eq. (27).
        duration: simulated time (s), at most ``checks.MAX_DURATION``. accuracy: integrator accuracy
            (relative) in [``checks.MIN_ACCURACY``, 1); None: the integrator's default (see
            ``simulation.default_accuracy``). Gains are at most ``checks.MAX_GAIN``, positions and
            lengths at most ``checks.MAX_POSITION`` m.
        name: a label used in file names and plots.
        disturbances: optional ``Disturbances`` (friction, model mismatch, camera noise, rate and
            delay, torque saturation) or a plain mapping of its fields; None: the paper's ideal loop.

    Raises:
        ValueError: one line naming the bad field, when any part is inconsistent.
    """

    manipulators: tuple[Manipulator, ...]
    graph: FormationGraph
    method: Method = Method.DISTANCE
    x_star: np.ndarray | None = None
    edge_lengths: np.ndarray | None = None
    k_s: np.ndarray | float = 0.5
    k_d: np.ndarray | float = 0.4
    duration: float = 100.0
    accuracy: float | None = None
    name: str = "scenario"
    disturbances: Disturbances | None = None

    def __post_init__(self):
        manipulators = tuple(self.manipulators)
        if not manipulators or not all(isinstance(m, Manipulator) for m in manipulators):
            raise ValueError("manipulators: expected a non-empty list of Manipulator")
        if len(manipulators) > checks.MAX_MANIPULATORS:
            raise ValueError(f"manipulators: at most MAX_MANIPULATORS = {checks.MAX_MANIPULATORS}, "
                             f"got {len(manipulators)}")
        if not isinstance(self.name, str) or not self.name.strip() or len(self.name) > 200:
            raise checks.CheckTypeError(f"name: expected a non-empty string (at most 200 characters), "
                                        f"got {checks.show(self.name)}")
        object.__setattr__(self, "manipulators", manipulators)
        checks.instance("graph", self.graph, FormationGraph, "FormationGraph")
        n = len(manipulators)
        if self.graph.num_nodes != n:
            raise ValueError(f"graph: has {self.graph.num_nodes} nodes but there are {n} manipulators")
        method = Method.parse(self.method)
        object.__setattr__(self, "method", method)
        if self.x_star is not None:
            try:
                x_star = np.asarray(self.x_star, dtype=float)
            except OverflowError:
                raise ValueError(f"x_star: must be finite, got {checks.show(self.x_star)}") from None
            except (TypeError, ValueError):
                raise ValueError(f"x_star: expected {n} positions [x, y], got {checks.show(self.x_star)}") from None
            if x_star.shape not in ((n, 2), (2 * n,)):
                raise ValueError(f"x_star: expected {n} positions [x, y], got shape {x_star.shape}")
            x_star = checks.vector("x_star", x_star, high=checks.MAX_POSITION, unit="m").reshape(n, 2)
            if self.edge_lengths is not None:
                raise ValueError("edge_lengths: give either x_star or edge_lengths, not both")
        elif self.edge_lengths is not None:
            if method is Method.DISPLACEMENT:
                raise ValueError("edge_lengths: the displacement method needs x_star (positions), "
                                 "edge lengths do not fix the displacements")
            lengths = checks.positive_array("edge_lengths", self.edge_lengths, self.graph.num_edges,
                                            high=checks.MAX_POSITION, unit="m")
            object.__setattr__(self, "edge_lengths", lengths)
            x_star = realize_edge_lengths(self.graph, lengths)
        else:
            raise ValueError("x_star: the desired shape is missing (give x_star or edge_lengths)")
        object.__setattr__(self, "x_star", x_star)
        if method is Method.DISTANCE and not self.graph.is_infinitesimally_rigid(x_star):
            raise ValueError(f"graph: the framework (G, x*) is not infinitesimally rigid "
                             f"(rank R(x*) < 2N-3 = {2 * n - 3}); the distance method needs it")
        if method is Method.DISPLACEMENT and not self.graph.is_connected():
            raise ValueError("graph: is not connected; the displacement method needs a connected graph")
        if method is Method.DISTANCE:
            lengths = np.array([np.linalg.norm(x_star[i] - x_star[j]) for i, j in self.graph.edges])
            if np.any(lengths < 1e-9):
                raise ValueError("x_star: two neighbours share one desired position (zero edge length)")
        num_edges = self.graph.num_edges
        object.__setattr__(self, "k_s", checks.positive_array("k_s", self.k_s, num_edges, high=checks.MAX_GAIN))
        object.__setattr__(self, "k_d", checks.positive_array("k_d", self.k_d, n, high=checks.MAX_GAIN))
        object.__setattr__(self, "duration", checks.duration(self.duration))
        object.__setattr__(self, "accuracy", checks.accuracy(self.accuracy))
        object.__setattr__(self, "disturbances", as_disturbances(self.disturbances))

    @property
    def num_manipulators(self) -> int:
        return len(self.manipulators)

    @functools.cached_property
    def target(self) -> np.ndarray:
        """f_G(x*) per edge, shape (|E|, p)."""
        return edge_target(self.method, self.x_star, self.graph.edges)

    @functools.cached_property
    def desired_lengths(self) -> np.ndarray:
        """||x*_i - x*_j|| per edge (m)."""
        return np.array([np.linalg.norm(self.x_star[i] - self.x_star[j]) for i, j in self.graph.edges])

    @property
    def num_underactuated(self) -> int:
        return sum(m.kind is not Kind.FULLY_ACTUATED for m in self.manipulators)

    @property
    def initial_state(self) -> np.ndarray:
        """(q_i, q̇_i) stacked over manipulators, size 4N."""
        return np.concatenate([m.initial_state for m in self.manipulators])

    def replace(self, **changes) -> "Scenario":
        """A copy with ``changes`` (Scenario fields) applied and validated again."""
        fields = [f.name for f in dataclasses.fields(self)]
        for key in changes:
            if key not in fields:
                raise checks.CheckTypeError(str(checks.unknown_key("Scenario.replace", key, fields)))
        return dataclasses.replace(self, **changes)


def scenario_differences(a: Scenario, b: Scenario) -> list[str]:
    """Names of the Scenario fields in which ``a`` and ``b`` differ (empty: equal field by field).

    Arrays are compared exactly; manipulators field by field (``manipulators[2].q0``, 1-based).
    """
    diffs = []
    if len(a.manipulators) != len(b.manipulators):
        diffs.append("manipulators")
    else:
        for k, (ma, mb) in enumerate(zip(a.manipulators, b.manipulators, strict=True)):
            for f in dataclasses.fields(Manipulator):
                va, vb = getattr(ma, f.name), getattr(mb, f.name)
                same = np.array_equal(va, vb) if isinstance(va, np.ndarray) else va == vb
                if not same:
                    diffs.append(f"manipulators[{k + 1}].{f.name}")
    if a.graph.num_nodes != b.graph.num_nodes or a.graph.edges != b.graph.edges:
        diffs.append("graph")
    for f in dataclasses.fields(Scenario):
        if f.name in ("manipulators", "graph"):
            continue
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            same = va is None and vb is None or (va is not None and vb is not None and np.array_equal(va, vb))
        else:
            same = va == vb
        if not same:
            diffs.append(f.name)
    return diffs
