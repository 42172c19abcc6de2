"""Local stability by Drake's Linearize at the final equilibrium, and the region-of-attraction summary."""

import json

import numpy as np
import pytest

from flexform_drake.analysis import stability
from flexform_drake.cli import main
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.simulation import simulate


@pytest.fixture(scope="module")
def case3_report():
    return stability.analyse(paper_case(3))


@pytest.fixture(scope="module")
def case2_report():
    return stability.analyse(paper_case(2))


def test_case3_equilibrium_is_locally_asymptotically_stable(case3_report):
    """Case 3: S_W is finite, so apart from the N dissipated-energy states no eigenvalue is zero."""
    r = case3_report
    assert r.A.shape == (20, 20) and r.num_dissipation_states == 4
    assert r.dissipation_block == 0.0  # W_i rows and columns vanish exactly
    assert r.sw_dimension == 0 and r.sw_regular
    assert r.zero_modes == []
    assert np.all(r.mechanical_eigenvalues.real < -0.2)
    assert r.max_real_nonzero == pytest.approx(-0.2346, abs=1e-3)
    assert np.sum(r.eigenvalues == 0) == 4
    assert r.locally_asymptotically_stable
    assert r.derivative_residual < 1e-12


def test_linearize_matches_finite_differences(case3_report):
    assert case3_report.fd_difference < 1e-7


def test_both_implementations_linearize_alike(case3_report):
    """The Python TemplateSystems and the SymbolicVectorSystems both convert to AutoDiffXd."""
    python = stability.analyse(paper_case(3), states=case3_report.equilibrium, implementation="python")
    assert python.labels == case3_report.labels
    np.testing.assert_allclose(python.A, case3_report.A, rtol=1e-9, atol=1e-9)


def test_case2_has_one_zero_eigenvalue_along_its_curve_of_equilibria(case2_report):
    """Case 2 (distance): S_W is a curve, so the mechanical block has exactly one zero eigenvalue,
    whose eigenvector moves the active joints along S_W (passive joints and velocities fixed)."""
    r = case2_report
    assert r.sw_dimension == 1 and r.sw_regular
    (zero,) = r.zero_modes
    assert abs(zero.eigenvalue) < 1e-10
    assert zero.along_sw and zero.formation_rate < 1e-10 and zero.passive_part < 1e-10
    gap = np.sort(np.abs(r.mechanical_eigenvalues))[1]
    assert gap > 0.2  # the next eigenvalue is far from zero
    assert r.max_real_nonzero < -0.2 and r.locally_asymptotically_stable


def test_the_zero_direction_is_a_direction_of_equilibria(case2_report):
    """Independent check: moving q along the zero mode leaves q̈ = O(eps^2); a generic direction gives O(eps)."""
    r = case2_report
    sc = r.scenario
    handles = build_formation_diagram(sc, log=False)
    context = handles.diagram.CreateDefaultContext()
    rows = [r.labels.index(f"manipulator_{i + 1}.v{j}") for i in range(4) for j in (1, 2)]

    def accel(dq):
        states = r.equilibrium.copy()
        states[:, :2] += dq
        for plant, s in zip(handles.plants, states):
            plant.set_initial_state(plant.GetMyMutableContextFromRoot(context), s[:2], s[2:])
        return np.linalg.norm(handles.diagram.EvalTimeDerivatives(context).CopyToVector()[rows])

    along = r.zero_modes[0].q_direction
    generic = np.random.default_rng(1).standard_normal((4, 2))
    generic /= np.linalg.norm(generic)
    a1, a2 = accel(1e-3 * along), accel(2e-3 * along)
    assert a2 / a1 == pytest.approx(4.0, rel=0.05)  # quadratic
    g1, g2 = accel(1e-3 * generic), accel(2e-3 * generic)
    assert g2 / g1 == pytest.approx(2.0, rel=0.05)  # linear
    assert a1 < 1e-3 * g1


def test_an_unstable_equilibrium_is_not_called_stable():
    """Negative check: a controller whose spring model is 4x too stiff (mismatch +3) has an
    equilibrium near Case 3's with an eigenvalue in the right half-plane."""
    eq = simulate(paper_case(3)).states[-1]
    r = stability.analyse(paper_case(3, disturbances=Disturbances(stiffness_mismatch=3.0)), states=eq)
    assert r.derivative_residual < 1e-10
    assert r.max_real_nonzero > 1.0
    assert not r.locally_asymptotically_stable


def test_a_state_that_is_no_equilibrium_is_refused():
    with pytest.raises(ValueError, match="^linearize: no equilibrium near the given state"):
        stability.analyse(paper_case(3), states=paper_case(3).initial_state, polish=False)


def test_camera_disturbances_cannot_be_linearized():
    with pytest.raises(ValueError, match="^linearize: camera noise, rate or delay add discrete states"):
        stability.analyse(paper_case(3, disturbances=Disturbances(camera_rate=30.0)))


def test_friction_keeps_the_equilibrium_stable():
    r = stability.analyse(paper_case(3, disturbances=Disturbances(viscous_friction=0.05)))
    assert r.locally_asymptotically_stable and r.max_real_nonzero < -0.2


def test_linearize_command_prints_json(capsys):
    assert main(["sweep", "case3", "--linearize", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["locally_asymptotically_stable"] and out["sw_dimension"] == 0
    assert len(out["mechanical_eigenvalues"]) == 16 and out["num_dissipation_states"] == 4
