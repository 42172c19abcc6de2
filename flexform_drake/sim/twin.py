"""The compiled twin as Drake systems: one LeafSystem over the loaded library, its loggers and handles.

``compile.py`` makes the C sources and compiles them, ``library.py`` loads them with ctypes; here
they are wrapped so that ``simulate()`` can use the twin where it uses a FormationDiagram. The
continuous twin (``CompiledFormationSystem``) is here; the discrete one is ``discrete.py``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem, ValueProducer
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from flexform_drake import names
from flexform_drake.model.state import ARM_STATE_SIZE
from flexform_drake.sim.library import CompiledLibrary
from flexform_drake.sim.relay import SinkRelay
from flexform_drake.sim.signals import FromKept, FromTwinU
from flexform_drake.systems.lyapunov import LyapunovRates


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where things sit in the diagram's continuous state.

    ``state_slices``: per manipulator (first index of the plant's 4 states [q, q̇], index of the
    controller's W_i); ``num_states``: size of the continuous state; ``default_state``: every
    leaf's default continuous state, in place (empty: zeros).
    """

    num_states: int
    state_slices: tuple
    default_state: tuple = ()


@dataclasses.dataclass
class Wiring:
    """How the twin meets the systems it keeps as they are (empty for the paper's loop).

    ``inputs``: the twin's input ports, (name, size), one per kept system's output port that the
    compiled part reads; their values, stacked, are the external input e. ``outputs``: the twin's
    output ports feeding kept systems, (name, rows of the signal buffer, constant values where a
    row is None, input ports the values depend on). ``kept``: the kept systems (``compile.Kept``).
    """

    inputs: list = dataclasses.field(default_factory=list)
    input_sources: list = dataclasses.field(default_factory=list)  # (kept index, output port) per input
    outputs: list = dataclasses.field(default_factory=list)
    kept: list = dataclasses.field(default_factory=list)
    signal_size: int = 0

    @property
    def external_size(self) -> int:
        return sum(size for _, size in self.inputs)


class TwinSystem(LeafSystem):
    """What the continuous and the discrete twin share: the closed loop as one LeafSystem over the
    compiled library, its state the formation diagram's, in the diagram's own layout.

    Ports:
        x (output, size of the state): the state.
        manipulator_<i>_state (output, 4): [q (rad), q̇ (rad/s)]; controller_<i>_dissipated_energy (output, 1, J).
        U (output, 1, J): the Lyapunov function of eq. (29).
        With kept systems (``Wiring``): one input port ``from_<system>_<port>`` per kept output
        the compiled part reads, one output port ``to_<system>_<port>`` per kept input it feeds
        (depending on the state and on the inputs it needs only).

    Subclasses declare the state (``_declare_state`` -> (state output callback, state ticket)) and
    read it (``state_vector``).
    """

    def __init__(self, library: CompiledLibrary, layout: Layout, wiring: Wiring | None = None):
        LeafSystem.__init__(self)
        self.library = library
        self.layout = layout
        self.wiring = wiring = wiring or Wiring()
        ticket = self._declare_state(layout.num_states)
        state_only = {ticket}
        for i, (first, w) in enumerate(layout.state_slices):
            arm = self._slice_calc(first, first + ARM_STATE_SIZE)
            self.DeclareVectorOutputPort(names.state_port_name(i), ARM_STATE_SIZE, arm,
                                         prerequisites_of_calc=state_only)
            self.DeclareVectorOutputPort(names.dissipation_port_name(i), 1, self._slice_calc(w, w + 1),
                                         prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("U", 1, self._calc_U, prerequisites_of_calc=state_only)
        self._inputs = [self.DeclareVectorInputPort(name, size) for name, size in wiring.inputs]
        # Signals that need the state only are computed once per state (a cache entry), however
        # many kept systems read them.
        self._state_signals = self.DeclareCacheEntry(
            "state_signals", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(0)),
                                           calc=self._calc_state_signals), {ticket})
        for name, rows, values, depends in wiring.outputs:
            tickets = {ticket, *(self._inputs[k].ticket() for k in depends)}
            self.DeclareVectorOutputPort(name, len(rows), self._signal_calc(rows, values, depends),
                                         prerequisites_of_calc=tickets)
        # Fixed buffers with their addresses taken once: the per-call cost is then one copy in,
        # the C call and one copy out (numpy's .ctypes.data alone costs more than the C function).
        self._x = np.zeros(layout.num_states)
        self._x_address = self._x.ctypes.data
        self._e = np.zeros(max(wiring.external_size, 1))
        self._e_address = self._e.ctypes.data
        self._e_slices = []
        first = 0
        for _, size in wiring.inputs:
            self._e_slices.append(slice(first, first + size))
            first += size

    def _declare_state(self, size: int):
        raise NotImplementedError

    def state_vector(self, context) -> np.ndarray:
        """A copy of the twin's state in ``context`` (its own context)."""
        raise NotImplementedError

    def set_state(self, context, x) -> None:
        """Writes the state ``x`` into ``context`` (its own context)."""
        raise NotImplementedError

    def _slice_calc(self, start: int, stop: int):
        def calc(context, output):
            output.SetFromVector(self.state_vector(context)[start:stop])
        return calc

    def external_input(self, context, ports=None) -> np.ndarray:
        """e from the input ports (only ``ports``, others 0, if given)."""
        e = np.zeros(self.wiring.external_size)
        for k in range(len(self._inputs)) if ports is None else ports:
            e[self._e_slices[k]] = self._inputs[k].Eval(context)
        return e

    def _signal_calc(self, rows, values, depends):
        rows_or_zero = np.array([0 if r is None else r for r in rows], dtype=int)
        constant = np.array([r is None for r in rows])
        values = np.array(values, dtype=float)

        def calc(context, output):
            if depends:
                signals = self.library.signals(self.state_vector(context), self.external_input(context, depends))
            else:
                signals = self._state_signals.Eval(context)
            output.SetFromVector(np.where(constant, values, signals[rows_or_zero]))
        return calc

    def _calc_state_signals(self, context, value):
        value.set_value(self.library.signals(self.state_vector(context)).copy())

    def _calc_U(self, context, output):  # U reads the state only; e does not enter it
        output.SetAtIndex(0, self.library.energy(self.state_vector(context))[0])


class CompiledFormationSystem(TwinSystem):
    """The continuous twin: ``TwinSystem`` with a continuous state whose derivatives are the compiled
    ẋ = f(x, e), integrated by Drake's integrator (one C call per derivative evaluation)."""

    def __init__(self, library: CompiledLibrary, layout: Layout, wiring: Wiring | None = None):
        TwinSystem.__init__(self, library, layout, wiring)
        self._rhs, self._evaluate = library.rhs_function, library.eval_function
        self._xdot = np.zeros(layout.num_states)
        self._xdot_address = self._xdot.ctypes.data

    def _declare_state(self, size: int):
        self.DeclareStateOutputPort("x", self.DeclareContinuousState(size))
        return self.xc_ticket()

    def state_vector(self, context) -> np.ndarray:
        return context.get_continuous_state_vector().CopyToVector()

    def set_state(self, context, x) -> None:
        context.SetContinuousState(x)

    def DoCalcTimeDerivatives(self, context, derivatives):
        self._x[:] = context.get_continuous_state_vector().value()
        if self._inputs:
            self._e[:self.wiring.external_size] = self.external_input(context)
            self._evaluate(self._x_address, self._e_address, self._xdot_address, None)
        else:
            self._rhs(self._x_address, self._xdot_address)
        derivatives.SetFromVector(self._xdot)


class _SliceLog:
    """Rows of a VectorLog, with the VectorLog methods simulate() reads."""

    def __init__(self, log, rows):
        self._log, self._rows = log, rows

    def sample_times(self):
        return self._log.sample_times()

    def data(self):
        return self._log.data()[self._rows]

    def num_samples(self):
        return self._log.num_samples()


@dataclasses.dataclass(frozen=True)
class SliceLogger:
    """One manipulator's (or controller's) share of the twin's state logger: ``FindLog(root)``
    returns its rows, sampled as the interpreted diagram's per-system loggers (every step)."""

    logger: VectorLogSink
    rows: slice
    name: str

    def FindLog(self, root_context):
        return _SliceLog(self.logger.FindLog(root_context), self.rows)

    def get_name(self) -> str:
        return self.name


@dataclasses.dataclass(frozen=True)
class TwinParts:
    """A compiled twin before any Diagram of it is built: the loaded library, the state layout and
    wiring it was compiled for, the interpreted source (``CompiledFormation.source``), whether it
    logs, whether the library came from the cache, the build's timings and the library's key.
    ``continuous()`` builds the continuous twin; ``discrete.discrete_twin`` the discrete one."""

    source: object
    library: CompiledLibrary
    layout: Layout
    wiring: Wiring
    log: bool
    cached: bool
    timings: dict
    key: str = ""

    def continuous(self) -> "CompiledFormation":
        """The continuous twin (``twin_diagram``). Raises RuntimeError when Drake refuses its wiring."""
        diagram, system, state_loggers, dissipation_loggers = twin_diagram(
            self.source, self.library, self.layout, self.wiring, self.log)
        return CompiledFormation(diagram, system, self.source, self.library, state_loggers, dissipation_loggers,
                                 cached=self.cached, timings=self.timings, key=self.key)


@dataclasses.dataclass
class CompiledFormation:
    """The twin of a FormationDiagram; satisfies ``sim.handles.FormationHandles`` as the diagram does.

    Attributes:
        diagram: a Diagram holding the twin ``system`` (CompiledFormationSystem, named
            "compiled_formation") and, with logging, ``state_logger`` (every step, as the
            interpreted loggers).
        lyapunov: the twin itself (output port ``U``), in place of the LyapunovFunction.
        state_loggers, dissipation_loggers: per manipulator, SliceLoggers of the state logger.
        state_slices: per manipulator (first index of the plant's [q, q̇], index of W_i) in the state.
        source: the interpreted FormationDiagram (the model: plants, controllers, wiring), or a
            stand-in for it holding the scenario and its disturbances (``sim.recall``).
        library: the CompiledLibrary; cached: whether it came from the cache; timings: seconds
            spent generating the C source and compiling it.
    """

    diagram: Diagram
    system: TwinSystem
    source: object
    library: CompiledLibrary
    state_loggers: list
    dissipation_loggers: list
    cached: bool
    timings: dict
    clones: list | None = None  # the kept systems' copies in ``diagram`` (None: those of the wiring)
    key: str = ""  # the library's cache key (``fingerprint.twin_key``)

    @property
    def scenario(self):
        return self.source.scenario

    @property
    def disturbances(self):
        return self.source.disturbances

    @property
    def frictions(self) -> tuple:
        return self.source.frictions

    @property
    def parts(self) -> TwinParts:
        """What this twin is made of (a discrete twin of it shares them)."""
        return TwinParts(self.source, self.library, self.system.layout, self.system.wiring, bool(self.state_loggers),
                         self.cached, self.timings, self.key)

    @property
    def lyapunov(self):
        return self.system

    @property
    def state_slices(self) -> tuple:
        return self.system.layout.state_slices

    @property
    def state_layout(self):
        """Where each arm's (q1, q2, v1, v2) and W_i sit in the twin's state (the diagram's layout)."""
        return self.system.layout.state_slices

    def initial_state(self) -> np.ndarray:
        """x(0) as the interpreted diagram's ``set_initial_state`` writes it (same layout), from the
        leaves' default states (no context of the interpreted diagram is made)."""
        layout = self.system.layout
        default = np.array(layout.default_state) if layout.default_state else np.zeros(layout.num_states)
        return self.source.initial_state(default, layout.state_slices)

    def set_initial_state(self, root_context) -> None:
        """Writes every manipulator's q(0), q̇(0) (and W_i = 0) into ``root_context`` of ``diagram``,
        and into each kept system's copy the state the interpreted diagram starts with (camera
        holds and delay lines filled, noise seeded)."""
        self.system.set_state(self.system.GetMyMutableContextFromRoot(root_context), self.initial_state())
        kept = self.system.wiring.kept
        clones = self.clones if self.clones is not None else [k.clone for k in kept]
        for k, clone in zip(kept, clones, strict=True):
            context = k.original.CreateDefaultContext()
            self.source.set_subsystem_initial_state(k.original, context)
            if isinstance(clone, SinkRelay):  # the user's own sink, driven beside the twin
                clone.start_from(context)
            else:
                clone.GetMyMutableContextFromRoot(root_context).SetStateAndParametersFrom(context)

    def state_vector(self, root_context) -> np.ndarray:
        """The twin's state in ``root_context`` (the diagram's layout)."""
        return self.system.state_vector(self.system.GetMyContextFromRoot(root_context))

    def lyapunov_rates(self, root_context) -> LyapunovRates:
        """(U, U̇, U̇_ideal) at the state of ``root_context``: U of eq. (29), U̇ = ∂U/∂x · ẋ with the
        compiled ẋ (the kept systems' current outputs entering it), and -Σ k_D |q̇^a|² (eq. (31))
        minus the friction power."""
        context = self.system.GetMyContextFromRoot(root_context)
        x = self.system.state_vector(context)
        e = self.system.external_input(context) if self.system.wiring.inputs else None
        return self.library.energy(x, e)


def source_name(source) -> str:
    """The interpreted diagram's name; a stand-in without a diagram (``sim.recall``) carries it as
    ``diagram_name``."""
    name = getattr(source, "diagram_name", None)
    return source.diagram.get_name() if name is None else name


def twin_diagram(handles, library: CompiledLibrary, layout: Layout, wiring: Wiring, log: bool):
    """The Diagram of the continuous twin: the compiled system, copies of the kept systems wired as in
    the interpreted diagram, and (``log``) one state logger (every step). Returns (diagram, system,
    state_loggers, dissipation_loggers)."""
    system = CompiledFormationSystem(library, layout, wiring)
    diagram, state_loggers, dissipation_loggers = assemble(handles, system, [k.clone for k in wiring.kept], log)
    return diagram, system, state_loggers, dissipation_loggers


def assemble(handles, system: TwinSystem, clones: list, log: bool):
    """A Diagram of ``system`` (named "compiled_formation"), the kept systems' copies ``clones`` (one
    per ``system.wiring.kept``) wired as in the interpreted diagram, and (``log``) one state logger,
    every step. Returns (diagram, state_loggers, dissipation_loggers)."""
    wiring, layout = system.wiring, system.layout
    builder = DiagramBuilder()
    builder.AddNamedSystem("compiled_formation", system)
    for clone in clones:
        builder.AddNamedSystem(clone.get_name(), clone)
    port = 0
    for kept, clone in zip(wiring.kept, clones, strict=True):
        for index, source in enumerate(kept.inputs):
            if source is None:
                continue
            if isinstance(source, FromKept):
                builder.Connect(clones[source.kept].get_output_port(source.port), clone.get_input_port(index))
            elif isinstance(source, FromTwinU):  # the Lyapunov function's U: the twin's own
                builder.Connect(system.GetOutputPort("U"), clone.get_input_port(index))
            else:
                builder.Connect(system.GetOutputPort(wiring.outputs[port][0]), clone.get_input_port(index))
                port += 1
    for name, (k, output) in zip((name for name, _ in wiring.inputs), wiring.input_sources):
        builder.Connect(clones[k].get_output_port(output), system.GetInputPort(name))
    state_loggers, dissipation_loggers = [], []
    if log:
        logger = LogVectorOutput(system.GetOutputPort("x"), builder)
        logger.set_name("state_logger")
        for i, (first, w) in enumerate(layout.state_slices):
            state_loggers.append(SliceLogger(logger, slice(first, first + ARM_STATE_SIZE), names.state_logger_name(i)))
            dissipation_loggers.append(SliceLogger(logger, slice(w, w + 1), names.dissipation_logger_name(i)))
    diagram = builder.Build()
    diagram.set_name(f"{source_name(handles)}_compiled")
    return diagram, state_loggers, dissipation_loggers
