"""Kinematics and formation errors over many samples at once (float arrays) equal the one-sample forms."""

import numpy as np
import pytest

from flexform_drake.model import formation, kinematics
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sweep.outcome import max_formation_errors


@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_max_formation_errors_over_a_trajectory_equal_the_per_sample_ones(method, rng):
    scenario = paper_case(3, method=method)
    states = rng.normal(size=(40, scenario.num_manipulators, 4))
    per_sample = []
    for row in states:
        x = np.array([kinematics.end_effector_position(m, s[:2]) for m, s in zip(scenario.manipulators, row)])
        per_sample.append(np.max(np.abs(formation.formation_error(scenario.method, x, scenario.graph.edges,
                                                                  scenario.target))))
    np.testing.assert_array_equal(max_formation_errors(scenario, states), per_sample)


def test_end_effector_positions_of_many_configurations_at_once(rng):
    m = paper_case(2).manipulators[1]
    q = rng.uniform(-np.pi, np.pi, (2, 7))
    many = kinematics.end_effector_position(m, q)
    assert many.shape == (2, 7)
    np.testing.assert_array_equal(many.T, [kinematics.end_effector_position(m, q[:, t]) for t in range(7)])
