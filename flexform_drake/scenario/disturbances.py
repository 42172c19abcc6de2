"""Disturbances and non-idealities: what the paper's ideal closed loop leaves out.

The paper motivates flexible joints by robustness (its introduction: small disturbances such as
joint friction broke the earlier design). A ``Disturbances`` value, stored in
``Scenario.disturbances`` or passed to ``build_formation_diagram(disturbances=...)``, adds any of:

- joint friction on every joint, passive ones included, in the plant dynamics
  M q̈ + C q̇ + K q + τ_f(q̇) = u with τ_f = B q̇ + F tanh(q̇ / v_eps) (``dynamics.JointFriction``);
- a model mismatch: the controllers' model of their own arm has stiffness (1 + f_K) K and link
  lengths (1 + f_L) (L1, L2, l1, l2), while the plant keeps the true values (the controller of
  eq. (27) uses K to cancel the active springs and L1, L2 in x̂ and its Jacobian; it never uses the
  masses or inertias, so mismatching those would change nothing);
- camera measurement noise: zero-mean Gaussian, standard deviation ``camera_noise`` (m), on each
  of the four coordinates of (x_end, x_mid), fresh at every camera frame, seeded;
- a camera sampled at a finite rate (ZeroOrderHold) and with a delay (DiscreteTimeDelay);
- actuator torque saturation |u| <= ``torque_limit`` on every active joint (Saturation).

Everything is off by default; with nothing on, the diagram is exactly the paper's. The camera of
arm j (a ``Camera`` named ``camera_<j>``) sits between ``manipulator_<j>.camera_measurement`` and
the ``neighbour_<j>`` inputs of j's neighbours' controllers, so all neighbours see the same frame;
the controllers stay connected along graph edges only. The saturation of arm i
(``saturation_<i>``) sits between ``controller_<i>.actuation`` and ``manipulator_<i>.actuation``.

Which guarantees survive: friction only removes energy (q̇ τ_f >= 0), so U of eq. (29) stays
non-increasing and the invariant set of LaSalle's argument is unchanged (the smoothed Coulomb
term vanishes at rest): the formation still converges. Noise, sampling, delay, saturation and
model mismatch void the proof; the Lyapunov monitor's verdict is then reported, not asserted.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flexform_drake import checks
from flexform_drake.model.dynamics import JointFriction

# Camera noise needs a frame rate; without ``camera_rate`` (continuous camera) the noise is
# drawn at this rate (Hz) and held in between.
DEFAULT_NOISE_RATE = 100.0
# A delay must be a whole number of camera periods, up to this relative rounding.
DELAY_STEP_RTOL = 1e-6

@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """The one declaration of a disturbance field: type, bounds, unit and help.

    The YAML keys and their validation (``Disturbances``), the CLI flags (``cli.disturbance_flags``:
    ``--<name with dashes>``, metavar, help) and the sweep's ranges (``sweep.fields``) all derive from it.
    Values must lie in [minimum, maximum] (``strict``: minimum excluded); ``optional`` fields may be None.
    """

    name: str
    unit: str
    help: str
    metavar: str
    minimum: float = 0.0
    maximum: float | None = None
    strict: bool = False
    optional: bool = False
    integer: bool = False

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def check(self, value, name: str | None = None):
        """The validated value (float, int or None); raises ValueError ``<name>: <reason>, got <value>``."""
        name = name or self.name
        if value is None and self.optional:
            return None
        if self.integer:
            return checks.integer(name, value, low=int(self.minimum), high=self.maximum)
        return checks.number(name, value, low=self.minimum, low_open=self.strict, high=self.maximum, unit=self.unit)


# Every field, in order. Upper bounds: far beyond physical use, so that no run is endless or overflows
# (friction and torques of desk-sized arms are below 10 N m; a mismatch of 10 is a 1000 % model error).
SPECS: dict[str, FieldSpec] = {f.name: f for f in (
    FieldSpec("viscous_friction", "N m s/rad", "viscous friction B on every joint, passive ones included", "B",
              maximum=1e3),
    FieldSpec("coulomb_friction", "N m", "Coulomb friction F on every joint, smoothed as F tanh(q̇ / v_eps)", "F",
              maximum=1e3),
    FieldSpec("coulomb_smoothing", "rad/s", "velocity scale v_eps of the smoothed Coulomb friction", "V_EPS",
              strict=True, maximum=checks.MAX_RATE),
    FieldSpec("stiffness_mismatch", "", "fraction f_K: the controllers' model has stiffness (1 + f_K) K",
              "FRACTION", minimum=-1.0, strict=True, maximum=10.0),
    FieldSpec("length_mismatch", "", "fraction f_L: the controllers' model has link lengths (1 + f_L) L",
              "FRACTION", minimum=-1.0, strict=True, maximum=10.0),
    FieldSpec("camera_noise", "m", "standard deviation of Gaussian noise on each camera coordinate (x_end, x_mid)",
              "STD", maximum=checks.MAX_POSITION),
    FieldSpec("noise_seed", "", "seed of the camera noise (camera j uses a seed derived from it and j)", "S",
              maximum=checks.MAX_SEED, integer=True),
    FieldSpec("camera_rate", "Hz", "camera frame rate (zero-order hold); null: continuous", "HZ",
              strict=True, optional=True, maximum=1e6),
    FieldSpec("camera_delay", "s", "camera delay, a whole number of camera periods (needs camera_rate)", "S",
              maximum=checks.MAX_DURATION),
    FieldSpec("torque_limit", "N m", "actuator saturation |u| <= limit on every active joint; null: none", "TAU",
              strict=True, optional=True, maximum=1e6),
)}
# Views of SPECS for readers that want plain tuples: (unit, help) of every field, and (minimum, strict,
# optional) of every real-valued one.
FIELDS = {name: (f.unit, f.help) for name, f in SPECS.items()}
BOUNDS = {name: (f.minimum, f.strict, f.optional) for name, f in SPECS.items() if not f.integer}


@dataclasses.dataclass(frozen=True)
class Disturbances:
    """Optional non-idealities of the closed loop; the defaults switch every one off.

    Attributes (units, bounds and help in ``SPECS``): viscous_friction B, coulomb_friction F, coulomb_smoothing
    v_eps, stiffness_mismatch f_K (> -1), length_mismatch f_L (> -1), camera_noise (std, m),
    noise_seed (int), camera_rate (Hz or None), camera_delay (s), torque_limit (N m or None).

    Raises:
        ValueError: one line naming the field, e.g. ``camera_noise: must be non-negative, got -1``.
    """

    viscous_friction: float = 0.0
    coulomb_friction: float = 0.0
    coulomb_smoothing: float = 0.01
    stiffness_mismatch: float = 0.0
    length_mismatch: float = 0.0
    camera_noise: float = 0.0
    noise_seed: int = 0
    camera_rate: float | None = None
    camera_delay: float = 0.0
    torque_limit: float | None = None

    def __post_init__(self):
        for name, spec in SPECS.items():
            object.__setattr__(self, name, spec.check(getattr(self, name)))
        if self.camera_delay > 0:
            if self.camera_rate is None:
                raise ValueError(f"camera_delay: needs camera_rate (the delay is a whole number of camera "
                                 f"periods), got camera_delay = {self.camera_delay:g} s and no camera_rate")
            steps = self.camera_delay * self.camera_rate
            if abs(steps - round(steps)) > DELAY_STEP_RTOL * max(1.0, steps):
                raise ValueError(f"camera_delay: must be a whole number of camera periods 1/{self.camera_rate:g} s, "
                                 f"got {self.camera_delay:g} s = {steps:.4g} periods")

    # -- what is switched on ------------------------------------------------------------------

    @property
    def friction(self) -> JointFriction | None:
        """The plant's JointFriction, or None when there is no friction."""
        if self.viscous_friction == 0.0 and self.coulomb_friction == 0.0:
            return None
        return JointFriction(self.viscous_friction, self.coulomb_friction, self.coulomb_smoothing)

    @property
    def has_mismatch(self) -> bool:
        return self.stiffness_mismatch != 0.0 or self.length_mismatch != 0.0

    @property
    def has_camera(self) -> bool:
        """True when the neighbours see arm j through a non-ideal camera (noise, rate or delay)."""
        return self.camera_noise > 0 or self.camera_rate is not None or self.camera_delay > 0

    @property
    def is_off(self) -> bool:
        """True when nothing is switched on: the diagram is the paper's."""
        return (self.friction is None and not self.has_mismatch and not self.has_camera
                and self.torque_limit is None)

    @property
    def only_dissipative(self) -> bool:
        """True when the only disturbance is friction: then U of eq. (29) must not rise."""
        return not self.has_mismatch and not self.has_camera and self.torque_limit is None

    @property
    def noise_rate(self) -> float:
        """Rate (Hz) at which fresh noise is drawn: the camera's, else DEFAULT_NOISE_RATE."""
        return self.camera_rate if self.camera_rate is not None else DEFAULT_NOISE_RATE

    @property
    def delay_steps(self) -> int:
        return 0 if self.camera_delay == 0 else int(round(self.camera_delay * self.camera_rate))

    def camera_seed(self, j: int) -> int:
        """The noise seed of camera j (0-based): distinct per camera, fixed by ``noise_seed``."""
        return int(np.random.SeedSequence([self.noise_seed, j]).generate_state(1)[0])

    def describe(self) -> str:
        """One line listing what is on, e.g. 'viscous_friction=0.02, camera_noise=0.001'."""
        on = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
              for k, v in self.to_dict().items()]
        return ", ".join(on) if on else "none"

    # -- model mismatch -----------------------------------------------------------------------

    def controller_model(self, manipulator):
        """The controller's (mismatched) model of ``manipulator``: K and lengths scaled."""
        if not self.has_mismatch:
            return manipulator
        p = manipulator.params
        fk, fl = 1.0 + self.stiffness_mismatch, 1.0 + self.length_mismatch
        params = p.replace(K1=fk * p.K1, K2=fk * p.K2, L1=fl * p.L1, L2=fl * p.L2, l1=fl * p.l1, l2=fl * p.l2)
        return manipulator.replace(params=params)

    def controller_models(self, scenario) -> list | None:
        """One controller model per manipulator (for ``build_formation_diagram``), None without mismatch."""
        if not self.has_mismatch:
            return None
        return [self.controller_model(m) for m in scenario.manipulators]

    # -- plain data (scenario files, sweep specs) ---------------------------------------------

    def to_dict(self, full: bool = False) -> dict:
        """Plain data: the fields that differ from the defaults (all of them with ``full``)."""
        default = Disturbances()
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if full or getattr(self, f.name) != getattr(default, f.name)}

    @classmethod
    def from_dict(cls, data, where: str = "disturbances") -> "Disturbances":
        """Validated Disturbances from plain data (a YAML mapping); missing keys keep their defaults.

        Errors are one line naming the field as ``<where>.<field>`` (just ``<field>`` when
        ``where`` is empty), e.g. ``disturbances.camera_noise: must be non-negative, got -0.1``.
        """
        prefix = f"{where}." if where else ""
        if data is None:
            return cls()
        checks.instance(where or "disturbances", data, dict, f"a mapping of {', '.join(FIELDS)}")
        for key in data:
            if key not in FIELDS:
                raise ValueError(f"{prefix}{checks.unknown_key(key, key, FIELDS)}")
        try:
            return cls(**data)
        except ValueError as exc:
            raise ValueError(f"{prefix}{exc}") from None


def as_disturbances(value, where: str = "disturbances") -> Disturbances | None:
    """None, a Disturbances or a plain mapping -> Disturbances | None (validated)."""
    if value is None or isinstance(value, Disturbances):
        return value
    if isinstance(value, dict):
        return Disturbances.from_dict(value, where)
    raise ValueError(f"{where}: expected Disturbances or a mapping, got {type(value).__name__}")
