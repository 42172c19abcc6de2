"""The local dimension of S_W at a solution (Remarks 3.1 / 3.2 made computable).

At a regular solution the dimension is n - rank(de/dq^a) (implicit-function theorem); at a
rank-deficient one the rank only bounds it, and ``probe_dimension`` measures it by re-solving
from small perturbations.
"""

from __future__ import annotations

import math

import numpy as np

from flexform_drake.analysis.equations import (
    RANK_RTOL,
    active_end_effectors,
    independent_equations,
    num_variables,
    numerical_rank,
    residual,
    residual_jacobian,
)
from flexform_drake.analysis.program import MultistartProgram, max_abs
from flexform_drake.scenario.scenario import Scenario

RESIDUAL_TOL = 1e-9  # max |e_k| accepted as a solution (m^2 for distance, m for displacement)
# Probing the local dimension at rank-deficient solutions: perturb q^a by PROBE_STEP (rad) in
# 2n random directions, re-solve, and count the directions the x̂ displacements span.
PROBE_STEP = 1e-3
PROBE_ABS = 1e-3 * PROBE_STEP  # m (RMS displacement per probe); below: not a direction of S_W
PROBE_RTOL = 1e-3


def rank_dimension(scenario: Scenario, q_active, rank_rtol: float = RANK_RTOL,
                   independent: int | None = None) -> tuple[int, bool]:
    """(n - rank(de/dq^a), regular) at a solution.

    ``regular`` means rank(de/dq^a) equals the number of independent equations (``independent_equations``):
    then S_W is a manifold of dimension n - rank near the solution (implicit-function theorem) and the
    number is exact; or rank = n (an overdetermined system whose solution is isolated). At any other
    (rank-deficient, singular) solution the number is only an upper bound. ``independent`` may pass
    ``independent_equations(scenario)`` when it is known.
    """
    r = numerical_rank(residual_jacobian(scenario, q_active), rank_rtol)
    n = num_variables(scenario)
    if independent is None:
        independent = independent_equations(scenario)
    return n - r, r == n or r == independent


def probe_dimension(program: "MultistartProgram", q_active, *, residual_tol: float = RESIDUAL_TOL,
                    step: float = PROBE_STEP, seed: int = 0) -> int:
    """Dimension of S_W near a solution, measured: re-solve from q^a + step u_k for 2n random unit
    directions u_k and count the directions the x̂ displacements span (singular values of the
    displacement matrix above PROBE_ABS per probe and PROBE_RTOL relative). Works at singular
    solutions, where the Jacobian rank only bounds the dimension. A probe is kept when its
    max|e| < 100 residual_tol (convergence is slow at folds)."""
    sc = program.scenario
    q0 = np.asarray(q_active, dtype=float)
    x0 = active_end_effectors(sc, q0).reshape(-1)
    rng = np.random.default_rng(seed)
    displacements = []
    for _ in range(2 * len(q0)):
        u = rng.normal(size=len(q0))
        q, _ = program.solve(q0 + step * u / np.linalg.norm(u))
        if max_abs(residual(sc, q)) < 100 * residual_tol:
            displacements.append(active_end_effectors(sc, q).reshape(-1) - x0)
    if not displacements:
        return 0
    sv = np.linalg.svd(np.asarray(displacements), compute_uv=False) / math.sqrt(len(displacements))
    return int(np.sum((sv > PROBE_ABS) & (sv > PROBE_RTOL * sv[0])))


def local_dimension(scenario: Scenario, q_active, *, rank_rtol: float = RANK_RTOL, probe: bool = True,
                    program: "MultistartProgram | None" = None, residual_tol: float = RESIDUAL_TOL) -> int:
    """The dimension of S_W near the solution q^a (0 = isolated): n - rank(de/dq^a) at a regular
    solution, ``probe_dimension`` at a rank-deficient one (unless ``probe`` is False)."""
    dim, source = dimension_at(scenario, q_active, rank_rtol, program if probe else None, residual_tol)
    if source == "rank-bound" and probe:
        dim = probe_dimension(MultistartProgram(scenario), q_active, residual_tol=residual_tol)
    return dim


def dimension_at(scenario, q_active, rank_rtol, program, residual_tol, independent=None) -> tuple[int, str]:
    """(dimension, source): "rank" at a regular solution, else "probe" with a ``program`` to re-solve, else
    "rank-bound" (an upper bound)."""
    dim, regular = rank_dimension(scenario, q_active, rank_rtol, independent)
    if regular:
        return dim, "rank"
    if program is None:
        return dim, "rank-bound"
    return probe_dimension(program, q_active, residual_tol=residual_tol), "probe"
