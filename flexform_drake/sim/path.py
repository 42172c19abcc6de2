"""Which path a run takes: the discrete twin, the continuous twin, or the interpreted diagram.

- **discrete twin** (``sim/discrete.py``): the integration scheme ``DISCRETE_SCHEME``; the compiled
  library integrates each period itself (Dormand–Prince 5(4), the monitor's checks at every step).
  It needs the compiled twin and kept systems that sample and hold; otherwise the run takes the
  continuous twin with Drake's ``FALLBACK_SCHEME`` (``RunPath.reason`` says why).
- **continuous twin** (``CompiledFormationSystem``): any of Drake's schemes; Drake's integrator
  calls the compiled ẋ = f(x) once per evaluation.
- **interpreted diagram**: ``compiled=False``, or when the twin cannot be made.
"""

from __future__ import annotations

import dataclasses

from pydrake.systems.analysis import SimulatorConfig
from pydrake.systems.framework import DiagramBuilder

from flexform_drake.checks import DISCRETE_SCHEME
from flexform_drake.sim.compile import built_twin, compile_parts
from flexform_drake.sim.config import DEFAULT_ACCURACY, default_accuracy
from flexform_drake.sim.diagram import add_loggers
from flexform_drake.sim.discrete import NotDiscrete, Settings, discrete_twin
from flexform_drake.sim.periods import PeriodError, twin_period
from flexform_drake.sim.twin import TwinParts

FALLBACK_SCHEME = "runge_kutta5"
DISCRETE, CONTINUOUS, INTERPRETED = "discrete twin", "continuous twin", "interpreted diagram"


@dataclasses.dataclass
class RunPath:
    """The handles a run simulates, the path's name (DISCRETE, CONTINUOUS or INTERPRETED), the
    SimulatorConfig it runs with, and why it is not the discrete twin when that was asked for."""

    handles: object
    name: str
    config: SimulatorConfig
    reason: str | None = None


def check_period(period, duration: float, scheme: str) -> float | None:
    """``period`` (s) checked against ``duration`` before anything is built (None passes through).

    Raises:
        PeriodError: a bad value or one that does not divide the duration (``periods.twin_period``),
            or a period for a scheme other than DISCRETE_SCHEME.
    """
    if period is None:
        return None
    if scheme != DISCRETE_SCHEME:
        raise PeriodError(f"period: only the discrete twin (integrator {DISCRETE_SCHEME!r}) has a period, "
                          f"got integrator {scheme!r}")
    return twin_period(duration, {}, period)


def _fallback(config: SimulatorConfig) -> SimulatorConfig:
    """The config of the continuous path in place of the discrete scheme: FALLBACK_SCHEME, at its own
    default accuracy unless another accuracy was asked for."""
    accuracy = config.accuracy
    if accuracy == DEFAULT_ACCURACY.get(DISCRETE_SCHEME):
        accuracy = default_accuracy(FALLBACK_SCHEME)
    return SimulatorConfig(integration_scheme=FALLBACK_SCHEME, max_step_size=config.max_step_size,
                           accuracy=accuracy, use_error_control=True, start_time=0.0,
                           target_realtime_rate=config.target_realtime_rate,
                           publish_every_time_step=config.publish_every_time_step)


def choose_path(handles, config: SimulatorConfig, duration: float, *, compiled: bool = True,
                period: float | None = None) -> RunPath:
    """The path a run of ``handles`` (a built FormationDiagram) over ``duration`` s takes with ``config``.

    ``period``: the discrete twin's period (s; default ``periods.twin_period``'s). A period the user
    set that breaks the rules is a PeriodError; a default one that cannot be met (a duration that
    is not a whole number of camera periods) sends the run to the continuous path.
    """
    return twin_path(compile_parts(handles) if compiled else None, handles, config, duration, period)


def choose_unbuilt_path(handles, builder: DiagramBuilder, config: SimulatorConfig, duration: float, *,
                        period: float | None = None) -> RunPath:
    """``choose_path`` for ``handles`` added into ``builder`` with ``log=False`` and not built yet, for
    a run that logs: the twin is read from the builder (``compile_parts(builder=)``) and logs; the
    diagram, with the loggers of ``add_formation(log=True)`` (``add_loggers``), is built only when
    it is what runs. When the twin cannot be made from the builder, the diagram is built and
    ``choose_path`` runs on it (its warning then names the systems as the built diagram does)."""
    parts = compile_parts(handles, builder=builder, quiet=True, log=True)
    if parts is None:
        return choose_path(add_loggers(builder, handles).build(builder), config, duration, period=period)
    chosen = twin_path(parts, handles, config, duration, period)
    if chosen.handles is handles:
        add_loggers(builder, handles).build(builder)
    return chosen


def twin_path(twin: TwinParts | None, handles, config: SimulatorConfig, duration: float,
              period: float | None = None) -> RunPath:
    """``choose_path`` once the twin is compiled: ``twin`` (its ``TwinParts``; None: none could be
    made) runs, else ``handles``, with the rules of ``choose_path``. Only the Diagram of the path
    taken is built; one that Drake refuses to wire runs ``handles`` (``compile.built_twin``)."""
    def continuous(cfg: SimulatorConfig, reason: str | None = None) -> RunPath:
        made = built_twin(twin.continuous) if twin is not None else None
        return RunPath(made or handles, CONTINUOUS if made else INTERPRETED, cfg, reason)

    if config.integration_scheme != DISCRETE_SCHEME:
        return continuous(config)
    reason = "no compiled twin"
    if twin is not None:
        settings = Settings(accuracy=float(config.accuracy), max_step=float(config.max_step_size))
        try:
            made = built_twin(lambda: discrete_twin(twin, duration, settings, period))
        except NotDiscrete as error:
            reason = error.reason
        except PeriodError as error:
            if period is not None:
                raise
            reason = str(error).removeprefix("period: ")
        else:
            if made is not None:
                return RunPath(made, DISCRETE, config)
            return RunPath(handles, INTERPRETED, _fallback(config), "the twin's diagram could not be built")
    return continuous(_fallback(config), reason)
