"""Simulating a formation scenario with Drake's Simulator (``simulate``); the result is ``sim.result``."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import EventStatus

from flexform_drake import checks
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.result import CONVERGED_FORMATION_ERROR, CONVERGED_VELOCITY, SimulationResult
from flexform_drake.systems.lyapunov import MonitorVerdict, reference_energy, state_layout
from flexform_drake.systems.monitor import LyapunovMonitor

__all__ = ["CONVERGED_FORMATION_ERROR", "CONVERGED_VELOCITY", "SimulationResult", "check_integrator",
           "DEFAULT_INTEGRATOR", "default_accuracy", "simulate", "simulator_config"]

# Integrator defaults, chosen by fidelity (benchmarks/bench_defaults.py, docs/performance.md): the
# cheapest setting that ends paper Cases 1-3, both methods, within 1e-6 rad and 1e-6 rad/s of a tight
# reference with |U + sum W_i - U(0)| <= 1e-6 U(0), and still does at 2x and 4x looser accuracy
# (RK5's final deviation is not monotone in the accuracy): RK5 at 5e-7 with steps of at most 0.1 s
# (compiled twin: worst 7.5e-9 rad, 6.9e-8 rad/s, 2.0e-7 U(0)). RK5's steps are bounded by stability
# (|lambda| ~ 16-25 /s near rest), not by the accuracy, so tighter costs little (2e-7: +1 %
# evaluations). RK3 needs 2.5e-7 for the same margin (+19 %); radau3 misses the energy balance
# (1e-4 U(0) at 1e-6). So RK5 at every team size; a radau3 or RK3 run asked for by name gets its most
# faithful setting.
DEFAULT_INTEGRATOR = "runge_kutta5"
DEFAULT_ACCURACY = {"runge_kutta5": 5e-7, "runge_kutta3": 2.5e-7, "radau3": 1e-6}
FALLBACK_ACCURACY = 1e-6
# The monitor evaluates U at most this many times per run (evenly in simulated time).
MONITOR_CHECKS = 500
# Largest integrator step (s), just below RK5's stability bound near rest (~0.14-0.2 s on the paper
# cases): at the bound the step-size controller chatters and leaves |q̇| ~ 1e-5 rad/s where the
# reference is at rest to 1e-11 (2 s: 6.7e-6 rad/s off; 0.12 s: 1.1e-6; 0.1 s: 6.9e-8), for +6 %
# evaluations (benchmarks/bench_defaults.py).
DEFAULT_MAX_STEP = 0.1


def default_accuracy(integrator: str) -> float:
    return DEFAULT_ACCURACY.get(integrator, FALLBACK_ACCURACY)

# Drake's schemes (GetIntegrationSchemes) that estimate their error, so that a target accuracy
# means something; the others, and why simulate refuses them (tests/test_simulation.py probes both).
ERROR_CONTROLLED_SCHEMES = ("bogacki_shampine3", "implicit_euler", "radau1", "radau3", "runge_kutta3",
                            "runge_kutta5", "velocity_implicit_euler")
REFUSED_SCHEMES = {
    "explicit_euler": "is fixed-step (no error estimate, so no accuracy control)",
    "runge_kutta2": "is fixed-step (no error estimate, so no accuracy control)",
    "semi_explicit_euler": "is fixed-step (no error estimate, so no accuracy control)",
    "cenic": "needs a MultibodyPlant named 'plant' (a contact integrator)",
}
# The progress bar appears only for runs that take longer than this (wall seconds).
PROGRESS_DELAY = 1.0


def check_integrator(name, argument: str = "integrator") -> str | None:
    """``name`` if it is one of ERROR_CONTROLLED_SCHEMES (None passes through), else a one-line ValueError."""
    if name is None:
        return None
    if isinstance(name, str) and name in REFUSED_SCHEMES:
        raise ValueError(f"{argument}: {name!r} {REFUSED_SCHEMES[name]}; use one of "
                         f"{', '.join(ERROR_CONTROLLED_SCHEMES)}")
    return checks.choice(argument, name, ERROR_CONTROLLED_SCHEMES)


def simulator_config(scenario: Scenario, *, integrator: str | None = None, accuracy: float | None = None,
                     max_step: float | None = None, config: SimulatorConfig | None = None) -> SimulatorConfig:
    """The SimulatorConfig ``simulate`` applies, every field checked (ValueError naming it).

    Precedence, field by field: the explicit argument, then ``config``, then the defaults
    (``DEFAULT_INTEGRATOR``; the scenario's accuracy, else ``default_accuracy(scheme)``;
    DEFAULT_MAX_STEP). A given ``config`` must use error control and start at t = 0.
    """
    if config is None:
        base = SimulatorConfig(integration_scheme=DEFAULT_INTEGRATOR,
                               max_step_size=DEFAULT_MAX_STEP, accuracy=np.nan, use_error_control=True)
    elif not isinstance(config, SimulatorConfig):
        raise checks.CheckTypeError(f"config: expected a pydrake SimulatorConfig or None, got {checks.show(config)}")
    else:
        base = config
        if not base.use_error_control:
            raise ValueError("config.use_error_control: must be True (the monitor and the defaults rely on the "
                             "integrator's error control)")
        if base.start_time != 0.0:
            raise ValueError(f"config.start_time: must be 0 (runs start at t = 0), got {base.start_time!r}")
        checks.non_negative("config.target_realtime_rate", base.target_realtime_rate)
    prefix = "" if config is None else "config."
    scheme = check_integrator(integrator) if integrator is not None else check_integrator(
        base.integration_scheme, f"{prefix}integration_scheme")
    step = checks.max_step(max_step) if max_step is not None else checks.max_step(
        base.max_step_size, f"{prefix}max_step_size")
    if accuracy is not None:
        target = checks.accuracy(accuracy)
    elif config is not None:
        target = checks.accuracy(base.accuracy, "config.accuracy")
    elif scenario.accuracy is not None:
        target = checks.accuracy(scenario.accuracy, "scenario.accuracy")
    else:
        target = default_accuracy(scheme)
    return SimulatorConfig(integration_scheme=scheme, max_step_size=step, accuracy=target, use_error_control=True,
                           start_time=0.0, target_realtime_rate=base.target_realtime_rate,
                           publish_every_time_step=base.publish_every_time_step)


def _flag(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise checks.CheckTypeError(f"{name}: expected True or False, got {checks.show(value)}")
    return bool(value)


def simulate(scenario: Scenario, *, duration: float | None = None, accuracy: float | None = None,
             integrator: str | None = None, max_step: float | None = None, config: SimulatorConfig | None = None,
             monitor: bool = True, monitor_period: float | None = None, monitor_rtol: float | None = None,
             monitor_enforce: bool | None = None, progress: bool = False, compiled: bool = True,
             build=build_formation_diagram,
             **build_kwargs) -> SimulationResult:
    """Runs ``scenario`` with an error-controlled integrator and returns the logged result.

    Every argument is checked before anything is built (ValueError or TypeError naming it).

    Args:
        scenario: what to simulate; its ``duration`` and ``accuracy`` are the defaults.
        duration: simulated time (s), in (0, checks.MAX_DURATION]; default the scenario's.
        config: a pydrake ``SimulatorConfig``, applied with ``ApplySimulatorConfig``; it must use
            error control. ``integrator`` (a scheme of ERROR_CONTROLLED_SCHEMES, default
            ``DEFAULT_INTEGRATOR``), ``accuracy`` (in (0, 1); default the config's, else the
            scenario's, else ``default_accuracy``) and ``max_step`` (s, > 0; default DEFAULT_MAX_STEP)
            override its fields (see ``simulator_config``).
        monitor: check Theorem 3.1 along the run (``systems.monitor.LyapunovMonitor``: eq. (31) at
            every check, U never rising beyond the measured energy-balance error, divergence), every
            ``monitor_period`` simulated seconds (default duration / MONITOR_CHECKS). ``monitor_rtol``:
            a fixed tolerance rtol x U(0) for the rise of U instead of the measured one (the sweep's
            divergence guard). ``monitor_enforce``: stop on a failed check (default for the paper's
            loop and friction), or only report it (default when noise, sampling, delay, saturation
            or a model mismatch are wired: eq. (31) need not hold). Divergence always stops the run.
        progress: show a tqdm bar over simulated time on stderr (after PROGRESS_DELAY wall seconds).
        compiled: simulate the diagram's compiled twin (``sim.compile.compile_formation``: one C
            function over the same state layout; same integrator, same results to rounding); it
            falls back to the diagram itself, with a one-line notice, when it cannot compile.
        build: diagram factory with the signature of ``build_formation_diagram``; ``build_kwargs``
            are passed to it (e.g. ``implementation="python"``).

    Returns:
        SimulationResult. When the monitor stops the run (status "stopped" or "diverged"), the
        result ends there and ``result.monitor`` says which check tripped, when and by how much.
    """
    if not isinstance(scenario, Scenario):
        raise checks.CheckTypeError(f"scenario: expected a Scenario, got {checks.show(scenario)}")
    duration = checks.duration(scenario.duration if duration is None else duration)
    cfg = simulator_config(scenario, integrator=integrator, accuracy=accuracy, max_step=max_step, config=config)
    monitor = _flag("monitor", monitor)
    progress = _flag("progress", progress)
    compiled = _flag("compiled", compiled)
    period = duration / MONITOR_CHECKS if monitor_period is None else checks.positive("monitor_period",
                                                                                     monitor_period, unit="s")
    if monitor_rtol is not None:
        monitor_rtol = checks.positive("monitor_rtol", monitor_rtol)
    if monitor_enforce is not None:
        monitor_enforce = _flag("monitor_enforce", monitor_enforce)
    if not callable(build):
        raise checks.CheckTypeError(f"build: expected a diagram factory (callable), got {checks.show(build)}")

    handles = build(scenario, **build_kwargs)
    if compiled:
        from flexform_drake.sim.compile import compile_formation

        handles = compile_formation(handles) or handles
    simulator = Simulator(handles.diagram)
    ApplySimulatorConfig(cfg, simulator)
    root = simulator.get_mutable_context()
    handles.set_initial_state(root)
    layout = getattr(handles, "state_slices", None) or state_layout(handles)
    bar = _progress_bar(scenario, duration) if progress else None
    on_step = None if bar is None else (lambda t: bar.update(min(t, duration) - bar.n))
    d = handles.disturbances  # what the factory actually wired (None: the paper's loop)
    if monitor_enforce is None:
        monitor_enforce = d is None or d.only_dissipative
    watcher = None
    if monitor:
        if not callable(getattr(handles, "lyapunov_rates", None)):
            raise TypeError(f"build: the monitor needs handles with lyapunov_rates(root_context) (a FormationDiagram "
                            f"from add_formation or build_formation_diagram), got {type(handles).__name__}")
        w_index = [w for _, w in layout]
        v_index = [i + k for i, _ in layout for k in (2, 3)]
        U0 = None
        if monitor_rtol is not None:
            from flexform_drake.systems.lyapunov import lyapunov_value

            U0 = float(lyapunov_value(scenario, scenario.initial_state.reshape(-1, 4)))
        watcher = LyapunovMonitor(
            rates=handles.lyapunov_rates,
            dissipated=lambda ctx: float(np.sum(ctx.get_continuous_state_vector().CopyToVector()[w_index])),
            velocity_indices=np.array(v_index, dtype=int),
            period=period, enforce=monitor_enforce, friction_power=_friction_power(handles, layout),
            rise_tolerance=None if U0 is None else monitor_rtol * U0, reference_energy=reference_energy(scenario),
            progress=on_step)
        watcher.attach(simulator)
    elif on_step is not None:
        def show_progress(ctx):
            on_step(ctx.get_time())
            return EventStatus.DidNothing()

        simulator.set_monitor(show_progress)
    integ = simulator.get_mutable_integrator()
    # Drake's implicit integrators abort in StopDenseIntegration after a rejected first step
    # (RemoveFinalSegment on an empty trajectory), so dense output is used for explicit ones only.
    use_dense = cfg.integration_scheme.startswith(("runge_kutta", "bogacki"))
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
        if watcher is None or watcher.stopped is None:
            raise
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    dense = integ.StopDenseIntegration() if dense_started else None
    verdict = MonitorVerdict("ok", None, "not monitored (monitor=False)")
    if watcher is not None:
        if watcher.stopped is None:
            watcher.period = 0.0
            watcher.check(root)  # the final state, whatever the period
        verdict = watcher.verdict()
    logs = [lg.FindLog(root) for lg in handles.state_loggers]
    times = logs[0].sample_times()
    states = np.stack([lg.data().T for lg in logs], axis=1)
    dissipated = np.stack([lg.FindLog(root).data()[0] for lg in handles.dissipation_loggers], axis=1)
    return SimulationResult(scenario=scenario, times=times, states=states, dissipated=dissipated, monitor=verdict,
                            max_U_rise=watcher.max_rise if watcher else float("nan"), wall_seconds=wall,
                            steps=int(integ.get_num_steps_taken()),
                            derivative_evaluations=int(integ.get_num_derivative_evaluations()),
                            integrator=cfg.integration_scheme, accuracy=float(cfg.accuracy), dense=dense,
                            state_slices=tuple(layout), energy_drift=watcher.max_drift if watcher else float("nan"))


def _friction_power(handles, layout):
    """x -> Σ_i q̇_i · τ_f,i(q̇_i) (W) over the continuous state x, or None without friction."""
    plants = getattr(handles, "plants", None)
    d = handles.disturbances
    frictions = ([getattr(p, "friction", None) for p in plants] if plants is not None
                 else [d.friction if d is not None else None] * len(layout))
    arms = [(first, f) for (first, _), f in zip(layout, frictions, strict=True) if f is not None and not f.is_zero]
    if not arms:
        return None
    from flexform_drake.model.dynamics import friction_torque

    return lambda x: sum(float(np.dot(x[i + 2:i + 4], friction_torque(f, x[i + 2:i + 4]))) for i, f in arms)


def _progress_bar(scenario: Scenario, duration: float):
    import sys

    from tqdm import tqdm

    return tqdm(total=duration, unit="s", unit_scale=False, desc=f"{scenario.name} (simulated s)", file=sys.stderr,
                delay=PROGRESS_DELAY, leave=False, dynamic_ncols=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} s [{elapsed}<{remaining}]")
