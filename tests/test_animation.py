"""Meshcat animation: the static HTML holds the recorded keyframes of the arms, at the simulated poses."""

import base64
import dataclasses
import re

import msgpack
import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from flexform_drake.model import kinematics
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz import animation

FRAMES = 120


@pytest.fixture(scope="module")
def run():
    return simulate(paper_case(2), duration=4.0)


@pytest.fixture(scope="module")
def html(run, tmp_path_factory):
    path = tmp_path_factory.mktemp("anim") / "case2.html"
    assert animation.save_animation(run, path, frames=FRAMES, playback_seconds=4.0) == path
    return path.read_text()


def _commands(html_text):
    """Every Meshcat command embedded in the static HTML: msgpack blobs in ``fetch("data:...;base64,...")``."""
    out = []
    for blob in re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html_text):
        out.append(msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False))
    return out


@pytest.fixture(scope="module")
def tracks(html):
    """{(path, track name): [(frame, value), ...]} of the published animation."""
    (anim,) = [c for c in _commands(html) if c.get("type") == "set_animation"]
    return {(a["path"], t["name"]): [(k["time"], k["value"]) for k in t["keys"]]
            for a in anim["animations"] for t in a["clip"]["tracks"]}, anim


def test_html_is_self_contained(html):
    assert html.lstrip().startswith("<!DOCTYPE html>") and "<script" in html
    assert not re.search(r"<script[^>]+src=", html)  # the viewer is inline, not fetched
    assert any(c.get("type") == "set_object" for c in _commands(html))


def test_every_moving_part_has_a_track_with_every_frame(tracks):
    by_path, _ = tracks
    for i in range(4):
        for part in ("link_1", "link_2", "elbow", "end_effector"):
            keys = by_path[f"/formation/manipulator_{i + 1}/{part}", ".position"]
            assert [frame for frame, _ in keys] == list(range(FRAMES))
    for k in range(5):
        assert len(by_path[f"/formation/edges/edge_{k + 1}/<object>", ".scale"]) == FRAMES


def test_animation_plays_at_the_requested_speed(tracks):
    _, anim = tracks
    for a in anim["animations"]:
        assert a["clip"]["fps"] == pytest.approx((FRAMES - 1) / 4.0)


@pytest.mark.parametrize("frame, sample", [(0, 0), (FRAMES - 1, -1)])
def test_end_effector_keyframes_are_the_simulated_positions(run, tracks, frame, sample):
    by_path, _ = tracks
    for i, m in enumerate(run.scenario.manipulators):
        x = kinematics.end_effector_position(m, run.states[sample, i, :2])
        value = dict(by_path[f"/formation/manipulator_{i + 1}/end_effector", ".position"])[frame]
        np.testing.assert_allclose(value, [x[0], 0.0, x[1]], atol=1e-12)


def test_link_keyframes_put_the_box_between_its_joints(run, tracks):
    """Pose of link 2 at the last frame: the box's x-axis ends (±L2/2) are the elbow and the end-effector."""
    by_path, _ = tracks
    m, q = run.scenario.manipulators[2], run.states[-1, 2, :2]
    path = "/formation/manipulator_3/link_2"
    p = dict(by_path[path, ".position"])[FRAMES - 1]
    x, y, z, w = dict(by_path[path, ".quaternion"])[FRAMES - 1]  # three.js order
    X = RigidTransform(RotationMatrix(Quaternion(w, x, y, z)), p)
    L2 = m.params.L2
    mid, end = kinematics.mid_joint_position(m, q), kinematics.end_effector_position(m, q)
    np.testing.assert_allclose(X.multiply([-L2 / 2, 0, 0]), [mid[0], 0, mid[1]], atol=1e-9)
    np.testing.assert_allclose(X.multiply([L2 / 2, 0, 0]), [end[0], 0, end[1]], atol=1e-9)


def test_edge_keyframes_stretch_to_the_end_effector_distance(run, tracks):
    by_path, _ = tracks
    i, j = run.scenario.graph.edges[4]
    x = run.x_end[-1]
    scale = dict(by_path["/formation/edges/edge_5/<object>", ".scale"])[FRAMES - 1]
    assert scale[0] == pytest.approx(np.linalg.norm(x[i] - x[j]), rel=1e-12)


def test_segment_transform_maps_the_x_axis_onto_the_segment(rng):
    a, b = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
    X = animation.segment_transform(a, b)
    half = np.linalg.norm(b - a) / 2
    np.testing.assert_allclose(X.multiply([-half, 0, 0]), animation.to_world(a), atol=1e-12)
    np.testing.assert_allclose(X.multiply([half, 0, 0]), animation.to_world(b), atol=1e-12)


def test_intermediate_frames_follow_the_resampled_run(run, tracks):
    """Between integrator steps (long once the arms settle) frames use ``resample``, not straight lines."""
    by_path, _ = tracks
    smooth = run.resample(FRAMES)
    keys = dict(by_path["/formation/manipulator_1/end_effector", ".position"])
    for frame in (17, 60, 101):
        x = smooth.x_end[frame, 0]
        np.testing.assert_allclose(keys[frame], [x[0], 0.0, x[1]], atol=1e-12)


def test_interpolated_states_hit_the_logged_samples(run):
    k = len(run.times) // 2
    states = animation.interpolated_states(run, run.times[[0, k, -1]])
    np.testing.assert_array_equal(states, run.states[[0, k, -1]])


def test_too_few_frames_are_refused(run):
    with pytest.raises(ValueError, match="^frames:"):
        animation.frame_times(run, 1)


def test_default_playback_compresses_long_runs(run, tmp_path):
    """A 100 s run plays in 10 s: 300 frames at 29.9 frames/s."""
    long_run = dataclasses.replace(run, times=run.times * (100.0 / run.times[-1]), dense=None)
    path = animation.save_animation(long_run, tmp_path / "long.html")
    (anim,) = [c for c in _commands(path.read_text()) if c.get("type") == "set_animation"]
    clip = anim["animations"][0]["clip"]
    assert clip["fps"] == pytest.approx(299 / 10.0)
    assert max(k["time"] for t in clip["tracks"] for k in t["keys"]) == 299
