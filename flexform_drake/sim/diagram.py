"""Factories that wire plants, controllers and the Lyapunov function into a Drake Diagram."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Saturation, VectorLogSink

from flexform_drake import checks
from flexform_drake.model import kinematics
from flexform_drake.model.state import StateLayout
from flexform_drake.names import (
    LYAPUNOV,
    camera_name,
    controller_name,
    dissipation_logger_name,
    neighbour_port_name,
    plant_name,
    saturation_name,
    state_logger_name,
    state_port_name,
)
from flexform_drake.scenario.disturbances import Disturbances, as_disturbances
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.systems.camera import Camera
from flexform_drake.systems.controller import FormationController, LocalFormation
from flexform_drake.systems.lyapunov import LyapunovFunction, SymbolicGradient, state_layout
from flexform_drake.systems.plant import FlexibleJointManipulator


@dataclasses.dataclass
class FormationDiagram:
    """Handles to the parts of a formation added to a builder (``add_formation``) or built
    (``build_formation_diagram``).

    The lists are Python lists, indexed 0..N-1; the systems carry the paper's 1-based names:
    ``plants[0]`` is ``manipulator_1``, ``controllers[2]`` is ``controller_3``. ``diagram`` is None
    until ``build`` (or ``build_formation_diagram``) has built it.

    Satisfies ``sim.handles.FormationHandles`` (what ``simulate``'s steps read).

    Every plant's default state is its q(0), q̇(0) and every controller's W_i starts at 0, so a
    fresh context (``Simulator(handles.diagram)``, ``CreateDefaultContext``, ``SetDefaultContext``)
    is the scenario's initial state; ``set_initial_state`` is needed only for cameras with noise
    (see there).
    """

    diagram: Diagram | None
    scenario: Scenario
    plants: list
    controllers: list
    lyapunov: object
    state_loggers: list[VectorLogSink]
    dissipation_loggers: list[VectorLogSink]
    disturbances: Disturbances | None = None
    cameras: list = dataclasses.field(default_factory=list)  # Camera or None per manipulator
    saturations: list = dataclasses.field(default_factory=list)  # Saturation per manipulator (if any)

    def build(self, builder: DiagramBuilder, name: str | None = None) -> "FormationDiagram":
        """Builds ``builder`` (the one given to ``add_formation``, with whatever the caller added),
        names the diagram (default: the scenario's name), stores it in ``diagram`` and returns self."""
        if self.diagram is not None:
            raise ValueError("builder: this formation's diagram is already built")
        self.diagram = builder.Build()
        self.diagram.set_name(self.scenario.name if name is None else name)
        return self

    @property
    def diagram_name(self) -> str:
        """The name of ``diagram``; before it is built, the name ``build`` gives it by default (the scenario's)."""
        return self.scenario.name if self.diagram is None else self.diagram.get_name()

    @property
    def frictions(self) -> tuple:
        """Per manipulator, the JointFriction its plant models (None: none; a plant of a caller's
        factory that says nothing about friction models none)."""
        return tuple(getattr(plant, "friction", None) for plant in self.plants)

    @functools.cached_property
    def state_layout(self) -> StateLayout:
        """Where each arm's (q1, q2, v1, v2) and W_i sit in the continuous state of ``diagram``."""
        if self.diagram is None:
            raise ValueError("handles: the formation's diagram is not built (handles.build(builder))")
        return state_layout(self)

    @functools.cached_property
    def lyapunov_gradient(self) -> SymbolicGradient:
        """U of eq. (29) and ∂U/∂x over the arms' states, built once (see ``SymbolicGradient``)."""
        return SymbolicGradient(self.scenario)

    def set_initial_state(self, root_context) -> None:
        """Writes every manipulator's q(0), q̇(0) into ``root_context`` and seeds/fills the cameras.

        ``root_context``: a context of ``diagram``, or (with ``diagram`` None: the formation was
        added into a caller's builder, which built it) of the root diagram holding the formation.
        The whole continuous state is written at once (one invalidation of the diagram's caches).
        The plants' part, and the cameras' hold and delay line (filled with the initial
        measurement), equal their default state: what a fresh context already holds. The noise
        is not a default: pydrake's RandomSource takes no default seed, so a camera's noise is
        seeded here (``SetRandomContext`` with the camera's own seed).
        """
        layout = self.state_layout if self.diagram is not None else state_layout(self, root_context)
        root_context.SetContinuousState(self.initial_state(root_context.get_continuous_state_vector().CopyToVector(),
                                                           layout))
        for camera in self.cameras:
            if camera is not None:
                self.set_subsystem_initial_state(camera, camera.GetMyMutableContextFromRoot(root_context))

    def initial_state(self, x: np.ndarray, layout: StateLayout) -> np.ndarray:
        """``x`` (a continuous state laid out as ``layout``) with every arm's q(0), q̇(0) written in."""
        return arm_initial_state(self.scenario, x, layout)

    def set_subsystem_initial_state(self, system, context) -> None:
        """Writes the scenario's initial state into ``context``, a context of ``system`` (one of this
        formation's systems, or a copy of one): a camera's noise seeded, its hold and delay line
        filled with the initial measurement; other systems start from their default state."""
        for j, camera in enumerate(self.cameras):
            if camera is system:
                m = self.scenario.manipulators[j]
                camera.set_initial_state(context, kinematics.camera_measurement(m, m.q0))

    def lyapunov_rates(self, root_context):
        """(U, U̇, U̇_ideal) of eqs. (29), (31) at ``root_context``; see ``systems.lyapunov.lyapunov_rates``."""
        from flexform_drake.systems.lyapunov import lyapunov_rates

        return lyapunov_rates(self, root_context)


def arm_initial_state(scenario: Scenario, x: np.ndarray, layout: StateLayout) -> np.ndarray:
    """A copy of ``x`` (a continuous state laid out as ``layout``) with every arm's q(0), q̇(0) of
    ``scenario`` written in."""
    x = np.array(x, dtype=float)
    x[layout.state_indices] = scenario.initial_state.reshape(len(layout), -1)
    return x


def wired_disturbances(scenario: Scenario, disturbances: Disturbances | dict | None = None) -> Disturbances | None:
    """The non-idealities ``add_formation`` wires: ``disturbances`` (default: the scenario's), None
    when there are none or all are off."""
    d = as_disturbances(scenario.disturbances if disturbances is None else disturbances)
    return None if d is not None and d.is_off else d


IMPLEMENTATIONS = ("symbolic", "python")


def add_formation(builder: DiagramBuilder, scenario: Scenario, *, implementation: str = "symbolic",
                  log: bool = True, controller_models=None, controller_factory=None,
                  disturbances: Disturbances | dict | None = None) -> FormationDiagram:
    """Adds the closed loop of ``scenario`` to ``builder``: one plant and one controller per manipulator.

    In the ``AddXxx(builder, ...)`` style of Drake's Manipulation code: the caller may add its own
    systems (disturbance torques, loggers, estimators, visualizers) to the same builder, then
    build with ``handles.build(builder)`` (or ``builder.Build()``). Every system gets a name:
    ``manipulator_<i>``, ``controller_<i>``, ``lyapunov``, ``camera_<j>``, ``saturation_<i>``,
    with the paper's 1-based i, j.

    Wiring: manipulator_i.state -> controller_i.state; manipulator_j.camera_measurement ->
    controller_i.neighbour_j for every edge (i, j); controller_i.actuation -> manipulator_i.actuation;
    every state -> lyapunov.manipulator_i_state. To put something between a controller and its
    plant, ``builder.Disconnect`` that connection and wire your own.

    Args:
        builder: the DiagramBuilder to add into.
        scenario: the validated Scenario.
        implementation: "symbolic" (default: the equations as Drake symbolic systems, evaluated
            in C++) or "python" (the reference LeafSystems). Both give the same trajectories.
        log: add a VectorLogSink (every step) per plant state and per controller's dissipated energy.
        controller_models: optional list of Manipulator models the controllers use instead of
            the plants' (model mismatch experiments).
        controller_factory: callable(LocalFormation) -> System with the ports of
            FormationController (inputs ``state``, ``neighbour_<j>``; outputs ``actuation``,
            ``dissipated_energy``), or None to keep the default controller for that arm
            (``local.index`` is the 0-based arm index). Default: the implementation's controller.
        disturbances: non-idealities to add (see ``disturbances.py``); default: the scenario's
            ``disturbances`` field. With none (or all off) the diagram is the paper's loop exactly.
            Friction goes into the plants; a model mismatch gives the controllers scaled models
            (not together with ``controller_models``); camera noise, rate or delay add a Camera
            ``camera_<j>`` between manipulator_j.camera_measurement and every neighbour_j input;
            a torque limit adds ``saturation_<i>`` between controller_i and manipulator_i.

    Returns:
        FormationDiagram handles with ``diagram=None`` (build it with ``handles.build(builder)``).
    """
    checks.instance("builder", builder, DiagramBuilder, "a pydrake DiagramBuilder")
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    checks.choice("implementation", implementation, IMPLEMENTATIONS)
    d = wired_disturbances(scenario, disturbances)
    friction = d.friction if d is not None else None
    if d is not None and d.has_mismatch:
        if controller_models is not None:
            raise ValueError("controller_models: give either controller_models or a model mismatch in "
                             "disturbances, not both")
        controller_models = d.controller_models(scenario)
    models = controller_models or [None] * scenario.num_manipulators
    locals_ = [LocalFormation.from_scenario(scenario, i, manipulator=model) for i, model in enumerate(models)]
    if implementation == "symbolic":
        from flexform_drake.systems import symbolic as symbolic_systems

        make_plant = symbolic_systems.SymbolicManipulator
        default_controller = symbolic_systems.controller_factory(locals_)
    else:
        make_plant, default_controller = FlexibleJointManipulator, FormationController

    def make_controller(local):
        system = controller_factory(local) if controller_factory is not None else None
        return default_controller(local) if system is None else system

    n = scenario.num_manipulators
    plants, controllers, cameras, saturations = [], [], [], []
    for i, manipulator in enumerate(scenario.manipulators):
        plant = make_plant(manipulator) if friction is None else make_plant(manipulator, friction=friction)
        plants.append(builder.AddNamedSystem(plant_name(i), plant))
        controllers.append(builder.AddNamedSystem(controller_name(i), make_controller(locals_[i])))
    lyapunov = builder.AddNamedSystem(LYAPUNOV, LyapunovFunction(scenario))
    # What the neighbours of j read: j's plant directly, or j's camera.
    seen = [plant.GetOutputPort("camera_measurement") for plant in plants]
    for j in range(n):
        camera = None
        if d is not None and d.has_camera and scenario.graph.neighbours(j):
            initial = kinematics.camera_measurement(scenario.manipulators[j], scenario.manipulators[j].q0)
            camera = builder.AddNamedSystem(camera_name(j), Camera(d, d.camera_seed(j), initial_measurement=initial))
            builder.Connect(plants[j].GetOutputPort("camera_measurement"), camera.GetInputPort("camera_measurement"))
            seen[j] = camera.GetOutputPort("measurement")
        cameras.append(camera)
    for i in range(n):
        builder.Connect(plants[i].GetOutputPort("state"), controllers[i].GetInputPort("state"))
        actuation = controllers[i].GetOutputPort("actuation")
        if d is not None and d.torque_limit is not None:
            limit = np.full(scenario.manipulators[i].num_active, d.torque_limit)
            saturation = builder.AddNamedSystem(saturation_name(i), Saturation(-limit, limit))
            builder.Connect(actuation, saturation.get_input_port())
            actuation = saturation.get_output_port()
            saturations.append(saturation)
        builder.Connect(actuation, plants[i].GetInputPort("actuation"))
        builder.Connect(plants[i].GetOutputPort("state"), lyapunov.GetInputPort(state_port_name(i)))
        for j in scenario.graph.neighbours(i):
            builder.Connect(seen[j], controllers[i].GetInputPort(neighbour_port_name(j)))
    handles = FormationDiagram(None, scenario, plants, controllers, lyapunov, [], [], disturbances=d,
                               cameras=cameras if d is not None and d.has_camera else [], saturations=saturations)
    return add_loggers(builder, handles) if log else handles


def add_loggers(builder: DiagramBuilder, handles: FormationDiagram) -> FormationDiagram:
    """Adds to ``builder`` what ``add_formation(log=True)`` logs, for ``handles`` added with ``log=False``
    (the same systems, names and order): a VectorLogSink (every step) per plant state
    (``state_logger_<i>``) and per controller's dissipated energy (``dissipation_logger_<i>``), into
    ``handles.state_loggers`` and ``handles.dissipation_loggers``. Returns ``handles``."""
    if handles.diagram is not None or handles.state_loggers or handles.dissipation_loggers:
        raise ValueError("handles: already built or logged")
    for i, (plant, controller) in enumerate(zip(handles.plants, handles.controllers, strict=True)):
        logger = LogVectorOutput(plant.GetOutputPort("state"), builder)
        logger.set_name(state_logger_name(i))
        handles.state_loggers.append(logger)
        logger = LogVectorOutput(controller.GetOutputPort("dissipated_energy"), builder)
        logger.set_name(dissipation_logger_name(i))
        handles.dissipation_loggers.append(logger)
    return handles


def build_formation_diagram(scenario: Scenario, *, builder: DiagramBuilder | None = None,
                            **kwargs) -> FormationDiagram:
    """Builds the closed loop of ``scenario`` as a Diagram named after the scenario.

    ``add_formation`` into a new DiagramBuilder, then ``handles.build``; ``kwargs`` are those of
    ``add_formation`` (implementation, log, controller_models, controller_factory, disturbances).
    With ``builder`` given this is ``add_formation(builder, scenario, **kwargs)`` (the caller builds).

    Returns:
        FormationDiagram with the built diagram and system handles.
    """
    if builder is not None:
        return add_formation(builder, scenario, **kwargs)
    builder = DiagramBuilder()
    return add_formation(builder, scenario, **kwargs).build(builder)
