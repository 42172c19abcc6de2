"""A user's own test of a user's own scenario file, with the fixtures of the flexform pytest plugin."""
from flexform_drake.testing import assert_formation_reached, assert_lyapunov_nonincreasing


def test_my_team_dissipates_and_forms_the_triangle(formation_run):
    result = formation_run("my_team.yaml")  # next to this file; simulated once per test session
    assert_lyapunov_nonincreasing(result)  # U of eq. (29) never rises
    assert_formation_reached(result, tol=1e-6)  # every |e| of eq. (24) at the end
