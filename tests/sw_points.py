"""Points of S_W from the multistart, and "lies in a box on the torus", for the certifier tests."""

import math

from flexform_drake.analysis import equations, program


def multistart_points(scenario, starts=200, seed=0):
    """q^a of every converged start (wrapped), not only one per shape."""
    prog = program.MultistartProgram(scenario)
    out = []
    for q0 in program.random_starts(scenario, starts, seed):
        q, _ = prog.solve(q0)
        if program.max_abs(equations.residual(scenario, q)) < 1e-9:
            out.append(equations.wrap_angles(q))
    return out


def in_box(q, box) -> bool:
    """q (wrapped angles) lies in the (n, 2) box modulo 2 pi in each angle."""
    return all(any(lo <= v + s <= hi for s in (-2 * math.pi, 0.0, 2 * math.pi)) for v, (lo, hi) in zip(q, box))
