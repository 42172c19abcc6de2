"""The compiled twin as Drake systems: the loaded library, one LeafSystem, its loggers and handles.

``compile.py`` makes the C sources and compiles them; here the shared library is loaded with
ctypes and wrapped so that ``simulate()`` can use the twin where it uses a FormationDiagram.
"""

from __future__ import annotations

import ctypes
import dataclasses

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from flexform_drake.systems.lyapunov import LyapunovRates


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where things sit in the diagram's continuous state.

    ``state_slices``: per manipulator (first index of the plant's 4 states [q, q̇], index of the
    controller's W_i); ``num_states``: size of the continuous state.
    """

    num_states: int
    state_slices: tuple


class CompiledLibrary:
    """The loaded shared library: ``rhs(x) -> ẋ`` and ``energy(x) -> (U, U̇, U̇_ideal)`` on float arrays."""

    def __init__(self, path, num_states: int):
        self.path = path
        self.num_states = num_states
        self._lib = ctypes.CDLL(str(path))
        self._rhs = self._lib.flexform_rhs
        self._energy = self._lib.flexform_energy
        for f in (self._rhs, self._energy):
            f.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
            f.restype = None
        self._xdot = np.zeros(num_states)
        self._xdot_address = self._xdot.ctypes.data
        self._out = np.zeros(4)
        self._out_address = self._out.ctypes.data

    def rhs(self, x) -> np.ndarray:
        """ẋ = f(x) (a view on a buffer reused by the next call)."""
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.num_states,):
            raise ValueError(f"x: expected {self.num_states} states, got shape {x.shape}")
        self._rhs(x.ctypes.data, self._xdot_address)
        return self._xdot

    def energy(self, x) -> LyapunovRates:
        """LyapunovRates (U of eq. (29), ∂U/∂x · f(x), -Σ k_D |q̇^a|² - friction power; scale) at ``x``."""
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.num_states,):
            raise ValueError(f"x: expected {self.num_states} states, got shape {x.shape}")
        self._energy(x.ctypes.data, self._out_address)
        return LyapunovRates(*self._out)


class CompiledFormationSystem(LeafSystem):
    """The whole closed loop as one LeafSystem evaluating the compiled ẋ = f(x).

    State: the formation diagram's continuous state, in the diagram's own layout.
    Ports (all outputs, from the state only; no inputs):
        x (size of the state): the continuous state.
        manipulator_<i>_state (4): [q (rad), q̇ (rad/s)] of arm i; controller_<i>_dissipated_energy (1, J): W_i.
        U (1, J): the Lyapunov function of eq. (29).
    """

    def __init__(self, library: CompiledLibrary, layout: Layout, names=("manipulator", "controller")):
        LeafSystem.__init__(self)
        self.library = library
        self.layout = layout
        index = self.DeclareContinuousState(layout.num_states)
        self.DeclareStateOutputPort("x", index)
        state_only = {self.xc_ticket()}
        for i, (first, w) in enumerate(layout.state_slices):
            self.DeclareVectorOutputPort(f"{names[0]}_{i + 1}_state", 4, self._slice_calc(first, first + 4),
                                         prerequisites_of_calc=state_only)
            self.DeclareVectorOutputPort(f"{names[1]}_{i + 1}_dissipated_energy", 1, self._slice_calc(w, w + 1),
                                         prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("U", 1, self._calc_U, prerequisites_of_calc=state_only)
        # Fixed buffers with their addresses taken once: the per-call cost is then one copy in,
        # the C call and one copy out (numpy's .ctypes.data alone costs more than the C function).
        self._rhs = library._rhs
        self._x = np.zeros(layout.num_states)
        self._x_address = self._x.ctypes.data
        self._xdot = np.zeros(layout.num_states)
        self._xdot_address = self._xdot.ctypes.data

    @staticmethod
    def _slice_calc(start: int, stop: int):
        def calc(context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector()[start:stop])
        return calc

    def DoCalcTimeDerivatives(self, context, derivatives):
        self._x[:] = context.get_continuous_state_vector().value()
        self._rhs(self._x_address, self._xdot_address)
        derivatives.SetFromVector(self._xdot)

    def _calc_U(self, context, output):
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
    """The twin of a FormationDiagram, with the attributes ``simulate()`` uses.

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

    def initial_state(self) -> np.ndarray:
        """x(0) as the interpreted diagram's ``set_initial_state`` writes it (same layout)."""
        context = self.source.diagram.CreateDefaultContext()
        self.source.set_initial_state(context)
        return context.get_continuous_state_vector().CopyToVector()

    def set_initial_state(self, root_context) -> None:
        """Writes every manipulator's q(0), q̇(0) (and W_i = 0) into ``root_context`` of ``diagram``."""
        self.system.GetMyMutableContextFromRoot(root_context).SetContinuousState(self.initial_state())

    def lyapunov_rates(self, root_context) -> LyapunovRates:
        """(U, U̇, U̇_ideal) at the state of ``root_context``: U of eq. (29), U̇ = ∂U/∂x · ẋ with the
        compiled ẋ, and -Σ k_D |q̇^a|² (eq. (31)) minus the friction power."""
        x = self.system.GetMyContextFromRoot(root_context).get_continuous_state_vector().CopyToVector()
        return self.library.energy(x)


def twin_diagram(handles, library: CompiledLibrary, layout: Layout, log: bool):
    builder = DiagramBuilder()
    system = builder.AddNamedSystem("compiled_formation", CompiledFormationSystem(library, layout))
    state_loggers, dissipation_loggers = [], []
    if log:
        logger = LogVectorOutput(system.GetOutputPort("x"), builder)
        logger.set_name("state_logger")
        for i, (first, w) in enumerate(layout.state_slices):
            state_loggers.append(SliceLogger(logger, slice(first, first + 4), f"manipulator_{i + 1}_state_logger"))
            dissipation_loggers.append(SliceLogger(logger, slice(w, w + 1), f"controller_{i + 1}_dissipation_logger"))
    diagram = builder.Build()
    diagram.set_name(f"{handles.diagram.get_name()}_compiled")
    return diagram, system, state_loggers, dissipation_loggers


