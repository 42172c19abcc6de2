"""Arms read from model files (model/arm_file.py): the shipped SDFormat model is the paper's arm,
a parsed MultibodyPlant moves like the library's plant, and what is not a planar two-link arm
with joint springs is refused in one line."""

import math

import numpy as np
import pytest

from flexform_drake.model.arm_file import ModelFileError, parse_arm_plant, read_arm
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
from flexform_drake.models import PAPER_ARM
from flexform_drake.systems.plant import FlexibleJointManipulator

PAPER = LinkParameters()  # Section 4's values


def _sdf(tmp_path, *, model_pose="0 0 0 0 0 0", axis2="0 0 1", com1="0 0.1184 0", tip="0 0.5 0",
         damping=0.0, reference=0.0, springs=True, extra="", name="arm.sdf"):
    spring = (f"<dynamics><damping>{damping}</damping><spring_reference>{reference}</spring_reference>"
              "<spring_stiffness>5</spring_stiffness></dynamics>") if springs else ""
    text = f"""<?xml version="1.0"?>
<sdf version="1.9"><model name="arm"><pose>{model_pose}</pose>
  <link name="link1"><inertial><pose>{com1} 0 0 0</pose><mass>0.7223</mass>
    <inertia><ixx>0.0082</ixx><iyy>0.0082</iyy><izz>0.0082</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia>
  </inertial></link>
  <link name="link2"><pose>0 0.3 0 0 0 0</pose><inertial><pose>0 0.2357 0 0 0 0</pose><mass>1.2963</mass>
    <inertia><ixx>0.0358</ixx><iyy>0.0358</iyy><izz>0.0358</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia>
  </inertial></link>
  {extra}
  <frame name="end_effector" attached_to="link2"><pose>{tip} 0 0 0</pose></frame>
  <joint name="joint1" type="revolute"><parent>world</parent><child>link1</child>
    <axis><xyz>0 0 1</xyz><limit><effort>0</effort></limit>{spring}</axis></joint>
  <joint name="joint2" type="revolute"><parent>link1</parent><child>link2</child>
    <axis><xyz>{axis2}</xyz><limit><effort>0</effort></limit>{spring}</axis></joint>
</model></sdf>"""
    path = tmp_path / name
    path.write_text(text)
    return path


def _urdf(tmp_path, *, world_joint=True):
    fixed = ('<joint name="weld" type="fixed"><parent link="world"/><child link="base"/></joint>'
             if world_joint else "")
    inertial = '<inertial><origin xyz="0 {l} 0"/><mass value="{m}"/><inertia ixx="{I}" iyy="{I}" izz="{I}" ixy="0" ixz="0" iyz="0"/></inertial>'  # noqa: E501
    text = f"""<?xml version="1.0"?>
<robot name="arm">
  <link name="base"/>
  <link name="link1">{inertial.format(l=0.1184, m=0.7223, I=0.0082)}</link>
  <link name="link2">{inertial.format(l=0.2357, m=1.2963, I=0.0358)}</link>
  <link name="end_effector"/>
  {fixed}
  <joint name="joint1" type="continuous"><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/></joint>
  <joint name="joint2" type="continuous"><parent link="link1"/><child link="link2"/>
    <origin xyz="0 0.3 0"/><axis xyz="0 0 1"/></joint>
  <joint name="tip" type="fixed"><parent link="link2"/><child link="end_effector"/><origin xyz="0 0.5 0"/></joint>
</robot>"""
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    return path


def _assert_paper_parameters(params):
    for field in ("m1", "m2", "I1", "I2", "L1", "L2", "l1", "l2", "K1", "K2"):
        assert getattr(params, field) == pytest.approx(getattr(PAPER, field), rel=1e-12, abs=0), field


def test_the_shipped_model_is_the_papers_arm():
    arm = Manipulator.from_sdformat(PAPER_ARM, "ap")
    _assert_paper_parameters(arm.params)
    np.testing.assert_array_equal(arm.base, [0.0, 0.0])
    assert arm.beta == 0.0 and arm.kind is Kind.AP


def test_the_shipped_model_is_package_data():
    assert PAPER_ARM.is_file() and PAPER_ARM.parent.name == "models"


def _mbp_acceleration(plant, context, x, tau):
    plant.SetPositions(context, x[:2])
    plant.SetVelocities(context, x[2:])
    plant.get_applied_generalized_force_input_port().FixValue(context, tau)
    return plant.EvalTimeDerivatives(context).CopyToVector()[2:]


@pytest.mark.parametrize("pose", ["0 0 0 0 0 0", "1.5 -0.7 0.2 0 0 0.9", "-2 1 0 0 0 -2.5"],
                         ids=["origin", "placed", "turned"])
def test_the_parsed_plant_moves_like_the_librarys(tmp_path, pose, rng):
    """The MultibodyPlant parsed from the file (gravity off: the paper's arms move in a horizontal
    plane) and the library's plant of ``from_sdformat`` agree to 1e-12 at sampled states."""
    path = PAPER_ARM if pose.startswith("0 0 0 ") else _sdf(tmp_path, model_pose=pose)
    plant = parse_arm_plant(path)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    context = plant.CreateDefaultContext()
    arm = Manipulator.from_sdformat(path, "fa")
    x, y, _, _, _, yaw = (float(v) for v in pose.split())
    np.testing.assert_allclose(arm.base, [x, y], rtol=0, atol=1e-12)
    assert arm.beta == pytest.approx(yaw, abs=1e-12)
    system = FlexibleJointManipulator(arm)
    system_context = system.CreateDefaultContext()
    for _ in range(20):
        state = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2)])
        tau = rng.uniform(-4, 4, 2)
        system_context.SetContinuousState(state)
        system.GetInputPort("actuation").FixValue(system_context, tau)
        got = system.EvalTimeDerivatives(system_context).CopyToVector()[2:]
        want = _mbp_acceleration(plant, context, state, tau)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(want))))


def test_placement_overrides_the_files_pose():
    arm = Manipulator.from_sdformat(PAPER_ARM, "pa", base=[2.0, 1.0], beta=0.5, q0=[0.1, -0.2])
    np.testing.assert_array_equal(arm.base, [2.0, 1.0])
    assert arm.beta == 0.5 and list(arm.q0) == [0.1, -0.2]
    with pytest.raises(ValueError, match=r"placement: unknown field\(s\) \['bsae'\]"):
        Manipulator.from_sdformat(PAPER_ARM, "pa", bsae=[0, 0])


def test_a_urdf_arm_needs_its_stiffness_from_the_caller(tmp_path):
    path = _urdf(tmp_path)
    with pytest.raises(ModelFileError, match="Drake's URDF parser reads no joint springs.*stiffness=\\(K1, K2\\)"):
        Manipulator.from_urdf(path, "fa")
    arm = Manipulator.from_urdf(path, "fa", stiffness=(5.0, 5.0))
    _assert_paper_parameters(arm.params)


def test_stiffness_twice_is_refused():
    with pytest.raises(ModelFileError, match="stiffness: the model .* has its own joint springs \\[5, 5\\]"):
        Manipulator.from_sdformat(PAPER_ARM, "fa", stiffness=(4.0, 4.0))


@pytest.mark.parametrize("change, message", [
    ({"axis2": "1 0 0"}, r"joint 2 \(joint2\) rotates about \[1, 0, 0\] in the world, not \+z"),
    ({"com1": "0.01 0.1184 0"}, r"link 1's centre of mass lies 0.01 m off the line through its joints"),
    ({"tip": "0.5 0 0"}, r"at q = 0 link 2 turns -1.5708 rad from link 1"),
    ({"damping": 0.1}, r"joint 1 \(joint1\) has damping 0.1 N m s/rad"),
    ({"reference": 0.2}, r"the spring of joint1 has nominal angle 0.2 rad"),
    ({"springs": False}, r"no torsional spring at joint1, joint2 \(<axis><dynamics><spring_stiffness>\)"),
    ({"extra": '<link name="link3"><pose>0 0.8 0 0 0 0</pose></link><joint name="joint3" type="revolute">'
               "<parent>link2</parent><child>link3</child><axis><xyz>0 0 1</xyz></axis></joint>"},
     r"not a two-link arm: expected 2 revolute joints and 2 positions, got 3 revolute joint\(s\)"),
    ({"extra": '<link name="payload"><inertial><mass>0.5</mass></inertial></link><joint name="w" type="fixed">'
               "<parent>link2</parent><child>payload</child></joint>"},
     r"body payload has mass 0.5 kg"),
], ids=["axis", "com-off-line", "bent", "damping", "nominal-angle", "no-springs", "three-links", "payload"])
def test_models_that_are_not_the_papers_arm_are_refused(tmp_path, change, message):
    path = _sdf(tmp_path, **change)
    with pytest.raises(ModelFileError, match=message) as error:
        read_arm(path)
    assert "\n" not in str(error.value) and str(error.value).startswith(str(path))


def test_a_floating_base_is_refused(tmp_path):
    with pytest.raises(ModelFileError, match="a floating base: weld link 1's parent to the world"):
        read_arm(_urdf(tmp_path, world_joint=False), stiffness=(5, 5))


def test_no_end_effector_frame_is_refused(tmp_path):
    path = _sdf(tmp_path)
    path.write_text(path.read_text().replace('frame name="end_effector"', 'frame name="tip"'))
    with pytest.raises(ModelFileError, match="no frame named 'end_effector' on link 2"):
        read_arm(path)


@pytest.mark.parametrize("call, message", [
    (lambda p: read_arm(p / "arm.txt"), r"path: expected a .urdf or .sdf model file, got '.*arm.txt'"),
    (lambda p: read_arm(p / "missing.sdf"), r"path: no such file, got '.*missing.sdf'"),
    (lambda p: Manipulator.from_urdf(PAPER_ARM, "fa"), r"path: expected a URDF file \(.urdf\), got '.*sdf'"),
    (lambda p: Manipulator.from_sdformat(PAPER_ARM, "xy"), r"kind: unknown manipulator kind 'xy'"),
], ids=["suffix", "missing", "format", "kind"])
def test_bad_arguments_get_one_line(tmp_path, call, message):
    with pytest.raises(ValueError, match=message):
        call(tmp_path)


def test_a_file_drake_cannot_parse_is_refused_in_one_line(tmp_path):
    path = tmp_path / "broken.sdf"
    path.write_text("<sdf version='1.9'><model name='x'><link name='a'></model></sdf>")
    with pytest.raises(ModelFileError, match="Drake's parser refused it") as error:
        read_arm(path)
    assert "\n" not in str(error.value)


def test_beta_is_the_angle_from_plus_y(tmp_path):
    arm = read_arm(_sdf(tmp_path, model_pose=f"0 0 0 0 0 {math.pi / 2}"))
    assert arm.beta == pytest.approx(math.pi / 2, abs=1e-12)
