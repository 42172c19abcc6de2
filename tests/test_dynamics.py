"""Plant dynamics against Drake's MultibodyPlant, and the plants' port structure.

The MultibodyPlant is an independent model of the same arm: two rigid bodies with the paper's
masses, CoM offsets and central inertias, two revolute joints about z (zero damping) and a
RevoluteSpring on each, in zero gravity. Its geometry follows eq. (3): link j points along its
body's +y axis, the base frame sits at x_base rotated by beta.
"""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, RevoluteJoint, RevoluteSpring, RotationalInertia, SpatialInertia

from flexform_drake.model import dynamics, kinematics
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
from flexform_drake.systems.plant import FlexibleJointManipulator
from flexform_drake.systems.symbolic import SymbolicManipulator

SAMPLES = 25
TOL = 1e-9


def _mbp_arm(manipulator: Manipulator):
    """A continuous MultibodyPlant of the arm; returns (plant, tip_frame, elbow_frame)."""
    p = manipulator.params
    plant = MultibodyPlant(time_step=0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    links = []
    for j, (m, I, l) in enumerate(((p.m1, p.I1, p.l1), (p.m2, p.I2, p.l2)), start=1):
        # Any Ixx = Iyy works for planar motion about z; only Izz = I enters the dynamics.
        inertia = SpatialInertia.MakeFromCentralInertia(m, [0.0, l, 0.0], RotationalInertia(I, I, I))
        links.append(plant.AddRigidBody(f"link{j}", inertia))
    base = plant.AddFrame(FixedOffsetFrame(
        "base", plant.world_frame(),
        RigidTransform(RotationMatrix.MakeZRotation(manipulator.beta), [*manipulator.base, 0.0])))
    elbow = plant.AddFrame(FixedOffsetFrame("elbow", links[0].body_frame(), RigidTransform([0.0, p.L1, 0.0])))
    tip = plant.AddFrame(FixedOffsetFrame("tip", links[1].body_frame(), RigidTransform([0.0, p.L2, 0.0])))
    joints = [
        plant.AddJoint(RevoluteJoint("joint1", base, links[0].body_frame(), [0.0, 0.0, 1.0], damping=0.0)),
        plant.AddJoint(RevoluteJoint("joint2", elbow, links[1].body_frame(), [0.0, 0.0, 1.0], damping=0.0)),
    ]
    for joint, K in zip(joints, (p.K1, p.K2), strict=True):
        plant.AddForceElement(RevoluteSpring(joint, nominal_angle=0.0, stiffness=K))
        plant.AddJointActuator(f"{joint.name()}_motor", joint)
    plant.Finalize()
    assert all(j.default_damping() == 0.0 for j in joints)
    return plant, tip, elbow


def _mbp_acceleration(plant, context, q, v, u_both):
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    plant.get_actuation_input_port().FixValue(context, u_both)
    return plant.EvalTimeDerivatives(context).CopyToVector()[2:]


def _system_derivatives(system, context, x, u_active):
    system.set_initial_state(context, q=x[:2], v=x[2:])
    system.GetInputPort("actuation").FixValue(context, u_active)
    return system.EvalTimeDerivatives(context).CopyToVector()


def _plant_pair(implementation, manipulator):
    """(MultibodyPlant, its context, the library's plant, its context) of ``manipulator``."""
    plant, _, _ = _mbp_arm(manipulator)
    system = implementation(manipulator)
    return plant, plant.CreateDefaultContext(), system, system.CreateDefaultContext()


def _both(manipulator, u_active):
    u = np.zeros(2)
    u[list(manipulator.active_joints)] = u_active
    return u


@pytest.fixture(params=[FlexibleJointManipulator, SymbolicManipulator], ids=["python", "symbolic"])
def implementation(request):
    return request.param


def _random_state(rng):
    return np.concatenate([rng.uniform(-2 * np.pi, 2 * np.pi, 2), rng.uniform(-3.0, 3.0, 2)])


def test_mbp_geometry_matches_end_effector_and_mid_joint(kind, random_manipulator, rng):
    m = random_manipulator(kind)
    plant, tip, elbow = _mbp_arm(m)
    context = plant.CreateDefaultContext()
    for _ in range(SAMPLES):
        q = rng.uniform(-2 * np.pi, 2 * np.pi, 2)
        plant.SetPositions(context, q)
        p_tip = tip.CalcPoseInWorld(context).translation()
        p_elbow = elbow.CalcPoseInWorld(context).translation()
        np.testing.assert_allclose(p_tip[:2], kinematics.end_effector_position(m, q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(p_elbow[:2], kinematics.mid_joint_position(m, q), rtol=0, atol=1e-12)


def test_mass_matrix_equals_mbp(random_manipulator, rng):
    m = random_manipulator(Kind.FULLY_ACTUATED)
    plant, _, _ = _mbp_arm(m)
    context = plant.CreateDefaultContext()
    for _ in range(SAMPLES):
        q = rng.uniform(-2 * np.pi, 2 * np.pi, 2)
        plant.SetPositions(context, q)
        np.testing.assert_allclose(dynamics.mass_matrix(m.params, q), plant.CalcMassMatrix(context),
                                   rtol=0, atol=TOL)


def test_coriolis_term_equals_mbp_bias(random_manipulator, rng):
    m = random_manipulator(Kind.FULLY_ACTUATED)
    plant, _, _ = _mbp_arm(m)
    context = plant.CreateDefaultContext()
    for _ in range(SAMPLES):
        q, v = rng.uniform(-2 * np.pi, 2 * np.pi, 2), rng.uniform(-3, 3, 2)
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        np.testing.assert_allclose(dynamics.coriolis_matrix(m.params, q, v) @ v, plant.CalcBiasTerm(context),
                                   rtol=0, atol=TOL)


def test_plant_acceleration_equals_mbp(kind, implementation, random_manipulator, rng):
    """q̈ of the plant system (FixValue + EvalTimeDerivatives) equals MultibodyPlant's, passive torque 0."""
    for _ in range(4):  # a few different arms, several states each
        m = random_manipulator(kind)
        plant, _, _ = _mbp_arm(m)
        mbp_context = plant.CreateDefaultContext()
        system = implementation(m)
        context = system.CreateDefaultContext()
        for _ in range(SAMPLES // 4 + 1):
            x = _random_state(rng)
            u = rng.uniform(-5.0, 5.0, m.num_active)
            xdot = _system_derivatives(system, context, x, u)
            np.testing.assert_array_equal(xdot[:2], x[2:])
            expected = _mbp_acceleration(plant, mbp_context, x[:2], x[2:], _both(m, u))
            np.testing.assert_allclose(xdot[2:], expected, rtol=0, atol=TOL * max(1.0, np.max(np.abs(expected))))


def test_paper_arm_acceleration_equals_mbp(kind, implementation, rng):
    m = Manipulator(kind=kind, base=[3.0, 2.0], beta=0.0, params=LinkParameters())
    plant, mbp_context, system, context = _plant_pair(implementation, m)
    for _ in range(SAMPLES):
        x = _random_state(rng)
        u = rng.uniform(-5.0, 5.0, m.num_active)
        expected = _mbp_acceleration(plant, mbp_context, x[:2], x[2:], _both(m, u))
        np.testing.assert_allclose(_system_derivatives(system, context, x, u)[2:], expected, rtol=0, atol=TOL)


def test_dynamics_acceleration_function_equals_mbp(random_manipulator, rng):
    m = random_manipulator(Kind.FULLY_ACTUATED)
    plant, _, _ = _mbp_arm(m)
    context = plant.CreateDefaultContext()
    for _ in range(SAMPLES):
        q, v, u = rng.uniform(-7, 7, 2), rng.uniform(-3, 3, 2), rng.uniform(-5, 5, 2)
        np.testing.assert_allclose(dynamics.acceleration(m.params, q, v, u),
                                   _mbp_acceleration(plant, context, q, v, u), rtol=0, atol=TOL)


def test_kinetic_energy_equals_mbp(random_manipulator, rng):
    m = random_manipulator(Kind.FULLY_ACTUATED)
    plant, _, _ = _mbp_arm(m)
    context = plant.CreateDefaultContext()
    for _ in range(SAMPLES):
        q, v = rng.uniform(-7, 7, 2), rng.uniform(-3, 3, 2)
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        assert dynamics.kinetic_energy(m.params, q, v) == pytest.approx(plant.EvalKineticEnergy(context), abs=TOL)
        spring = 0.5 * (m.params.K1 * q[0] ** 2 + m.params.K2 * q[1] ** 2)
        assert spring == pytest.approx(plant.EvalPotentialEnergy(context), abs=TOL)


def test_plant_outputs_match_kinematics(kind, implementation, random_manipulator, rng):
    m = random_manipulator(kind)
    system = implementation(m)
    context = system.CreateDefaultContext()
    x = _random_state(rng)
    system.set_initial_state(context, q=x[:2], v=x[2:])
    np.testing.assert_array_equal(system.GetOutputPort("state").Eval(context), x)
    np.testing.assert_allclose(system.GetOutputPort("end_effector_position").Eval(context),
                               kinematics.end_effector_position(m, x[:2]), rtol=0, atol=1e-14)
    np.testing.assert_allclose(system.GetOutputPort("mid_joint_position").Eval(context),
                               kinematics.mid_joint_position(m, x[:2]), rtol=0, atol=1e-14)
    np.testing.assert_allclose(system.GetOutputPort("camera_measurement").Eval(context),
                               kinematics.camera_measurement(m, x[:2]), rtol=0, atol=1e-14)


def test_set_initial_state_defaults_to_q0_v0(implementation):
    m = Manipulator(kind="pa", base=[0, 0], q0=[0.3, -0.2], v0=[0.1, 0.05])
    system = implementation(m)
    context = system.CreateDefaultContext()
    system.set_initial_state(context)
    np.testing.assert_array_equal(system.GetOutputPort("state").Eval(context), [0.3, -0.2, 0.1, 0.05])


@pytest.mark.parametrize("kind, size", [(Kind.FULLY_ACTUATED, 2), (Kind.AP, 1), (Kind.PA, 1)])
def test_ports_have_the_documented_names_and_sizes(kind, size, implementation):
    system = implementation(Manipulator(kind=kind, base=[0, 0]))
    inputs = {system.get_input_port(k).get_name(): system.get_input_port(k).size()
              for k in range(system.num_input_ports())}
    assert inputs == {"actuation": size, "external_torque": 2}
    outputs = {system.get_output_port(k).get_name(): system.get_output_port(k).size()
               for k in range(system.num_output_ports())}
    assert outputs == {"state": 4, "end_effector_position": 2, "mid_joint_position": 2, "camera_measurement": 4}


def test_plant_has_no_direct_feedthrough(kind, implementation):
    system = implementation(Manipulator(kind=kind, base=[0, 0]))
    for i in range(system.num_input_ports()):
        for o in range(system.num_output_ports()):
            assert not system.HasDirectFeedthrough(i, o), system.get_output_port(o).get_name()
    assert not system.HasAnyDirectFeedthrough()


def test_passive_joint_gets_no_torque(kind, implementation, rng):
    """With the active torque zero, the plant moves exactly like the unforced MultibodyPlant."""
    m = Manipulator(kind=kind, base=[0, 0])
    plant, _, _ = _mbp_arm(m)
    mbp_context = plant.CreateDefaultContext()
    system = implementation(m)
    context = system.CreateDefaultContext()
    x = _random_state(rng)
    u = rng.uniform(-5, 5, m.num_active)
    got = _system_derivatives(system, context, x, u)[2:]
    # Any torque at a passive joint would change the MBP result: check that one would notice.
    for j in m.passive_joints:
        wrong = _both(m, u)
        wrong[j] = 1.0
        assert np.max(np.abs(_mbp_acceleration(plant, mbp_context, x[:2], x[2:], wrong) - got)) > 1e-3
    np.testing.assert_allclose(got, _mbp_acceleration(plant, mbp_context, x[:2], x[2:], _both(m, u)),
                               rtol=0, atol=TOL)


def test_plant_converts_to_autodiff_and_symbolic(kind):
    system = FlexibleJointManipulator(Manipulator(kind=kind, base=[0, 0]))
    assert system.ToAutoDiffXd().GetInputPort("actuation").size() == len(kind.active_joints)
    assert system.ToSymbolic().num_output_ports() == 4


def _mbp_acceleration_with_force(plant, context, q, v, u_both, tau_ext):
    plant.get_applied_generalized_force_input_port().FixValue(context, tau_ext)
    return _mbp_acceleration(plant, context, q, v, u_both)


def test_external_torque_equals_mbp_applied_generalized_force(kind, implementation, random_manipulator, rng):
    """M q̈ + C q̇ + K q = u + τ_ext: the external torque acts on both joints, passive ones included,
    as MultibodyPlant's applied generalized force does."""
    m = random_manipulator(kind)
    plant, mbp_context, system, context = _plant_pair(implementation, m)
    for _ in range(SAMPLES):
        x = _random_state(rng)
        u = rng.uniform(-5, 5, m.num_active)
        tau = rng.uniform(-3, 3, 2)
        system.GetInputPort("external_torque").FixValue(context, tau)
        got = _system_derivatives(system, context, x, u)[2:]
        want = _mbp_acceleration_with_force(plant, mbp_context, x[:2], x[2:], _both(m, u), tau)
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL * max(1.0, np.max(np.abs(want))))
        unforced = _mbp_acceleration_with_force(plant, mbp_context, x[:2], x[2:], _both(m, u), np.zeros(2))
        assert np.max(np.abs(unforced - got)) > 1e-6  # the torque is not ignored


def test_unconnected_external_torque_reads_zero(kind, implementation, rng):
    m = Manipulator(kind=kind, base=[0, 0])
    system = implementation(m)
    x, u = _random_state(rng), rng.uniform(-5, 5, m.num_active)
    free = _system_derivatives(system, system.CreateDefaultContext(), x, u)
    context = system.CreateDefaultContext()
    system.GetInputPort("external_torque").FixValue(context, np.zeros(2))
    np.testing.assert_array_equal(_system_derivatives(system, context, x, u), free)
