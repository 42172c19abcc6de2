"""The formation as SceneGraph geometry (viz/scene_geometry.py): frames and geometries registered,
their poses those of the library's kinematics, drawn by Drake's MeshcatVisualizer, on the twin."""

import base64
import re
import warnings

import msgpack
import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, Role, SceneGraph
from pydrake.systems.framework import DiagramBuilder

from flexform_drake.model import kinematics
from flexform_drake.sim.compile import TwinFallbackWarning, compile_formation
from flexform_drake.sim.diagram import add_formation
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz.scene_geometry import add_formation_geometry, link_frame_name


@pytest.fixture(scope="module")
def meshcat():
    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)  # a local server; no browser is needed


def _with_geometry(scenario, meshcat=None):
    builder = DiagramBuilder()
    handles = add_formation(builder, scenario)
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    geometry = add_formation_geometry(builder, handles, scene_graph)
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    return handles.build(builder), scene_graph, geometry


def test_every_arm_gets_two_frames_and_four_geometries(case2):
    handles, scene_graph, geometry = _with_geometry(case2)
    inspector = scene_graph.model_inspector()
    n = case2.num_manipulators
    assert inspector.num_frames() == 1 + 2 * n  # the world's and two links per arm
    assert inspector.num_geometries() == 4 * n  # two link boxes, the end-effector, the anchored base
    assert inspector.NumGeometriesWithRole(Role.kIllustration) == 4 * n
    names = sorted(inspector.GetName(f) for pair in geometry.frames for f in pair)
    assert names == sorted(link_frame_name(i, k) for i in range(n) for k in (1, 2))


def test_the_poses_are_those_of_the_kinematics(case2, rng):
    handles, scene_graph, geometry = _with_geometry(case2)
    context = handles.diagram.CreateDefaultContext()
    qs = rng.uniform(-np.pi, np.pi, (case2.num_manipulators, 2))
    for plant, q in zip(handles.plants, qs, strict=True):
        plant.set_initial_state(plant.GetMyMutableContextFromRoot(context), q=q, v=[0.0, 0.0])
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    for m, q, (_, second) in zip(case2.manipulators, qs, geometry.frames, strict=True):
        tip = query.GetPoseInWorld(second).multiply([0.0, m.params.L2, 0.0])
        np.testing.assert_allclose(tip[:2], kinematics.end_effector_position(m, q), atol=1e-12)
        assert tip[2] == 0.0


def test_meshcat_visualizer_draws_it_and_the_twin_stays_on(case2, meshcat):
    handles, _, _ = _with_geometry(case2, meshcat)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TwinFallbackWarning)  # the poses, SceneGraph and the visualizer are copied
        assert compile_formation(handles) is not None
        result = simulate(case2, duration=1.0, build=lambda sc: handles)
    assert result.monitor.status == "ok"
    path = "/drake/visualizer/manipulator_3/link_2"  # the frame's name under the visualizer's prefix
    assert meshcat.HasPath(path)
    elbow = _meshcat_translation(meshcat, path)  # where the visualizer put the elbow frame last
    m = case2.manipulators[2]
    np.testing.assert_allclose(elbow[:2], kinematics.mid_joint_position(m, result.states[-1, 2, :2]), atol=1e-9)


def _meshcat_translation(meshcat, path):
    """The translation Meshcat holds for ``path``, decoded from its static HTML (msgpack commands)."""
    for blob in re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', meshcat.StaticHtml()):
        command = msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False)
        if command.get("type") == "set_transform" and command.get("path") == path:
            return np.array(command["matrix"][12:15])  # column-major 4x4: the translation
    raise AssertionError(f"Meshcat holds no transform for {path}")
