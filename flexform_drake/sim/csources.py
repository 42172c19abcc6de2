"""Whole C functions of the twin from per-leaf kernels: ẋ = f(x) over a diagram's state layout.

``codegen.py`` turns expressions into kernels; here they are put together with index tables and
tables of calls, so that the compiler's time grows with the number of distinct kernels (arm and
controller shapes), not with the size of the team.
"""

from __future__ import annotations

import collections

from pydrake.symbolic import Expression, Variable

from flexform_drake.sim.codegen import UnsupportedExpression, array, kernel, literal
from flexform_drake.sim.signals import Constant, ExternalInput, LeafOutput, state_element

# Kernel sources of expression sets seen before (the symbolic systems share expression objects
# between leaves of one shape): id-key -> (expressions kept alive, feedthrough, kernels).
_KERNEL_MEMO: dict[tuple, tuple] = {}
_KERNEL_MEMO_SIZE = 4096


def _memoized(arrays, make, extra=()):
    """``make()`` for expression arrays seen before (by the identity of their elements, and
    ``extra``; the arrays are kept alive with the result, so no identity is reused)."""
    key = (tuple(tuple(id(a) for a in array) for array in arrays), extra)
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


def _leaf_kernels(e, shared=((), ())) -> tuple[bool, tuple]:
    """(feedthrough, kernels) of one leaf's LeafExpressions ``e``; each kernel a ``codegen.Kernel``,
    ``shared[k]`` the modes of kernel k's sines and cosines (``codegen.kernel``).

    Without feedthrough (outputs from the state only) the outputs and the derivatives are two
    kernels, since the outputs are needed before the inputs are known; otherwise one kernel.
    """
    first, second = (tuple(modes) for modes in shared)
    if leaf_feedthrough(e):
        return True, (_memoized((e.state, e.input, e.output, e.dynamics),
                                lambda: kernel("KERNEL", e.state, e.input, e.output, e.dynamics, first), first),)
    return False, (_memoized((e.state, e.input, e.output),
                             lambda: kernel("KERNEL", e.state, e.input, e.output, shared=first), first),
                   _memoized((e.state, e.input, e.dynamics),
                             lambda: kernel("KERNEL", e.state, e.input, derivatives=e.dynamics, shared=second), second))


def _trig_key(leaf, kind: str, argument):
    """What a sine or cosine of ``leaf``'s kernel computes, over x: (kind, x indices of the argument's
    elements) — sorted for a sum of two (a + b is b + a to the bit) — or None when its argument is
    not state elements."""
    if argument is None:
        return None
    refs = argument[1:] if argument[0] == "add" else (argument,)
    elements = [leaf.first_state + k if ref == "s" else state_element(leaf.inputs[k]) for ref, k in refs]
    if any(x is None for x in elements):
        return None
    return (kind, tuple(sorted(elements)))


def _shared_trig(calls, kernels) -> tuple[dict, list]:
    """The sines and cosines of state elements that more than one call computes: each is computed by
    the first call that needs it, which writes it to a slot, and read there by the later ones.

    ``calls``: (leaf, kernel index) in the order they run; ``kernels[id(leaf)]``: its plain kernels.
    Returns (modes per (id(leaf), kernel index), per call the slots its shared values use, in order).
    """
    keys = [[_trig_key(leaf, kind, argument) for kind, argument in kernels[id(leaf)][k].trig] for leaf, k in calls]
    count = collections.Counter(key for row in keys for key in set(row) if key is not None)
    slot_of, modes, slots = {}, {}, []
    for (leaf, k), row in zip(calls, keys, strict=True):
        seen, mode, used = set(), [], []
        for key in row:
            if key is None or count[key] < 2 or key in seen:
                mode.append(None)
                continue
            seen.add(key)
            mode.append("in" if key in slot_of else "out")
            used.append(slot_of.setdefault(key, len(slot_of)))
        modes[(id(leaf), k)] = tuple(mode)
        slots.append(used)
    return modes, slots


# Up to this many kernel calls, flexform_eval is written out call by call instead of a loop over a table.
STRAIGHT_CALLS = 64

# A kernel's parameters (state, signals, input table, parameters, outputs, derivatives), as its type names them.
_KERNEL_PARAMETERS = "const double *, double *, const int *, const double *, double *, double *"
# Kernels written in units of their own are visible inside the library only.
_HIDDEN = '__attribute__((visibility("hidden"))) '
# Above STRAIGHT_CALLS calls, the kernels are spread over this many translation units (compiled in parallel).
KERNEL_UNITS = 2

_PRELUDE = ("#include <math.h>\n#include <string.h>\n"
            f"typedef void (*kernel_t)({_KERNEL_PARAMETERS});\n"
            "/* One kernel call: state, input-table, parameter, output and derivative offsets (-1: none). */\n"
            "struct call { kernel_t kernel; int s, u, p, y, d; };\n")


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
    Outputs go to a signal buffer sig = [leaf outputs, e, constants, shared sines and cosines
    (``_shared_trig``)]; each kernel reads its inputs there through an index table; a table of
    calls runs the kernels: first the outputs of the leaves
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
    texts, _, tables = _rhs_parts(leaves, num_states, num_external)
    kernels = "".join(text.replace("KERNEL", name, 1) for text, name in texts.items())
    return _PRELUDE + kernels + tables(), signal_index(leaves, num_external)


def rhs_units(leaves, num_states: int, num_external: int = 0):
    """The C of ``rhs_source`` as translation units (file name, text), each yielded as soon as it is
    made, so that the compiler can start on it while the next is written: with more than
    STRAIGHT_CALLS kernel calls (a loop over the table of calls, which calls through pointers) the
    kernels first, spread over KERNEL_UNITS units ``rhs_kernels_<k>.c`` (hidden symbols, declared
    in rhs.c), then ``rhs.c``; otherwise ``rhs.c`` alone, as ``rhs_source`` writes it.

    Raises:
        UnsupportedExpression: as ``rhs_source``.
    """
    texts, num_calls, tables = _rhs_parts(leaves, num_states, num_external)
    if num_calls <= STRAIGHT_CALLS or len(texts) < 2:
        kernels = "".join(text.replace("KERNEL", name, 1) for text, name in texts.items())
    else:
        units = [[] for _ in range(min(KERNEL_UNITS, len(texts)))]
        sizes = [0] * len(units)
        for text, name in texts.items():  # each kernel to the smallest unit so far
            k = sizes.index(min(sizes))
            units[k].append(text.replace("static void KERNEL", f"{_HIDDEN}void {name}", 1))
            sizes[k] += len(text)
        for k, unit in enumerate(units):
            yield f"rhs_kernels_{k}.c", _PRELUDE + "".join(unit)
        kernels = "".join(f"{_HIDDEN}void {name}({_KERNEL_PARAMETERS});\n" for name in texts.values())
    yield "rhs.c", _PRELUDE + kernels + tables()


def _rhs_parts(leaves, num_states: int, num_external: int):
    """What ``rhs_source`` writes: (kernel text -> function name, the number of calls, tables()), with
    ``tables()`` the text after the kernels (the tables, ``flexform_eval`` and ``flexform_rhs``)."""
    y_offset = signal_index(leaves, num_external)
    num_outputs = y_offset["e"]
    first_constant = num_outputs + num_external
    constants, inputs = [], {}  # inputs[id(leaf)]: where each input element of the leaf sits in sig
    for leaf in leaves:
        row = inputs[id(leaf)] = []
        for signal in leaf.inputs:
            if isinstance(signal, LeafOutput):
                row.append(y_offset[id(signal.leaf)] + signal.index)
            elif isinstance(signal, ExternalInput):
                row.append(num_outputs + signal.index)
            else:
                row.append(first_constant + len(constants))
                constants.append(signal.value)
    size = first_constant + len(constants)  # sig: outputs, e, constants; then the shared sines and cosines
    plain = {id(leaf): _leaf_kernels(leaf.expressions) for leaf in leaves}
    # The calls: first the outputs of the leaves without direct feedthrough, then the leaves with
    # feedthrough in dependency order, then the remaining derivatives.
    order = [(leaf, 0) for leaf in leaves if not plain[id(leaf)][0]]
    order += [(leaf, 0) for leaf in _dependency_order([leaf for leaf in leaves if plain[id(leaf)][0]])]
    order += [(leaf, 1) for leaf in leaves if not plain[id(leaf)][0]]
    modes, slots = _shared_trig(order, {key: kernels for key, (_, kernels) in plain.items()})
    texts: dict[str, str] = {}  # kernel source -> function name
    offsets, p_offset, table, calls = [], {}, [], []
    for leaf in leaves:
        p_offset[id(leaf)] = len(offsets)
        offsets.extend(plain[id(leaf)][1][0].offsets)
    for (leaf, k), used in zip(order, slots, strict=True):
        feedthrough, kernels = _leaf_kernels(leaf.expressions, (modes.get((id(leaf), 0), ()),
                                                                modes.get((id(leaf), 1), ())))
        name = texts.setdefault(kernels[k].source, f"k{len(texts)}")
        with_output, with_derivative = k == 0, feedthrough or k == 1
        calls.append([name, leaf.first_state, len(table), p_offset[id(leaf)] if with_output else -1,
                      y_offset[id(leaf)] if with_output else -1, leaf.first_state if with_derivative else -1])
        table.extend(inputs[id(leaf)] + [size + slot for slot in used])
    num_shared = max((slot + 1 for used in slots for slot in used), default=0)

    def tables() -> str:
        return (array("double", "P", offsets, literal) + array("double", "C", constants, literal)
                + array("int", "G", table, str)
                + array("struct call", "CALLS", ["{" + ", ".join(map(str, c)) + "}" for c in calls], str)
                + "void flexform_eval(const double *restrict x, const double *restrict e, double *restrict xdot,\n"
                "                   double *restrict sig_out) {\n"
                f"  double sig[{size + num_shared or 1}], scratch[{num_states or 1}];\n"
                "  double *restrict dx = xdot ? xdot : scratch;\n"
                f"  if (e) memcpy(sig + {num_outputs}, e, {num_external} * sizeof(double));\n"
                f"  else memset(sig + {num_outputs}, 0, {num_external} * sizeof(double));\n"
                f"  memcpy(sig + {first_constant}, C, {len(constants)} * sizeof(double));\n"
                + _run_calls(calls)
                + f"  if (sig_out) memcpy(sig_out, sig, {size} * sizeof(double));\n}}\n"
                "void flexform_rhs(const double *restrict x, double *restrict xdot) "
                "{ flexform_eval(x, 0, xdot, 0); }\n")
    return texts, len(calls), tables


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
