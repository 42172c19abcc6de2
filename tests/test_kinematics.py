"""Kinematics: h_i, J_i, virtual end-effectors and their reconstruction from camera data (eqs. 3, 4, 16-22)."""

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from flexform_drake.model import kinematics
from flexform_drake.model.parameters import Kind, Manipulator

SAMPLES = 20


def _autodiff_jacobian(f, x):
    """(value, d f / d x) of a vector function by forward-mode AutoDiff."""
    xa = InitializeAutoDiff(np.asarray(x, dtype=float)).reshape(-1)
    ya = np.asarray(f(xa), dtype=object).reshape(-1)
    return ExtractValue(ya).reshape(-1), ExtractGradient(ya)


def test_h_is_equation_3_written_out():
    m = Manipulator(kind="fa", base=[0.5, -1.0], beta=0.3)
    q1, q2, p = 0.7, -1.1, m.params
    expected = [-p.L1 * np.sin(q1 + 0.3) - p.L2 * np.sin(q1 + q2 + 0.3),
                p.L1 * np.cos(q1 + 0.3) + p.L2 * np.cos(q1 + q2 + 0.3)]
    np.testing.assert_allclose(kinematics.h(m, q1, q2), expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(kinematics.end_effector_position(m, [q1, q2]), np.add(expected, [0.5, -1.0]),
                               rtol=0, atol=1e-15)


def test_zero_angles_point_the_arm_along_local_y(kind):
    m = Manipulator(kind=kind, base=[1.0, 2.0], beta=0.0)
    np.testing.assert_allclose(kinematics.end_effector_position(m, [0.0, 0.0]), [1.0, 2.0 + 0.3 + 0.5], atol=1e-15)


def test_jacobian_equals_autodiff_derivative_of_end_effector(random_manipulator, rng):
    for _ in range(SAMPLES):
        m = random_manipulator(Kind.FULLY_ACTUATED)
        q = rng.uniform(-2 * np.pi, 2 * np.pi, 2)
        value, grad = _autodiff_jacobian(lambda x, m=m: kinematics.end_effector_position(m, x), q)
        np.testing.assert_allclose(value, kinematics.end_effector_position(m, q), rtol=0, atol=1e-14)
        np.testing.assert_allclose(kinematics.jacobian(m, q), grad, rtol=0, atol=1e-13)


def _virtual_of_active(m, q_full, q_active):
    """x̂(q) as a function of the active joint angles, with the passive angle held at its value."""
    q = np.array(q_full, dtype=object)
    for slot, j in enumerate(m.active_joints):
        q[j] = q_active[slot]
    return kinematics.virtual_end_effector(m, q)


def test_virtual_jacobian_equals_autodiff_derivative_wrt_active_joints(kind, random_manipulator, rng):
    for _ in range(SAMPLES):
        m = random_manipulator(kind)
        q = rng.uniform(-2 * np.pi, 2 * np.pi, 2)
        q_active = q[list(m.active_joints)]
        _, grad = _autodiff_jacobian(lambda qa, m=m, q=q: _virtual_of_active(m, q, qa), q_active)
        J = kinematics.virtual_jacobian(m, q)
        assert J.shape == (2, m.num_active)
        np.testing.assert_allclose(J, grad, rtol=0, atol=1e-13)


@pytest.mark.parametrize("kind", [Kind.AP, Kind.PA], ids=["ap", "pa"])
def test_virtual_end_effector_does_not_depend_on_the_passive_joint(kind, random_manipulator, rng):
    m = random_manipulator(kind)
    q = rng.uniform(-np.pi, np.pi, 2)
    _, grad = _autodiff_jacobian(lambda x, m=m: kinematics.virtual_end_effector(m, x), q)
    np.testing.assert_array_equal(grad[:, m.passive_joints[0]], 0.0)


def test_virtual_end_effector_is_actual_end_effector_when_passive_joint_is_zero(kind, random_manipulator, rng):
    m = random_manipulator(kind)
    q = rng.uniform(-np.pi, np.pi, 2)
    for j in m.passive_joints:
        q[j] = 0.0
    np.testing.assert_allclose(kinematics.virtual_end_effector(m, q), kinematics.end_effector_position(m, q),
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("kind, formula", [
    (Kind.FULLY_ACTUATED, lambda m, q: kinematics.h(m, q[0], q[1]) + m.base),  # eq. (16)
    (Kind.AP, lambda m, q: kinematics.h(m, q[0], 0.0) + m.base),  # eq. (17)
    (Kind.PA, lambda m, q: kinematics.h(m, 0.0, q[1]) + m.base),  # eq. (19)
])
def test_virtual_end_effector_follows_its_equation(kind, formula, random_manipulator, rng):
    m = random_manipulator(kind)
    q = rng.uniform(-np.pi, np.pi, 2)
    np.testing.assert_allclose(kinematics.virtual_end_effector(m, q), formula(m, q), rtol=0, atol=1e-15)


def test_virtual_end_effector_from_measurement_matches_joint_angles(kind, random_manipulator, rng):
    """eq. (16)/(18)/(21) from (x_end, x_mid) equals eq. (16)/(17)/(19) from q, including |q2| > pi."""
    for _ in range(SAMPLES):
        m = random_manipulator(kind)
        q = rng.uniform(-3 * np.pi, 3 * np.pi, 2)
        measurement = kinematics.camera_measurement(m, q)
        np.testing.assert_allclose(kinematics.virtual_end_effector_from_measurement(m, measurement),
                                   kinematics.virtual_end_effector(m, q), rtol=0, atol=1e-12)


@pytest.mark.parametrize("q2", [np.pi - 1e-6, -np.pi + 1e-6, 1.5 * np.pi, -2.5 * np.pi, 4 * np.pi + 0.3])
def test_pa_measurement_wraps_the_elbow_angle_through_atan2(q2, random_manipulator):
    m = random_manipulator(Kind.PA)
    q = np.array([0.4, q2])
    measured = kinematics.elbow_angle_from_measurement(m, kinematics.camera_measurement(m, q))
    assert -np.pi <= measured <= np.pi
    assert np.cos(measured) == pytest.approx(np.cos(q2), abs=1e-12)
    assert np.sin(measured) == pytest.approx(np.sin(q2), abs=1e-12)
    np.testing.assert_allclose(kinematics.virtual_end_effector_from_measurement(m, kinematics.camera_measurement(m, q)),
                               kinematics.virtual_end_effector(m, q), rtol=0, atol=1e-12)


def test_mid_joint_is_at_distance_L1_from_the_base(random_manipulator, rng):
    for _ in range(SAMPLES):
        m = random_manipulator(Kind.FULLY_ACTUATED)
        q = rng.uniform(-np.pi, np.pi, 2)
        x_mid = kinematics.mid_joint_position(m, q)
        assert np.linalg.norm(x_mid - m.base) == pytest.approx(m.params.L1, rel=1e-14)
        x_end = kinematics.end_effector_position(m, q)
        assert np.linalg.norm(x_end - x_mid) == pytest.approx(m.params.L2, rel=1e-14)


def test_camera_measurement_is_end_then_mid(random_manipulator, rng):
    m = random_manipulator(Kind.AP)
    q = rng.uniform(-np.pi, np.pi, 2)
    meas = kinematics.camera_measurement(m, q)
    assert meas.shape == (4,)
    np.testing.assert_array_equal(meas[:2], kinematics.end_effector_position(m, q))
    np.testing.assert_array_equal(meas[2:], kinematics.mid_joint_position(m, q))


def test_reachable_set_parametrisation_matches_virtual_end_effector(kind, random_manipulator, rng):
    m = random_manipulator(kind)
    q = rng.uniform(-np.pi, np.pi, 2)
    np.testing.assert_allclose(kinematics.virtual_end_effector_of_active(m, q[list(m.active_joints)]),
                               kinematics.virtual_end_effector(m, q), rtol=0, atol=1e-15)


# Drake's Expression arithmetic raises the FPU "invalid" flag internally, and numpy's object-dtype
# loops report it as a RuntimeWarning (reproduced with `0.5 * np.array([-sin(x), cos(x)])` alone).
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_kinematics_accepts_symbolic_scalars(kind):
    from pydrake.symbolic import Evaluate, MakeVectorVariable

    m = Manipulator(kind=kind, base=[1.0, 0.5], beta=0.2)
    q = MakeVectorVariable(2, "q")
    expr = kinematics.virtual_end_effector(m, q)
    values = [0.3, -0.8]
    got = Evaluate(np.asarray(expr).reshape(-1, 1), dict(zip(q, values, strict=True))).reshape(-1)
    np.testing.assert_allclose(got, kinematics.virtual_end_effector(m, np.array(values)), rtol=0, atol=1e-15)
