"""C source from ``pydrake.symbolic`` expressions, each distinct subexpression computed once.

``drake::symbolic::CodeGen`` is not bound in Python, so this module walks ``Expression`` trees
itself (``get_kind`` / ``Unapply``) and writes one ``const double`` temporary per distinct node
(hash-consing on the node's operation and its operands' names: a subexpression that occurs twice,
in one expression or in several, is named once). Drake evaluates products through ``pow``;
integer powers are written as products (``x*x`` for ``pow(x, 2)``), which rounds the same way.

``Emitter`` writes the statements of one C function (and, by reverse mode over its records, the
gradient of a value); ``kernel`` writes a whole function for the expressions of one
SymbolicVectorSystem leaf (outputs and/or state derivatives from its state and input vectors).
Nothing here knows about formations: the expressions come from the leaves and the library's U.
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np
from pydrake.symbolic import Expression, ExpressionKind, Variable

_UNARY = {
    ExpressionKind.Sin: "sin", ExpressionKind.Cos: "cos", ExpressionKind.Tan: "tan",
    ExpressionKind.Asin: "asin", ExpressionKind.Acos: "acos", ExpressionKind.Atan: "atan",
    ExpressionKind.Sinh: "sinh", ExpressionKind.Cosh: "cosh", ExpressionKind.Tanh: "tanh",
    ExpressionKind.Exp: "exp", ExpressionKind.Log: "log", ExpressionKind.Sqrt: "sqrt",
    ExpressionKind.Abs: "fabs", ExpressionKind.Ceil: "ceil", ExpressionKind.Floor: "floor",
}
_BINARY = {ExpressionKind.Atan2: "atan2", ExpressionKind.Min: "fmin", ExpressionKind.Max: "fmax"}
_ADD, _MUL, _DIV, _POW = ExpressionKind.Add, ExpressionKind.Mul, ExpressionKind.Div, ExpressionKind.Pow
_VAR, _CONSTANT = ExpressionKind.Var, ExpressionKind.Constant


class UnsupportedExpression(ValueError):
    """An expression kind the generator does not write (if-then-else, uninterpreted functions, NaN)."""


def literal(value: float) -> str:
    """A C literal that parses back to exactly ``value`` (shortest round-trip repr)."""
    value = float(value)
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    text = repr(value)
    return f"({text})" if value < 0 else text


def _power(base: str, exponent: float) -> str:
    """``base`` to a constant power, integer powers (|n| <= 4) as products."""
    if exponent == int(exponent) and 1 <= abs(exponent) <= 4:
        product = "*".join([base] * int(abs(exponent)))
        return product if exponent > 0 else f"1.0/({product})"
    if exponent == 0.5:
        return f"sqrt({base})"
    return f"pow({base}, {literal(exponent)})"


class Emitter:
    """Writes C statements for expressions; each distinct node becomes one temporary.

    Args:
        names: variable id (``Variable.get_id()``) -> C expression reading it (e.g. ``"s[2]"``).
        prefix: name prefix of the temporaries.

    ``records`` keeps (temporary, kind, operands, constant exponent) for ``gradient``.
    """

    def __init__(self, names: dict[int, str], prefix: str = "t"):
        self.names = names
        self.prefix = prefix
        self.lines: list[str] = []
        self.records: list[tuple] = []
        self._memo: dict[tuple, str] = {}

    def _temp(self, key: tuple, code: str, operands, exponent=None) -> str:
        name = self._memo.get(key)
        if name is None:
            name = f"{self.prefix}{len(self._memo)}"
            self._memo[key] = name
            self.lines.append(f"const double {name} = {code};")
            self.records.append((name, key[0], operands, exponent))
        return name

    def __call__(self, e) -> str:
        """The C operand (a temporary, a variable or a constant) holding the value of ``e``."""
        if isinstance(e, Variable):
            return self._variable(e)
        if isinstance(e, (float, int, np.floating, np.integer)):
            return self._constant(float(e))
        return self._node(e)

    def _variable(self, v: Variable) -> str:
        name = self.names.get(v.get_id())
        if name is None:
            raise UnsupportedExpression(f"variable {v.get_name()!r} is neither a state nor an input")
        return name

    def _constant(self, value: float) -> str:
        return literal(value)

    def _node(self, e: Expression) -> str:
        kind = e.get_kind()
        _, args = e.Unapply()
        if kind == _VAR:
            return self._variable(args[0])
        if kind == _CONSTANT:
            return self._constant(args[0])
        if kind == _ADD:  # constant + Σ terms, summed in Drake's order
            terms = [self._node(t) for t in args[1:]]
            if args[0] != 0.0:
                terms.insert(0, self._constant(args[0]))
            return self._temp((kind, *terms), " + ".join(terms), terms)
        if kind == _MUL:  # constant * Π factors
            factors = [self._node(f) for f in args[1:]]
            if args[0] != 1.0:
                factors.insert(0, self._constant(args[0]))
            return self._temp((kind, *factors), " * ".join(factors), factors)
        if kind == _POW:
            base, exponent = args
            b = self._node(base)
            if exponent.get_kind() == _CONSTANT:  # the exponent shapes the code: always a literal
                value = exponent.Unapply()[1][0]
                return self._temp((kind, b, value), _power(b, value), [b], value)
            x = self._node(exponent)
            return self._temp((kind, b, x), f"pow({b}, {x})", [b, x])
        if kind == _DIV:
            a, b = self._node(args[0]), self._node(args[1])
            return self._temp((kind, a, b), f"{a} / {b}", [a, b])
        if kind in _UNARY:
            a = self._node(args[0])
            return self._temp((kind, a), f"{_UNARY[kind]}({a})", [a])
        if kind in _BINARY:
            a, b = self._node(args[0]), self._node(args[1])
            return self._temp((kind, a, b), f"{_BINARY[kind]}({a}, {b})", [a, b])
        raise UnsupportedExpression(f"expression kind {kind.name} is not supported by the C generator")

    def assign(self, target: str, e) -> None:
        """Appends ``target = <value of e>;``."""
        self.lines.append(f"{target} = {self(e)};")

    def gradient(self, output: str, adjoint_of) -> list[str]:
        """Statements adding ∂output/∂variable to ``adjoint_of(variable operand)`` for each variable
        that ``output`` (an operand this emitter returned) depends on (none where ``adjoint_of``
        gives None: a variable not differentiated by).

        Reverse-mode differentiation of the recorded temporaries: the chain rule written once per
        node (``_partials``), so the gradient costs a small multiple of evaluating ``output``.
        """
        variables = set(self.names.values())
        temporaries = set(self._memo.values())
        if output in variables:
            return [] if adjoint_of(output) is None else [f"{adjoint_of(output)} += 1.0;"]
        if output not in temporaries:
            return []  # a constant
        adjoint, lines = {output}, [f"const double a{output} = 1.0;"]
        for name, kind, operands, exponent in reversed(self.records):
            if name not in adjoint:
                continue
            for token, partial in _partials(kind, name, operands, exponent):
                contribution = f"a{name} * ({partial})"
                if token in temporaries:
                    if token in adjoint:
                        lines.append(f"a{token} += {contribution};")
                    else:
                        adjoint.add(token)
                        lines.append(f"double a{token} = {contribution};")
                elif token in variables and adjoint_of(token) is not None:
                    lines.append(f"{adjoint_of(token)} += {contribution};")
        return lines


def _partials(kind, r: str, operands: list[str], exponent) -> list[tuple[str, str]]:
    """(operand, ∂r/∂operand as C) for the node r = kind(operands); constants need none (callers skip them)."""
    if kind == _ADD:
        return [(a, "1.0") for a in operands]
    if kind == _MUL:
        return [(a, " * ".join(operands[:k] + operands[k + 1:]) or "1.0") for k, a in enumerate(operands)]
    if kind == _POW:
        if exponent is not None:
            b = operands[0]
            return [(b, f"{literal(exponent)} * {_power(b, exponent - 1)}" if exponent != 1 else "1.0")]
        b, e = operands
        return [(b, f"{e} * pow({b}, {e} - 1.0)"), (e, f"log({b}) * {r}")]
    if kind == _DIV:
        a, b = operands
        return [(a, f"1.0 / {b}"), (b, f"-{r} / {b}")]
    if kind == ExpressionKind.Atan2:
        a, b = operands
        return [(a, f"{b} / ({a}*{a} + {b}*{b})"), (b, f"-{a} / ({a}*{a} + {b}*{b})")]
    if kind in (ExpressionKind.Min, ExpressionKind.Max):
        a, b = operands
        pick = "<=" if kind == ExpressionKind.Min else ">="
        return [(a, f"({a} {pick} {b})"), (b, f"!({a} {pick} {b})")]
    a = operands[0]
    unary = {
        ExpressionKind.Sin: f"cos({a})", ExpressionKind.Cos: f"-sin({a})", ExpressionKind.Tan: f"1.0 + {r}*{r}",
        ExpressionKind.Asin: f"1.0 / sqrt(1.0 - {a}*{a})", ExpressionKind.Acos: f"-1.0 / sqrt(1.0 - {a}*{a})",
        ExpressionKind.Atan: f"1.0 / (1.0 + {a}*{a})", ExpressionKind.Sinh: f"cosh({a})",
        ExpressionKind.Cosh: f"sinh({a})", ExpressionKind.Tanh: f"1.0 - {r}*{r}", ExpressionKind.Exp: r,
        ExpressionKind.Log: f"1.0 / {a}", ExpressionKind.Sqrt: f"0.5 / {r}",
        ExpressionKind.Abs: f"({a} > 0.0) - ({a} < 0.0)", ExpressionKind.Ceil: "0.0", ExpressionKind.Floor: "0.0",
    }
    return [(a, unary[kind])]


def split_offset(e) -> tuple[float, list] | None:
    """(c, terms) with e = c + Σ terms when ``e`` is a sum, else None.

    A kernel reads c from a per-instance parameter, so leaves whose expressions differ only by
    such offsets (e.g. arms at different bases) share one C function. The sum keeps Drake's
    order, c first (c = 0 adds exactly nothing).
    """
    if isinstance(e, Expression) and e.get_kind() == _ADD:
        _, args = e.Unapply()
        return float(args[0]), args[1:]
    return None


def kernel(name: str, state, inputs, outputs=(), derivatives=(), shared=()) -> Kernel:
    """One C function ``void name(const double *s, double *u, const int *g, const double *p,
    double *y, double *d)``.

    ``s``: the leaf's state (``state`` Variables in order); input element k is ``u[g[k]]`` (the
    kernel reads the signals it uses where they are, through the index table ``g``: nothing is
    gathered); ``y``: ``outputs`` evaluated, ``d``: ``derivatives`` evaluated, ``p``: the constant
    offsets of the outputs (see ``split_offset``).

    ``shared``: per sine or cosine of the kernel (``Kernel.trig``, in order), None, "in" or "out":
    "in" reads the value another kernel computed, "out" also writes it for other kernels; the
    m-th of these (in order) is ``u[g[len(inputs) + m]]``. (The same value: the argument is the
    same state elements, summed in the same order.)
    """
    parts = [_output_parts(e) for e in outputs]
    offsets = np.array([offset for offset, _ in parts], dtype=float)
    emit, assignments, read = _walk(state, inputs, [terms for _, terms in parts], list(derivatives))
    lines, trig = _trig_lines(emit, shared, len(inputs))
    reads = [f"const double u{k} = u[g[{k}]];" for k, v in enumerate(inputs) if v.get_id() in read]
    body = "\n  ".join(reads + lines + assignments)
    source = (f"static void {name}(const double *restrict s, double *restrict u, const int *restrict g,\n"
              f"    const double *restrict p, double *restrict y, double *restrict d) {{\n"
              f"  (void)s; (void)u; (void)g; (void)p; (void)y; (void)d;\n  {body}\n}}\n")
    return Kernel(source, offsets, trig)


def _walk(state, inputs, terms: list, derivatives: list) -> tuple[Emitter, list[str], frozenset]:
    """(the Emitter after walking every output's ``terms`` and the ``derivatives``, the assignments
    of y and d, the ids of the variables read). Walked once per structure: leaves that differ only in
    their outputs' constant terms (arms of one shape at their bases), and the same leaf's kernel
    with other shared sines and cosines, reuse the walk, checked term by term (``_same``)."""
    key = (tuple(v.get_id() for v in state), tuple(v.get_id() for v in inputs),
           tuple(tuple(str(t) for t in row) for row in terms), tuple(str(e) for e in derivatives))
    hit = _WALKS.get(key)
    if hit is not None and _same(hit[0], (terms, derivatives)):
        return hit[1]
    names = _Reads({v.get_id(): f"s[{k}]" for k, v in enumerate(state)})
    names.update({v.get_id(): f"u{k}" for k, v in enumerate(inputs)})
    emit = Emitter(names)
    assignments = []
    for k, row in enumerate(terms):
        assignments.append(f"y[{k}] = {' + '.join([f'p[{k}]', *(emit(t) for t in row)])};")
    for k, e in enumerate(derivatives):
        assignments.append(f"d[{k}] = {emit(e)};")
    if len(_WALKS) >= _WALKS_SIZE:
        _WALKS.clear()
    walked = emit, assignments, frozenset(names.read)
    _WALKS[key] = ((terms, derivatives), walked)
    return walked


# Walks of kernels' expressions (``_walk``), by their structure's key: (the outputs' terms and the
# derivatives walked, what the walk gave).
_WALKS: dict[tuple, tuple] = {}
_WALKS_SIZE = 4096


def _output_parts(e) -> tuple[float, list]:
    """(p, terms) of one output y = p + Σ terms: ``split_offset``'s for a sum (0 + a is exactly a), a
    constant's value with no terms, else 0 and the output itself."""
    split = split_offset(e)
    if split is not None:
        return split[0], list(split[1])
    if isinstance(e, (float, int)) or (isinstance(e, Expression) and e.get_kind() == _CONSTANT):
        return float(e.Evaluate() if isinstance(e, Expression) else e), []
    return 0.0, [e]


def _same(a, b) -> bool:
    """Whether ``a`` and ``b`` (expressions, variables, numbers, or lists or tuples of these, nested)
    are the same, structurally (Drake's ``EqualTo``: variables by identity) and in their printed
    form (which tells -0.0 from 0.0)."""
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return (isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b)
                and all(map(_same, a, b)))
    if isinstance(a, (Expression, Variable)) or isinstance(b, (Expression, Variable)):
        return type(a) is type(b) and bool(a.EqualTo(b)) and str(a) == str(b)
    return type(a) is type(b) and repr(a) == repr(b)


@dataclasses.dataclass(frozen=True)
class Kernel:
    """A kernel's C text, its outputs' constant offsets, and per sine or cosine it computes (in
    order) (kind, argument) with argument ("s", k) for s[k], ("u", k) for input k, ("add", a, b)
    for the sum of two of these, or None for any other argument."""

    source: str
    offsets: np.ndarray
    trig: tuple


def _trig_lines(emit: Emitter, shared, num_inputs: int) -> tuple[list[str], tuple]:
    """``emit``'s lines with the sines and cosines ``shared`` marks read or written through u (see
    ``kernel``), and the (kind, argument) of each sine and cosine."""
    sums = {name: operands for name, kind, operands, _ in emit.records if kind == _ADD and len(operands) == 2}

    def argument(token: str):
        if token.startswith("s[") and token.endswith("]"):
            return ("s", int(token[2:-1]))
        if token.startswith("u") and token[1:].isdigit():
            return ("u", int(token[1:]))
        terms = [argument(t) for t in sums.get(token, ())]
        return ("add", *terms) if terms and all(t and t[0] != "add" for t in terms) else None

    lines, trig, slot = [], [], num_inputs
    for line, (name, kind, args, _) in zip(emit.lines, emit.records, strict=True):
        if kind not in (ExpressionKind.Sin, ExpressionKind.Cos):
            lines.append(line)
            continue
        node = argument(args[0])
        mode = shared[len(trig)] if len(trig) < len(shared) else None
        trig.append((kind.name, node))
        if mode == "in":
            lines.append(f"const double {name} = u[g[{slot}]];")
        else:
            lines.append(line)
        if mode == "out":
            lines.append(f"u[g[{slot}]] = {name};")
        slot += mode is not None
    return lines, tuple(trig)


class _Reads(dict):
    """A name table that records which variables were looked up (``read``: their ids)."""

    def __init__(self, *args):
        super().__init__(*args)
        self.read: set[int] = set()

    def get(self, key, default=None):
        self.read.add(key)
        return super().get(key, default)


def array(ctype: str, name: str, values, fmt) -> str:
    values = list(values) or [0]
    rows = [", ".join(fmt(v) for v in values[i:i + 8]) for i in range(0, len(values), 8)]
    return f"static const {ctype} {name}[{len(values)}] = {{\n  " + ",\n  ".join(rows) + "\n};\n"


def raise_recursion_limit(depth: int = 20000) -> None:
    """Deep expression trees recurse once per level; keep Python's limit above them."""
    if sys.getrecursionlimit() < depth:
        sys.setrecursionlimit(depth)
