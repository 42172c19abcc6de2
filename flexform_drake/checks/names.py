"""Switches, types and names: ``flag``, ``instance``, ``run``, ``choice`` (with "did you mean") and ``unknown_key``."""

from __future__ import annotations

import difflib
import numbers
from collections.abc import Iterable

import numpy as np

from flexform_drake.checks.display import CheckTypeError, show

__all__ = ["choice", "did_you_mean", "flag", "instance", "run", "unknown_key"]


def flag(name: str, value) -> bool:
    """``value`` as a ``bool`` if it is True or False (a numpy bool too; never 0, 1 or a string).

    Raises:
        CheckTypeError: ``<name>: expected True or False, got <value>``.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise CheckTypeError(f"{name}: expected True or False, got {show(value)}")
    return bool(value)


def did_you_mean(word, options: Iterable, cutoff: float = 0.5) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``options`` (difflib similarity >= ``cutoff``), else ``""``."""
    word = str(word)[:100]
    close = difflib.get_close_matches(word, [str(o) for o in options], n=1, cutoff=cutoff)
    return f" (did you mean {close[0]!r}?)" if close else ""


def instance(name: str, value, kind: type | tuple[type, ...], what: str):
    """``value`` if it is an instance of ``kind``, else ``CheckTypeError``: ``<name>: expected <what>, got <value>``,
    the value shown when it is plain data (``got 'case2'``, ``got None``), else by its type (``got Scenario``)."""
    if not isinstance(value, kind):
        plain = value is None or isinstance(value, (str, bytes, bool, numbers.Number, list, tuple, dict))
        raise CheckTypeError(f"{name}: expected {what}, got {show(value) if plain else type(value).__name__}")
    return value


def run(name: str, value):
    """``value`` if it reads as a simulation run: it has ``scenario``, ``times`` and ``states`` (a SimulationResult,
    or any object with those, as the test assertions take) and holds at least one sample."""
    if not all(hasattr(value, attribute) for attribute in ("scenario", "times", "states")):
        raise CheckTypeError(f"{name}: expected a SimulationResult (with scenario, times, states), "
                             f"got {type(value).__name__}")
    if len(value.times) == 0:
        raise ValueError(f"{name}: the run holds no samples")
    return value


def choice(name: str, value, choices: Iterable[str]) -> str:
    """``value`` if it is one of ``choices`` (strings), else a ValueError with the closest match.

    Raises:
        CheckTypeError: ``value`` is not a string.
        ValueError: ``<name>: unknown choice 'x' (did you mean 'y'?); expected one of a, b, c``.
    """
    options = tuple(choices)
    if not isinstance(value, str):
        raise CheckTypeError(f"{name}: expected one of {', '.join(options)}, got {show(value)}")
    if value not in options:
        raise ValueError(f"{name}: unknown choice {show(value)}{did_you_mean(value, options)}; "
                         f"expected one of {', '.join(options)}")
    return value


def unknown_key(name: str, key, allowed: Iterable[str]) -> ValueError:
    """The error for a key not in ``allowed``: ``<name>: unknown key 'x' (did you mean 'y'?); allowed: ...``.

    Returned, not raised, so that the caller can wrap it (``raise unknown_key(...)``).
    """
    allowed = tuple(allowed)
    return ValueError(f"{name}: unknown key {show(key)}{did_you_mean(key, allowed)}; allowed: {', '.join(allowed)}")
