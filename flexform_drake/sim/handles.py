"""What a formation diagram's handles provide: ``FormationHandles``, the interface ``simulate``'s
steps (build, monitor, advance, collect) read.

Two classes satisfy it: ``sim.diagram.FormationDiagram`` (the interpreted block diagram, with its
plants, controllers and cameras besides) and ``sim.twin.CompiledFormation`` (its compiled twin).
A factory passed as ``simulate(build=...)`` returns one of them, or anything else with these
members.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from pydrake.systems.framework import Context, Diagram

from flexform_drake.model.state import StateLayout
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.systems.lyapunov import LyapunovRates


@runtime_checkable
class LogSource(Protocol):
    """A logger of one arm's state or one controller's W_i: ``FindLog(root)`` gives its samples
    (``sample_times()``, ``data()`` with one row per entry), as Drake's VectorLogSink does."""

    def FindLog(self, root_context: Context): ...

    def get_name(self) -> str: ...


@runtime_checkable
class FormationHandles(Protocol):
    """A built formation diagram and what is known about it.

    Attributes:
        diagram: the Diagram to simulate (``Simulator(handles.diagram)``).
        scenario: the Scenario it was built from.
        disturbances: the non-idealities that were wired (None: the paper's loop).
        state_loggers, dissipation_loggers: per manipulator (paper order), a ``LogSource`` of its
            state [q (rad), q̇ (rad/s)] and of its controller's dissipated energy W_i (J), every step.
        state_layout: where each arm's (q1, q2, v1, v2) and W_i sit in the diagram's continuous state.
    """

    @property
    def diagram(self) -> Diagram: ...

    @property
    def scenario(self) -> Scenario: ...

    @property
    def disturbances(self) -> Disturbances | None: ...

    @property
    def state_loggers(self) -> Sequence[LogSource]: ...

    @property
    def dissipation_loggers(self) -> Sequence[LogSource]: ...

    @property
    def state_layout(self) -> StateLayout: ...

    @property
    def frictions(self) -> Sequence:
        """Per manipulator, the ``JointFriction`` its plant models, or None."""

    def set_initial_state(self, root_context: Context) -> None:
        """Writes the scenario's initial state into ``root_context`` (a context of ``diagram``)."""

    def lyapunov_rates(self, root_context: Context) -> LyapunovRates:
        """(U, U̇, U̇_ideal) of eqs. (29), (31) at the state of ``root_context``."""
