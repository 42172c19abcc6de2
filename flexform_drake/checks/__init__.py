"""Argument checks: the one home of "a finite positive number", "a positive integer", "one of these",
"a place where a file can be written" (``checks.paths``), "a scheduler address" (``checks.network``),
and of how the command line renames an argument to its flag (``checks.flags``). Modules: this one (numbers,
arrays, the simulation settings), ``display`` (``show``, ``CheckTypeError``), ``names`` (switches, types,
choices, keys), ``paths``, ``network``, ``flags``; every name is used as ``checks.<name>``.

Used by the model, scenario, sim, sweep and CLI layers alike (plain Python: no Drake, no argparse),
so that a notebook user and a command-line user get the same one-line message for the same mistake::

    duration: must be at most 10000 s, got 1e+308
    integrator: unknown choice 'radau' (did you mean 'radau3'?); expected one of radau3, runge_kutta3, ...

Every check returns the normalised value (a ``float``, an ``int``, a ``str``, a numpy array) and
raises, with one line ``<name>: <reason>, got <value>``:

- ``CheckTypeError`` (both a ``TypeError`` and a ``ValueError``) when the value has the wrong type,
  e.g. a string or a bool where a number is expected; catching ``ValueError`` catches every check;
- ``ValueError`` when the type is right but the value is not (not finite, out of bounds, unknown).

A file reader re-prefixes these messages with ``<file>: <field path>`` (see ``scenario.files``); the
CLI prints them after ``flexform <command>: error:`` and exits 2.

Functions:
    number(name, value, *, low=None, high=None, low_open=False, high_open=False, unit="", text=False)
        a finite float inside optional bounds (``low_open``/``high_open``: strict bounds).
    positive(name, value, *, high=None, unit="", text=False)           finite, > 0, <= high.
    non_negative(name, value, *, high=None, unit="", text=False)       finite, >= 0, <= high.
    optional_positive(name, value, **kw)                               None or ``positive``.
    integer(name, value, *, low=None, high=None, text=False)           an int (no bool, no 2.5) in [low, high].
    positive_int(name, value, *, high=None, text=False)                an int >= 1.
    non_negative_int(name, value, *, high=None, text=False)            an int >= 0.
    seed(name, value, *, text=False)                                   an int in [0, MAX_SEED].
    vector(name, value, size=None, *, high=None, unit="")              finite floats, |x| <= high, 1-D.
    positive_array(name, value, size, *, high=None, unit="")           one value (broadcast) or ``size`` values > 0.
    duration(value, name="duration", *, text=False)                    (0, MAX_DURATION] s.
    accuracy(value, name="accuracy", *, text=False)                    [MIN_ACCURACY, 1), None passes through.
    max_step(value, name="max_step", *, text=False)                    >= MIN_STEP s (capped at MAX_DURATION).
    flag(name, value) -> bool                                          True or False (numpy bools too; no 0/1).
    instance(name, value, kind, what)                                  ``value`` if ``isinstance(value, kind)``.
    run(name, value)                                                   a simulation run: scenario, times, states.
    integrator(name, value) -> str | None                              an error-controlled Drake scheme, None passes.
    choice(name, value, choices)                                       one of ``choices``, with "did you mean".
    unknown_key(name, key, allowed) -> ValueError                      the error for a misspelt mapping key.
    did_you_mean(word, options, cutoff=0.5) -> str                     ' (did you mean 'x'?)' or ''.
    show(value, limit=60) -> str                                       a bounded repr, safe for any value.
    output_file(name, path, *, overwrite=True, suffixes=None) -> Path  a writable file location (``checks.paths``).
    output_dir(name, path) -> Path                                     a writable directory, or one that can be made.
    scheduler_address(name, value) -> str | None                       SCHEME://HOST:PORT (``checks.network``).
    flag_names(flags) -> context manager                               argument names -> flags (``checks.flags``).

Documented upper bounds (module constants; physical magnitudes far beyond any formation of desk-
or factory-sized arms, chosen so that no arithmetic on them overflows a float and no run is
silently endless):
    MAX_DURATION   = 1e4 s       simulated time (100 times the paper's 100 s runs).
    MIN_ACCURACY   = 1e-12       integrator target accuracy (below, steps shrink to round-off).
    MIN_STEP       = 1e-9 s      smallest allowed max_step (a smaller cap never finishes a run).
    MAX_LENGTH     = 1e2 m       link lengths L_j, l_j; also MAX_POSITION = 1e3 m for bases and x*.
    MAX_MASS       = 1e4 kg      link masses m_j;  MAX_INERTIA = 1e4 kg m^2 for I_j.
    MAX_STIFFNESS  = 1e6 N m/rad joint springs K_j.
    MAX_GAIN       = 1e6         controller gains k_S, k_D (units of eq. (25), (27)).
    MAX_ANGLE      = 1e3 rad     joint angles and the frame angle beta; MAX_RATE = 1e3 rad/s velocities.
    MAX_COUNT      = 10**6       counts (random starts, samples, workers) unless a caller says otherwise.
    MAX_SEED       = 2**32 - 1   random seeds (numpy's SeedSequence entropy words are 32 bits).
    MAX_MANIPULATORS = 1024      arms in one team (the benchmarks go to 1024).

Integration schemes (names of Drake's ``GetIntegrationSchemes``; ``tests/test_simulation.py`` checks
both tables against Drake):
    ERROR_CONTROLLED_SCHEMES     the schemes that estimate their error, so that a target accuracy means
                                 something; ``integrator`` accepts these.
    REFUSED_SCHEMES              the others, each with the reason it is refused.
    DISCRETE_SCHEME              not Drake's: the discrete twin (``sim/discrete.py``), whose compiled
                                 library integrates each period itself; ``integrator`` accepts it too.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from flexform_drake.checks.display import CheckTypeError, show
from flexform_drake.checks.flags import flag_names
from flexform_drake.checks.names import choice, did_you_mean, flag, instance, run, unknown_key
from flexform_drake.checks.network import SCHEDULER_SCHEMES, scheduler_address
from flexform_drake.checks.paths import OutputError, output_dir, output_file

MAX_DURATION = 1e4  # s
MIN_ACCURACY = 1e-12
MIN_STEP = 1e-9  # s
MAX_LENGTH = 1e2  # m
MAX_POSITION = 1e3  # m
MAX_MASS = 1e4  # kg
MAX_INERTIA = 1e4  # kg m^2
MAX_STIFFNESS = 1e6  # N m / rad
MAX_GAIN = 1e6
MAX_ANGLE = 1e3  # rad
MAX_RATE = 1e3  # rad / s
MAX_COUNT = 10**6
MAX_SEED = 2**32 - 1
MAX_MANIPULATORS = 1024
ERROR_CONTROLLED_SCHEMES = ("bogacki_shampine3", "implicit_euler", "radau1", "radau3", "runge_kutta3",
                            "runge_kutta5", "velocity_implicit_euler")
DISCRETE_SCHEME = "discrete_dopri5"
REFUSED_SCHEMES = {
    "explicit_euler": "is fixed-step (no error estimate, so no accuracy control)",
    "runge_kutta2": "is fixed-step (no error estimate, so no accuracy control)",
    "semi_explicit_euler": "is fixed-step (no error estimate, so no accuracy control)",
    "cenic": "needs a MultibodyPlant named 'plant' (a contact integrator)",
}

__all__ = [
    "MAX_ANGLE", "MAX_COUNT", "MAX_DURATION", "MAX_GAIN", "MAX_INERTIA", "MAX_LENGTH", "MAX_MANIPULATORS", "MAX_MASS",
    "MAX_POSITION", "MAX_RATE", "MAX_SEED", "MAX_STIFFNESS", "MIN_ACCURACY", "MIN_STEP", "CheckTypeError",
    "DISCRETE_SCHEME", "ERROR_CONTROLLED_SCHEMES", "REFUSED_SCHEMES", "accuracy", "choice", "did_you_mean", "duration",
    "flag", "integer",
    "integrator", "max_step", "non_negative", "non_negative_int", "number",
    "optional_positive", "positive", "positive_array", "positive_int", "seed", "show", "unknown_key", "vector",
    "OutputError", "SCHEDULER_SCHEMES", "flag_names", "instance", "output_dir", "output_file", "run",
    "scheduler_address",
]


def _fmt(x: float) -> str:
    return f"{x:g}"


def _bound_text(bound: float, unit: str) -> str:
    return _fmt(bound) + (f" {unit}" if unit else "")


# ---------------------------------------------------------------------------------------------
# Numbers.


def _parse_text(name: str, value: str) -> int | float:
    """A command-line number: an integer literal as an int (so that a 400-digit one meets the bounds, not
    the float range), anything else through ``float``."""
    stripped = value.strip()
    if len(stripped) > 4000:
        raise ValueError(f"{name}: expected a number, got a {len(stripped)}-character string")
    try:
        return int(stripped) if stripped.lstrip("+-").isdigit() else float(stripped)
    except ValueError:
        raise ValueError(f"{name}: expected a number, got {show(value)}") from None


def _real(name: str, value, text: bool):
    """(value, float): a command-line string replaced by the number it holds (so messages show that
    number), and its float value (+-inf for an integer beyond the float range)."""
    if text and isinstance(value, str):
        value = _parse_text(name, value)
    return value, _to_float(name, value, text)


def _to_float(name: str, value, text: bool) -> float:
    if isinstance(value, bool) or value is None:
        raise CheckTypeError(f"{name}: expected a number, got {show(value)}")
    if isinstance(value, str):
        if not text:
            raise CheckTypeError(f"{name}: expected a number, got {show(value)}")
        value = _parse_text(name, value)
    if not isinstance(value, (numbers.Real, np.ndarray)) or (isinstance(value, np.ndarray) and value.ndim):
        raise CheckTypeError(f"{name}: expected a number, got {show(value)}")
    try:
        return float(value)
    except OverflowError:  # an int beyond the float range: +-inf, so that upper bounds name themselves
        return math.inf if value > 0 else -math.inf
    except (TypeError, ValueError):
        raise CheckTypeError(f"{name}: expected a number, got {show(value)}") from None


def number(name: str, value, *, low: float | None = None, high: float | None = None, low_open: bool = False,
           high_open: bool = False, unit: str = "", text: bool = False) -> float:
    """``value`` as a finite float with ``low <= value <= high`` (``<`` with ``low_open``/``high_open``).

    Args:
        name: what the message names (an argument, a field path, a flag).
        unit: appended to the bounds in the message ("s", "m").
        text: also accept a string holding a number (command-line values).

    Raises:
        CheckTypeError: not a real number (bool, None, a list, a string unless ``text``).
        ValueError: NaN, infinite, too large for a float, or outside the bounds.
    """
    value, x = _real(name, value, text)
    if math.isnan(x) or (math.isinf(x) and not isinstance(value, numbers.Integral)):
        raise ValueError(f"{name}: must be finite, got {show(value)}")
    if low is not None and (x < low or (low_open and x == low)):
        if low == 0:
            reason = "must be positive" if low_open else "must be non-negative"
        else:
            reason = f"must be {'>' if low_open else '>='} {_bound_text(low, unit)}"
        raise ValueError(f"{name}: {reason}, got {show(value)}")
    if high is not None and (x > high or (high_open and x == high)):
        word = "below" if high_open else "at most"
        raise ValueError(f"{name}: must be {word} {_bound_text(high, unit)}, got {show(value)}")
    if math.isinf(x):  # an integer too large for a float, and no bound said so
        raise ValueError(f"{name}: must be finite, got {show(value)}")
    return x


def positive(name: str, value, *, high: float | None = None, unit: str = "", text: bool = False) -> float:
    """A finite float > 0 (and <= ``high`` when given); see ``number``."""
    return number(name, value, low=0.0, low_open=True, high=high, unit=unit, text=text)


def non_negative(name: str, value, *, high: float | None = None, unit: str = "", text: bool = False) -> float:
    """A finite float >= 0 (and <= ``high`` when given); see ``number``."""
    return number(name, value, low=0.0, high=high, unit=unit, text=text)


def optional_positive(name: str, value, **kwargs) -> float | None:
    """None, or ``positive(name, value, **kwargs)``."""
    return None if value is None else positive(name, value, **kwargs)


def integer(name: str, value, *, low: int | None = None, high: int | None = None, text: bool = False) -> int:
    """An ``int`` (numpy integers and integral strings with ``text`` too; never a bool or 2.5) in [low, high]."""
    if isinstance(value, str) and text:
        stripped = value.strip()
        if len(stripped) > 30 or not stripped.lstrip("+-").isdigit():
            raise ValueError(f"{name}: expected an integer, got {show(value)}")
        value = int(stripped)
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        raise CheckTypeError(f"{name}: expected an integer, got {show(value)}")
    k = int(value)
    if low is not None and k < low:
        raise ValueError(f"{name}: must be at least {low}, got {show(value)}")
    if high is not None and k > high:
        raise ValueError(f"{name}: must be at most {high}, got {show(value)}")
    return k


def positive_int(name: str, value, *, high: int | None = MAX_COUNT, text: bool = False) -> int:
    """An int >= 1 (and <= ``high``, MAX_COUNT by default); see ``integer``."""
    return integer(name, value, low=1, high=high, text=text)


def non_negative_int(name: str, value, *, high: int | None = MAX_COUNT, text: bool = False) -> int:
    """An int >= 0 (and <= ``high``, MAX_COUNT by default); see ``integer``."""
    return integer(name, value, low=0, high=high, text=text)


def seed(name: str, value, *, text: bool = False) -> int:
    """A random seed: an int in [0, MAX_SEED]; see ``integer``."""
    return integer(name, value, low=0, high=MAX_SEED, text=text)


def _array(name: str, value, what: str) -> np.ndarray:
    if isinstance(value, (str, bytes)) or value is None:
        raise CheckTypeError(f"{name}: expected {what}, got {show(value)}")
    try:
        a = np.asarray(value, dtype=float)
    except OverflowError:
        raise ValueError(f"{name}: must be finite, got {show(value)}") from None
    except (TypeError, ValueError):
        raise CheckTypeError(f"{name}: expected {what}, got {show(value)}") from None
    if a.dtype == bool:
        raise CheckTypeError(f"{name}: expected {what}, got {show(value)}")
    return a.reshape(-1)


def _finite_bounded(name: str, a: np.ndarray, value, high: float | None, unit: str) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {show(value)}")
    if high is not None and np.any(np.abs(a) > high):
        raise ValueError(f"{name}: magnitudes must be at most {_bound_text(high, unit)}, "
                         f"got {show(value)}")


def vector(name: str, value, size: int | None = None, *, high: float | None = None, unit: str = "") -> np.ndarray:
    """A 1-D float array (of ``size`` numbers when given), finite, each ``|x| <= high`` when given."""
    what = f"{size} numbers" if size is not None else "numbers"
    a = _array(name, value, what)
    if size is not None and a.size != size:
        raise ValueError(f"{name}: expected {size} numbers, got {a.size}")
    _finite_bounded(name, a, value, high, unit)
    return a


def positive_array(name: str, value, size: int, *, high: float | None = None, unit: str = "") -> np.ndarray:
    """``size`` floats > 0 (one value is repeated ``size`` times), finite and <= ``high`` when given."""
    a = _array(name, value, f"a number or {size} numbers")
    if a.size == 1:
        a = np.full(size, a[0])
    if a.size != size:
        raise ValueError(f"{name}: expected 1 or {size} values, got {a.size}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"{name}: must be positive and finite, got {show(value)}")
    _finite_bounded(name, a, value, high, unit)
    return a


# ---------------------------------------------------------------------------------------------
# Simulation settings (the scenario, ``simulate`` and the CLI share these).


def _setting(name: str, value, text: bool, valid, reason: str, within, limit: str) -> float:
    """The shape of the simulation settings below: ``valid(x, value)`` or ``<name>: <reason>``, then
    ``within(x)`` or ``<name>: <limit>`` (the documented bound)."""
    value, x = _real(name, value, text)
    if not valid(x, value):
        raise ValueError(f"{name}: {reason}, got {show(value)}")
    if not within(x):
        raise ValueError(f"{name}: {limit}, got {show(value)}")
    return x


def duration(value, name: str = "duration", *, text: bool = False) -> float:
    """Simulated time in (0, MAX_DURATION] s."""
    return _setting(name, value, text, lambda x, v: x > 0 and (math.isfinite(x) or isinstance(v, numbers.Integral)),
                    "must be positive and finite (seconds)", lambda x: x <= MAX_DURATION,
                    f"must be at most MAX_DURATION = {MAX_DURATION:g} s")


def accuracy(value, name: str = "accuracy", *, text: bool = False) -> float | None:
    """Integrator target accuracy in [MIN_ACCURACY, 1); None (the integrator's default) passes through."""
    if value is None:
        return None
    return _setting(name, value, text, lambda x, v: math.isfinite(x) and 0 < x < 1, "must lie in (0, 1)",
                    lambda x: x >= MIN_ACCURACY, f"must be at least MIN_ACCURACY = {MIN_ACCURACY:g}")


def max_step(value, name: str = "max_step", *, text: bool = False) -> float | None:
    """The integrator's largest step in [MIN_STEP, MAX_DURATION] s; None (no cap) passes through."""
    if value is None:
        return None
    x = _setting(name, value, text, lambda x, v: math.isfinite(x) and x > 0, "must be positive and finite (seconds)",
                 lambda x: x >= MIN_STEP, f"must be at least MIN_STEP = {MIN_STEP:g} s")
    return min(x, MAX_DURATION)


def integrator(name: str, value) -> str | None:
    """``value`` if it is DISCRETE_SCHEME or one of ERROR_CONTROLLED_SCHEMES; None (the caller's default)
    passes through.

    Raises:
        ValueError: a refused scheme, with its reason (``integrator: 'explicit_euler' is fixed-step ...``),
            or an unknown name (see ``choice``); CheckTypeError when ``value`` is not a string.
    """
    if value is None:
        return None
    if isinstance(value, str) and value in REFUSED_SCHEMES:
        raise ValueError(f"{name}: {show(value)} {REFUSED_SCHEMES[value]}; use one of "
                         f"{', '.join((DISCRETE_SCHEME, *ERROR_CONTROLLED_SCHEMES))}")
    return choice(name, value, (DISCRETE_SCHEME, *ERROR_CONTROLLED_SCHEMES))
