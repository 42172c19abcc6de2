"""Tightening a root box (``boxsearch.tighten``): the enclosure of the one zero ends tight even where the
Krawczyk operator barely contracts the box and neither half of it can be excluded."""

import numpy as np

from flexform_drake.analysis import boxsearch
from flexform_drake.analysis.intervals import ball


class _Bent:
    """e = (a x² + y - b, x - a y² + xy/4), with its Jacobian, as arb balls."""

    num_equations = 2

    def __init__(self, a, b):
        self.a, self.b = a, b

    def residual_at(self, q):
        x, y = q
        return [self.a * x * x + y - self.b, x - self.a * y * y + 0.25 * x * y]

    def jacobian_at(self, q):
        x, y = q
        return [2 * self.a * x, ball(1.0, 1.0), 1 + 0.25 * y, -2 * self.a * y + 0.25 * x]


A, B = 1.7607574645490969, 0.5273961137149222
# A root box of e (K(X) inside X) on which K(X) ∩ X keeps over 90 % of the width and a halving
# excludes neither half (found by a random search over such systems).
LO = np.array([-0.001251246096771963, 0.14581510397208758])
HI = np.array([0.5258152226527046, 0.6528771240637221])


def _newton_root():
    x = 0.5 * (LO + HI)
    for _ in range(30):
        J = np.array([[2 * A * x[0], 1.0], [1 + 0.25 * x[1], -2 * A * x[1] + 0.25 * x[0]]])
        F = np.array([A * x[0] ** 2 + x[1] - B, x[0] - A * x[1] ** 2 + 0.25 * x[0] * x[1]])
        x = x - np.linalg.solve(J, F)
    return x


def test_a_stalled_root_box_is_tightened_around_its_zero():
    system = boxsearch.System(_Bent(A, B), 2)
    K = boxsearch.krawczyk(system, LO, HI)
    widths = [float(v.upper()) - float(v.lower()) for v in K]
    assert min(HI[j] - LO[j] - widths[j] for j in range(2)) > 0  # a root box ...
    assert np.max(np.minimum(HI, [float(v.upper()) for v in K]) - np.maximum(LO, [float(v.lower()) for v in K])) \
        >= 0.9 * np.max(HI - LO)  # ... that Krawczyk barely contracts
    enclosure = boxsearch.tighten(system, LO, HI)
    root = _newton_root()
    assert np.max(enclosure[:, 1] - enclosure[:, 0]) < 1e-12
    assert np.all((enclosure[:, 0] <= root) & (root <= enclosure[:, 1]))


def test_no_newton_box_is_taken_for_an_over_determined_system():
    class Three(_Bent):
        num_equations = 3

        def residual_at(self, q):
            return super().residual_at(q) + [q[0] - q[0]]

        def jacobian_at(self, q):
            return super().jacobian_at(q) + [ball(0.0, 0.0), ball(0.0, 0.0)]

    assert boxsearch._around_newton_point(boxsearch.System(Three(A, B), 2), LO, HI) is None
