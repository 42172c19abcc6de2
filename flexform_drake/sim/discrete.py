"""The discrete twin: the compiled closed loop as one LeafSystem with a periodic discrete update, the way
``MultibodyPlant(time_step)`` runs.

At every period boundary t_k = k h one call of the compiled ``flexform_advance`` (``integrator_c.py``)
integrates ẋ = f(x, e) over [t_k, t_k+1] with an error-controlled Dormand–Prince 5(4) pair and runs the
Lyapunov monitor's checks at every accepted internal step; no Python runs inside the period. The state
at t_k is x(t_k). The update also writes it into the context's ``PeriodRecord`` (a cache entry the
update appends to, as Drake's ``VectorLogSink`` keeps its log), which the twin's loggers read: the
trajectory at every period boundary. A twin with no kept systems (the paper's loop) runs several
periods per update (``periods_per_call``, one call of ``flexform_advance_periods``), so that Drake
calls into Python once per call rather than once per period; the record is the same.

Inputs from the systems the twin keeps as they are (cameras that sample or delay, with or without
noise) are held over a period, as the camera holds them: the kept systems sample at the boundaries,
and the twin's update comes right after theirs (an offset of ``KEPT_OFFSET`` periods, so that it reads
the frame taken at t_k, exactly as the continuous diagram does on [t_k, t_k+1)).

The period follows the rules of ``sim/periods.py``; a kept system that does not sample and hold
keeps the diagram on the continuous twin (``discrete_reason`` says why). The record and the
loggers that read it are ``sim/period_record.py``.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, ValueProducer

from flexform_drake import names
from flexform_drake.model.state import ARM_STATE_SIZE
from flexform_drake.sim import integrator_c
from flexform_drake.sim.period_record import PeriodRecord, RecordSlice
from flexform_drake.sim.periods import MULTIPLE_RTOL, periods_per_call, sample_periods, twin_period
from flexform_drake.sim.relay import SinkRelay
from flexform_drake.sim.twin import CompiledFormation, TwinParts, TwinSystem, assemble
from flexform_drake.systems import monitor as monitor_module

# The twin's update comes this fraction of a period after the boundary when it reads kept systems.
KEPT_OFFSET = 1e-9
# Free running needs periods shorter than FREE_RATIO x the max step.
FREE_RATIO = 0.5
# The local-error weight is ATOL_RATIO x accuracy + accuracy x |x|.
ATOL_RATIO = 1e-3


class _Parameters(ctypes.Structure):
    _fields_ = [(name, {"int": ctypes.c_int, "double": ctypes.c_double}.get(ctype, ctypes.c_void_p))
                for name, ctype in integrator_c.PARAMETERS]


@dataclasses.dataclass(frozen=True)
class Settings:
    """The integration inside a period: accuracy (rtol; atol = ATOL_RATIO x accuracy) and max_step (s)."""

    accuracy: float
    max_step: float


class DiscreteFormationSystem(TwinSystem):
    """The discrete twin: ``TwinSystem`` whose state is discrete, updated every ``period`` s by one call
    of the compiled integrator (``integrator_c``), with the monitor's memory as a second discrete
    state group (``integrator_c.MEMORY``, zeros at the start). Without kept systems feeding it, and
    with periods shorter than FREE_RATIO x the max step, the integrator runs free (steps cut at
    ``end_time``, the run's end, and at a boundary only when that keeps at least half the step; its
    own state is scratch that it carries on from only where it left off) and the state at the other
    boundaries comes from its dense output; otherwise every boundary is a step's end. Without any
    kept system, an update runs ``count`` periods (``periods_per_call``, in one C call). Every
    update writes the boundaries it reaches into the context's ``PeriodRecord`` (``record``).
    The updates fall on the multiples of ``count`` periods: a run starts at t = 0 (or at such a
    multiple), as ``simulate()`` runs it. Between two updates the discrete state is the state at the
    end of the last update's periods (up to ``count`` periods ahead of the context's time); the
    states at the boundaries up to the context's time are those of ``logged``.

    ``configure_checks(monitor)`` switches the compiled checks on with a ``LyapunovMonitor``'s
    settings; without it only the integration runs.
    """

    def __init__(self, library, layout, wiring, period: float, settings: Settings, end_time: float = math.inf):
        if library.advance_function is None:
            raise ValueError("library: built without flexform_advance (no discrete twin)")
        self.period = float(period)
        self.offset = KEPT_OFFSET * self.period if wiring.inputs else 0.0
        # Free running when no kept system feeds the twin and the periods are shorter than the steps may
        # be: its steps then need not end at the periods (otherwise every boundary is a step's end).
        self.free = not wiring.inputs and self.period < FREE_RATIO * settings.max_step
        n, ne = layout.num_states, wiring.external_size
        self.count = periods_per_call(end_time, self.period) if not wiring.kept else 1
        self._capacity = round(end_time / self.period) + 1 if math.isfinite(end_time) else 1024
        TwinSystem.__init__(self, library, layout, wiring)
        self._memory = np.zeros(len(integrator_c.MEMORY))
        self._dense = np.zeros(integrator_c.dense_size(n) if self.free else 1)
        self._work = np.zeros(integrator_c.work_size(n, ne))
        slots = layout.state_slices  # a StateLayout
        self._indices = {"v": np.ascontiguousarray(slots.velocity_indices, dtype=np.int32),
                         "w": np.ascontiguousarray(slots.dissipation_indices, dtype=np.int32)}
        p = self.parameters = _Parameters()
        p.n, p.ne = n, ne
        p.free, p.t_end = int(self.free), float(end_time)
        p.nv, p.nw = len(self._indices["v"]), len(self._indices["w"])
        p.v_index, p.w_index = self._indices["v"].ctypes.data, self._indices["w"].ctypes.data
        p.rtol, p.atol, p.max_step = settings.accuracy, ATOL_RATIO * settings.accuracy, settings.max_step
        p.monitor = 0
        self.settings = settings
        self._advance = library.advance_function
        self._advance_periods = library.advance_periods_function
        if self.count > 1 and self._advance_periods is None:
            raise ValueError("library: built without flexform_advance_periods (no discrete twin)")
        p.x, p.e, p.memory = self._x_address, self._e_address, self._memory.ctypes.data
        p.work, p.dense = self._work.ctypes.data, self._dense.ctypes.data
        self._parameters_address = ctypes.addressof(p)

    def _declare_state(self, size: int):
        index = self.DeclareDiscreteState(size)
        self.DeclareStateOutputPort("x", index)
        self.DeclareDiscreteState(len(integrator_c.MEMORY))
        self._record = self.DeclareCacheEntry(
            "period_record", ValueProducer(allocate=lambda: AbstractValue.Make(PeriodRecord(size, self._capacity)),
                                           calc=lambda context, value: None), {self.nothing_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self.count * self.period, self.offset, self._update)
        return self.discrete_state_ticket(index)

    def state_vector(self, context) -> np.ndarray:
        return context.get_discrete_state(0).CopyToVector()

    def set_state(self, context, x) -> None:
        context.SetDiscreteState(0, x)
        context.SetDiscreteState(1, np.zeros(len(integrator_c.MEMORY)))

    def record(self, context) -> PeriodRecord:
        """The period boundaries reached in ``context`` (its own context)."""
        return self._record.get_mutable_cache_entry_value(context).GetMutableValueOrThrow()

    def logged(self, context) -> tuple[np.ndarray, np.ndarray, tuple | None]:
        """(times, rows, stop) of the run in ``context``: ``rows`` (m, n) the record's states at the
        boundaries ``times`` up to the context's time (an update also writes the boundaries ahead
        of it), or, when the checks stopped the run, before the stop, which is then
        stop = (t_s, x(t_s)) (else None)."""
        record = self.record(context)
        times = np.arange(record.first, record.filled) * self.period
        rows = record.rows[record.first:record.filled]
        memory = self.memory(context)
        if not memory["stop_status"]:
            m = int(np.searchsorted(times, context.get_time() + MULTIPLE_RTOL * self.period, side="right"))
            return times[:m], rows[:m], None
        stop = memory["stop_time"]
        m = int(np.searchsorted(times, stop, side="left"))
        return times[:m], rows[:m], (stop, self.state_vector(context))

    def memory(self, context) -> integrator_c.Memory:
        """The compiled checks' memory in ``context`` (its own context)."""
        return integrator_c.Memory(context.get_discrete_state(1).value())

    def configure_checks(self, monitor) -> None:
        """Runs ``monitor``'s checks (a LyapunovMonitor: enforce, identity, rise_tolerance,
        reference_energy, friction) in C at every accepted step, with the monitor's thresholds."""
        p = self.parameters
        p.monitor, p.enforce, p.identity = 1, int(monitor.enforce), int(monitor.identity)
        p.friction = int(monitor.friction_power is not None)
        p.identity_rtol, p.drift_factor = monitor_module.IDENTITY_RTOL, monitor_module.DRIFT_FACTOR
        p.rounding = monitor_module.ROUNDING_ULPS * monitor_module.EPS
        p.divergence_factor, p.max_speed = monitor_module.DIVERGENCE_FACTOR, monitor_module.MAX_SPEED
        p.reference_energy = float(monitor.reference_energy)
        p.rise_tolerance = math.nan if monitor.rise_tolerance is None else float(monitor.rise_tolerance)
        if monitor.velocity_indices is None:
            p.nv = 0

    def _update(self, context, discrete_state):
        # Drake hands the update its state's current values; they are copied through fixed buffers
        # (taking a numpy view's address costs more than copying it).
        x, memory = discrete_state.get_mutable_value(0), discrete_state.get_mutable_value(1)
        self._x[:] = x
        self._memory[:] = memory
        if self._inputs:
            self._e[:self.wiring.external_size] = self.external_input(context)
        k0 = round((context.get_time() - self.offset) / self.period)
        record = self.record(context)
        record.write(k0, self._x[None])
        rows = record.open(k0 + 1, self.count)  # the C call writes the boundaries it reaches in place
        if self.count == 1:
            t0 = k0 * self.period
            code = self._advance(self._parameters_address, t0, t0 + self.period)
            rows[0] = self._x
        else:
            code = self._advance_periods(self._parameters_address, float(k0), self.period, self.count,
                                         rows.ctypes.data)
        reached = self.count
        if code != integrator_c.ADVANCED:  # the boundaries before the stop
            stop = integrator_c.Memory(self._memory)["stop_time"]
            reached = int(np.sum((k0 + 1 + np.arange(self.count)) * self.period < stop))
        record.close(k0 + 1 + reached)
        if code == integrator_c.STEP_UNDERFLOW:
            raise RuntimeError(f"discrete twin: the step size fell below 1e-14 s of t in [{k0 * self.period:g}, "
                               f"{(k0 + self.count) * self.period:g}] s (the error control cannot proceed)")
        x[:] = self._x
        memory[:] = self._memory
        if code == integrator_c.STOPPED:  # the state and the record of the stop are kept; the run ends
            return EventStatus.ReachedTermination(self, "the compiled monitor checks stopped the run")
        return EventStatus.Succeeded()


@dataclasses.dataclass
class DiscreteFormation(CompiledFormation):
    """The discrete twin of a FormationDiagram, with the attributes ``simulate()`` uses (those of
    ``CompiledFormation``); ``period`` (s); ``configure_checks(monitor)``; ``memory(root_context)``."""

    period: float = 0.0

    def configure_checks(self, monitor) -> None:
        self.system.configure_checks(monitor)

    def memory(self, root_context) -> integrator_c.Memory:
        return self.system.memory(self.system.GetMyContextFromRoot(root_context))

    def logged_states(self, root_context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times (T,), arm states (T, N, 4), W_i (T, N)) of the run, read from the period record at
        once (what the per-arm loggers give, stacked)."""
        times, rows, stop = self.system.logged(self.system.GetMyContextFromRoot(root_context))
        if stop is not None:
            times, rows = np.append(times, stop[0]), np.vstack([rows, stop[1]])
        layout = self.state_layout
        return times, layout.states(rows), layout.dissipated(rows)

    def counts(self, root_context) -> dict:
        """{"steps", "derivative_evaluations", "rejected"}: the compiled integrator's work so far."""
        m = self.memory(root_context)
        return {"steps": int(m["steps"]), "derivative_evaluations": int(m["evaluations"]),
                "rejected": int(m["rejected"])}


class NotDiscrete(ValueError):
    """A twin that cannot run discretely; ``reason`` says why (``discrete_reason``)."""

    def __init__(self, reason: str):
        super().__init__(f"discrete twin: {reason}")
        self.reason = reason


def _parts(twin) -> TwinParts:
    return twin.parts if isinstance(twin, CompiledFormation) else twin


def _sample_periods_or_reason(parts: TwinParts) -> tuple[dict, str | None]:
    if parts.library.advance_function is None:
        return {}, "the library has no flexform_advance"
    return sample_periods(parts.wiring)


def discrete_reason(twin: CompiledFormation | TwinParts) -> str | None:
    """Why ``twin`` cannot run discretely (a kept system that does not sample and hold), or None."""
    return _sample_periods_or_reason(_parts(twin))[1]


def discrete_twin(twin: CompiledFormation | TwinParts, duration: float, settings: Settings,
                  period: float | None = None) -> DiscreteFormation:
    """The discrete twin of the continuous ``twin`` or of its ``TwinParts`` (same library, layout and
    wiring; fresh copies of the kept systems), for a run of ``duration`` s.

    Raises:
        PeriodError: the period rules (``twin_period``). NotDiscrete: ``discrete_reason`` is not None.
        RuntimeError: Drake refuses the wiring of its Diagram.
    """
    parts = _parts(twin)
    samples, reason = _sample_periods_or_reason(parts)
    if reason is not None:
        raise NotDiscrete(reason)
    wiring = parts.wiring
    h = twin_period(duration, samples, period)
    system = DiscreteFormationSystem(parts.library, parts.layout, wiring, h, settings, end_time=duration)
    clones = []
    for kept in wiring.kept:  # fresh copies: a system belongs to one diagram
        clone = SinkRelay(kept.original) if isinstance(kept.clone, SinkRelay) else kept.original.Clone()
        clone.set_name(kept.clone.get_name())
        clones.append(clone)
    diagram = assemble(parts.source, system, clones, log=False)[0]
    state_loggers, dissipation_loggers = [], []
    if parts.log:
        for i, (first, w) in enumerate(system.layout.state_slices):
            state_loggers.append(RecordSlice(system, slice(first, first + ARM_STATE_SIZE), names.state_logger_name(i)))
            dissipation_loggers.append(RecordSlice(system, slice(w, w + 1), names.dissipation_logger_name(i)))
    return DiscreteFormation(diagram, system, parts.source, parts.library, state_loggers, dissipation_loggers,
                             cached=parts.cached, timings=parts.timings, clones=clones, key=parts.key, period=h)
