"""The HTML recording: the FormationVisualizer's keyframes at the simulated poses, a readable time readout,
a playback a viewer can follow, and tracks that loop together."""

import base64
import math
import re

import msgpack
import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from flexform_drake.model import kinematics
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz import animation, geometry, visualizer

DURATION = 4.0
FPS = 10.0


@pytest.fixture(scope="module")
def run():
    return simulate(paper_case(2), duration=DURATION)


@pytest.fixture(scope="module")
def html(run, tmp_path_factory):
    path = tmp_path_factory.mktemp("anim") / "case2.html"
    assert animation.save_animation(run, path, playback_speed=1.0, fps=FPS) == path
    return path.read_text()


def commands(html_text):
    """Every Meshcat command embedded in the static HTML: msgpack blobs in ``fetch("data:...;base64,...")``."""
    out = []
    for blob in re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html_text):
        out.append(msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False))
    return out


@pytest.fixture(scope="module")
def recording(html):
    """({(path, track name): [(frame, value), ...]}, the set_animation command)."""
    (anim,) = [c for c in commands(html) if c.get("type") == "set_animation"]
    return {(a["path"], t["name"]): [(k["time"], k["value"]) for k in t["keys"]]
            for a in anim["animations"] for t in a["clip"]["tracks"]}, anim


FRAMES = int(DURATION * FPS) + 1  # playback at 1x: one frame per 0.1 s of simulation, both ends included


def _at(keys, frame):
    """Value of a track at ``frame``: its last keyframe at or before it (the readout switches by step)."""
    return [v for f, v in keys if f <= frame][-1]


def read_readout(tracks, frame, chars):
    """The characters the seven-segment readout shows at ``frame``."""
    glyphs = {frozenset(v): k for k, v in visualizer._GLYPHS.items()}
    text = ""
    for c in range(chars):
        lit = frozenset(name for name in visualizer._SEGMENTS
                        if _at(tracks[f"/formation/time/char_{c}/{name}/<object>", ".scale"], frame)[0] > 0.5)
        text += glyphs.get(lit, "?")
    return text


def test_html_is_self_contained(html):
    assert html.lstrip().startswith("<!DOCTYPE html>") and "<script" in html
    assert not re.search(r"<script[^>]+src=", html)  # the viewer is inline, not fetched
    assert any(c.get("type") == "set_object" for c in commands(html))


def test_every_moving_part_has_a_keyframe_in_every_frame(recording):
    tracks, _ = recording
    for i in range(4):
        for part in ("link_1", "link_2", "elbow", "end_effector"):
            keys = tracks[f"/formation/manipulator_{i + 1}/{part}", ".position"]
            assert [frame for frame, _ in keys] == list(range(FRAMES))
    for k in range(5):
        assert len(tracks[f"/formation/edges/edge_{k + 1}/<object>", ".scale"]) == FRAMES
        assert len(tracks[f"/formation/desired_shape/edge_{k + 1}/<object>", ".scale"]) == FRAMES


def test_every_track_ends_at_the_last_frame(recording):
    """Meshcat plays each path as its own looping clip: a track that ended early would loop early."""
    tracks, _ = recording
    assert {keys[-1][0] for keys in tracks.values()} == {FRAMES - 1}


def test_recording_plays_at_the_requested_speed_and_loops(recording):
    _, anim = recording
    assert {a["clip"]["fps"] for a in anim["animations"]} == {FPS}
    assert anim["options"]["play"] is True and anim["options"]["repetitions"] == animation.REPEAT


@pytest.mark.parametrize("frame, sample", [(0, 0), (FRAMES - 1, -1)])
def test_end_effector_keyframes_are_the_simulated_positions(run, recording, frame, sample):
    tracks, _ = recording
    for i, m in enumerate(run.scenario.manipulators):
        x = kinematics.end_effector_position(m, run.states[sample, i, :2])
        value = dict(tracks[f"/formation/manipulator_{i + 1}/end_effector", ".position"])[frame]
        np.testing.assert_allclose(value, [x[0], -0.01, x[1]], atol=1e-12)


def test_intermediate_frames_follow_the_resampled_run(run, recording):
    """Between integrator steps (long once the arms settle) frames use ``resample``, not straight lines."""
    tracks, _ = recording
    times = np.arange(FRAMES) / FPS
    smooth = run.resample(times=times)
    keys = dict(tracks["/formation/manipulator_1/end_effector", ".position"])
    for frame in (7, 19, 33):
        x = smooth.x_end[frame, 0]
        np.testing.assert_allclose(keys[frame], [x[0], -0.01, x[1]], atol=1e-12)


def _pose(tracks, path, frame):
    p = dict(tracks[path, ".position"])[frame]
    x, y, z, w = dict(tracks[path, ".quaternion"])[frame]  # three.js order
    return RigidTransform(RotationMatrix(Quaternion(w, x, y, z)), p)


def test_link_keyframes_put_the_box_between_its_joints(run, recording):
    """Pose of link 2 at the last frame: the box's x-axis ends (±L2/2) are the elbow and the end-effector."""
    tracks, _ = recording
    m, q = run.scenario.manipulators[2], run.states[-1, 2, :2]
    X = _pose(tracks, "/formation/manipulator_3/link_2", FRAMES - 1)
    _, mid, end = geometry.arm_points(m, q)
    np.testing.assert_allclose(X.multiply([-m.params.L2 / 2, 0, 0]), [mid[0], 0, mid[1]], atol=1e-9)
    np.testing.assert_allclose(X.multiply([m.params.L2 / 2, 0, 0]), [end[0], 0, end[1]], atol=1e-9)


def test_edges_stretch_between_the_end_effectors(run, recording):
    tracks, _ = recording
    i, j = run.scenario.graph.edges[4]
    x = run.x_end[-1]
    scale = dict(tracks["/formation/edges/edge_5/<object>", ".scale"])[FRAMES - 1]
    assert scale[0] == pytest.approx(np.linalg.norm(x[i] - x[j]), rel=1e-12)


def test_desired_shape_is_the_shared_fit_of_x_star_to_the_end_effectors(run, recording):
    tracks, _ = recording
    shape = geometry.desired_shape(run.scenario, run.x_end[-1])
    for k, (i, j) in enumerate(run.scenario.graph.edges):
        path = f"/formation/desired_shape/edge_{k + 1}"
        X = _pose(tracks, path, FRAMES - 1)
        half = dict(tracks[f"{path}/<object>", ".scale"])[FRAMES - 1][0] / 2
        np.testing.assert_allclose(X.multiply([-half, 0, 0]), visualizer.to_world(shape[i], visualizer.DEPTH_SHAPE),
                                   atol=1e-9)
        np.testing.assert_allclose(X.multiply([half, 0, 0]), visualizer.to_world(shape[j], visualizer.DEPTH_SHAPE),
                                   atol=1e-9)


@pytest.mark.parametrize("frame", [0, 1, 17, 25, FRAMES - 1])
def test_readout_shows_the_simulated_time(recording, frame):
    tracks, _ = recording
    t = frame / FPS
    assert read_readout(tracks, frame, 3) == visualizer.readout_text(t, 1)
    assert read_readout(tracks, frame, 3) == f"t{math.floor(t * 10 + 1e-9):02d}"  # "t17" is 1.7 s


def test_readout_text():
    assert visualizer.readout_text(7.25, 3) == "t  72"
    assert visualizer.readout_text(100.0, 3) == "t1000"
    assert visualizer.readout_text(0.0, 2) == "t 00"


def test_segment_transform_maps_the_x_axis_onto_the_segment(rng):
    a, b = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
    X = visualizer.segment_transform(a, b)
    half = np.linalg.norm(b - a) / 2
    np.testing.assert_allclose(X.multiply([-half, 0, 0]), visualizer.to_world(a), atol=1e-12)
    np.testing.assert_allclose(X.multiply([half, 0, 0]), visualizer.to_world(b), atol=1e-12)


def test_default_playback_follows_real_time_up_to_20_s_then_speeds_up():
    assert animation.default_playback_speed(4.0) == 1.0
    assert animation.default_playback_speed(100.0) == pytest.approx(5.0)  # 100 s plays in 20 s


def test_frame_times_end_on_the_last_state(run):
    times = animation.frame_times(run, playback_speed=3.0, fps=FPS)
    assert times[0] == run.times[0] and times[-1] == run.times[-1]
    assert np.all(np.diff(times) <= 3.0 / FPS + 1e-12)


@pytest.mark.parametrize("kwargs", [{"playback_speed": 0.0}, {"playback_speed": float("nan")}, {"fps": -1.0}])
def test_bad_playback_is_refused(run, tmp_path, kwargs):
    with pytest.raises(ValueError, match=f"^{next(iter(kwargs))}:"):
        animation.save_animation(run, tmp_path / "x.html", **kwargs)
