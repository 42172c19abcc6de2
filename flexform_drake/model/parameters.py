"""Parameters of one planar two-link manipulator with flexible joints.

Symbols follow the paper (Section 2.1): for link j of manipulator i, m_j (kg) is its mass,
I_j (kg m^2) its moment of inertia about its centre of mass (CoM), L_j (m) its length and
l_j (m) the distance from joint j to the link's CoM; K_j (N m / rad) is the stiffness of
the torsional spring at joint j. The defaults are the values of Section 4 (from [XL14]).

The manipulator *kind* is data, not a class: it says which joints are active.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from flexform_drake import checks


class Kind(enum.Enum):
    """Which joints of a two-link manipulator carry an actuator."""

    FULLY_ACTUATED = "fa"
    AP = "ap"  # active base joint, passive elbow
    PA = "pa"  # passive base joint, active elbow

    @classmethod
    def _missing_(cls, value) -> "Kind":
        """``Kind("x")`` reads like ``Kind.parse``: the aliases, else one line naming ``kind``."""
        return cls.parse(value)

    @classmethod
    def parse(cls, value: "Kind | str") -> "Kind":
        """Accepts a Kind or one of 'fa', 'ap', 'pa' (also 'fully-actuated')."""
        if isinstance(value, Kind):
            return value
        key = str(value).strip().lower().replace("_", "-")
        aliases = {"fa": cls.FULLY_ACTUATED, "fully-actuated": cls.FULLY_ACTUATED, "full": cls.FULLY_ACTUATED,
                   "ap": cls.AP, "active-passive": cls.AP, "pa": cls.PA, "passive-active": cls.PA}
        if key not in aliases:
            raise ValueError(f"kind: unknown manipulator kind {checks.show(value)} (expected 'fa', 'ap' or 'pa')")
        return aliases[key]

    @property
    def active_joints(self) -> tuple[int, ...]:
        """Indices (0 = base joint, 1 = elbow) of the actuated joints."""
        return _ACTIVE_JOINTS[self.value]

    @property
    def passive_joints(self) -> tuple[int, ...]:
        return _PASSIVE_JOINTS[self.value]

    @property
    def label(self) -> str:
        return {"fa": "fully-actuated", "ap": "AP", "pa": "PA"}[self.value]


_ACTIVE_JOINTS = {"fa": (0, 1), "ap": (0,), "pa": (1,)}
_PASSIVE_JOINTS = {"fa": (), "ap": (1,), "pa": (0,)}


@dataclasses.dataclass(frozen=True)
class LinkParameters:
    """Mechanical parameters of one two-link arm with torsional springs at both joints.

    Units: kg, kg m^2, m, N m/rad. Defaults: paper Section 4. Every value must be positive and finite,
    and at most ``checks.MAX_MASS`` (m_j), ``MAX_INERTIA`` (I_j), ``MAX_LENGTH`` (L_j, l_j) or
    ``MAX_STIFFNESS`` (K_j); l_j must lie in (0, L_j].
    """

    m1: float = 0.7223
    m2: float = 1.2963
    I1: float = 0.0082
    I2: float = 0.0358
    L1: float = 0.3
    L2: float = 0.5
    l1: float = 0.1184
    l2: float = 0.2357
    K1: float = 5.0
    K2: float = 5.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            high, unit = _PARAMETER_BOUNDS[f.name[0]]
            object.__setattr__(self, f.name, checks.positive(f.name, getattr(self, f.name), high=high, unit=unit))
        if self.l1 > self.L1:
            raise ValueError(f"l1: CoM distance must lie in (0, L1] = (0, {self.L1:g}], got {self.l1:g}")
        if self.l2 > self.L2:
            raise ValueError(f"l2: CoM distance must lie in (0, L2] = (0, {self.L2:g}], got {self.l2:g}")

    @property
    def alpha1(self) -> float:
        return self.m1 * self.l1**2 + self.m2 * self.L1**2 + self.I1

    @property
    def alpha2(self) -> float:
        return self.m2 * self.l2**2 + self.I2

    @property
    def alpha3(self) -> float:
        return self.m2 * self.L1 * self.l2

    @property
    def alphas(self) -> tuple[float, float, float]:
        """(alpha1, alpha2, alpha3) of the mass matrix, paper eq. (1)."""
        return self.alpha1, self.alpha2, self.alpha3

    @property
    def stiffness(self) -> np.ndarray:
        return np.array([self.K1, self.K2])

    def replace(self, **changes) -> "LinkParameters":
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"parameters: unknown field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)


# Upper bound and unit of each parameter, by the first letter of its name (m1, I1, L1, l1, K1).
_PARAMETER_BOUNDS = {"m": (checks.MAX_MASS, "kg"), "I": (checks.MAX_INERTIA, "kg m^2"), "L": (checks.MAX_LENGTH, "m"),
                     "l": (checks.MAX_LENGTH, "m"), "K": (checks.MAX_STIFFNESS, "N m/rad")}

# Relative tolerance for "alpha2 == alpha3" (Lemma 2.2 needs alpha2 != alpha3 for PA arms).
ALPHA_EQUALITY_RTOL = 1e-9


@dataclasses.dataclass(frozen=True)
class Manipulator:
    """One manipulator of the team: its kind, where it stands, its arm and its initial state.

    Args:
        kind: Kind.FULLY_ACTUATED, Kind.AP or Kind.PA (or 'fa'/'ap'/'pa').
        base: x_i^base in the world frame (m).
        beta: angle beta_i between the world frame and the local frame (rad).
        params: LinkParameters (paper values by default).
        q0: initial joint angles q_i(0) (rad).
        v0: initial joint velocities (rad/s), zero by default.

    Bounds (``flexform_drake.checks``): |base| <= MAX_POSITION, |beta|, |q0| <= MAX_ANGLE, |v0| <= MAX_RATE.
    """

    kind: Kind
    base: np.ndarray
    beta: float = 0.0
    params: LinkParameters = dataclasses.field(default_factory=LinkParameters)
    q0: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    v0: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))

    def __post_init__(self):
        object.__setattr__(self, "kind", Kind.parse(self.kind))
        object.__setattr__(self, "base", checks.vector("base", self.base, 2, high=checks.MAX_POSITION, unit="m"))
        object.__setattr__(self, "beta", checks.number("beta", self.beta, low=-checks.MAX_ANGLE,
                                                       high=checks.MAX_ANGLE, unit="rad"))
        object.__setattr__(self, "q0", checks.vector("q0", self.q0, 2, high=checks.MAX_ANGLE, unit="rad"))
        object.__setattr__(self, "v0", checks.vector("v0", self.v0, 2, high=checks.MAX_RATE, unit="rad/s"))
        checks.instance("params", self.params, LinkParameters, "LinkParameters")
        p = self.params
        if self.kind is Kind.PA and math.isclose(p.alpha2, p.alpha3, rel_tol=ALPHA_EQUALITY_RTOL):
            raise ValueError(
                f"params: PA manipulator with alpha2 = alpha3 = {p.alpha2:.6g}; Lemma 2.2 fails "
                "(the passive joint need not settle at 0), so the controller cannot be used")

    @property
    def active_joints(self) -> tuple[int, ...]:
        return self.kind.active_joints

    @property
    def passive_joints(self) -> tuple[int, ...]:
        return self.kind.passive_joints

    @property
    def num_active(self) -> int:
        return len(self.kind.active_joints)

    @property
    def initial_state(self) -> np.ndarray:
        """(q, qdot) at t = 0, size 4."""
        return np.concatenate([self.q0, self.v0])

    def replace(self, **changes) -> "Manipulator":
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_urdf(cls, path, kind: "Kind | str", *, stiffness=None, **placement) -> "Manipulator":
        """The arm of the URDF file ``path``, read through Drake's Parser (``model.arm_file``).

        m, l, I, L come from the file; Drake's URDF parser reads no joint springs, so ``stiffness``
        = (K1, K2) in N m/rad is needed unless the file is refused for another reason first.
        ``placement``: ``base``, ``beta`` (default: the file's pose of joint 1), ``q0``, ``v0``.
        """
        return cls._from_model_file(path, kind, "URDF", stiffness, placement)

    @classmethod
    def from_sdformat(cls, path, kind: "Kind | str", *, stiffness=None, **placement) -> "Manipulator":
        """The arm of the SDFormat file ``path``, read through Drake's Parser (``model.arm_file``):
        m, l, I, L and K (``<spring_stiffness>``, a RevoluteSpring) from the file; ``placement``
        as in ``from_urdf``. ``flexform_drake.models.PAPER_ARM`` is the paper's arm (Section 4)."""
        return cls._from_model_file(path, kind, "SDFormat", stiffness, placement)

    @classmethod
    def _from_model_file(cls, path, kind, format: str, stiffness, placement: dict) -> "Manipulator":
        from flexform_drake.model.arm_file import read_arm  # parses with pydrake.multibody: only when asked

        unknown = set(placement) - {"base", "beta", "q0", "v0"}
        if unknown:
            raise ValueError(f"placement: unknown field(s) {sorted(unknown)} (expected base, beta, q0, v0)")
        arm = read_arm(path, stiffness=stiffness, format=format)
        placement.setdefault("base", arm.base)
        placement.setdefault("beta", arm.beta)
        return cls(kind=kind, params=arm.params, **placement)
