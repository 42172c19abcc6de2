"""Testing helpers for formation controllers: assertions on runs and a pytest plugin.

    from flexform_drake.testing import assert_lyapunov_nonincreasing, assert_formation_reached

    def test_my_team(formation_run):                 # fixture of the installed pytest plugin
        result = formation_run("my_team.yaml")       # next to this test file; cached per session
        assert_lyapunov_nonincreasing(result)        # U of eq. (29) never rises
        assert_formation_reached(result, tol=1e-6)   # |e| of eq. (24) at the end

The plugin (``flexform_drake.testing.plugin``, entry point ``pytest11``) provides the fixtures
``paper_case``, ``scenario_file``, ``formation_run``, ``formation_result`` and the marker
``formation_scenario``; see docs/testing.md.
"""

from flexform_drake.testing.assertions import (
    DEFAULT_RTOL,
    DEFAULT_TOL,
    assert_formation_reached,
    assert_lyapunov_nonincreasing,
    assert_passive_joints_at_rest,
    monitor_verdict,
)

__all__ = [
    "DEFAULT_RTOL",
    "DEFAULT_TOL",
    "assert_formation_reached",
    "assert_lyapunov_nonincreasing",
    "assert_passive_joints_at_rest",
    "monitor_verdict",
]
