"""Factories that wire plants, controllers and the Lyapunov function into a Drake Diagram."""

from __future__ import annotations

import dataclasses

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from flexform_drake.controller import FormationController, LocalFormation, neighbour_port_name
from flexform_drake.lyapunov import LyapunovFunction, state_port_name
from flexform_drake.plant import FlexibleJointManipulator
from flexform_drake.scenario import Scenario


def plant_name(i: int) -> str:
    return f"manipulator_{i + 1}"


def controller_name(i: int) -> str:
    return f"controller_{i + 1}"


@dataclasses.dataclass
class FormationDiagram:
    """A built formation diagram and handles to its parts (0-based lists, one entry per manipulator)."""

    diagram: Diagram
    scenario: Scenario
    plants: list
    controllers: list
    lyapunov: object
    state_loggers: list[VectorLogSink]
    lyapunov_logger: VectorLogSink | None

    def set_initial_state(self, root_context) -> None:
        """Writes every manipulator's q(0), q̇(0) into ``root_context``."""
        for plant in self.plants:
            plant.set_initial_state(plant.GetMyMutableContextFromRoot(root_context))


def build_formation_diagram(scenario: Scenario, *, log: bool = True, controller_models=None,
                            builder: DiagramBuilder | None = None) -> FormationDiagram:
    """Builds the closed loop of ``scenario``: one plant and one controller per manipulator.

    Wiring: manipulator_i.state -> controller_i.state; manipulator_j.camera_measurement ->
    controller_i.neighbour_j for every edge (i, j); controller_i.actuation -> manipulator_i.actuation;
    every state -> lyapunov.manipulator_i_state.

    Args:
        scenario: the validated Scenario.
        log: add a VectorLogSink (every step) per state and for U.
        controller_models: optional list of Manipulator models the controllers use instead of
            the plants' (model mismatch experiments).
        builder: add into an existing builder (then the caller builds the diagram).

    Returns:
        FormationDiagram with the diagram (named after the scenario) and system handles.
    """
    own_builder = builder is None
    builder = DiagramBuilder() if own_builder else builder
    n = scenario.num_manipulators
    plants, controllers = [], []
    for i, manipulator in enumerate(scenario.manipulators):
        plants.append(builder.AddNamedSystem(plant_name(i), FlexibleJointManipulator(manipulator)))
        model = None if controller_models is None else controller_models[i]
        local = LocalFormation.from_scenario(scenario, i, manipulator=model)
        controllers.append(builder.AddNamedSystem(controller_name(i), FormationController(local)))
    lyapunov = builder.AddNamedSystem("lyapunov", LyapunovFunction(scenario))
    for i in range(n):
        builder.Connect(plants[i].GetOutputPort("state"), controllers[i].GetInputPort("state"))
        builder.Connect(controllers[i].GetOutputPort("actuation"), plants[i].GetInputPort("actuation"))
        builder.Connect(plants[i].GetOutputPort("state"), lyapunov.GetInputPort(state_port_name(i)))
        for j in scenario.graph.neighbours(i):
            builder.Connect(plants[j].GetOutputPort("camera_measurement"),
                            controllers[i].GetInputPort(neighbour_port_name(j)))
    state_loggers, lyapunov_logger = [], None
    if log:
        for i in range(n):
            logger = LogVectorOutput(plants[i].GetOutputPort("state"), builder)
            logger.set_name(f"{plant_name(i)}_state_logger")
            state_loggers.append(logger)
        lyapunov_logger = LogVectorOutput(lyapunov.GetOutputPort("U"), builder)
        lyapunov_logger.set_name("lyapunov_logger")
    diagram = None
    if own_builder:
        diagram = builder.Build()
        diagram.set_name(scenario.name)
    return FormationDiagram(diagram, scenario, plants, controllers, lyapunov, state_loggers, lyapunov_logger)
