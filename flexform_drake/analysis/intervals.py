"""Rigorous interval evaluation of ``pydrake.symbolic`` expressions in arb balls (python-flint).

The S_W equations are written once, in ``analysis.equations``, for float, AutoDiff and symbolic
scalars. ``IntervalTape`` compiles the symbolic ``Expression`` trees that those same functions
build on ``symbolic.Variable`` inputs into a flat list of operations (a memoized walk: a
sub-expression met twice is computed once), and evaluates it on arb balls: every result encloses
the exact value of the expression for every input inside the input balls (FLINT's arb library
rounds outwards and bounds every error, including those of sin and cos).

What is certified is therefore the Expression as Drake holds it, with its double constants taken
exactly (e.g. 0.3 is the double 0.29999999999999998889..., and Drake folds L1 + L2 = 0.3 + 0.5
of an AP arm into the double 0.8000000000000000444).

The powers x^2 (and any even power) are evaluated as tight squares: a ball containing 0 gives
[0, max|x|^2], not the [-r^2, r^2]-type overestimate of x * x.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

try:  # python-flint is a compiled wheel; without it certification reports why instead of failing deep inside
    from flint import arb, arb_mat
except ImportError:  # pragma: no cover - exercised by a test that hides the module
    arb = arb_mat = None

from pydrake.symbolic import Expression, ExpressionKind, Variable

FLINT_MISSING = "certification needs python-flint (arb ball arithmetic): pip install python-flint"


def require_flint() -> None:
    """Raises RuntimeError with a one-line reason when python-flint is not importable."""
    if arb is None:
        raise RuntimeError(FLINT_MISSING)


def ball(lo: float, hi: float):
    """The arb ball enclosing the real interval [lo, hi] (floats, taken exactly)."""
    return arb(lo) if lo == hi else arb(lo).union(arb(hi))


def lower(x) -> float:
    """A float <= every point of the ball x (rounded down)."""
    return math.nextafter(float(x.lower()), -math.inf)


def upper(x) -> float:
    """A float >= every point of the ball x (rounded up)."""
    return math.nextafter(float(x.upper()), math.inf)


def square(x):
    """Tight enclosure of x^2: [0, max|x|^2] for a ball containing 0."""
    if x.contains(0):
        u = x.abs_upper()
        return arb(0).union(u * u)
    return x * x


def integer_power(x, k: int):
    """x^k for an integer k, tight for even k (through ``square``)."""
    if k < 0:
        return 1 / integer_power(x, -k)
    if k == 0:
        return arb(1)
    if k == 1:
        return x
    half = integer_power(x, k // 2)
    out = square(half)
    return out * x if k % 2 else out


def _power(base, exponent):
    if exponent.is_exact() and exponent.is_integer():
        return integer_power(base, int(exponent.unique_fmpz()))
    return (exponent * base.log()).exp()  # non-integer powers: base must be positive (log is nan otherwise)


def _sum(*xs):
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


def _product(*xs):
    out = xs[0]
    for x in xs[1:]:
        out = out * x
    return out


_UNARY = {
    ExpressionKind.Sin: lambda x: x.sin(), ExpressionKind.Cos: lambda x: x.cos(),
    ExpressionKind.Tan: lambda x: x.tan(), ExpressionKind.Exp: lambda x: x.exp(),
    ExpressionKind.Log: lambda x: x.log(), ExpressionKind.Sqrt: lambda x: x.sqrt(),
    ExpressionKind.Abs: lambda x: abs(x), ExpressionKind.Asin: lambda x: x.asin(),
    ExpressionKind.Acos: lambda x: x.acos(), ExpressionKind.Atan: lambda x: x.atan(),
    ExpressionKind.Sinh: lambda x: x.sinh(), ExpressionKind.Cosh: lambda x: x.cosh(),
    ExpressionKind.Tanh: lambda x: x.tanh(),
}
_BINARY = {
    ExpressionKind.Div: lambda a, b: a / b,
    ExpressionKind.Pow: _power,
    ExpressionKind.Atan2: lambda y, x: y.atan2(x),
    ExpressionKind.Min: lambda a, b: a.min(b),
    ExpressionKind.Max: lambda a, b: a.max(b),
}


class IntervalTape:
    """A list of symbolic Expressions compiled for arb evaluation.

    Args:
        expressions: the outputs (any shape; flattened in C order).
        variables: the inputs, in the order ``evaluate`` takes them.

    Raises:
        ValueError: an expression uses a variable not in ``variables`` or a kind that has no
            interval counterpart here (ceil, floor, if-then-else, uninterpreted functions).
    """

    def __init__(self, expressions, variables: Sequence[Variable]):
        require_flint()
        self.variables = tuple(variables)
        self.shape = np.shape(expressions)
        self._slots: dict[str, int] = {}
        self._ops: list[tuple] = []  # (function, argument slots); the result goes to the next slot
        self._constants: list = []  # slot -> arb for constant slots, filled on first use
        index = {v.get_id(): k for k, v in enumerate(self.variables)}
        self._num_inputs = len(self.variables)
        self._var_index = index
        flat = [e if isinstance(e, Expression) else Expression(e) for e in np.asarray(expressions, dtype=object).flat]
        self.outputs = [self._compile(e) for e in flat]

    @property
    def num_operations(self) -> int:
        return len(self._ops)

    def _new_slot(self, key: str, op: tuple) -> int:
        self._ops.append(op)
        slot = self._num_inputs + len(self._ops) - 1
        self._slots[key] = slot
        return slot

    def _compile(self, e: Expression) -> int:
        key = e.to_string()  # 17 significant digits: equal strings are equal trees
        if key in self._slots:
            return self._slots[key]
        kind = e.get_kind()
        if kind == ExpressionKind.Constant:
            return self._new_slot(key, ("const", arb(float(e.Evaluate()))))
        if kind == ExpressionKind.Var:
            (v,) = e.GetVariables()
            if v.get_id() not in self._var_index:
                raise ValueError(f"expressions: variable {v.get_name()!r} is not among the inputs")
            self._slots[key] = self._var_index[v.get_id()]
            return self._slots[key]
        _, args = e.Unapply()
        args = [a if isinstance(a, Expression) else Expression(a) for a in args]
        if kind == ExpressionKind.Add:
            fn = _sum
        elif kind == ExpressionKind.Mul:
            fn = _product
        elif kind in _UNARY:
            fn = _UNARY[kind]
        elif kind in _BINARY:
            fn = _BINARY[kind]
        else:
            raise ValueError(f"expressions: cannot evaluate a {kind.name} expression in interval arithmetic")
        # Drop the neutral constant Drake puts first in sums (0) and products (1).
        if kind in (ExpressionKind.Add, ExpressionKind.Mul) and args[0].get_kind() == ExpressionKind.Constant:
            neutral = 0.0 if kind == ExpressionKind.Add else 1.0
            if float(args[0].Evaluate()) == neutral and len(args) > 1:
                args = args[1:]
        slots = tuple(self._compile(a) for a in args)
        return self._new_slot(key, (fn, slots))

    def evaluate(self, inputs: Sequence) -> list:
        """The outputs (flat list of arb balls) for arb (or float) inputs, one per variable."""
        if len(inputs) != self._num_inputs:
            raise ValueError(f"inputs: expected {self._num_inputs} values, got {len(inputs)}")
        slots = [x if isinstance(x, arb) else arb(float(x)) for x in inputs]
        append = slots.append
        for fn, args in self._ops:
            if fn == "const":
                append(args)
            else:
                append(fn(*[slots[a] for a in args]))
        return [slots[k] for k in self.outputs]

    def evaluate_float(self, inputs: Sequence[float]) -> np.ndarray:
        """The outputs at a point, as floats (the balls' midpoints), in the expressions' shape."""
        return np.array([float(v.mid()) for v in self.evaluate([arb(float(x)) for x in inputs])]).reshape(self.shape)


def to_arb_matrix(values: Sequence, rows: int, cols: int):
    """A flat list of arb balls as an arb_mat of the given size."""
    return arb_mat([[values[r * cols + c] for c in range(cols)] for r in range(rows)])


def matrix_norm_upper(M) -> float:
    """An upper bound of the infinity norm (max row sum of |entries|) of an arb_mat."""
    worst = 0.0
    for r in range(M.nrows()):
        s = arb(0)
        for c in range(M.ncols()):
            s += M[r, c].abs_upper()
        worst = max(worst, upper(s))
    return worst


__all__ = ["FLINT_MISSING", "IntervalTape", "ball", "integer_power", "lower", "matrix_norm_upper", "require_flint",
           "square", "to_arb_matrix", "upper"]
