"""The formation's links as SceneGraph geometry, so that Drake's own visualizers draw it.

``add_formation_geometry(builder, handles, scene_graph)`` registers, for every manipulator i of a
formation added to ``builder``, two frames (``manipulator_<i>/link_1`` at the base joint,
``manipulator_<i>/link_2`` at the elbow x^mid, each rotated about z by β + q1, resp. β + q1 + q2)
with a box along each link's +y and a sphere at the end-effector, and a box fixed at the base
(anchored). A ``FormationPoses`` system reads the plants' states and writes the frames' poses to
SceneGraph, through the library's kinematics (eq. (3)). The formation plane is the world's x-y
plane (z up); then ``MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)`` draws it.

Every geometry carries the illustration role with the arm's colour (the figures' colours).
The poses system has scalar conversion, so the compiled twin copies it (with SceneGraph and the
visualizer) and the formation keeps its twin.
"""

from __future__ import annotations

import dataclasses

from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    FramePoseVector_,
    GeometryFrame,
    GeometryInstance,
    IllustrationProperties,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform_, RollPitchYaw_
from pydrake.systems.framework import LeafSystem_

from flexform_drake import checks
from flexform_drake.model import kinematics
from flexform_drake.model.state import ARM_STATE_SIZE, positions
from flexform_drake.sim.diagram import FormationDiagram
from flexform_drake.systems import templates
from flexform_drake.systems.lyapunov import state_port_name
from flexform_drake.viz.visualizer import LINK_WIDTH, arm_colour

SOURCE_NAME = "formation"
BASE_SIZE = 0.08  # m, edge of the cube drawn at each base
TIP_RADIUS = 0.03  # m, radius of the end-effector sphere


@dataclasses.dataclass(frozen=True)
class FormationGeometry:
    """What ``add_formation_geometry`` registered and added.

    Attributes:
        source_id: the SceneGraph source ``"formation"``.
        frames: per manipulator, the (link 1, link 2) FrameIds.
        poses: the FormationPoses system feeding SceneGraph's pose port.
    """

    source_id: object
    frames: tuple
    poses: object


def link_frame_name(i: int, link: int) -> str:
    """``manipulator_<i>/link_<link>``, the paper's 1-based i (``i`` 0-based here, ``link`` 1 or 2)."""
    return f"manipulator_{i + 1}/link_{link}"


@templates.define("FormationPoses_", __name__)
def FormationPoses_(T):

    class Impl(LeafSystem_[T]):
        """Poses of every arm's two link frames from the plants' states.

        Ports:
            manipulator_<i>_state (input, 4): [q (rad), q̇ (rad/s)] of manipulator i (1-based).
            geometry_pose (output, abstract FramePoseVector): for SceneGraph's source pose port.
        """

        def _construct(self, scenario, frames, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.scenario, self.frames = scenario, tuple(frames)
            self._ports = [self.DeclareVectorInputPort(state_port_name(i), ARM_STATE_SIZE)
                           for i in range(scenario.num_manipulators)]
            self.DeclareAbstractOutputPort("geometry_pose", lambda: _abstract_poses(T), self._calc_poses,
                                           prerequisites_of_calc={self.all_input_ports_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.scenario, other.frames, converter=converter)

        def _calc_poses(self, context, output):
            poses = output.get_mutable_value()
            poses.clear()
            for port, m, (first, second) in zip(self._ports, self.scenario.manipulators, self.frames, strict=True):
                q = positions(port.Eval(context))
                elbow = kinematics.mid_joint_position(m, q)
                poses.set_value(first, _planar_pose(m.base, m.beta + q[0]))
                poses.set_value(second, _planar_pose(elbow, m.beta + q[0] + q[1]))

    return Impl


FormationPoses = FormationPoses_[None]


def _abstract_poses(T):
    return AbstractValue.Make(FramePoseVector_[T]())


def _planar_pose(xy, angle) -> RigidTransform_[float]:
    """The pose of a frame at ``xy`` (m) in the world's x-y plane, turned by ``angle`` (rad) about z."""
    return RigidTransform_[float](RollPitchYaw_[float](0.0, 0.0, float(angle)), [float(xy[0]), float(xy[1]), 0.0])


def _illustrated(instance: GeometryInstance, colour) -> GeometryInstance:
    properties = IllustrationProperties()
    properties.AddProperty("phong", "diffuse", colour)
    instance.set_illustration_properties(properties)
    return instance


def add_formation_geometry(builder, handles, scene_graph: SceneGraph) -> FormationGeometry:
    """Registers the formation of ``handles`` (from ``add_formation(builder, ...)``, not built yet)
    with ``scene_graph`` (already in ``builder``) and wires the plants' states to its poses.

    Registers 2 frames per manipulator (``link_frame_name``), 3 geometries on them (a box per link
    along the link's +y, L_j long, ``LINK_WIDTH`` wide; a sphere of ``TIP_RADIUS`` at the
    end-effector) and one anchored cube of ``BASE_SIZE`` at the base.

    Returns:
        FormationGeometry (source id, frame ids per manipulator, the FormationPoses system).
    """
    checks.instance("scene_graph", scene_graph, SceneGraph, "a pydrake SceneGraph")
    checks.instance("handles", handles, FormationDiagram, "the handles of add_formation(builder, ...)")
    if getattr(handles, "diagram", None) is not None:
        raise ValueError("handles: the diagram is already built; add the geometry before handles.build(builder)")
    source = scene_graph.RegisterSource(SOURCE_NAME)
    frames = []
    for i, m in enumerate(handles.scenario.manipulators):
        colour = arm_colour(i)
        pair = []
        for link, length in ((1, m.params.L1), (2, m.params.L2)):
            frame = scene_graph.RegisterFrame(source, GeometryFrame(link_frame_name(i, link)))
            box = GeometryInstance(RigidTransform_[float]([0.0, length / 2, 0.0]), Box(LINK_WIDTH, length, LINK_WIDTH),
                                   f"{link_frame_name(i, link)}/box")
            scene_graph.RegisterGeometry(source, frame, _illustrated(box, colour))
            pair.append(frame)
        tip = GeometryInstance(RigidTransform_[float]([0.0, m.params.L2, 0.0]), Sphere(TIP_RADIUS),
                               f"{link_frame_name(i, 2)}/end_effector")
        scene_graph.RegisterGeometry(source, pair[1], _illustrated(tip, colour))
        base = GeometryInstance(RigidTransform_[float]([*m.base, 0.0]), Box(BASE_SIZE, BASE_SIZE, BASE_SIZE),
                                f"manipulator_{i + 1}/base")
        scene_graph.RegisterAnchoredGeometry(source, _illustrated(base, colour))
        frames.append(tuple(pair))
    poses = builder.AddNamedSystem("formation_poses", FormationPoses(handles.scenario, frames))
    for i, plant in enumerate(handles.plants):
        builder.Connect(plant.GetOutputPort("state"), poses.GetInputPort(state_port_name(i)))
    builder.Connect(poses.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(source))
    return FormationGeometry(source, tuple(frames), poses)
