"""Simulating a formation scenario with Drake's Simulator: ``simulate`` and its public steps.

``simulate(scenario)`` is four steps, each usable on its own:

1. build: ``build_formation_diagram`` (or the caller's factory), then the compiled twin
   (``sim.compile.compile_formation``) unless ``compiled=False``; a twin cached before for the
   same scenario (up to its initial state) is recalled without building the diagram (``sim.recall``);
2. monitor: ``attach_monitor`` (``sim.monitoring``) with ``MonitorOptions``;
3. advance: ``Simulator.AdvanceTo`` with the merged ``SimulatorConfig`` (``sim.config``);
4. collect: ``collect_result`` reads the loggers into a ``SimulationResult`` (``sim.result``).
"""

from __future__ import annotations

import contextlib
import gc
import inspect
import sys
import time

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from tqdm import tqdm

from flexform_drake import checks
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim import recall
from flexform_drake.sim.compile import start_shared
from flexform_drake.sim.config import simulator_config
from flexform_drake.sim.diagram import add_formation, build_formation_diagram
from flexform_drake.sim.discrete import DiscreteFormation
from flexform_drake.sim.monitoring import MonitorOptions, attach_monitor, attach_progress
from flexform_drake.sim.path import DISCRETE, RunPath, check_period, choose_path, choose_unbuilt_path, twin_path
from flexform_drake.sim.result import SimulationResult
from flexform_drake.systems.lyapunov import MonitorVerdict
from flexform_drake.systems.monitor import LyapunovMonitor

__all__ = ["MonitorOptions", "attach_monitor", "collect_result", "monitor_options", "simulate"]

# The progress bar appears only for runs that take longer than this (wall seconds).
PROGRESS_DELAY = 1.0
_OWN_ARGUMENTS = ("duration", "accuracy", "integrator", "max_step", "config", "period", "monitor", "monitor_period",
                  "monitor_rtol", "monitor_enforce", "progress", "compiled", "build")


def monitor_options(monitor: bool | MonitorOptions = True, *, period: float | None = None, rtol: float | None = None,
                    enforce: bool | None = None) -> MonitorOptions:
    """``simulate``'s ``monitor`` argument and its ``monitor_*`` shorthands as one ``MonitorOptions``.

    A shorthand fills a field that ``monitor`` leaves at None; one that disagrees with a field the
    given MonitorOptions sets is a ValueError naming both.
    """
    shorthands = {"period": None if period is None else checks.positive("monitor_period", period, unit="s"),
                  "rtol": None if rtol is None else checks.positive("monitor_rtol", rtol),
                  "enforce": None if enforce is None else checks.flag("monitor_enforce", enforce)}
    if not isinstance(monitor, MonitorOptions):
        return MonitorOptions(enabled=checks.flag("monitor", monitor), **shorthands)
    fields = {}
    for field, value in shorthands.items():
        own = getattr(monitor, field)
        if value is not None and own is not None and value != own:
            raise ValueError(f"monitor_{field}: {checks.show(value)} conflicts with monitor.{field} = "
                             f"{checks.show(own)}; give it in one place")
        fields[field] = own if own is not None else value
    return MonitorOptions(enabled=monitor.enabled, **fields)


def _check_build(build, build_kwargs: dict) -> None:
    if not callable(build):
        raise checks.CheckTypeError(f"build: expected a diagram factory (callable), got {checks.show(build)}")
    target = add_formation if build is build_formation_diagram else build  # its **kwargs are add_formation's
    parameters = inspect.signature(target).parameters
    if any(p.kind is p.VAR_KEYWORD for p in parameters.values()):
        return
    accepted = [name for name, p in parameters.items() if p.kind is p.KEYWORD_ONLY or
                (p.kind is p.POSITIONAL_OR_KEYWORD and name not in ("builder", "scenario"))]
    for name in build_kwargs:
        if name not in accepted:
            hint = checks.did_you_mean(name, (*_OWN_ARGUMENTS, *accepted))
            raise TypeError(f"{name}: not an argument of simulate() or of its build factory "
                            f"{getattr(build, '__name__', 'build')}(){hint}")


def collect_result(simulator: Simulator, handles, monitor: LyapunovMonitor | None = None, *,
                   config: SimulatorConfig | None = None, wall_seconds: float = float("nan"),
                   dense=None, path: str = "") -> SimulationResult:
    """The ``SimulationResult`` of a run that ``simulator`` has advanced (by ``simulate`` or by hand).

    Args:
        simulator: the Simulator of ``handles.diagram`` after ``AdvanceTo``.
        handles: the formation's handles; their state and dissipation loggers are read.
        monitor: the monitor from ``attach_monitor``, or None (verdict "not monitored"). Unless it
            stopped the run, it checks the final state once more, whatever its period.
        config: the SimulatorConfig applied, for the result's integrator and accuracy fields
            (default: the integrator's target accuracy, and integrator "unknown": Drake's Python
            bindings do not name the scheme of a configured integrator).
        wall_seconds: wall time of the advance (s). dense: the integrator's dense output, if any.
        path: which path ran (``sim.path``: "discrete twin", "continuous twin", "interpreted diagram").
    """
    checks.instance("simulator", simulator, Simulator, "a pydrake Simulator")
    root = simulator.get_context()
    verdict = MonitorVerdict("ok", None, "not monitored (monitor=False)")
    if monitor is not None:
        if monitor.stopped is None:
            monitor.period = 0.0
            monitor.check(root)
        verdict = monitor.verdict()
    integ = simulator.get_integrator()
    scheme = config.integration_scheme if config is not None else "unknown"
    accuracy = float(config.accuracy) if config is not None else float(integ.get_target_accuracy())
    counts = handles.counts(root) if isinstance(handles, DiscreteFormation) else {  # the discrete twin's own
        "steps": integ.get_num_steps_taken(), "derivative_evaluations": integ.get_num_derivative_evaluations()}
    if isinstance(handles, DiscreteFormation):  # its period record holds every arm at once
        times, states, dissipated = handles.logged_states(root)
    else:
        logs = [lg.FindLog(root) for lg in handles.state_loggers]
        times, states = logs[0].sample_times(), np.stack([lg.data().T for lg in logs], axis=1)
        dissipated = np.stack([lg.FindLog(root).data()[0] for lg in handles.dissipation_loggers], axis=1)
    return SimulationResult(scenario=handles.scenario, times=times, states=states,
                            dissipated=dissipated, monitor=verdict,
                            max_U_rise=monitor.max_rise if monitor else float("nan"), wall_seconds=wall_seconds,
                            steps=int(counts["steps"]), derivative_evaluations=int(counts["derivative_evaluations"]),
                            integrator=scheme, accuracy=accuracy, dense=dense, state_slices=handles.state_layout,
                            energy_drift=monitor.max_drift if monitor else float("nan"), path=path)


def _advance(simulator: Simulator, cfg: SimulatorConfig, duration: float, monitor: LyapunovMonitor | None):
    """AdvanceTo(duration); (wall seconds, dense output or None). A monitor's stop ends the run, not the call."""
    integ = simulator.get_mutable_integrator()
    # Drake's implicit integrators abort in StopDenseIntegration after a rejected first step
    # (RemoveFinalSegment on an empty trajectory), so dense output is used for explicit ones only.
    use_dense = cfg.integration_scheme.startswith(("runge_kutta", "bogacki"))  # (the discrete twin: no dense)
    start = time.perf_counter()
    dense_started = False
    try:
        simulator.Initialize()
        if use_dense:
            integ.StartDenseIntegration()
            dense_started = True
        simulator.AdvanceTo(duration)
    except RuntimeError:
        # Drake raises (rather than returning kEventHandlerFailed) when a monitor fails.
        if monitor is None or monitor.stopped is None:
            raise
    wall = time.perf_counter() - start
    return wall, (integ.StopDenseIntegration() if dense_started else None)


@contextlib.contextmanager
def collector_paused():
    """Python's cyclic garbage collector paused within (if it is on; restored on exit, also after an
    error). Building a diagram and reading it for its twin make many small objects that live on,
    and each full collection walks them all; cycles made meanwhile are collected after."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _recalled_or_built(scenario, cfg, duration, period, compiled, build, build_kwargs) -> RunPath:
    """The path of the run: the twin recalled from the cache without building the diagram when it can
    be (``sim.recall``), else ``choose_path`` on the built diagram (remembering its twin for next time;
    the default factory's diagram is built only if it runs: ``choose_unbuilt_path``)."""
    key = recall.scenario_key(scenario, build_kwargs) if compiled and build is build_formation_diagram else None
    twin = recall.recall(scenario, key, build_kwargs) if key is not None else None
    if twin is not None:
        chosen = twin_path(twin, None, cfg, duration, period)
        if chosen.handles is not None:  # (None: its Diagram could not be built; the diagram runs)
            return chosen
    if compiled:
        start_shared()  # the library's shared part compiles while the diagram is built
    if key is None:
        chosen = choose_path(build(scenario, **build_kwargs), cfg, duration, compiled=compiled, period=period)
    else:  # build_formation_diagram's diagram, built only if it runs
        builder = DiagramBuilder()
        chosen = choose_unbuilt_path(build(scenario, builder=builder, log=False, **build_kwargs), builder, cfg,
                                     duration, period=period)
        recall.remember(key, chosen.handles)
    return chosen


def simulate(scenario: Scenario, *, duration: float | None = None, accuracy: float | None = None,
             integrator: str | None = None, max_step: float | None = None, config: SimulatorConfig | None = None,
             period: float | None = None, monitor: bool | MonitorOptions = True, monitor_period: float | None = None,
             monitor_rtol: float | None = None, monitor_enforce: bool | None = None, progress: bool = False,
             compiled: bool = True, build=build_formation_diagram, **build_kwargs) -> SimulationResult:
    """Runs ``scenario`` with an error-controlled integrator and returns the logged result.

    Every argument is checked before anything is built (ValueError or TypeError naming it); an
    argument that neither ``simulate`` nor ``build`` takes is a TypeError naming it.

    Args:
        scenario: what to simulate; its ``duration`` and ``accuracy`` are the defaults.
        duration: simulated time (s), in (0, checks.MAX_DURATION]; default the scenario's.
        integrator, accuracy, max_step, config: the integrator settings, merged field by field into
            one SimulatorConfig (``sim.config.simulator_config`` documents the precedence: explicit
            argument, then a set field of ``config``, then the scenario's accuracy, then defaults).
            The scheme picks the path (``sim.path``): ``checks.DISCRETE_SCHEME`` (the default) runs
            the discrete twin, whose compiled library integrates every period itself with a
            Dormand-Prince 5(4) pair at ``accuracy`` and steps of at most ``max_step``; Drake's
            schemes run the continuous twin (or, ``compiled=False``, the diagram itself). The
            result's ``path`` says which ran.
        period: the discrete twin's period (s): the state is logged and the kept systems' outputs
            are held once per period. Default: the cameras' sample period when they sample, else
            duration / 1000, at most 0.1 s (``sim.periods.twin_period``); it must divide the
            duration and every camera period.
        monitor: True/False, or ``MonitorOptions``: check Theorem 3.1 along the run
            (``systems.monitor.LyapunovMonitor``). ``monitor_period`` (s), ``monitor_rtol`` and
            ``monitor_enforce`` are shorthands for its fields (see ``monitor_options``).
        progress: show a tqdm bar over simulated time on stderr (after PROGRESS_DELAY wall seconds).
        compiled: simulate the diagram's compiled twin (``sim.compile.compile_formation``: the same
            equations as one C library over the same state layout); it falls back to the diagram
            itself, with a warning, when it cannot compile. ``compiled=False`` runs the diagram
            itself with Drake's integrator (the discrete scheme then becomes ``runge_kutta5``).
        build: diagram factory with the signature of ``build_formation_diagram``; ``build_kwargs``
            are passed to it (e.g. ``implementation="python"``).

    Returns:
        SimulationResult. When the monitor stops the run (status "stopped" or "diverged"), the
        result ends there and ``result.monitor`` says which check tripped, when and by how much.
    """
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    duration = checks.duration(scenario.duration if duration is None else duration)
    cfg = simulator_config(scenario, integrator=integrator, accuracy=accuracy, max_step=max_step, config=config)
    period = check_period(period, duration, cfg.integration_scheme)
    options = monitor_options(monitor, period=monitor_period, rtol=monitor_rtol, enforce=monitor_enforce)
    progress = checks.flag("progress", progress)
    compiled = checks.flag("compiled", compiled)
    _check_build(build, build_kwargs)

    with collector_paused():
        chosen = _recalled_or_built(scenario, cfg, duration, period, compiled, build, build_kwargs)
    handles, cfg = chosen.handles, chosen.config
    simulator = Simulator(handles.diagram)
    if chosen.name != DISCRETE:  # the discrete twin has no continuous state: Drake's integrator idles
        ApplySimulatorConfig(cfg, simulator)
    handles.set_initial_state(simulator.get_mutable_context())
    bar = _progress_bar(scenario, duration) if progress else None
    on_step = None if bar is None else (lambda t: bar.update(min(t, duration) - bar.n))
    watcher = None
    if options.enabled:
        watcher = attach_monitor(simulator, handles, options, duration=duration, progress=on_step)
    elif on_step is not None:
        attach_progress(simulator, on_step)
    try:
        wall, dense = _advance(simulator, cfg, duration, watcher)
    finally:
        if bar is not None:
            bar.close()
    return collect_result(simulator, handles, watcher, config=cfg, wall_seconds=wall, dense=dense, path=chosen.name)


def _progress_bar(scenario: Scenario, duration: float):
    return tqdm(total=duration, unit="s", unit_scale=False, desc=f"{scenario.name} (simulated s)", file=sys.stderr,
                delay=PROGRESS_DELAY, leave=False, dynamic_ncols=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} s [{elapsed}<{remaining}]")
