"""Reading a scenario file's plain data with exact field paths (``manipulators[3].params.m1``).

``Reader(source)`` checks types (mappings with allowed and required keys, numbers, integers, lists of
a given length, matrices) and turns the one-line ValueErrors of the dataclasses and of
``flexform_drake.checks`` into ``ScenarioFileError("<source>: <field path>: <what is wrong>")``.
List positions in paths count from 1, like the paper's manipulator numbers.
"""

from __future__ import annotations

from collections.abc import Callable

from flexform_drake import checks
from flexform_drake.checks import show
from flexform_drake.scenario.yaml_loader import ScenarioFileError, number_from_text


class Reader:
    """Typed reading of plain data with field paths; every error is one ScenarioFileError line
    ``<source>: <path>: <what is wrong>``. Type checks happen here; value checks stay in the dataclasses
    (and ``flexform_drake.checks``), whose one-line messages ``checked`` re-prefixes with the path.
    """

    def __init__(self, source: str):
        self.source = source

    def error(self, path: str, message: str) -> ScenarioFileError:
        return ScenarioFileError(f"{self.source}: {path}: {message}" if path else f"{self.source}: {message}")

    def mapping(self, path: str, value, allowed, required=()) -> dict:
        if not isinstance(value, dict):
            raise self.error(path, f"expected a mapping of {', '.join(allowed)}, got {show(value)}")
        for key in value:
            if key not in allowed:
                raise self.error("", str(checks.unknown_key(join(path, str(key)[:40]), key, allowed)))
        for key in required:
            if key not in value:
                raise self.error(join(path, key), "is missing (required)")
        return value

    def number(self, path: str, value, **bounds) -> float:
        """A finite number (written as a literal or as arithmetic in pi); ``bounds`` as ``checks.number``."""
        return self.check(checks.number, path, self.arithmetic(path, value), **bounds)

    def arithmetic(self, path: str, value):
        """``value`` with a string written as arithmetic in pi replaced by its float (other values unchanged)."""
        if not isinstance(value, str):
            return value
        x = number_from_text(value)
        if x is None:
            raise self.error(path, f"expected a number, got {show(value)}")
        return x

    def check(self, check: Callable, path: str, value, **kwargs):
        """``check(path, value, **kwargs)`` from ``flexform_drake.checks``, its error prefixed with the file."""
        try:
            return check(path, value, **kwargs)
        except ValueError as exc:
            raise self.error("", str(exc)) from None

    def integer(self, path: str, value) -> int:
        return self.check(checks.integer, path, value)

    def text(self, path: str, value) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.error(path, f"expected a non-empty string, got {show(value)}")
        return value

    def sequence(self, path: str, value, what: str) -> list:
        if not isinstance(value, list):
            raise self.error(path, f"expected a list of {what}, got {show(value)}")
        return value

    def numbers(self, path: str, value, size: int | None = None, what: str = "numbers") -> list[float]:
        """A list of numbers (exactly ``size`` of them when given)."""
        items = self.sequence(path, value, f"{size} {what}" if size else what)
        if size is not None and len(items) != size:
            raise self.error(path, f"expected {size} {what}, got {len(items)}: {show(value)}")
        return [self.number(f"{path}[{k + 1}]", v) for k, v in enumerate(items)]

    def number_or_numbers(self, path: str, value) -> float | list[float]:
        if isinstance(value, list):
            if not value:
                raise self.error(path, "expected a number or a non-empty list of numbers, got []")
            return self.numbers(path, value)
        return self.number(path, value)

    def matrix(self, path: str, value, columns: int | None, what: str) -> list[list[float]]:
        rows = self.sequence(path, value, what)
        return [self.numbers(f"{path}[{k + 1}]", row, columns) for k, row in enumerate(rows)]

    def checked(self, path: str, build: Callable, renames: dict | None = None):
        """Calls ``build()``; a ValueError 'field: message' becomes '<file>: <path>.<field>: message'."""
        try:
            return build()
        except ScenarioFileError:
            raise
        except ValueError as exc:
            raise self.error(*_rebase(str(exc), path, renames or {})) from None


def _rebase(message: str, path: str, renames: dict) -> tuple[str, str]:
    field, sep, rest = message.partition(": ")
    if not sep or " " in field:
        return path, message
    if field in renames:
        return renames[field], rest
    return join(path, field), rest


def join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


_show = checks.show
