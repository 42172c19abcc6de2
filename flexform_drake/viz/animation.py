"""A simulated formation replayed in Meshcat: the FormationVisualizer published at uniform times, recorded.

``show_in_meshcat(result, meshcat)`` publishes a ``FormationVisualizer`` (the same system a live
diagram uses) at uniformly spaced times of the run while Meshcat records, adds the end-effector
paths as static lines and publishes the recording; ``save_animation(result, "run.html")`` does the
same in a private Meshcat and writes its self-contained static HTML (no server needed to open it).

Playback: a run plays at ``playback_speed`` simulated seconds per second, by default so that it
lasts at most ``DEFAULT_PLAYBACK_SECONDS`` (100 s of simulation at 5x) and never faster than real
time for short runs; it starts on load and loops (``REPEAT`` times), so a page that loads slowly
still shows the run from the start; the readout in the corner shows the simulated time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatAnimation, MeshcatParams

from flexform_drake import checks
from flexform_drake.model import kinematics
from flexform_drake.model.state import positions
from flexform_drake.sim.result import SimulationResult
from flexform_drake.viz.visualizer import ROOT, FormationVisualizer, arm_colour, to_world

DEFAULT_PLAYBACK_SECONDS = 20.0  # longest default playback (s)
DEFAULT_FPS = 20.0  # recorded frames per second of playback
REPEAT = 1000  # loops of the recording (Meshcat has no "forever")


def default_playback_speed(duration: float) -> float:
    """Simulated seconds per playback second: real time up to DEFAULT_PLAYBACK_SECONDS, then faster."""
    return max(1.0, float(duration) / DEFAULT_PLAYBACK_SECONDS)


def frame_times(result, playback_speed: float, fps: float = DEFAULT_FPS) -> np.ndarray:
    """Simulation times of the recorded frames: every ``playback_speed / fps`` s from the first logged
    time, and the last logged time (so the recording ends on the final state)."""
    t0, t1 = float(result.times[0]), float(result.times[-1])
    count = max(2, int(math.floor((t1 - t0) / playback_speed * fps + 1e-9)) + 1)
    times = t0 + np.arange(count) * playback_speed / fps
    return times if math.isclose(times[-1], t1, rel_tol=0, abs_tol=1e-9) else np.append(times, t1)


def frame_states(result, times) -> np.ndarray:
    """(len(times), N, 4) states at ``times``: ``result.resample`` (dense output or a cubic spline;
    steps of an implicit integrator can be seconds long once the arms settle)."""
    resampled = result.resample(times=times)
    return resampled.states


def show_in_meshcat(result, meshcat: Meshcat, *, playback_speed: float | None = None,
                    fps: float = DEFAULT_FPS) -> FormationVisualizer:
    """Records ``result`` in ``meshcat`` through a FormationVisualizer and publishes the recording.

    Args:
        result: a SimulationResult.
        meshcat: a Meshcat (``pydrake.geometry.StartMeshcat()``); its scene under ``/formation`` and
            its recording are replaced.
        playback_speed: simulated seconds per second of playback (default:
            ``default_playback_speed(duration)``).
        fps: recorded frames per second of playback.

    Returns:
        The FormationVisualizer used (its system can be reused in a diagram).
    """
    duration = float(result.times[-1] - result.times[0])
    speed = default_playback_speed(duration) if playback_speed is None else playback_speed
    speed = checks.positive("playback_speed", speed)
    fps = checks.positive("fps", fps, high=1000.0)  # recorded frames per second of playback
    scenario = result.scenario
    meshcat.DeleteRecording()
    visualizer = FormationVisualizer(meshcat, scenario, publish_period=None, playback_speed=speed,
                                     duration=float(result.times[-1]))
    times = frame_times(result, speed, fps)
    states = frame_states(result, times)
    context = visualizer.CreateDefaultContext()
    meshcat.StartRecording(frames_per_second=fps, set_visualizations_while_recording=False)
    for k, (t, row) in enumerate(zip(times, states, strict=True)):
        if k == len(times) - 1:
            visualizer.resend_readout()
        context.SetTime(float(t))
        for i in range(scenario.num_manipulators):
            visualizer.get_input_port(i).FixValue(context, row[i])
        visualizer.ForcedPublish(context)
    meshcat.StopRecording()
    for i, m in enumerate(scenario.manipulators):
        trail = np.array([to_world(kinematics.end_effector_position(m, positions(s)), 0.05) for s in states[:, i]]).T
        meshcat.SetLine(f"{ROOT}/paths/manipulator_{i + 1}", trail, 1.0, arm_colour(i, 0.6))
    animation = meshcat.get_mutable_recording()
    animation.set_autoplay(True)
    animation.set_loop_mode(MeshcatAnimation.LoopMode.kLoopRepeat)
    animation.set_repetitions(REPEAT)
    meshcat.PublishRecording()
    return visualizer


def save_animation(result, path_html: str | Path, *, playback_speed: float | None = None, fps: float = DEFAULT_FPS,
                   meshcat: Meshcat | None = None) -> Path:
    """Records ``result`` (see ``show_in_meshcat``) and writes Meshcat's self-contained HTML to ``path_html``.

    A private Meshcat on localhost is started for the recording unless ``meshcat`` is given.

    Returns:
        The path written.
    """
    checks.instance("result", result, SimulationResult, "a SimulationResult")
    path = checks.output_file("path_html", path_html)
    own = meshcat is None
    if own:
        params = MeshcatParams()
        params.host = "localhost"
        meshcat = Meshcat(params)
    try:
        show_in_meshcat(result, meshcat, playback_speed=playback_speed, fps=fps)
        path.write_text(meshcat.StaticHtml(), encoding="utf-8")
    finally:
        if own:
            del meshcat
    return path
