"""Two-link arms read from URDF and SDFormat model files through Drake's ``Parser``.

The file is parsed into a MultibodyPlant and the paper's parameters are taken from the plant
(Section 2.1: m_j, l_j, I_j, L_j, K_j), with the base x_i^base and the angle β_i from the pose
of the first joint. What the file must hold, in flexform_drake's conventions (``kinematics``):

- two revolute joints in a chain world -> link 1 -> link 2 (link 1's parent welded to the
  world, no floating base), both rotating about the world's +z: the arm moves in the x-y plane;
- a frame named ``end_effector`` fixed on link 2: its distance from joint 2 is L_2 (L_1 is the
  distance between the joints); at q = 0 link 2 continues along link 1, and β_i is the angle
  from the world's +y to link 1 then;
- each link's centre of mass on the line through its joints (l_j is its distance from joint j)
  and I_j its moment of inertia about the centre of mass, axis z; links of zero mass may be
  welded on (a URDF tip link);
- a torsional spring at each joint with nominal angle 0: SDFormat's
  ``<axis><dynamics><spring_stiffness>``, which Drake parses into a RevoluteSpring. Drake's URDF
  parser has no joint-spring tag, so for a URDF file K comes from the caller (``stiffness``);
- no joint damping and no other force element (the paper's eq. (1) has none). Gravity is
  not read: the paper's arms move in a horizontal plane.

Anything else is refused with one line naming what is wrong.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    BodyIndex,
    ForceElementIndex,
    JointIndex,
    RevoluteJoint,
    RevoluteSpring,
    UniformGravityFieldElement,
)

from flexform_drake.model.parameters import LinkParameters

SUFFIXES = {".urdf": "URDF", ".sdf": "SDFormat"}
END_EFFECTOR_FRAME = "end_effector"
# Geometric tolerance (m, or rad for directions) for "on the line", "along +z", "in one plane".
GEOMETRY_TOL = 1e-9


class ModelFileError(ValueError):
    """A model file that is not a planar two-link arm with joint springs; the message says why."""


@dataclasses.dataclass(frozen=True)
class ArmModel:
    """What a model file says of one arm: its link parameters and where its base stands.

    Attributes:
        params: LinkParameters (kg, m, kg m^2, N m/rad).
        base: position of joint 1 in the world's x-y plane (m).
        beta: angle from the world's +y to link 1 at q = 0 (rad, in (-π, π]).
        plant: the finalized MultibodyPlant the file was parsed into.
    """

    params: LinkParameters
    base: np.ndarray
    beta: float
    plant: MultibodyPlant


def parse_arm_plant(path) -> MultibodyPlant:
    """The finalized continuous MultibodyPlant of the model file ``path`` (.urdf or .sdf)."""
    path = _model_path(path)
    plant = MultibodyPlant(time_step=0.0)
    try:
        Parser(plant).AddModels(str(path))
    except RuntimeError as error:
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ModelFileError(f"{path}: Drake's parser refused it: {first}") from None
    plant.Finalize()
    return plant


def read_arm(path, *, stiffness=None, format: str | None = None) -> ArmModel:
    """The arm of the model file ``path``: see the module docstring for what it must hold.

    Args:
        path: a .urdf or .sdf file.
        stiffness: (K_1, K_2) in N m/rad for a model without joint springs (a URDF file);
            None: the springs come from the file.
        format: "URDF" or "SDFormat" to require that format (by the file's suffix); None: either.

    Raises:
        ModelFileError: the file is not a planar two-link arm with joint springs (one line).
    """
    path = _model_path(path)
    if format is not None and SUFFIXES[path.suffix.lower()] != format:
        wanted = next(suffix for suffix, name in SUFFIXES.items() if name == format)
        raise ModelFileError(f"path: expected a {format} file ({wanted}), got '{path}'")
    plant = parse_arm_plant(path)
    first, second = _chain(path, plant)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.zeros(plant.num_positions()))
    joints_at = [plant.CalcRelativeTransform(context, plant.world_frame(), j.frame_on_child()) for j in (first, second)]
    for label, joint, pose in zip(("joint 1", "joint 2"), (first, second), joints_at, strict=True):
        axis = pose.rotation().matrix() @ np.asarray(joint.revolute_axis())
        if np.linalg.norm(axis - [0.0, 0.0, 1.0]) > GEOMETRY_TOL:
            raise ModelFileError(f"{path}: {label} ({joint.name()}) rotates about {_show(axis)} in the world, not +z: "
                                 "the arm must move in the x-y plane")
        if joint.default_damping() != 0.0:
            raise ModelFileError(f"{path}: {label} ({joint.name()}) has damping {joint.default_damping():g} N m s/rad; "
                                 "the paper's model has none (joint friction is a disturbance)")
    if not plant.HasFrameNamed(END_EFFECTOR_FRAME):
        raise ModelFileError(f"{path}: no frame named '{END_EFFECTOR_FRAME}' on link 2 (its distance from joint 2 "
                             "is L2)")
    tip = plant.GetFrameByName(END_EFFECTOR_FRAME)
    if tip.body().index() not in {b.index() for b in plant.GetBodiesWeldedTo(second.child_body())}:
        raise ModelFileError(f"{path}: frame '{END_EFFECTOR_FRAME}' is on {tip.body().name()}, not fixed on link 2 "
                             f"({second.child_body().name()})")
    points = [pose.translation() for pose in joints_at]
    points.append(plant.CalcRelativeTransform(context, plant.world_frame(), tip).translation())
    if max(abs(p[2] - points[0][2]) for p in points) > GEOMETRY_TOL:
        raise ModelFileError(f"{path}: the joints and the end effector are not in one plane z = const at q = 0")
    lengths, directions = [], []
    for label, a, b in (("link 1", points[0], points[1]), ("link 2", points[1], points[2])):
        length = float(np.linalg.norm(b[:2] - a[:2]))
        if length <= GEOMETRY_TOL:
            raise ModelFileError(f"{path}: {label} has zero length")
        lengths.append(length)
        directions.append((b[:2] - a[:2]) / length)
    if abs(_cross(*directions)) > GEOMETRY_TOL or directions[0] @ directions[1] < 0:
        angle = math.atan2(_cross(*directions), directions[0] @ directions[1])
        raise ModelFileError(f"{path}: at q = 0 link 2 turns {angle:.6g} rad from link 1; flexform_drake's q2 = 0 "
                             "has link 2 along link 1")
    masses, offsets, inertias = [], [], []
    for label, joint, a, d in zip(("link 1", "link 2"), (first, second), points[:2], directions, strict=True):
        body = joint.child_body()
        X_WB = plant.EvalBodyPoseInWorld(context, body)
        com = X_WB.multiply(body.default_com())
        along, across = (com[:2] - a[:2]) @ d, _cross(d, com[:2] - a[:2])
        if abs(across) > GEOMETRY_TOL:
            raise ModelFileError(f"{path}: {label}'s centre of mass lies {abs(across):.3g} m off the line through its "
                                 "joints; the paper's model has it on that line")
        central = body.default_spatial_inertia().Shift(body.default_com()).CalcRotationalInertia()
        R = X_WB.rotation().matrix()
        masses.append(body.default_mass())
        offsets.append(float(along))
        inertias.append(float((R @ central.CopyToFullMatrix3() @ R.T)[2, 2]))
    _refuse_extra_bodies(path, plant, first, second)
    springs = _springs(path, plant, (first, second), stiffness)
    try:
        params = LinkParameters(m1=masses[0], m2=masses[1], I1=inertias[0], I2=inertias[1], L1=lengths[0],
                                L2=lengths[1], l1=offsets[0], l2=offsets[1], K1=springs[0], K2=springs[1])
    except ValueError as error:
        raise ModelFileError(f"{path}: {error}") from None
    beta = math.atan2(-directions[0][0], directions[0][1]) + 0.0  # link direction [-sin β, cos β] at q = 0; no -0
    return ArmModel(params, np.array(points[0][:2]), beta, plant)


def _model_path(path) -> Path:
    try:
        path = Path(path)
    except TypeError:
        raise ModelFileError(f"path: expected a file path, got {type(path).__name__}") from None
    if path.suffix.lower() not in SUFFIXES:
        raise ModelFileError(f"path: expected a .urdf or .sdf model file, got '{path}'")
    if not path.is_file():
        raise ModelFileError(f"path: no such file, got '{path}'")
    return path


def _chain(path, plant) -> tuple:
    """(joint 1, joint 2): the revolute joints world -> link 1 -> link 2."""
    joints = [plant.get_joint(JointIndex(k)) for k in range(plant.num_joints())]
    moving = [j for j in joints if j.num_positions() > 0]
    revolute = [j for j in moving if isinstance(j, RevoluteJoint)]
    if len(revolute) != 2 or plant.num_positions() != 2:
        floating = plant.num_positions() > len(moving)  # a free body's six positions
        floating = " (a floating base: weld link 1's parent to the world)" if floating else ""
        raise ModelFileError(f"{path}: not a two-link arm: expected 2 revolute joints and 2 positions, got "
                             f"{len(revolute)} revolute joint(s) and {plant.num_positions()} position(s){floating}")
    grounded = {b.index() for b in plant.GetBodiesWeldedTo(plant.world_body())}
    first = [j for j in revolute if j.parent_body().index() in grounded]
    if len(first) != 1:
        raise ModelFileError(f"{path}: the joints are not a chain world -> link 1 -> link 2 ({len(first)} joints "
                             "start at the world)")
    second = next(j for j in revolute if j is not first[0])
    if second.parent_body().index() not in {b.index() for b in plant.GetBodiesWeldedTo(first[0].child_body())}:
        raise ModelFileError(f"{path}: {second.name()} does not hang on {first[0].name()}'s child link: not a chain "
                             "world -> link 1 -> link 2")
    return first[0], second


def _refuse_extra_bodies(path, plant, first, second) -> None:
    links = {first.child_body().index(), second.child_body().index(), plant.world_body().index()}
    for k in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(k))
        if body.index() not in links and body.default_mass() > 0.0:
            raise ModelFileError(f"{path}: body {body.name()} has mass {body.default_mass():g} kg; the paper's arm "
                                 "has two links (bodies welded on must be massless)")


def _springs(path, plant, joints, stiffness) -> tuple[float, float]:
    found = {}
    for k in range(plant.num_force_elements()):
        element = plant.get_force_element(ForceElementIndex(k))
        if isinstance(element, UniformGravityFieldElement):
            continue
        if not isinstance(element, RevoluteSpring):
            raise ModelFileError(f"{path}: holds a {type(element).__name__}; the paper's model has joint springs only")
        if element.default_nominal_angle() != 0.0:
            raise ModelFileError(f"{path}: the spring of {element.joint().name()} has nominal angle "
                                 f"{element.default_nominal_angle():g} rad; the paper's K q needs 0")
        found[element.joint().index()] = element.default_stiffness()
    if stiffness is not None:
        if found:
            raise ModelFileError(f"stiffness: the model {path} has its own joint springs "
                                 f"{_show([found.get(j.index(), 0.0) for j in joints])} N m/rad; give stiffness only "
                                 "for a model without (a URDF file)")
        return tuple(float(k) for k in stiffness)
    missing = [j.name() for j in joints if j.index() not in found]
    if missing:
        why = (" (Drake's URDF parser reads no joint springs)" if path.suffix.lower() == ".urdf"
               else " (<axis><dynamics><spring_stiffness>)")
        raise ModelFileError(f"{path}: no torsional spring at {', '.join(missing)}{why}; give "
                             "stiffness=(K1, K2) in N m/rad")
    return tuple(float(found[j.index()]) for j in joints)


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _show(values) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in np.asarray(values, dtype=float)) + "]"
