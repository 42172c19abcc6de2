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

import contextlib
import math
from collections.abc import Sequence

import numpy as np

try:  # python-flint is a compiled wheel; without it certification reports why instead of failing deep inside
    from flint import arb, arb_mat, ctx
except ImportError:  # pragma: no cover - exercised by a test that hides the module
    arb = arb_mat = ctx = None

from pydrake.symbolic import Expression, ExpressionKind, Variable

FLINT_MISSING = "certification needs python-flint (arb ball arithmetic): pip install python-flint"


def require_flint() -> None:
    """Raises RuntimeError with a one-line reason when python-flint is not importable."""
    if arb is None:
        raise RuntimeError(FLINT_MISSING)


@contextlib.contextmanager
def precision(bits: int):
    """Run a block with arb's working precision at ``bits`` (sums and products of doubles stay exact)."""
    saved = ctx.prec
    ctx.prec = max(saved, int(bits))
    try:
        yield
    finally:
        ctx.prec = saved


def ball(lo: float, hi: float):
    """The arb ball enclosing the real interval [lo, hi] (floats, taken exactly)."""
    if lo == hi:
        return arb(lo)
    mid = 0.5 * (lo + hi)
    # One rounding in each subtraction: one ulp up bounds the true half-widths.
    return arb(mid, math.nextafter(max(hi - mid, mid - lo), math.inf))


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
        return arb(0).union(u * u).nonnegative_part()  # the union's radius is rounded up: clip at 0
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
    """base^exponent for a non-integer exponent: base must be positive (log is nan otherwise)."""
    return (exponent * base.log()).exp()


# Code templates per expression kind; {0}, {1} are argument slots.
_UNARY = {
    ExpressionKind.Sin: "{0}.sin()", ExpressionKind.Cos: "{0}.cos()", ExpressionKind.Tan: "{0}.tan()",
    ExpressionKind.Exp: "{0}.exp()", ExpressionKind.Log: "{0}.log()", ExpressionKind.Sqrt: "{0}.sqrt()",
    ExpressionKind.Abs: "abs({0})", ExpressionKind.Asin: "{0}.asin()", ExpressionKind.Acos: "{0}.acos()",
    ExpressionKind.Atan: "{0}.atan()", ExpressionKind.Sinh: "{0}.sinh()", ExpressionKind.Cosh: "{0}.cosh()",
    ExpressionKind.Tanh: "{0}.tanh()",
}
_BINARY = {
    ExpressionKind.Div: "{0} / {1}", ExpressionKind.Atan2: "{0}.atan2({1})",
    ExpressionKind.Min: "{0}.min({1})", ExpressionKind.Max: "{0}.max({1})",
}


class IntervalTape:
    """A list of symbolic Expressions compiled for arb evaluation.

    The Expression trees are walked once (memoized on their text, so a shared sub-expression is one
    operation) into straight-line Python code over arb balls, compiled with ``compile``.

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
        self._names: dict[str, str] = {}  # expression text -> local name in the generated code
        self._lines: list[str] = []
        self._namespace: dict = {"_sq": square, "_ipow": integer_power, "_pow": _power}
        self._var_index = {v.get_id(): k for k, v in enumerate(self.variables)}
        flat = [e if isinstance(e, Expression) else Expression(e) for e in np.asarray(expressions, dtype=object).flat]
        outputs = [self._compile(e) for e in flat]
        self.outputs = outputs
        args = ", ".join(f"x{k}" for k in range(len(self.variables)))
        source = "\n".join([f"def _tape({args}):"] + [f"    {line}" for line in self._lines]
                           + [f"    return [{', '.join(outputs)}]"])
        exec(compile(source, "<interval tape>", "exec"), self._namespace)  # code we generated above
        self._fn = self._namespace["_tape"]

    @property
    def num_operations(self) -> int:
        return len(self._lines)

    def _emit(self, key: str, code: str) -> str:
        name = f"t{len(self._lines)}"
        self._lines.append(f"{name} = {code}")
        self._names[key] = name
        return name

    def _compile(self, e: Expression) -> str:
        key = e.to_string()  # 17 significant digits: equal strings are equal trees
        if key in self._names:
            return self._names[key]
        kind = e.get_kind()
        if kind == ExpressionKind.Constant:
            name = f"c{len(self._namespace)}"
            self._namespace[name] = arb(float(e.Evaluate()))  # the double, exactly
            self._names[key] = name
            return name
        if kind == ExpressionKind.Var:
            (v,) = e.GetVariables()
            if v.get_id() not in self._var_index:
                raise ValueError(f"expressions: variable {v.get_name()!r} is not among the inputs")
            self._names[key] = f"x{self._var_index[v.get_id()]}"
            return self._names[key]
        _, args = e.Unapply()
        args = [a if isinstance(a, Expression) else Expression(a) for a in args]
        if kind in (ExpressionKind.Add, ExpressionKind.Mul):
            # Drop the neutral constant Drake puts first in sums (0) and products (1).
            neutral = 0.0 if kind == ExpressionKind.Add else 1.0
            if (len(args) > 1 and args[0].get_kind() == ExpressionKind.Constant
                    and float(args[0].Evaluate()) == neutral):
                args = args[1:]
            names = [self._compile(a) for a in args]
            return self._emit(key, (" + " if kind == ExpressionKind.Add else " * ").join(names))
        if kind == ExpressionKind.Pow:
            base, exponent = args
            if exponent.get_kind() == ExpressionKind.Constant and float(exponent.Evaluate()).is_integer():
                k = int(exponent.Evaluate())
                b = self._compile(base)
                return self._emit(key, f"_sq({b})" if k == 2 else f"_ipow({b}, {k})")
            return self._emit(key, f"_pow({self._compile(base)}, {self._compile(exponent)})")
        if kind in _UNARY:
            return self._emit(key, _UNARY[kind].format(self._compile(args[0])))
        if kind in _BINARY:
            return self._emit(key, _BINARY[kind].format(*[self._compile(a) for a in args]))
        raise ValueError(f"expressions: cannot evaluate a {kind.name} expression in interval arithmetic")

    def evaluate(self, inputs: Sequence) -> list:
        """The outputs (flat list of arb balls) for arb (or float) inputs, one per variable."""
        if len(inputs) != len(self.variables):
            raise ValueError(f"inputs: expected {len(self.variables)} values, got {len(inputs)}")
        return self._fn(*[x if isinstance(x, arb) else arb(float(x)) for x in inputs])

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


__all__ = ["FLINT_MISSING", "IntervalTape", "arb", "ball", "ctx", "integer_power", "lower", "matrix_norm_upper",
           "precision", "require_flint",
           "square", "to_arb_matrix", "upper"]
