"""The Lyapunov monitor's settings (``MonitorOptions``) and ``attach_monitor``, for any Simulator.

``simulate()`` uses these; so can a user who drives Drake's Simulator by hand::

    simulator = Simulator(handles.diagram)
    handles.set_initial_state(simulator.get_mutable_context())
    monitor = ff.attach_monitor(simulator, handles)
    simulator.AdvanceTo(10.0)           # raises RuntimeError when the monitor stops the run
    result = ff.collect_result(simulator, handles, monitor)
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from flexform_drake import checks
from flexform_drake.model.dynamics import friction_torque
from flexform_drake.model.state import velocities
from flexform_drake.sim.discrete import DiscreteFormation
from flexform_drake.sim.loop import external_torques_wired, outside_loop_inputs
from flexform_drake.sim.twin import CompiledFormation
from flexform_drake.systems.lyapunov import lyapunov_value, reference_energy
from flexform_drake.systems.monitor import LyapunovMonitor

__all__ = ["MONITOR_CHECKS", "MonitorOptions", "attach_monitor"]

# The monitor evaluates U at most this many times per run (evenly in simulated time) by default.
MONITOR_CHECKS = 500


@dataclasses.dataclass(frozen=True)
class MonitorOptions:
    """Settings of the Lyapunov monitor (``systems.monitor.LyapunovMonitor``).

    Attributes:
        enabled: check Theorem 3.1 along the run (False: no monitor).
        period: simulated seconds between full checks (> 0); None: the run's duration / MONITOR_CHECKS.
            Finiteness and the joint-speed bound are checked after every step whatever the period.
            (The discrete twin runs every check at every accepted step, in compiled code: no period.)
        rtol: a fixed tolerance rtol x U(0) for the rise of U (> 0), instead of the one measured from
            the energy balance; None: measured.
        enforce: stop the run on a failed identity or integrated check (True) or only report it
            (False); None: decided by what the diagram wires: stop for the paper's loop and for
            friction alone, report when noise, sampling, delay, saturation or a model mismatch are
            wired, or a torque on a plant's ``external_torque`` (``sim.loop``); eq. (31) need not
            hold there. Divergence always stops the run.
    """

    enabled: bool = True
    period: float | None = None
    rtol: float | None = None
    enforce: bool | None = None

    def __post_init__(self):
        object.__setattr__(self, "enabled", checks.flag("monitor.enabled", self.enabled))
        if self.period is not None:
            object.__setattr__(self, "period", checks.positive("monitor.period", self.period, unit="s"))
        if self.rtol is not None:
            object.__setattr__(self, "rtol", checks.positive("monitor.rtol", self.rtol))
        if self.enforce is not None:
            object.__setattr__(self, "enforce", checks.flag("monitor.enforce", self.enforce))


def _friction_power(handles, layout):
    """x -> Σ_i q̇_i · τ_f,i(q̇_i) (W) over the continuous state x, or None without friction."""
    arms = [(i, f) for i, f in enumerate(handles.frictions) if f is not None and not f.is_zero]
    if not arms:
        return None

    def power(x):
        v = velocities(layout.states(x))
        return sum(float(np.dot(v[i], friction_torque(f, v[i]))) for i, f in arms)

    return power


def _default_enforce(handles) -> bool:
    d = handles.disturbances  # what the factory actually wired (None: the paper's loop)
    return (d is None or d.only_dissipative) and not external_torques_wired(handles)


def attach_monitor(simulator: Simulator, handles, options: MonitorOptions | None = None, *,
                   duration: float | None = None, progress=None) -> LyapunovMonitor:
    """Attaches the Lyapunov monitor to ``simulator`` (``Simulator.set_monitor``) and returns it.

    On the discrete twin the checks run in its compiled integrator at every accepted step and the
    monitor reads their record (``LyapunovMonitor.record``); it is set on the simulator only to
    show progress. Attach after the initial state is set: with ``options.rtol`` the tolerance is rtol x U of the
    context's state now.

    Args:
        simulator: a Simulator of ``handles.diagram``; the monitor reads its context.
        handles: the formation's handles (``build_formation_diagram``, ``add_formation`` after
            ``build``, or ``compile_formation``): they provide ``lyapunov_rates`` and the loggers.
        options: ``MonitorOptions`` (default: enabled, period duration / MONITOR_CHECKS).
        duration: the run's horizon (s), for the default period; default the scenario's duration.
        progress: callable(t) after every step (a progress bar), or None.

    Returns:
        The ``LyapunovMonitor``: after the run ``monitor.verdict()`` says what it found, and
        ``monitor.stopped`` is the verdict that ended the run early (None if none did).
    """
    options = MonitorOptions() if options is None else options
    checks.instance("options", options, MonitorOptions, "MonitorOptions or None")
    checks.instance("simulator", simulator, Simulator, "a pydrake Simulator")
    if not callable(getattr(handles, "lyapunov_rates", None)):
        raise checks.CheckTypeError(f"handles: the monitor needs handles with lyapunov_rates(root_context) (a "
                                    f"FormationDiagram from add_formation or build_formation_diagram), got "
                                    f"{type(handles).__name__}")
    if not options.enabled:
        raise ValueError("options.enabled: is False; attach no monitor instead")
    horizon = handles.scenario.duration if duration is None else checks.duration(duration)
    layout = handles.state_layout
    w_index = layout.dissipation_indices
    rise_tolerance = None
    if options.rtol is not None:
        root = simulator.get_context()
        x0 = (handles.state_vector(root) if isinstance(handles, CompiledFormation)  # the twins know their state
              else root.get_continuous_state_vector().CopyToVector())
        rise_tolerance = options.rtol * float(lyapunov_value(handles.scenario, layout.states(x0)))
    monitor = LyapunovMonitor(
        rates=handles.lyapunov_rates,
        dissipated=lambda ctx: float(np.sum(ctx.get_continuous_state_vector().CopyToVector()[w_index])),
        velocity_indices=layout.velocity_indices,
        period=horizon / MONITOR_CHECKS if options.period is None else options.period,
        enforce=_default_enforce(handles) if options.enforce is None else options.enforce,
        friction_power=_friction_power(handles, layout), rise_tolerance=rise_tolerance,
        reference_energy=reference_energy(handles.scenario), progress=progress,
        outside_loop=outside_loop_inputs(handles))
    if isinstance(handles, DiscreteFormation):  # the checks run in its compiled integrator
        handles.configure_checks(monitor)
        monitor.record = handles.memory
        if progress is None:  # nothing to do after a step: the run ends itself at a stop
            return monitor
    monitor.attach(simulator)
    return monitor


def attach_progress(simulator: Simulator, progress) -> None:
    """Calls ``progress(t)`` after every step, for runs without a monitor."""
    def show_progress(ctx):
        progress(ctx.get_time())
        return EventStatus.DidNothing()

    simulator.set_monitor(show_progress)
