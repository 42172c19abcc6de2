"""The discrete twin's period rules (``sim/discrete.py``).

The period is the kept systems' sample period when there are any, else ``default_period(duration)``
(the figures' resolution); a period the user sets must be positive, divide the duration and divide
every sample period of the kept systems (``twin_period``). A kept system the twin reads must hold its
output between its samples (no direct feedthrough; each of its leaves with an input updates its
discrete state by one periodic discrete update, sources inside it are seen through those:
``sample_periods``). Without kept systems one update runs ``periods_per_call`` periods.
"""

from __future__ import annotations

import math

from pydrake.systems.framework import Diagram

from flexform_drake import checks

# Periods per run by default (the figures' resolution), and the longest default period (s).
DEFAULT_PERIODS = 1000
MAX_DEFAULT_PERIOD = 0.1
# Relative slack when deciding that one time is a whole multiple of another.
MULTIPLE_RTOL = 1e-9
# A twin without kept systems runs up to this many periods per update.
PERIODS_PER_CALL = 100


class PeriodError(ValueError):
    """A period that breaks the rules (one line naming the rule)."""


def default_period(duration: float) -> float:
    """duration / DEFAULT_PERIODS, or the largest period of at most MAX_DEFAULT_PERIOD dividing the duration."""
    return duration / max(DEFAULT_PERIODS, math.ceil(duration / MAX_DEFAULT_PERIOD - MULTIPLE_RTOL))


def periods_per_call(duration: float, period: float) -> int:
    """The most periods, at most PERIODS_PER_CALL, that divide the run's duration / period periods evenly
    (1 for an unbounded run)."""
    if not math.isfinite(duration):
        return 1
    total = max(round(duration / period), 1)
    return max(k for k in range(1, PERIODS_PER_CALL + 1) if total % k == 0)


def _multiple(big: float, small: float) -> bool:
    ratio = big / small
    return round(ratio) >= 1 and abs(ratio - round(ratio)) <= MULTIPLE_RTOL * max(ratio, 1.0)


def _leaves(system):
    if isinstance(system, Diagram):
        for child in system.GetSystems():
            yield from _leaves(child)
    else:
        yield system


def sample_periods(wiring) -> tuple[dict, str | None]:
    """({kept system name: its sample period (s)}, None) for the kept systems the twin reads, or
    ({}, reason) when one of them does not hold its output between samples."""
    read = {k for k, _ in wiring.input_sources}
    periods = {}
    for index in sorted(read):
        system = wiring.kept[index].original
        name = system.get_name()
        if system.HasAnyDirectFeedthrough():
            return {}, f"{name} passes its input straight through (no sample and hold)"
        found = set()
        for leaf in _leaves(system):
            # Sources inside (noise) are seen only through the samplers: their own updates do not count.
            if leaf.num_input_ports() and leaf.CreateDefaultContext().num_discrete_state_groups():
                attribute = leaf.GetUniquePeriodicDiscreteUpdateAttribute()
                if attribute is None:
                    return {}, f"{leaf.GetSystemPathname()} has discrete updates that are not one periodic event"
                if attribute.offset_sec() != 0.0:
                    return {}, f"{leaf.GetSystemPathname()} samples with an offset"
                found.add(attribute.period_sec())
        if not found:
            return {}, f"{name} has no periodic sample"
        periods[name] = min(found)
        if any(not _multiple(p, periods[name]) for p in found):
            return {}, f"{name} samples at periods that are not multiples of each other"
    return periods, None


def twin_period(duration: float, samples: dict, period: float | None = None) -> float:
    """The discrete twin's period (s) for a run of ``duration`` whose kept systems sample at ``samples``
    ({name: period}); ``period``: the user's, checked.

    Raises:
        PeriodError: ``period`` is not positive and finite, does not divide ``duration``, or a kept
            system's sample period is not a whole number of it; with ``period`` None, when the
            duration is not a whole number of sample periods.
    """
    if period is None:
        if not samples:
            return default_period(duration)
        name, h = min(samples.items(), key=lambda item: item[1])
        if not _multiple(duration, h):
            raise PeriodError(f"period: the duration {duration:g} s is not a whole number of the sample period "
                              f"{h:g} s of {name}")
    else:
        h = checks.positive("period", period, unit="s")
        if h > duration:
            raise PeriodError(f"period: must be at most the duration {duration:g} s, got {h!r} s")
        if not _multiple(duration, h):
            raise PeriodError(f"period: must divide the duration {duration:g} s into whole periods, got {h!r} s")
    for name, sample in samples.items():
        if not _multiple(sample, h):
            raise PeriodError(f"period: the sample period {sample:g} s of {name} is not a whole number of "
                              f"periods, got {h!r} s")
    return h
