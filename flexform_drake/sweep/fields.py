"""The fields a sweep can vary and the ``--vary FIELD=RANGE`` syntax.

Range syntax:

- ``lo:hi``: uniform in [lo, hi] (integers for ``team_size``), a fresh draw per sample;
- ``lo:hi:log``: log-uniform in [lo, hi] (lo > 0);
- ``a,b,c`` (or one value ``a``): a list; ``lo:hi:n`` / ``lo:hi:n:log``: n evenly / log-spaced
  values. Lists form a grid: the sweep runs ``--samples`` samples at every grid point
  (the product of all lists), so the total is samples x (product of list lengths).

Fields (``FIELDS``): ``q0_perturbation`` (radius r, rad: q(0) + r d with d uniform on the unit
sphere of R^{2N}), ``k_s``, ``k_d`` (one value for every edge / arm), the disturbance fields of
``disturbances.FIELDS`` (``viscous_friction``, ``camera_noise``, ...; their bounds are
``disturbances.BOUNDS``, the one declaration), and ``team_size`` (a ``teams.triangulated_strip``
of that size with the base scenario's share of underactuated arms, method, gains and disturbances).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flexform_drake import checks
from flexform_drake.scenario import disturbances as dist

MAX_GRID_VALUES = 10_000  # values of one lo:hi:n list (a sweep's total is bounded by SweepSpec too)
MAX_TEAM_SIZE = 1024  # arms of a team_size sample (building and simulating grows ~2.5x per doubling)


@dataclasses.dataclass(frozen=True)
class FieldInfo:
    """A field a sweep can vary: values in [minimum, maximum] (minimum excluded with ``strict``)."""

    name: str
    help: str
    integer: bool = False
    minimum: float = 0.0
    strict: bool = False
    maximum: float | None = None

    def check(self, x, text: bool = False):
        """``x`` (a number, or a string holding one with ``text``) as the field's value, else a
        one-line ValueError ``<name>: <reason>, got <x>`` (``checks.number``)."""
        value = checks.number(self.name, x, low=self.minimum, low_open=self.strict, high=self.maximum, text=text)
        if self.integer:  # a whole number, however written (8, 8.0, "8"); else "expected an integer"
            return int(value) if value == int(value) else checks.integer(self.name, x, text=text)
        return value


def _disturbance_field(name: str) -> FieldInfo:
    unit, text = dist.FIELDS[name]
    minimum, strict, _ = dist.BOUNDS[name]
    return FieldInfo(name, text + (f" ({unit})" if unit else ""), minimum=minimum, strict=strict)


FIELDS: dict[str, FieldInfo] = {
    "q0_perturbation": FieldInfo("q0_perturbation", "radius r (rad) of the perturbation q(0) + r d, "
                                 "d uniform on the unit sphere of R^{2N}", maximum=checks.MAX_ANGLE),
    "k_s": FieldInfo("k_s", "virtual spring stiffness k_S of every edge", strict=True, maximum=checks.MAX_GAIN),
    "k_d": FieldInfo("k_d", "damping gain k_D of every arm", strict=True, maximum=checks.MAX_GAIN),
    "team_size": FieldInfo("team_size", "number of arms of a triangulated strip (teams.triangulated_strip)",
                           integer=True, minimum=3, maximum=MAX_TEAM_SIZE),
    **{name: _disturbance_field(name) for name in dist.BOUNDS},
}


def format_value(x) -> str:
    """Canonical text of a field value: ints as ints, floats by repr (so they parse back exactly)."""
    return str(int(x)) if isinstance(x, (int, np.integer)) else repr(float(x))


@dataclasses.dataclass(frozen=True)
class Variation:
    """One ``--vary FIELD=RANGE``: random (uniform / log-uniform) or a list of values (a grid axis)."""

    field: str
    kind: str  # "uniform", "loguniform" or "list"
    lo: float | None = None
    hi: float | None = None
    values: tuple = ()

    @property
    def is_grid(self) -> bool:
        return self.kind == "list"

    @property
    def text(self) -> str:
        """Canonical RANGE text (what the spec stores)."""
        if self.kind == "list":
            return ",".join(format_value(v) for v in self.values)
        return f"{format_value(self.lo)}:{format_value(self.hi)}" + (":log" if self.kind == "loguniform" else "")

    def draw(self, rng: np.random.Generator, integer: bool):
        """One random value (uniform or log-uniform in [lo, hi]; an int for integer fields)."""
        if self.kind == "uniform":
            if integer:
                return int(rng.integers(int(self.lo), int(self.hi) + 1))
            return float(rng.uniform(self.lo, self.hi))
        x = math.exp(rng.uniform(math.log(self.lo), math.log(self.hi)))
        return int(round(x)) if integer else float(x)


def _fail(spec: str, message: str) -> ValueError:
    """``vary: 'k_s=a:b': <what is wrong>``: the argument, the text given, the reason."""
    return ValueError(f"vary: {checks.show(spec)}: {message}")


def _parse_number(spec: str, text: str, info: FieldInfo):
    if not text.strip():
        raise _fail(spec, "empty value")
    try:
        return info.check(text.strip(), text=True)
    except ValueError as exc:
        raise _fail(spec, str(exc)) from None


_MALFORMED = "malformed range {!r} (expected lo:hi, lo:hi:log, lo:hi:n or lo:hi:n:log)"


def parse_variation(spec: str) -> Variation:
    """``FIELD=RANGE`` -> Variation; raises a one-line ValueError naming the problem."""
    checks.instance("vary", spec, str, "'FIELD=RANGE' text or a Variation")
    field, sep, text = spec.partition("=")
    field = field.strip()
    if not sep or not field:
        raise _fail(spec, "expected FIELD=RANGE, e.g. k_s=0.2:0.8 or camera_noise=1e-4,1e-3")
    if field not in FIELDS:
        raise _fail(spec, f"unknown field {checks.show(field)}{checks.did_you_mean(field, FIELDS)}; "
                          f"fields: {', '.join(FIELDS)}")
    info = FIELDS[field]
    text = text.strip()
    if not text:
        raise _fail(spec, "empty range")
    if ":" in text:
        parts = text.split(":")
        if len(parts) not in (2, 3, 4):
            raise _fail(spec, _MALFORMED.format(text))
        log = parts[-1].strip().lower() == "log"
        if log:
            parts = parts[:-1]
        if len(parts) not in (2, 3):
            raise _fail(spec, _MALFORMED.format(text))
        lo, hi = (_parse_number(spec, p, info) for p in parts[:2])
        if hi < lo:
            raise _fail(spec, f"empty range: hi {format_value(hi)} < lo {format_value(lo)}")
        if log and lo <= 0:
            raise _fail(spec, f"a log range needs lo > 0, got {format_value(lo)}")
        if len(parts) == 2:
            return Variation(field, "loguniform" if log else "uniform", lo, hi)
        count = parts[2].strip()
        if not count.isdigit() or int(count) < 1:
            raise _fail(spec, f"malformed range {text!r}: the third part must be a count n >= 1 or 'log'")
        n = int(count)
        if n > MAX_GRID_VALUES:
            raise _fail(spec, f"a list has at most {MAX_GRID_VALUES} values, got n = {n}")
        values = np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)
        values = [int(round(v)) for v in values] if info.integer else [float(v) for v in values]
        return Variation(field, "list", values=tuple(dict.fromkeys(values)))
    items = text.split(",")
    if any(not item.strip() for item in items):
        raise _fail(spec, f"malformed list {text!r} (empty item)")
    values = tuple(dict.fromkeys(_parse_number(spec, item, info) for item in items))
    return Variation(field, "list", values=values)
