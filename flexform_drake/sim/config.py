"""The integrator settings of a run: defaults, and one ``SimulatorConfig`` merged field by field.

Precedence, field by field (``simulator_config``):

1. an explicit argument (``integrator``, ``accuracy``, ``max_step``);
2. the given ``SimulatorConfig``: its ``integration_scheme`` always (a config names its scheme, as
   in Drake's ``ApplySimulatorConfig``); its ``accuracy`` and ``max_step_size`` when they differ from
   ``SimulatorConfig()``'s defaults, so that ``SimulatorConfig(max_step_size=0.05)`` does not
   replace the scenario's accuracy with Drake's 1e-4;
3. the scenario's own ``accuracy``;
4. the library defaults: ``DEFAULT_INTEGRATOR``, ``default_accuracy(scheme)``, ``DEFAULT_MAX_STEP``.

An explicit argument that disagrees with a field the config sets (one that differs from Drake's
default) is a ValueError naming both. The defaults are chosen by fidelity (docs/performance.md).
"""

from __future__ import annotations

import math

from pydrake.systems.analysis import SimulatorConfig

from flexform_drake import checks
from flexform_drake.scenario.scenario import Scenario

__all__ = ["DEFAULT_ACCURACY", "DEFAULT_INTEGRATOR", "DEFAULT_MAX_STEP", "default_accuracy", "simulator_config"]

DEFAULT_INTEGRATOR = checks.DISCRETE_SCHEME
# Per scheme, the loosest accuracy that meets the fidelity limits of tests/test_fidelity.py and still does at
# 2x and 4x looser accuracy (benchmarks/bench_defaults.py).
DEFAULT_ACCURACY = {checks.DISCRETE_SCHEME: 2.5e-7, "runge_kutta5": 5e-7, "runge_kutta3": 2.5e-7, "radau3": 1e-6}
FALLBACK_ACCURACY = 1e-6
# Largest integrator step (s): below RK5's stability bound near rest on the paper's cases.
DEFAULT_MAX_STEP = 0.1

_DRAKE_DEFAULT = SimulatorConfig()
# SimulatorConfig field -> (simulate()'s argument for it, that argument's checker)
_FIELDS = {
    "integration_scheme": ("integrator", checks.integrator),
    "accuracy": ("accuracy", lambda name, value: checks.accuracy(value, name)),
    "max_step_size": ("max_step", lambda name, value: checks.max_step(value, name)),
}


def default_accuracy(integrator: str) -> float:
    """The default target accuracy of ``integrator`` (a scheme name)."""
    return DEFAULT_ACCURACY.get(integrator, FALLBACK_ACCURACY)


def _differs_from_drake(config: SimulatorConfig, field: str) -> bool:
    value, default = getattr(config, field), getattr(_DRAKE_DEFAULT, field)
    if isinstance(value, float) and math.isnan(value):
        return False
    return value != default


def _merged(field: str, argument, config: SimulatorConfig | None, *, config_always: bool = False):
    """The checked value of one field from the argument and the config; None when neither sets it."""
    name, check = _FIELDS[field]
    given = check(name, argument) if argument is not None else None
    if config is None:
        return given
    evident = _differs_from_drake(config, field)
    if given is not None:
        if evident and given != check(f"config.{field}", getattr(config, field)):
            raise ValueError(f"{name}: {checks.show(argument)} conflicts with config.{field} = "
                             f"{checks.show(getattr(config, field))}; give it in one place")
        return given
    return check(f"config.{field}", getattr(config, field)) if evident or config_always else None


def simulator_config(scenario: Scenario, *, integrator: str | None = None, accuracy: float | None = None,
                     max_step: float | None = None, config: SimulatorConfig | None = None) -> SimulatorConfig:
    """The SimulatorConfig a run applies, merged by the precedence of this module's docstring.

    Every field is checked (ValueError or TypeError naming it, ``config.<field>`` for the config's).
    A given ``config`` must use error control and start at t = 0; its ``target_realtime_rate`` and
    ``publish_every_time_step`` are kept.
    """
    if config is not None:
        checks.instance("config", config, SimulatorConfig, "a pydrake SimulatorConfig or None")
        if not config.use_error_control:
            raise ValueError("config.use_error_control: must be True (the monitor and the defaults rely on the "
                             "integrator's error control)")
        if config.start_time != 0.0:
            raise ValueError(f"config.start_time: must be 0 (runs start at t = 0), got {config.start_time!r}")
        checks.non_negative("config.target_realtime_rate", config.target_realtime_rate)
    base = _DRAKE_DEFAULT if config is None else config
    scheme = _merged("integration_scheme", integrator, config, config_always=True) or DEFAULT_INTEGRATOR
    step = _merged("max_step_size", max_step, config) or DEFAULT_MAX_STEP
    target = _merged("accuracy", accuracy, config)
    if target is None:
        target = (checks.accuracy(scenario.accuracy, "scenario.accuracy") if scenario.accuracy is not None
                  else default_accuracy(scheme))
    return SimulatorConfig(integration_scheme=scheme, max_step_size=step, accuracy=target, use_error_control=True,
                           start_time=0.0, target_realtime_rate=base.target_realtime_rate,
                           publish_every_time_step=base.publish_every_time_step)
