"""FormationVisualizer: a Drake system that draws the formation in Meshcat while a diagram simulates.

Like Drake's ``MeshcatVisualizer``, it is a LeafSystem with a periodic publish event: add it to
any formation diagram (``FormationVisualizer.AddToBuilder(builder, handles, meshcat)``), and every
``publish_period`` seconds of simulated time it moves the arms in Meshcat. With
``simulator.set_target_realtime_rate(1)`` the browser shows the run as it happens. The HTML
recording (``flexform_drake.viz.animation``) is the same system published at chosen times while
Meshcat records.

What is drawn, in Meshcat's 2-D render mode (``Meshcat.Set2dRenderMode``: an orthographic camera
looking along +y, so the formation plane (X, Y) is Meshcat's x-z plane):
    bases (black cubes), links (boxes in each arm's colour), elbows x^mid (dark spheres),
    end-effectors x^end (spheres), the graph's edges between the end-effectors (grey bars), the
    desired shape x* fitted to the current end-effectors (``geometry.desired_shape``, wide
    translucent purple bars behind), and the simulated time as a seven-segment readout
    ("t 12.3", seconds) in the lower-left corner.

Ports:
    manipulator_<i>_state (input, 4): [q_i (rad), q̇_i (rad/s)] of manipulator i (1-based), one per
    manipulator, as the Lyapunov function's inputs; only q_i is drawn. No outputs.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import Box, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from flexform_drake import checks, names
from flexform_drake.model.state import ARM_STATE_SIZE, positions
from flexform_drake.names import state_port_name
from flexform_drake.viz.geometry import arm_points, desired_shape

ROOT = "/formation"
DEFAULT_PUBLISH_PERIOD = 1.0 / 30.0  # s of simulated time between frames
LINK_WIDTH = 0.05  # m, drawn thickness of a link
EDGE_WIDTH = 0.012  # m, drawn thickness of a graph edge
SHAPE_WIDTH = 0.06  # m, drawn thickness of a desired-shape edge
MARGIN = 0.3  # m around the arms' reach
# Depth along Meshcat's y (the camera looks along +y: smaller y is in front).
DEPTH_SHAPE, DEPTH_EDGES = 0.2, 0.1
ARM_COLOURS = ((0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
               (0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
               (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))  # matplotlib's tab10, as the figures use
SHAPE_COLOUR = Rgba(0.58, 0.40, 0.74, 0.35)
EDGE_COLOUR = Rgba(0.45, 0.45, 0.45, 0.9)
READOUT_COLOUR = Rgba(0.1, 0.1, 0.1, 1.0)

# Seven-segment glyphs: segments a (top), b, c (right, top to bottom), d (bottom), e, f (left,
# bottom to top), g (middle).
_GLYPHS = {"0": "abcdef", "1": "bc", "2": "abdeg", "3": "abcdg", "4": "bcfg", "5": "acdfg", "6": "acdefg",
           "7": "abc", "8": "abcdefg", "9": "abcdfg", "t": "defg", " ": ""}
# Segment centre (in digit widths / heights from the glyph's lower-left corner) and orientation.
_SEGMENTS = {"a": (0.5, 1.0, "h"), "b": (1.0, 0.75, "v"), "c": (1.0, 0.25, "v"), "d": (0.5, 0.0, "h"),
             "e": (0.0, 0.25, "v"), "f": (0.0, 0.75, "v"), "g": (0.5, 0.5, "h")}
_ON, _OFF = [1.0, 1.0, 1.0], [1e-6, 1e-6, 1e-6]  # a segment's scale when lit / dark


def arm_colour(i: int, alpha: float = 1.0) -> Rgba:
    """Manipulator i's colour (0-based), the same as matplotlib's C{i} in the figures."""
    r, g, b = ARM_COLOURS[i % len(ARM_COLOURS)]
    return Rgba(r, g, b, alpha)


def manipulator_path(i: int) -> str:
    """Meshcat path of manipulator i (0-based; named 1-based like the diagram's systems)."""
    return f"{ROOT}/{names.plant_name(i)}"


def edge_path(k: int) -> str:
    return f"{ROOT}/edges/edge_{k + 1}"


def shape_path(k: int) -> str:
    return f"{ROOT}/desired_shape/edge_{k + 1}"


def to_world(xy, depth: float = 0.0) -> np.ndarray:
    """A formation-plane point (X, Y) as the Meshcat point (X, depth, Y) that Set2dRenderMode shows."""
    return np.array([xy[0], depth, xy[1]], dtype=float)


def segment_transform(a, b, depth: float = 0.0) -> RigidTransform:
    """Pose of a box whose x-axis runs from formation-plane point ``a`` to ``b``, centred between them."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = b - a
    # R_y(phi) maps the x-axis to (cos phi, 0, -sin phi); we want (d_X, 0, d_Y) / |d|.
    return RigidTransform(RotationMatrix.MakeYRotation(-math.atan2(d[1], d[0])), to_world((a + b) / 2, depth))


def view_bounds(scenario) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of the formation plane that holds every arm at any configuration, m."""
    bases = np.array([m.base for m in scenario.manipulators], dtype=float)
    reach = np.array([m.params.L1 + m.params.L2 for m in scenario.manipulators])[:, None]
    lo, hi = (bases - reach).min(axis=0) - MARGIN, (bases + reach).max(axis=0) + MARGIN
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def readout_text(t: float, digits: int) -> str:
    """The readout's characters for time ``t`` (s): "t", ``digits`` integer digits (leading blanks) and
    the tenths; e.g. readout_text(7.25, 3) == "t  72", drawn with the point before the last digit."""
    tenths = int(math.floor(max(t, 0.0) * 10.0 + 1e-9))
    whole = str(tenths // 10)[-digits:].rjust(digits)
    return f"t{whole}{tenths % 10}"


class FormationVisualizer(LeafSystem):
    """Draws a formation in Meshcat at every publish (see the module docstring for what is drawn).

    Ports:
        manipulator_<i>_state (input, 4 = [q (rad), q̇ (rad/s)]) for i = 1..N.

    The visualizer owns the Meshcat path ``/formation``: constructing one replaces what is there
    (one visualizer per Meshcat).

    Args:
        meshcat: the Meshcat to draw in (``pydrake.geometry.StartMeshcat()`` in a notebook).
        scenario: the Scenario drawn (bases, links, graph, x*, method).
        publish_period: simulated seconds between frames (periodic publish); None: no periodic
            publish (only ``ForcedPublish``, as the recording does).
        playback_speed: simulated seconds per second of a recording (``time_in_recording =
            t / playback_speed``); live drawing ignores it.
        duration: longest time the readout must show (s); sets its number of digits
            (default: the scenario's duration).
    """

    def __init__(self, meshcat: Meshcat, scenario, *, publish_period: float | None = DEFAULT_PUBLISH_PERIOD,
                 playback_speed: float = 1.0, duration: float | None = None):
        super().__init__()
        checks.instance("meshcat", meshcat, Meshcat, "a pydrake.geometry.Meshcat")
        checks.optional_positive("publish_period", publish_period, unit="s")
        checks.positive("playback_speed", playback_speed)
        self.set_name("formation_visualizer")
        self._meshcat, self._scenario, self._speed = meshcat, scenario, float(playback_speed)
        self.publish_period = publish_period  # read by the compiled twin's SinkRelay (sim/relay.py)
        n = scenario.num_manipulators
        self._state_ports = [self.DeclareVectorInputPort(state_port_name(i), ARM_STATE_SIZE) for i in range(n)]
        if publish_period is not None:
            self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        self.DeclareInitializationPublishEvent(self._publish)
        span = scenario.duration if duration is None else duration
        self._digits = max(1, len(str(int(max(span or 0.0, 0.0)))))
        self._lit: dict[str, bool] = {}
        self._last_time = -math.inf
        self._bounds = view_bounds(scenario)
        self._glyph = 0.05 * (self._bounds[3] - self._bounds[2])  # digit height, m
        self.draw_scene()

    @classmethod
    def AddToBuilder(cls, builder, handles, meshcat: Meshcat, **kwargs) -> FormationVisualizer:
        """Adds a FormationVisualizer for ``handles`` (a FormationDiagram, or anything with ``.scenario``
        and ``.plants``) to ``builder``, connects every plant's ``state`` output and returns it."""
        visualizer = builder.AddSystem(cls(meshcat, handles.scenario, **kwargs))
        for i, plant in enumerate(handles.plants):
            builder.Connect(plant.GetOutputPort("state"), visualizer.get_input_port(i))
        return visualizer

    def draw_scene(self) -> None:
        """(Re)creates the scene's objects under ``/formation`` (called by the constructor)."""
        mc, sc = self._meshcat, self._scenario
        mc.Delete(ROOT)
        xmin, xmax, ymin, ymax = self._bounds
        mc.Set2dRenderMode(xmin=xmin, xmax=xmax, ymin=ymin, ymax=ymax)
        for i, m in enumerate(sc.manipulators):
            path, p = manipulator_path(i), m.params
            mc.SetObject(f"{path}/base", Box(0.12, 0.12, 0.12), Rgba(0.1, 0.1, 0.1, 1.0))
            mc.SetTransform(f"{path}/base", RigidTransform(to_world(m.base)))
            mc.SetObject(f"{path}/link_1", Box(p.L1, LINK_WIDTH, LINK_WIDTH), arm_colour(i))
            mc.SetObject(f"{path}/link_2", Box(p.L2, LINK_WIDTH, LINK_WIDTH), arm_colour(i))
            mc.SetObject(f"{path}/elbow", Sphere(0.035), Rgba(0.2, 0.2, 0.2, 1.0))
            mc.SetObject(f"{path}/end_effector", Sphere(0.05), arm_colour(i))
        for k in range(sc.graph.num_edges):
            mc.SetObject(edge_path(k), Box(1.0, EDGE_WIDTH, EDGE_WIDTH), EDGE_COLOUR)
            mc.SetObject(shape_path(k), Box(1.0, SHAPE_WIDTH, SHAPE_WIDTH), SHAPE_COLOUR)
        h, thick = self._glyph, 0.12 * self._glyph
        w = 0.55 * h
        for c in range(self._digits + 2):
            x0 = xmin + 0.5 * h + c * 1.6 * w
            for name, (u, v, orient) in _SEGMENTS.items():
                size = (w, thick, thick) if orient == "h" else (thick, thick, h / 2)
                path = f"{ROOT}/time/char_{c}/{name}"
                mc.SetObject(path, Box(*size), READOUT_COLOUR)
                mc.SetTransform(path, RigidTransform(to_world([x0 + u * w, ymin + 0.5 * h + v * h])))
                mc.SetProperty(f"{path}/<object>", "scale", _OFF)
        point = f"{ROOT}/time/point"  # always shown
        mc.SetObject(point, Box(thick, thick, thick), READOUT_COLOUR)
        x_point = xmin + 0.5 * h + (self._digits + 1) * 1.6 * w - 0.3 * w
        mc.SetTransform(point, RigidTransform(to_world([x_point, ymin + 0.5 * h])))
        self._lit = {}
        self._last_when = None
        self._resend = False

    def resend_readout(self) -> None:
        """Makes the next publish send every readout segment, changed or not. A recording calls it
        before its last frame: Meshcat plays each path's track as its own looping clip, so every
        track must end at the last frame."""
        self._resend = True

    def _recording_time(self, t: float) -> float:
        """``t / playback_speed``, snapped a quarter frame past the recording's nearest frame
        (Meshcat files a keyframe under floor(time * fps); exact multiples can round down)."""
        fps = self._meshcat.get_mutable_recording().frames_per_second()
        return (math.floor(t / self._speed * fps + 0.5) + 0.25) / fps

    def _publish(self, context) -> None:
        mc, sc = self._meshcat, self._scenario
        t = context.get_time()
        if t < self._last_time:  # a new run or recording: resend the readout
            self._lit, self._last_when = {}, None
        self._last_time = t
        when = self._recording_time(t)
        previous, self._last_when = self._last_when, when
        ends = []
        for i, m in enumerate(sc.manipulators):
            base, mid, end = arm_points(m, positions(self._state_ports[i].Eval(context)))
            path = manipulator_path(i)
            mc.SetTransform(f"{path}/link_1", segment_transform(base, mid), when)
            mc.SetTransform(f"{path}/link_2", segment_transform(mid, end), when)
            mc.SetTransform(f"{path}/elbow", RigidTransform(to_world(mid, -0.01)), when)
            mc.SetTransform(f"{path}/end_effector", RigidTransform(to_world(end, -0.01)), when)
            ends.append(end)
        ends = np.array(ends)
        shape = desired_shape(sc, ends)
        for k, (i, j) in enumerate(sc.graph.edges):
            for path, points, depth in ((edge_path(k), ends, DEPTH_EDGES), (shape_path(k), shape, DEPTH_SHAPE)):
                a, b = points[i], points[j]
                mc.SetTransform(path, segment_transform(a, b, depth), when)
                mc.SetProperty(f"{path}/<object>", "scale", [max(float(np.linalg.norm(b - a)), 1e-6), 1.0, 1.0], when)
        # Segments are switched by scale (recorded tracks interpolate, so a switch also repeats the old
        # scale at the previous frame: the change happens within one frame). Only changes are sent.
        for c, char in enumerate(readout_text(t, self._digits)):
            for name in _SEGMENTS:
                path, lit = f"{ROOT}/time/char_{c}/{name}/<object>", name in _GLYPHS[char]
                old = self._lit.get(path)
                if old != lit or self._resend:
                    if old is not None and old != lit and previous is not None and previous < when:
                        mc.SetProperty(path, "scale", _ON if old else _OFF, previous)
                    mc.SetProperty(path, "scale", _ON if lit else _OFF, when)
                    self._lit[path] = lit
        self._resend = False
        mc.SetSimulationTime(t)
