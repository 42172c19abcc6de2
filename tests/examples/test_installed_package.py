"""A user's tests against the installed package (run by .ci/package_check in a fresh venv, outside the repository)."""
import numpy as np

import flexform_drake as ff
from flexform_drake.models import PAPER_ARM
from flexform_drake.testing import assert_formation_reached, assert_lyapunov_nonincreasing


def test_my_team_forms_its_triangle_with_the_installed_plugin(formation_run, tmp_path):
    result = formation_run("my_team.yaml")  # the pytest11 plugin of the installed wheel
    assert_lyapunov_nonincreasing(result)
    assert_formation_reached(result, tol=1e-6)
    loaded = ff.SimulationResult.load(result.save(tmp_path / "my_team.npz"))
    np.testing.assert_array_equal(loaded.states, result.states)


def test_the_shipped_arm_model_gives_the_papers_arm():
    arm = ff.Manipulator.from_sdformat(PAPER_ARM, "fa", base=[0.0, 0.0])
    paper = ff.LinkParameters()
    for name in ("m1", "m2", "I1", "I2", "L1", "L2", "l1", "l2", "K1", "K2"):
        assert np.isclose(getattr(arm.params, name), getattr(paper, name), rtol=1e-12, atol=0.0), name
