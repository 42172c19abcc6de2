"""Meshcat animation of a simulated formation: the arms moving, in Meshcat's 2-D render mode.

The formation plane (X, Y) is drawn as Meshcat's x-z plane, which is what
``Meshcat.Set2dRenderMode`` looks at (an orthographic camera looking along +y). Each link is a
box, each joint a sphere; the graph edges are thin boxes between the end-effectors, stretched
every frame; the end-effector paths and the best-fitted desired shape x* at the end are static
lines. Frames are the states at uniformly spaced times (a few hundred; ``frame_states``),
recorded with ``StartRecording``/``SetTransform(..., time_in_recording)``/``PublishRecording``.

``save_animation(result, "run.html")`` writes Meshcat's self-contained static HTML (no server
needed to open it); ``show_in_meshcat(result, meshcat)`` does the same in a live Meshcat (e.g.
``pydrake.geometry.StartMeshcat()`` in a notebook) and returns it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from flexform_drake.model import kinematics
from flexform_drake.viz.geometry import arm_points, desired_shape

ROOT = "/formation"
DEFAULT_FRAMES = 300
MAX_FPS = 60.0
LINK_WIDTH = 0.05  # m, drawn thickness of a link
EDGE_WIDTH = 0.012  # m, drawn thickness of a graph edge
_COLORS = ((0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5))


def manipulator_path(i: int) -> str:
    """Meshcat path of manipulator i (0-based; named 1-based like the diagram's systems)."""
    return f"{ROOT}/manipulator_{i + 1}"


def edge_path(k: int) -> str:
    return f"{ROOT}/edges/edge_{k + 1}"


def to_world(xy) -> np.ndarray:
    """A formation-plane point (X, Y) as a Meshcat point (x, 0, z) in the plane Set2dRenderMode shows."""
    return np.array([xy[0], 0.0, xy[1]], dtype=float)


def segment_transform(a, b) -> RigidTransform:
    """Pose of a box whose x-axis runs from formation-plane point ``a`` to ``b``, centred between them."""
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    # R_y(phi) maps the x-axis to (cos phi, 0, -sin phi); we want (d_X, 0, d_Y) / |d|.
    return RigidTransform(RotationMatrix.MakeYRotation(-math.atan2(d[1], d[0])), to_world((np.asarray(a) + b) / 2))


def frame_times(result, frames: int = DEFAULT_FRAMES) -> np.ndarray:
    """``frames`` uniformly spaced simulation times from the first to the last logged time."""
    if frames < 2:
        raise ValueError(f"frames: need at least 2, got {frames}")
    return np.linspace(result.times[0], result.times[-1], frames)


def interpolated_states(result, times) -> np.ndarray:
    """(len(times), N, 4): the logged states linearly interpolated at ``times`` (exact at the ends)."""
    t, states = result.times, result.states
    out = np.empty((len(times),) + states.shape[1:])
    for i in range(states.shape[1]):
        for j in range(states.shape[2]):
            out[:, i, j] = np.interp(times, t, states[:, i, j])
    return out


def frame_states(result, frames: int = DEFAULT_FRAMES) -> np.ndarray:
    """(frames, N, 4) states at ``frame_times``: ``result.resample`` (the integrator's dense output or
    a cubic spline; steps of an implicit integrator can be seconds long once the arms settle), or,
    for a result without it, linear interpolation of the logged samples."""
    times = frame_times(result, frames)
    resample = getattr(result, "resample", None)
    if resample is None:
        return interpolated_states(result, times)
    resampled = resample(frames)
    if not np.allclose(resampled.times, times, rtol=0, atol=1e-9 * max(1.0, abs(times[-1]))):
        raise RuntimeError("resample: returned times other than the uniform frame times")
    return resampled.states


def _rgba(i: int, alpha: float = 1.0) -> Rgba:
    r, g, b = _COLORS[i % len(_COLORS)]
    return Rgba(r, g, b, alpha)


def show_in_meshcat(result, meshcat: Meshcat, *, frames: int = DEFAULT_FRAMES,
                    playback_seconds: float | None = None) -> Meshcat:
    """Draws ``result``'s formation in ``meshcat`` and publishes the recorded animation.

    Args:
        result: a SimulationResult.
        meshcat: a live Meshcat (``StartMeshcat()``); its scene under ``/formation`` is replaced.
        frames: number of recorded frames (uniform in simulation time).
        playback_seconds: length of the animation when played (default: the simulated time,
            at most 10 s, i.e. 100 s of simulation plays 10x faster).

    Returns:
        ``meshcat``, with the recording published (play it from the Meshcat controls).
    """
    scenario = result.scenario
    ms = scenario.manipulators
    duration = float(result.times[-1] - result.times[0])
    playback = playback_seconds if playback_seconds is not None else min(max(duration, 1e-3), 10.0)
    if not playback > 0:
        raise ValueError(f"playback_seconds: must be positive, got {playback_seconds!r}")
    frames = int(min(frames, max(2, math.floor(MAX_FPS * playback) + 1)))
    states = frame_states(result, frames)
    fps = (frames - 1) / playback

    meshcat.Delete(ROOT)
    meshcat.DeleteRecording()
    points = np.concatenate([arm_points(m, s[:2]) for row in states for m, s in zip(ms, row, strict=True)])
    lo, hi = points.min(axis=0) - 0.3, points.max(axis=0) + 0.3
    meshcat.Set2dRenderMode(xmin=float(lo[0]), xmax=float(hi[0]), ymin=float(lo[1]), ymax=float(hi[1]))

    for i, m in enumerate(ms):
        path, p = manipulator_path(i), m.params
        meshcat.SetObject(f"{path}/base", Box(0.12, 0.12, 0.12), Rgba(0.1, 0.1, 0.1, 1.0))
        meshcat.SetTransform(f"{path}/base", RigidTransform(to_world(m.base)))
        meshcat.SetObject(f"{path}/link_1", Box(p.L1, LINK_WIDTH, LINK_WIDTH), _rgba(i))
        meshcat.SetObject(f"{path}/link_2", Box(p.L2, LINK_WIDTH, LINK_WIDTH), _rgba(i, 0.8))
        meshcat.SetObject(f"{path}/elbow", Sphere(0.035), Rgba(0.2, 0.2, 0.2, 1.0))
        meshcat.SetObject(f"{path}/end_effector", Sphere(0.05), _rgba(i))
        trail = np.array([to_world(kinematics.end_effector_position(m, s[:2])) for s in states[:, i]]).T
        meshcat.SetLine(f"{ROOT}/paths/manipulator_{i + 1}", trail, 1.0, _rgba(i, 0.6))
    for k in range(scenario.graph.num_edges):
        meshcat.SetObject(edge_path(k), Box(1.0, EDGE_WIDTH, EDGE_WIDTH), Rgba(0.45, 0.45, 0.45, 0.8))
    x_final = np.array([kinematics.end_effector_position(m, s[:2]) for m, s in zip(ms, states[-1], strict=True)])
    shape = desired_shape(scenario, x_final)
    starts = np.array([to_world(shape[i]) for i, _ in scenario.graph.edges]).T
    ends = np.array([to_world(shape[j]) for _, j in scenario.graph.edges]).T
    meshcat.SetLineSegments(f"{ROOT}/desired_shape", starts, ends, 3.0, Rgba(0.58, 0.40, 0.74, 0.6))

    meshcat.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
    for f, row in enumerate(states):
        # Meshcat files a keyframe under frame(t * fps); a quarter frame of margin keeps rounding
        # (t * fps = 60.9999...) from sending two states to one frame.
        t = (f + 0.25) / fps
        ends_now = []
        for i, (m, s) in enumerate(zip(ms, row, strict=True)):
            base, mid, end = arm_points(m, s[:2])
            path = manipulator_path(i)
            meshcat.SetTransform(f"{path}/link_1", segment_transform(base, mid), t)
            meshcat.SetTransform(f"{path}/link_2", segment_transform(mid, end), t)
            meshcat.SetTransform(f"{path}/elbow", RigidTransform(to_world(mid)), t)
            meshcat.SetTransform(f"{path}/end_effector", RigidTransform(to_world(end)), t)
            ends_now.append(end)
        for k, (i, j) in enumerate(scenario.graph.edges):
            a, b = ends_now[i], ends_now[j]
            meshcat.SetTransform(edge_path(k), segment_transform(a, b), t)
            meshcat.SetProperty(f"{edge_path(k)}/<object>", "scale",
                                [max(float(np.linalg.norm(b - a)), 1e-6), 1.0, 1.0], t)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    return meshcat


def save_animation(result, path_html: str | Path, *, frames: int = DEFAULT_FRAMES,
                   playback_seconds: float | None = None, meshcat: Meshcat | None = None) -> Path:
    """Records ``result`` (see ``show_in_meshcat``) and writes Meshcat's self-contained HTML to ``path_html``.

    A private Meshcat on localhost is started for the recording unless ``meshcat`` is given.

    Returns:
        The path written.
    """
    path = Path(path_html)
    own = meshcat is None
    if own:
        params = MeshcatParams()
        params.host = "localhost"
        meshcat = Meshcat(params)
    try:
        show_in_meshcat(result, meshcat, frames=frames, playback_seconds=playback_seconds)
        path.write_text(meshcat.StaticHtml(), encoding="utf-8")
    finally:
        if own:
            del meshcat
    return path
