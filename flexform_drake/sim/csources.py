"""Whole C functions of the twin from per-leaf kernels: ẋ = f(x) over a diagram's state layout.

``codegen.py`` turns expressions into kernels; here they are put together with index tables and
tables of calls, so that the compiler's time grows with the number of distinct kernels (arm and
controller shapes), not with the size of the team.
"""

from __future__ import annotations

from pydrake.symbolic import Expression, Variable

from flexform_drake.sim.codegen import UnsupportedExpression, array, kernel, literal
from flexform_drake.sim.signals import Constant, ExternalInput, LeafOutput

# Kernel sources of expression sets seen before (the symbolic systems share expression objects
# between leaves of one shape): id-key -> (expressions kept alive, feedthrough, kernels).
_KERNEL_MEMO: dict[tuple, tuple] = {}
_KERNEL_MEMO_SIZE = 4096


def _memoized(arrays, make):
    """``make()`` for expression arrays seen before (by the identity of their elements; the
    arrays are kept alive with the result, so no identity is reused)."""
    key = tuple(tuple(id(a) for a in array) for array in arrays)
    hit = _KERNEL_MEMO.get(key)
    if hit is None:
        if len(_KERNEL_MEMO) >= _KERNEL_MEMO_SIZE:
            _KERNEL_MEMO.clear()
        hit = _KERNEL_MEMO[key] = (arrays, make())
    return hit[1]


def _variables_of(y) -> set[int]:
    if isinstance(y, Variable):
        return {y.get_id()}
    return {v.get_id() for v in y.GetVariables()} if isinstance(y, Expression) else set()


def _leaf_kernels(e) -> tuple[bool, tuple]:
    """(feedthrough, kernels) of one leaf's LeafExpressions ``e``; each kernel is (source, offsets).

    Without feedthrough (outputs from the state only) the outputs and the derivatives are two
    kernels, since the outputs are needed before the inputs are known; otherwise one kernel.
    """
    if leaf_feedthrough(e):
        return True, (_memoized((e.state, e.input, e.output, e.dynamics),
                                lambda: kernel("KERNEL", e.state, e.input, e.output, e.dynamics)),)
    return False, (_memoized((e.state, e.input, e.output), lambda: kernel("KERNEL", e.state, e.input, e.output)),
                   _memoized((e.state, e.input, e.dynamics),
                             lambda: kernel("KERNEL", e.state, e.input, derivatives=e.dynamics)))


# Up to this many kernel calls, flexform_eval is written out call by call instead of a loop over a table.
STRAIGHT_CALLS = 64

_PRELUDE = """#include <math.h>
#include <string.h>
typedef void (*kernel_t)(const double *, const double *, const int *, const double *, double *, double *);
/* One kernel call: state, input-table, parameter, output and derivative offsets (-1: none). */
struct call { kernel_t kernel; int s, u, p, y, d; };
"""


def leaf_feedthrough(e) -> bool:
    """Whether any output of a leaf (its LeafExpressions ``e``) depends on its input (then its
    outputs wait for its inputs)."""
    inputs = {v.get_id() for v in e.input}
    return _memoized((e.input, e.output), lambda: any(inputs & _variables_of(y) for y in e.output))


def signal_index(leaves, num_external: int = 0) -> dict:
    """Where the signals sit in sig = [leaf outputs, e, constants] (the ``index`` of ``rhs_source``):
    ``index[id(leaf)]`` where the leaf's outputs start, ``index["e"]`` where e starts, and
    ``index["size"]`` elements in all (one per ``Constant`` input element)."""
    index, first = {}, 0
    for leaf in leaves:
        index[id(leaf)] = first
        first += len(leaf.expressions.output)
    constants = sum(isinstance(signal, Constant) for leaf in leaves for signal in leaf.inputs)
    index.update(e=first, size=first + num_external + constants)
    return index


def rhs_source(leaves, num_states: int, num_external: int = 0) -> tuple[str, dict]:
    """C for ``flexform_eval(x, e, xdot, sig)`` and ``flexform_rhs(x, xdot)`` over the diagram's state layout.

    ``leaves``: objects with ``expressions`` (LeafExpressions), ``first_state`` (index of the
    leaf's state in x), ``inputs`` (per input element a ``signals.Signal``: a ``LeafOutput``, an
    ``ExternalInput`` element of ``e``, or a ``Constant``) and ``path``.
    Outputs go to a signal buffer sig = [leaf outputs, e, constants], inputs are gathered from
    it by an index table; a table of calls runs the kernels: first the outputs of the leaves
    without direct feedthrough, then the leaves with feedthrough in dependency order, then the
    remaining derivatives. (A table, not one line per call: the compiler's time then grows with
    the number of distinct kernels, not with the team.) ``flexform_eval`` copies sig out if asked
    (``sig`` non-null); ``flexform_rhs`` is it without external input.

    Returns:
        (source, index): ``index[id(leaf)]`` is where the leaf's outputs start in sig; e starts
        at ``index["e"]``, and sig has ``index["size"]`` elements.

    Raises:
        UnsupportedExpression: an expression the generator cannot write, or an algebraic loop.
    """
    texts: dict[str, str] = {}  # kernel source -> function name
    info = {}
    y_offset = signal_index(leaves, num_external)
    num_outputs = y_offset["e"]
    for leaf in leaves:
        feedthrough, kernels = _leaf_kernels(leaf.expressions)
        names = [texts.setdefault(text, f"k{len(texts)}") for text, _ in kernels]
        info[id(leaf)] = (feedthrough, names, kernels[0][1])
    first_constant = num_outputs + num_external
    constants, table, u_offset = [], [], {}
    for leaf in leaves:
        u_offset[id(leaf)] = len(table)
        for signal in leaf.inputs:
            if isinstance(signal, LeafOutput):
                table.append(y_offset[id(signal.leaf)] + signal.index)
            elif isinstance(signal, ExternalInput):
                table.append(num_outputs + signal.index)
            else:
                table.append(first_constant + len(constants))
                constants.append(signal.value)
    offsets, p_offset = [], {}
    for leaf in leaves:
        p_offset[id(leaf)] = len(offsets)
        offsets.extend(info[id(leaf)][2])

    def call(leaf, name, with_input, with_output, with_derivative) -> list:
        return [name, leaf.first_state, u_offset[id(leaf)], p_offset[id(leaf)] if with_output else -1,
                y_offset[id(leaf)] if with_output else -1, leaf.first_state if with_derivative else -1]

    first, middle, last = [], [], []
    for leaf in leaves:
        if not info[id(leaf)][0]:
            first.append(call(leaf, info[id(leaf)][1][0], False, True, False))
            last.append(call(leaf, info[id(leaf)][1][1], True, False, True))
    for leaf in _dependency_order([leaf for leaf in leaves if info[id(leaf)][0]]):
        middle.append(call(leaf, info[id(leaf)][1][0], True, True, True))
    calls = first + middle + last
    size = first_constant + len(constants)
    kernels = "".join(text.replace("KERNEL", name, 1) for text, name in texts.items())
    source = (_PRELUDE + kernels + array("double", "P", offsets, literal) + array("double", "C", constants, literal)
              + array("int", "G", table, str)
              + array("struct call", "CALLS", ["{" + ", ".join(map(str, c)) + "}" for c in calls], str)
              + "void flexform_eval(const double *restrict x, const double *restrict e, double *restrict xdot,\n"
              "                   double *restrict sig_out) {\n"
              f"  double sig[{size or 1}], scratch[{num_states or 1}];\n"
              "  double *restrict dx = xdot ? xdot : scratch;\n"
              f"  if (e) memcpy(sig + {num_outputs}, e, {num_external} * sizeof(double));\n"
              f"  else memset(sig + {num_outputs}, 0, {num_external} * sizeof(double));\n"
              f"  memcpy(sig + {first_constant}, C, {len(constants)} * sizeof(double));\n"
              + _run_calls(calls)
              + f"  if (sig_out) memcpy(sig_out, sig, {size} * sizeof(double));\n}}\n"
              "void flexform_rhs(const double *restrict x, double *restrict xdot) { flexform_eval(x, 0, xdot, 0); }\n")
    return source, y_offset


def _run_calls(calls) -> str:
    """The body that runs ``calls`` (lists of struct call's fields): written out one call per line for
    at most STRAIGHT_CALLS calls (direct calls: Case 2's compiled integration over 100 s takes a fifth
    less time), else a loop over the CALLS table (the compiler's time then grows with the distinct
    kernels, not with the team). Each kernel reads its inputs from sig through G."""
    if len(calls) > STRAIGHT_CALLS:
        return (f"  for (int i = 0; i < {len(calls)}; ++i) {{\n"
                "    const struct call *c = &CALLS[i];\n"
                "    c->kernel(x + c->s, sig, G + c->u, c->p < 0 ? 0 : P + c->p, c->y < 0 ? 0 : sig + c->y,\n"
                "              c->d < 0 ? 0 : dx + c->d);\n  }\n")
    lines = [f"{name}(x + {s}, sig, G + {u}, {'0' if p < 0 else f'P + {p}'}, {'0' if y < 0 else f'sig + {y}'}, "
             f"{'0' if d < 0 else f'dx + {d}'});" for name, s, u, p, y, d in calls]
    return "  (void)CALLS;\n  " + "\n  ".join(lines) + "\n"


def _dependency_order(leaves) -> list:
    """``leaves`` (all with direct feedthrough) so that each comes after those whose outputs it reads."""
    pending = {id(leaf): leaf for leaf in leaves}
    done, order = set(), []
    while pending:
        ready = [leaf for leaf in pending.values()
                 if all(not isinstance(a, LeafOutput) or id(a.leaf) not in pending or id(a.leaf) == id(leaf)
                        for a in leaf.inputs)]
        if not ready:
            names = ", ".join(sorted(leaf.path for leaf in pending.values()))
            raise UnsupportedExpression(f"algebraic loop between {names}")
        for leaf in ready:
            if any(isinstance(a, LeafOutput) and id(a.leaf) == id(leaf) for a in leaf.inputs):
                raise UnsupportedExpression(f"algebraic loop: {leaf.path} reads its own output")
            order.append(leaf)
            done.add(id(leaf))
            del pending[id(leaf)]
    return order
