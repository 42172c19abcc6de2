"""FormationVisualizer: a Drake system that publishes the formation to Meshcat during a simulation; a headless
browser (Debian's chromium) shows the arms, live and in the saved HTML."""

import base64
import colorsys
import re
import shutil
import subprocess
import warnings

import msgpack
import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from flexform_drake.model import kinematics
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.simulation import simulate
from flexform_drake.viz import animation
from flexform_drake.viz.visualizer import ARM_COLOURS, FormationVisualizer
from flexform_drake.warning_categories import TwinFallbackWarning

BROWSER = next((b for b in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
                if shutil.which(b)), None)
needs_browser = pytest.mark.skipif(BROWSER is None, reason="no headless browser: install Debian's chromium "
                                                           "(apt-get install chromium; .ci/run installs it)")
WINDOW = (640, 480)


@pytest.fixture(scope="module")
def meshcat():
    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


def _live_diagram(meshcat, scenario, **kwargs):
    builder = DiagramBuilder()
    handles = build_formation_diagram(scenario, builder=builder)
    vis = FormationVisualizer.AddToBuilder(builder, handles, meshcat, **kwargs)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    handles.set_initial_state(simulator.get_mutable_context())
    return simulator, vis


def _scene_end_effectors(meshcat, n):
    """End-effector positions (formation plane) that Meshcat holds now, decoded from its static HTML."""
    found = {}
    for blob in re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', meshcat.StaticHtml()):
        c = msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False)
        m = re.fullmatch(r"/formation/manipulator_(\d+)/end_effector", c.get("path", ""))
        if c.get("type") == "set_transform" and m:
            x, _, z = c["matrix"][12:15]  # column-major 4x4: the translation
            found[int(m.group(1)) - 1] = (x, z)
    return np.array([found[i] for i in range(n)])


def test_ports_are_one_state_per_manipulator(meshcat, case2):
    vis = FormationVisualizer(meshcat, case2)
    assert [vis.get_input_port(i).get_name() for i in range(vis.num_input_ports())] == [
        f"manipulator_{i}_state" for i in range(1, 5)]
    assert {vis.get_input_port(i).size() for i in range(4)} == {4} and vis.num_output_ports() == 0


def test_publishes_the_arms_during_a_simulation(meshcat, case2):
    simulator, vis = _live_diagram(meshcat, case2, publish_period=0.1)
    context = simulator.get_mutable_context()
    for t in (0.5, 1.0):
        simulator.AdvanceTo(t)
        states = [vis.get_input_port(i).Eval(vis.GetMyContextFromRoot(context)) for i in range(4)]
        expected = np.array([kinematics.end_effector_position(m, s[:2]) for m, s in zip(case2.manipulators, states)])
        np.testing.assert_allclose(_scene_end_effectors(meshcat, 4), expected, atol=1e-12)
    assert not np.allclose(_scene_end_effectors(meshcat, 4),
                           [kinematics.end_effector_position(m, m.q0) for m in case2.manipulators], atol=1e-3)


@pytest.mark.parametrize("integrator", [None, "runge_kutta5"], ids=["discrete-twin", "continuous-twin"])
def test_simulate_keeps_the_twin_and_the_visualizer_draws_the_run(meshcat, case2, integrator):
    """A FormationVisualizer in the diagram runs beside the compiled twin (it only reads the loop):
    no fallback, and its last frame is the run's final state."""
    vis = []

    def build(scenario):
        builder = DiagramBuilder()
        handles = build_formation_diagram(scenario, builder=builder)
        vis.append(FormationVisualizer.AddToBuilder(builder, handles, meshcat, publish_period=0.25))
        return handles.build(builder)

    with warnings.catch_warnings():
        warnings.simplefilter("error", TwinFallbackWarning)
        result = simulate(case2, duration=2.0, build=build, integrator=integrator)
    assert result.path.endswith("twin")
    expected = [kinematics.end_effector_position(m, q) for m, q in zip(case2.manipulators, result.states[-1, :, :2])]
    np.testing.assert_allclose(_scene_end_effectors(meshcat, 4), expected, atol=1e-9)


@pytest.mark.parametrize("kwargs, error", [({"publish_period": 0.0}, "^publish_period:"),
                                           ({"playback_speed": -1.0}, "^playback_speed:")])
def test_bad_arguments_are_refused(meshcat, case2, kwargs, error):
    with pytest.raises(ValueError, match=error):
        FormationVisualizer(meshcat, case2, **kwargs)


def test_meshcat_must_be_a_meshcat(case2):
    with pytest.raises(TypeError, match="^meshcat:"):
        FormationVisualizer("http://localhost:7000", case2)


def screenshot(url, tmp_path, budget_ms=3000):
    """A PNG of ``url`` from headless chromium (the page's JS runs ``budget_ms`` of virtual time)."""
    out = tmp_path / "shot.png"
    cmd = [BROWSER, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
           f"--window-size={WINDOW[0]},{WINDOW[1]}", f"--virtual-time-budget={budget_ms}", f"--screenshot={out}", url]
    proc = subprocess.run(cmd, capture_output=True, timeout=120)
    assert proc.returncode == 0 and out.exists(), proc.stderr.decode(errors="replace")[-500:]
    return out


def arm_pixels(png):
    """{arm index: (pixel count, centroid (col, row))} of pixels in each arm's hue (HSV, ±12°, saturated)."""
    from PIL import Image

    image = Image.open(png).convert("HSV")
    h, s, v = (np.asarray(c, dtype=float) for c in image.split())
    h, s, v = h * 360 / 255, s / 255, v / 255
    rows, cols = np.indices(h.shape)
    out = {}
    for i in range(4):
        hue = colorsys.rgb_to_hsv(*ARM_COLOURS[i])[0] * 360
        mask = (np.abs((h - hue + 180) % 360 - 180) < 12) & (s > 0.45) & (v > 0.25)
        out[i] = (int(mask.sum()), (cols[mask].mean(), rows[mask].mean()) if mask.any() else None)
    return out


def _assert_shows_case2_arms(png):
    pixels = arm_pixels(png)
    assert all(count > 150 for count, _ in pixels.values()), pixels
    (_, c1), (_, c2), (_, c3), (_, c4) = (pixels[i] for i in range(4))
    # Case 2's bases: 1 (0, 0) lower left, 2 (3, 0) lower right, 3 (3, 2) upper right, 4 (0, 2) upper left.
    assert c1[0] < c2[0] and c4[0] < c3[0] and c1[1] > c4[1] and c2[1] > c3[1], pixels


@needs_browser
def test_browser_shows_the_arms_of_a_live_simulation(meshcat, case2, tmp_path):
    simulator, _ = _live_diagram(meshcat, case2)
    simulator.AdvanceTo(2.0)
    _assert_shows_case2_arms(screenshot(meshcat.web_url(), tmp_path))


@needs_browser
def test_browser_shows_the_arms_of_the_saved_recording(tmp_path):
    path = animation.save_animation(simulate(paper_case(2), duration=2.0), tmp_path / "case2.html", fps=10.0)
    _assert_shows_case2_arms(screenshot(path.resolve().as_uri(), tmp_path))
