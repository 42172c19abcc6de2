"""The S_W equations of a scenario as interval functions (arb balls), built from the library's own functions.

``interval_equations(scenario)`` calls ``equations.active_end_effectors`` (x̂(q^a), eqs. (32)-(34)) and
``formation.formation_function`` (f_G, eqs. (35)/(36)) on ``pydrake.symbolic`` Variables, lets Drake
differentiate e = f_G(x̂(q^a)) - f_G(x*) symbolically, and compiles e, de/dq^a and x̂ into
``intervals.IntervalTape`` objects. Nothing is written a second time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flexform_drake.analysis import equations
from flexform_drake.analysis.intervals import IntervalTape, ball, require_flint
from flexform_drake.model import formation
from flexform_drake.model.formation import Method
from flexform_drake.scenario.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class IntervalEquations:
    """The S_W equations of one scenario compiled for arb evaluation.

    residual: e(q^a, x*) = f_G(x̂(q^a)) - f_G(x*) on ``edges`` (m outputs); jacobian: de/dq^a (m x n);
    end_effectors: x̂(q^a) (N x 2, m). The tapes' inputs are the n active angles, then x* (2N values,
    fixed at ``x_star``: the scenario's doubles, taken exactly).
    """

    scenario: Scenario
    edges: tuple
    residual: IntervalTape
    jacobian: IntervalTape
    end_effectors: IntervalTape
    x_star: tuple  # arb point balls

    @property
    def num_variables(self) -> int:
        return len(self.end_effectors.variables)

    @property
    def num_equations(self) -> int:
        return len(self.residual.outputs)

    def residual_at(self, q_balls) -> list:
        return self.residual.evaluate(list(q_balls) + list(self.x_star))

    def jacobian_at(self, q_balls) -> list:
        return self.jacobian.evaluate(list(q_balls) + list(self.x_star))


def certified_edges(scenario: Scenario) -> tuple:
    """The edges whose equations are certified: all of them for the distance method; for the
    displacement method a spanning tree (breadth first from manipulator 1, edges kept as oriented in
    the graph). x̂_i - x̂_j = x*_i - x*_j on a tree implies it on every other edge exactly (sum the
    tree equations along the cycle the edge closes), so the two systems have the same solutions."""
    edges = tuple(scenario.graph.edges)
    if scenario.method is not Method.DISPLACEMENT:
        return edges
    reached, tree, frontier = {0}, [], [0]
    while frontier:
        node = frontier.pop(0)
        for i, j in edges:
            if node in (i, j) and (j if i == node else i) not in reached:
                other = j if i == node else i
                reached.add(other)
                tree.append((i, j))
                frontier.append(other)
    return tuple(e for e in edges if e in tree)


def interval_equations(scenario: Scenario) -> IntervalEquations:
    """Builds e(q^a) = f_G(x̂(q^a)) - f_G(x*) (eqs. (35)/(36)), de/dq^a and x̂(q^a) on symbolic
    Variables, with x̂ from ``equations.active_end_effectors`` (eqs. (32)-(34)) and f_G from
    ``formation.formation_function``: the library's functions. x* enters as Variables too, fixed at
    its doubles when evaluated, so f_G(x*) is exact (not the float target, which is rounded)."""
    require_flint()
    from pydrake.symbolic import Expression, Jacobian, Variable

    n, N = equations.num_variables(scenario), scenario.num_manipulators
    q_vars = [Variable(f"qa_{k}") for k in range(n)]
    x_vars = [Variable(f"xstar_{i}_{c}") for i in range(N) for c in "xy"]
    q = np.array([Expression(v) for v in q_vars], dtype=object)
    x_star = np.array([Expression(v) for v in x_vars], dtype=object).reshape(N, 2)
    edges = certified_edges(scenario)
    with np.errstate(invalid="ignore"):  # numpy flags spurious "invalid" after ufuncs on object arrays
        x_hat = equations.active_end_effectors(scenario, q)
        e = (formation.formation_function(scenario.method, x_hat, edges)
             - formation.formation_function(scenario.method, x_star, edges))
        J = Jacobian(np.asarray(e, dtype=object), q_vars)
    inputs = q_vars + x_vars
    return IntervalEquations(scenario, edges, IntervalTape(e, inputs), IntervalTape(J, inputs),
                             IntervalTape(x_hat, q_vars),
                             tuple(ball(float(v), float(v)) for v in np.asarray(scenario.x_star).reshape(-1)))


__all__ = ["IntervalEquations", "certified_edges", "interval_equations"]
