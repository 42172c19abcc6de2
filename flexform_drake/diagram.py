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
    dissipation_loggers: list[VectorLogSink]

    def set_initial_state(self, root_context) -> None:
        """Writes every manipulator's q(0), q̇(0) into ``root_context``."""
        for plant in self.plants:
            plant.set_initial_state(plant.GetMyMutableContextFromRoot(root_context))


IMPLEMENTATIONS = ("symbolic", "python")


def build_formation_diagram(scenario: Scenario, *, implementation: str = "symbolic", log: bool = True,
                            controller_models=None, controller_factory=None,
                            builder: DiagramBuilder | None = None) -> FormationDiagram:
    """Builds the closed loop of ``scenario``: one plant and one controller per manipulator.

    Wiring: manipulator_i.state -> controller_i.state; manipulator_j.camera_measurement ->
    controller_i.neighbour_j for every edge (i, j); controller_i.actuation -> manipulator_i.actuation;
    every state -> lyapunov.manipulator_i_state.

    Args:
        scenario: the validated Scenario.
        implementation: "symbolic" (default: the equations as Drake symbolic systems, evaluated
            in C++) or "python" (the reference LeafSystems). Both give the same trajectories.
        log: add a VectorLogSink (every step) per plant state and per controller's dissipated energy.
        controller_models: optional list of Manipulator models the controllers use instead of
            the plants' (model mismatch experiments).
        controller_factory: callable(LocalFormation) -> System with the ports of
            FormationController (tests use it to wire deliberately wrong controllers);
            default: the implementation's controller.
        builder: add into an existing builder (then the caller builds the diagram).

    Returns:
        FormationDiagram with the diagram (named after the scenario) and system handles.
    """
    if implementation == "symbolic":
        from flexform_drake.symbolic_systems import SymbolicController, SymbolicManipulator

        make_plant, make_controller = SymbolicManipulator, SymbolicController
    elif implementation == "python":
        make_plant, make_controller = FlexibleJointManipulator, FormationController
    else:
        raise ValueError(f"implementation: expected one of {IMPLEMENTATIONS}, got {implementation!r}")
    make_controller = controller_factory or make_controller
    own_builder = builder is None
    builder = DiagramBuilder() if own_builder else builder
    n = scenario.num_manipulators
    plants, controllers = [], []
    for i, manipulator in enumerate(scenario.manipulators):
        plants.append(builder.AddNamedSystem(plant_name(i), make_plant(manipulator)))
        model = None if controller_models is None else controller_models[i]
        local = LocalFormation.from_scenario(scenario, i, manipulator=model)
        controllers.append(builder.AddNamedSystem(controller_name(i), make_controller(local)))
    lyapunov = builder.AddNamedSystem("lyapunov", LyapunovFunction(scenario))
    for i in range(n):
        builder.Connect(plants[i].GetOutputPort("state"), controllers[i].GetInputPort("state"))
        builder.Connect(controllers[i].GetOutputPort("actuation"), plants[i].GetInputPort("actuation"))
        builder.Connect(plants[i].GetOutputPort("state"), lyapunov.GetInputPort(state_port_name(i)))
        for j in scenario.graph.neighbours(i):
            builder.Connect(plants[j].GetOutputPort("camera_measurement"),
                            controllers[i].GetInputPort(neighbour_port_name(j)))
    state_loggers, dissipation_loggers = [], []
    if log:
        for i in range(n):
            logger = LogVectorOutput(plants[i].GetOutputPort("state"), builder)
            logger.set_name(f"{plant_name(i)}_state_logger")
            state_loggers.append(logger)
            logger = LogVectorOutput(controllers[i].GetOutputPort("dissipated_energy"), builder)
            logger.set_name(f"{controller_name(i)}_dissipation_logger")
            dissipation_loggers.append(logger)
    diagram = None
    if own_builder:
        diagram = builder.Build()
        diagram.set_name(scenario.name)
    return FormationDiagram(diagram, scenario, plants, controllers, lyapunov, state_loggers, dissipation_loggers)
