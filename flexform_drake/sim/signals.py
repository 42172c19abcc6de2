"""Where the compiled twin's signals come from: one small record per input element and per kept input.

``reading.py`` resolves every input element of a compiled leaf to a ``Signal``: another compiled
leaf's output element (``LeafOutput``), a constant (``Constant``), or an element of the twin's
external input (``ExternalInput``: an output of a system the twin keeps as it is). Each input
port of a kept system is fed by a ``KeptInput``: the compiled part (``FromTwin``), another kept
system (``FromKept``) or the twin's U output (``FromTwinU``).
"""

from __future__ import annotations

import dataclasses

from pydrake.symbolic import Expression, ExpressionKind, Variable


@dataclasses.dataclass(frozen=True, eq=False)
class LeafOutput:
    """Element ``index`` of the output vector of ``leaf`` (a ``reading.Leaf``)."""

    leaf: object
    index: int


@dataclasses.dataclass(frozen=True)
class Constant:
    """A constant element (a ConstantVectorSource's, or zero for an unconnected optional input)."""

    value: float


@dataclasses.dataclass(frozen=True)
class ExternalInput:
    """Element ``index`` of the twin's external input e (the outputs of the kept systems, stacked)."""

    index: int


Signal = LeafOutput | Constant | ExternalInput


def state_element(signal) -> int | None:
    """The index in x of the state element that ``signal`` is exactly (a compiled leaf's output that
    is one of that leaf's own state variables), or None."""
    if not isinstance(signal, LeafOutput):
        return None
    e = signal.leaf.expressions
    y = e.output[signal.index]
    if isinstance(y, Expression) and y.get_kind() == ExpressionKind.Var:
        y = y.Unapply()[1][0]
    if not isinstance(y, Variable):
        return None
    own = [k for k, v in enumerate(e.state) if v.get_id() == y.get_id()]
    return signal.leaf.first_state + own[0] if own else None


@dataclasses.dataclass(frozen=True)
class FromTwin:
    """A kept system's input port fed by the compiled part: one ``Signal`` per element."""

    signals: tuple


@dataclasses.dataclass(frozen=True)
class FromKept:
    """A kept system's input port fed by output ``port`` of kept system number ``kept``."""

    kept: int
    port: int


@dataclasses.dataclass(frozen=True)
class FromTwinU:
    """A kept system's input port fed by the Lyapunov function's U: the twin's own ``U`` output."""


KeptInput = FromTwin | FromKept | FromTwinU


@dataclasses.dataclass(frozen=True, eq=False)
class ExternalPort:
    """Output ``port`` of the kept ``system``, read by the compiled part as e[first:first + size]."""

    system: object
    port: int
    first: int
    size: int
