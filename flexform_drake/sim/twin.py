"""The compiled twin as Drake systems: the loaded library, one LeafSystem, its loggers and handles.

``compile.py`` makes the C sources and compiles them; here the shared library is loaded with
ctypes and wrapped so that ``simulate()`` can use the twin where it uses a FormationDiagram.
"""

from __future__ import annotations

import ctypes
import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem, ValueProducer
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from flexform_drake import names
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


class CompiledLibrary:
    """The loaded shared library on float arrays: ``rhs(x, e) -> ẋ``, ``signals(x, e)`` (every
    signal of the compiled part) and ``energy(x, e) -> LyapunovRates`` (U, U̇, U̇_ideal, scale).
    ``e``: the external input (values of the kept systems' outputs; None: zeros)."""

    def __init__(self, path, num_states: int, external_size: int = 0, signal_size: int = 0):
        self.path = path
        self.num_states = num_states
        self.external_size = external_size
        self.signal_size = signal_size
        self._lib = ctypes.CDLL(str(path))
        self._rhs = self._lib.flexform_rhs
        self._rhs.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
        self._eval = self._lib.flexform_eval
        self._eval.argtypes = (ctypes.c_void_p,) * 4
        self._energy = self._lib.flexform_energy
        self._energy.argtypes = (ctypes.c_void_p,) * 3
        for f in (self._rhs, self._eval, self._energy):
            f.restype = None
        self._xdot = np.zeros(num_states)
        self._xdot_address = self._xdot.ctypes.data
        self._sig = np.zeros(max(signal_size, 1))
        self._out = np.zeros(4)

    def _x(self, x) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.num_states,):
            raise ValueError(f"x: expected {self.num_states} states, got shape {x.shape}")
        return x

    def _e(self, e):
        if e is None:
            return None
        e = np.ascontiguousarray(e, dtype=float)
        if e.shape != (self.external_size,):
            raise ValueError(f"e: expected {self.external_size} external inputs, got shape {e.shape}")
        return e

    def rhs(self, x, e=None) -> np.ndarray:
        """ẋ = f(x, e) (a view on a buffer reused by the next call)."""
        x, e = self._x(x), self._e(e)
        self._eval(x.ctypes.data, None if e is None else e.ctypes.data, self._xdot_address, None)
        return self._xdot

    def signals(self, x, e=None) -> np.ndarray:
        """Every signal of the compiled part at (x, e): leaf outputs, e, constants."""
        x, e = self._x(x), self._e(e)
        self._eval(x.ctypes.data, None if e is None else e.ctypes.data, None, self._sig.ctypes.data)
        return self._sig

    def energy(self, x, e=None) -> LyapunovRates:
        """LyapunovRates (U of eq. (29), ∂U/∂x · ẋ, -Σ k_D |q̇^a|² - friction power; scale) at (x, e)."""
        x, e = self._x(x), self._e(e)
        self._energy(x.ctypes.data, None if e is None else e.ctypes.data, self._out.ctypes.data)
        return LyapunovRates(*self._out)


class CompiledFormationSystem(LeafSystem):
    """The closed loop as one LeafSystem evaluating the compiled ẋ = f(x, e).

    State: the formation diagram's continuous state, in the diagram's own layout.
    Ports:
        x (output, size of the state): the continuous state.
        manipulator_<i>_state (output, 4): [q (rad), q̇ (rad/s)]; controller_<i>_dissipated_energy (output, 1, J).
        U (output, 1, J): the Lyapunov function of eq. (29).
        With kept systems (``Wiring``): one input port ``from_<system>_<port>`` per kept output
        the compiled part reads, one output port ``to_<system>_<port>`` per kept input it feeds
        (depending on the state and on the inputs it needs only).
    """

    def __init__(self, library: CompiledLibrary, layout: Layout, wiring: Wiring | None = None):
        LeafSystem.__init__(self)
        self.library = library
        self.layout = layout
        self.wiring = wiring = wiring or Wiring()
        index = self.DeclareContinuousState(layout.num_states)
        self.DeclareStateOutputPort("x", index)
        state_only = {self.xc_ticket()}
        for i, (first, w) in enumerate(layout.state_slices):
            self.DeclareVectorOutputPort(names.state_port_name(i), 4, self._slice_calc(first, first + 4),
                                         prerequisites_of_calc=state_only)
            self.DeclareVectorOutputPort(names.dissipation_port_name(i), 1, self._slice_calc(w, w + 1),
                                         prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("U", 1, self._calc_U, prerequisites_of_calc=state_only)
        self._inputs = [self.DeclareVectorInputPort(name, size) for name, size in wiring.inputs]
        # Signals that need the state only are computed once per state (a cache entry), however
        # many kept systems read them.
        self._state_signals = self.DeclareCacheEntry(
            "state_signals", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(0)),
                                           calc=self._calc_state_signals), {self.xc_ticket()})
        for name, rows, values, depends in wiring.outputs:
            tickets = {self.xc_ticket(), *(self._inputs[k].ticket() for k in depends)}
            self.DeclareVectorOutputPort(name, len(rows), self._signal_calc(rows, values, depends),
                                         prerequisites_of_calc=tickets)
        # Fixed buffers with their addresses taken once: the per-call cost is then one copy in,
        # the C call and one copy out (numpy's .ctypes.data alone costs more than the C function).
        self._rhs, self._evaluate = library._rhs, library._eval
        self._x = np.zeros(layout.num_states)
        self._x_address = self._x.ctypes.data
        self._xdot = np.zeros(layout.num_states)
        self._xdot_address = self._xdot.ctypes.data
        self._e = np.zeros(max(wiring.external_size, 1))
        self._e_address = self._e.ctypes.data
        self._e_slices = []
        first = 0
        for _, size in wiring.inputs:
            self._e_slices.append(slice(first, first + size))
            first += size

    @staticmethod
    def _slice_calc(start: int, stop: int):
        def calc(context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector()[start:stop])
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
                signals = self.library.signals(context.get_continuous_state_vector().CopyToVector(),
                                               self.external_input(context, depends))
            else:
                signals = self._state_signals.Eval(context)
            output.SetFromVector(np.where(constant, values, signals[rows_or_zero]))
        return calc

    def _calc_state_signals(self, context, value):
        value.set_value(self.library.signals(context.get_continuous_state_vector().CopyToVector()).copy())

    def DoCalcTimeDerivatives(self, context, derivatives):
        self._x[:] = context.get_continuous_state_vector().value()
        if self._inputs:
            self._e[:self.wiring.external_size] = self.external_input(context)
            self._evaluate(self._x_address, self._e_address, self._xdot_address, None)
        else:
            self._rhs(self._x_address, self._xdot_address)
        derivatives.SetFromVector(self._xdot)

    def _calc_U(self, context, output):  # U reads the state only; e does not enter it
        output.SetAtIndex(0, self.library.energy(context.get_continuous_state_vector().CopyToVector())[0])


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
        source: the interpreted FormationDiagram (the model: plants, controllers, wiring).
        library: the CompiledLibrary; cached: whether it came from the cache; timings: seconds
            spent generating the C source and compiling it.
    """

    diagram: Diagram
    system: CompiledFormationSystem
    source: object
    library: CompiledLibrary
    state_loggers: list
    dissipation_loggers: list
    cached: bool
    timings: dict

    @property
    def scenario(self):
        return self.source.scenario

    @property
    def disturbances(self):
        return self.source.disturbances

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
        self.system.GetMyMutableContextFromRoot(root_context).SetContinuousState(self.initial_state())
        for kept in self.system.wiring.kept:
            context = kept.original.CreateDefaultContext()
            self.source.set_subsystem_initial_state(kept.original, context)
            if isinstance(kept.clone, SinkRelay):  # the user's own sink, driven beside the twin
                kept.clone.start_from(context)
            else:
                kept.clone.GetMyMutableContextFromRoot(root_context).SetStateAndParametersFrom(context)

    def lyapunov_rates(self, root_context) -> LyapunovRates:
        """(U, U̇, U̇_ideal) at the state of ``root_context``: U of eq. (29), U̇ = ∂U/∂x · ẋ with the
        compiled ẋ (the kept systems' current outputs entering it), and -Σ k_D |q̇^a|² (eq. (31))
        minus the friction power."""
        context = self.system.GetMyContextFromRoot(root_context)
        x = context.get_continuous_state_vector().CopyToVector()
        e = self.system.external_input(context) if self.system.wiring.inputs else None
        return self.library.energy(x, e)


def twin_diagram(handles, library: CompiledLibrary, layout: Layout, wiring: Wiring, log: bool):
    """The Diagram of the twin: the compiled system, copies of the kept systems wired as in the
    interpreted diagram, and (``log``) one state logger."""
    builder = DiagramBuilder()
    system = builder.AddNamedSystem("compiled_formation", CompiledFormationSystem(library, layout, wiring))
    clones = [builder.AddNamedSystem(k.clone.get_name(), k.clone) for k in wiring.kept]
    port = 0
    for kept, clone in zip(wiring.kept, clones):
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
            state_loggers.append(SliceLogger(logger, slice(first, first + 4), names.state_logger_name(i)))
            dissipation_loggers.append(SliceLogger(logger, slice(w, w + 1), names.dissipation_logger_name(i)))
    diagram = builder.Build()
    diagram.set_name(f"{handles.diagram.get_name()}_compiled")
    return diagram, system, state_loggers, dissipation_loggers


