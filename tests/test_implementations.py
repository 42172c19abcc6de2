"""The "python" (reference LeafSystems) and "symbolic" (C++-evaluated) implementations agree.

Both are built by ``build_formation_diagram``; the symbolic systems are generated from the same
functions the Python systems call, so closed-loop derivatives agree to rounding, and with one
fixed-step integrator (the same arithmetic map) trajectories agree to 1e-9.

Error-controlled integrators are not used for the trajectory comparison: the Python plant
declares its state as (q, v) and the symbolic one as misc. state z, which Drake's error norm
weights differently, so the two take different step sequences (measured: RK5 at 1e-8 on Case 2, 668 vs
841 steps in 5 s).
"""

import collections

import numpy as np
import pytest
from fixed_step import fixed_step_logs

from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.systems.controller import LocalFormation
from flexform_drake.systems.symbolic import controller_expressions, controller_shape, plant_expressions


def _random_states(scenario, rng):
    return [np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-2, 2, 2)]) for _ in scenario.manipulators]


def _closed_loop_derivatives(handles, states):
    """ẋ of every plant (N, 4) and Ẇ of every controller (N,) of the wired diagram at ``states``."""
    root = handles.diagram.CreateDefaultContext()
    for plant, s in zip(handles.plants, states, strict=True):
        plant.set_initial_state(plant.GetMyMutableContextFromRoot(root), q=s[:2], v=s[2:])
    # A subsystem's context inside the root evaluates its inputs through the diagram's wiring.
    xdot = np.array([p.EvalTimeDerivatives(p.GetMyContextFromRoot(root)).CopyToVector() for p in handles.plants])
    wdot = np.array([c.EvalTimeDerivatives(c.GetMyContextFromRoot(root)).CopyToVector()[0]
                     for c in handles.controllers])
    return xdot, wdot


def _assert_derivatives_agree(python, symbolic, rng, samples=4):
    for _ in range(samples):
        states = _random_states(python.scenario, rng)
        xdot_py, wdot_py = _closed_loop_derivatives(python, states)
        xdot_sym, wdot_sym = _closed_loop_derivatives(symbolic, states)
        np.testing.assert_allclose(xdot_sym, xdot_py, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(wdot_sym, wdot_py, rtol=1e-12, atol=1e-14)


def _fixed_step_run(scenario, implementation, duration):
    return fixed_step_logs(build_formation_diagram(scenario, implementation=implementation), duration)


@pytest.fixture(params=["case2", "random-team"])
def scenario(request, case2, random_scenario):
    return case2 if request.param == "case2" else random_scenario(6)


def test_closed_loop_derivatives_agree(scenario, rng):
    python = build_formation_diagram(scenario, implementation="python", log=False)
    symbolic = build_formation_diagram(scenario, implementation="symbolic", log=False)
    _assert_derivatives_agree(python, symbolic, rng)


def test_random_team_is_mixed(random_scenario):
    sc = random_scenario(6)
    assert sc.num_manipulators == 6
    assert sc.graph.num_edges == 2 * 6 - 3
    assert sc.graph.is_infinitesimally_rigid(sc.x_star)
    assert len({m.kind for m in sc.manipulators}) >= 2


@pytest.mark.parametrize("duration", [5.0])
def test_case2_trajectories_agree(case2, duration):
    t_py, x_py, w_py = _fixed_step_run(case2, "python", duration)
    t_sym, x_sym, w_sym = _fixed_step_run(case2, "symbolic", duration)
    np.testing.assert_array_equal(t_sym, t_py)
    assert t_py[-1] == pytest.approx(duration)
    assert np.max(np.abs(x_py[-1] - x_py[0])) > 0.1  # the arms moved
    np.testing.assert_allclose(x_sym, x_py, rtol=0, atol=1e-9)
    np.testing.assert_allclose(w_sym, w_py, rtol=0, atol=1e-9)


def test_random_team_trajectories_agree(random_scenario):
    sc = random_scenario(6)
    t_py, x_py, w_py = _fixed_step_run(sc, "python", 2.0)
    t_sym, x_sym, w_sym = _fixed_step_run(sc, "symbolic", 2.0)
    np.testing.assert_array_equal(t_sym, t_py)
    assert np.max(np.abs(x_py[-1] - x_py[0])) > 0.1
    np.testing.assert_allclose(x_sym, x_py, rtol=0, atol=1e-9)
    np.testing.assert_allclose(w_sym, w_py, rtol=0, atol=1e-9)


def test_both_implementations_have_the_same_diagram_shape(case2):
    def shape(implementation):
        diagram = build_formation_diagram(case2, implementation=implementation).diagram
        systems = sorted(s.get_name() for s in diagram.GetSystems())
        wires = sorted((dst.get_name(), dst.get_input_port(i).get_name(), src.get_name(),
                        src.get_output_port(o).get_name())
                       for (dst, i), (src, o) in diagram.connection_map().items())
        return systems, wires

    assert shape("python") == shape("symbolic")


@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_arms_of_one_shape_share_expressions_and_still_agree(rng, method):
    """A strip's arms stand at different bases but share their expression trees; the
    derivatives stay those of the reference systems."""
    scenario = triangulated_strip(24, num_underactuated=2, method=method)
    counts = collections.Counter(controller_shape(LocalFormation.from_scenario(scenario, i))
                                 for i in range(scenario.num_manipulators))
    repeated = [shape for shape, count in counts.items() if count > 1]
    # The middle arms (away from the ends and from the underactuated arms) look alike.
    assert sum(counts[shape] for shape in repeated) >= scenario.num_manipulators / 3
    plant_expressions.cache_clear()
    controller_expressions.cache_clear()
    symbolic = build_formation_diagram(scenario, implementation="symbolic", log=False)
    assert plant_expressions.cache_info().currsize == 3  # fa, AP, PA
    # One entry per shape: the repeated ones shared, the others each with its bases as constants.
    assert controller_expressions.cache_info().currsize == len(counts)
    python = build_formation_diagram(scenario, implementation="python", log=False)
    _assert_derivatives_agree(python, symbolic, rng)
