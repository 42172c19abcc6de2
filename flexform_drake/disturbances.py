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
import difflib
import math

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, DiscreteTimeDelay, Gain, PassThrough, RandomSource, ZeroOrderHold

from flexform_drake.dynamics import JointFriction

# Camera noise needs a frame rate; without ``camera_rate`` (continuous camera) the noise is
# drawn at this rate (Hz) and held in between.
DEFAULT_NOISE_RATE = 100.0
# A delay must be a whole number of camera periods, up to this relative rounding.
DELAY_STEP_RTOL = 1e-6

# (name, unit, help) of every field, in order; the CLI flags and the YAML keys use these names.
FIELDS = {
    "viscous_friction": ("N m s/rad", "viscous friction B on every joint, passive ones included"),
    "coulomb_friction": ("N m", "Coulomb friction F on every joint, smoothed as F tanh(q̇ / v_eps)"),
    "coulomb_smoothing": ("rad/s", "velocity scale v_eps of the smoothed Coulomb friction"),
    "stiffness_mismatch": ("", "fraction f_K: the controllers' model has stiffness (1 + f_K) K"),
    "length_mismatch": ("", "fraction f_L: the controllers' model has link lengths (1 + f_L) L"),
    "camera_noise": ("m", "standard deviation of Gaussian noise on each camera coordinate (x_end, x_mid)"),
    "noise_seed": ("", "seed of the camera noise (camera j uses a seed derived from it and j)"),
    "camera_rate": ("Hz", "camera frame rate (zero-order hold); null: continuous"),
    "camera_delay": ("s", "camera delay, a whole number of camera periods (needs camera_rate)"),
    "torque_limit": ("N m", "actuator saturation |u| <= limit on every active joint; null: none"),
}


def _number(field: str, value, *, minimum: float | None = 0.0, strict: bool = False, optional: bool = False):
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{field}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{field}: must be finite, got {value!r}")
    if minimum is not None and (x < minimum or (strict and x == minimum)):
        if minimum == 0:
            bound = "positive" if strict else "non-negative"
        else:
            bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
        raise ValueError(f"{field}: must be {bound}, got {value!r}")
    return x


@dataclasses.dataclass(frozen=True)
class Disturbances:
    """Optional non-idealities of the closed loop; the defaults switch every one off.

    Attributes (units in ``FIELDS``): viscous_friction B, coulomb_friction F, coulomb_smoothing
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
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("viscous_friction", _number("viscous_friction", self.viscous_friction))
        set_("coulomb_friction", _number("coulomb_friction", self.coulomb_friction))
        set_("coulomb_smoothing", _number("coulomb_smoothing", self.coulomb_smoothing, strict=True))
        for name in ("stiffness_mismatch", "length_mismatch"):
            set_(name, _number(name, getattr(self, name), minimum=-1.0, strict=True))
        set_("camera_noise", _number("camera_noise", self.camera_noise))
        seed = self.noise_seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
            raise ValueError(f"noise_seed: expected an integer in [0, 2^32), got {seed!r}")
        set_("noise_seed", int(seed))
        set_("camera_rate", _number("camera_rate", self.camera_rate, strict=True, optional=True))
        set_("camera_delay", _number("camera_delay", self.camera_delay))
        set_("torque_limit", _number("torque_limit", self.torque_limit, strict=True, optional=True))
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
        if not isinstance(data, dict):
            raise ValueError(f"{where or 'disturbances'}: expected a mapping of {', '.join(FIELDS)}, got {data!r}")
        for key in data:
            if key not in FIELDS:
                close = difflib.get_close_matches(str(key), list(FIELDS), n=1, cutoff=0.5)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"{prefix}{key}: unknown key {key!r}{hint}; allowed: {', '.join(FIELDS)}")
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


class Camera(Diagram):
    """The motion-tracking camera that shows arm j to its neighbours, with its non-idealities.

    Ports:
        camera_measurement (input, 4, m): the true [x_end, x_mid] of arm j (from the plant).
        measurement (output, 4, m): what j's neighbours receive.

    Inside, each stage only when switched on, in this order: ``noise`` (RandomSource, standard
    normal, redrawn every 1/noise_rate s) scaled by ``noise_gain`` (Gain, std in m) and added by
    ``add_noise`` (Adder); then either ``sample`` (ZeroOrderHold at camera_rate: frame k, taken at
    t_k = k / rate, is seen on [t_k, t_k+1)) or, with a delay, ``delay`` (DiscreteTimeDelay at
    camera_rate: frame k is seen on [t_k + delay, t_k+1 + delay)). ``set_initial_state`` seeds the noise and
    fills the hold and the delay line with the initial measurement (the arm rested at q(0) before
    t = 0), so the neighbours never see a zero measurement.
    """

    def __init__(self, disturbances: Disturbances, seed: int):
        Diagram.__init__(self)
        self.disturbances = d = disturbances
        self.seed = int(seed)
        builder = DiagramBuilder()
        self._noise = self._sample = self._delay = None
        entry = builder.AddNamedSystem("input", PassThrough(4)) if d.camera_noise == 0 else None
        if d.camera_noise > 0:
            self._noise = builder.AddNamedSystem(
                "noise", RandomSource(RandomDistribution.kGaussian, 4, 1.0 / d.noise_rate))
            gain = builder.AddNamedSystem("noise_gain", Gain(d.camera_noise, 4))
            entry = builder.AddNamedSystem("add_noise", Adder(2, 4))
            builder.Connect(self._noise.get_output_port(), gain.get_input_port())
            builder.Connect(gain.get_output_port(), entry.get_input_port(1))
        builder.ExportInput(entry.get_input_port(0), "camera_measurement")
        out = entry.get_output_port()
        if d.delay_steps:
            # DiscreteTimeDelay samples its input every period itself and outputs the frame taken
            # delay_steps periods earlier (a hold in front of it would add one more period).
            self._delay = builder.AddNamedSystem(
                "delay", DiscreteTimeDelay(1.0 / d.camera_rate, d.delay_steps, 4))
            builder.Connect(out, self._delay.get_input_port())
            out = self._delay.get_output_port()
        elif d.camera_rate is not None:
            self._sample = builder.AddNamedSystem("sample", ZeroOrderHold(1.0 / d.camera_rate, 4))
            builder.Connect(out, self._sample.get_input_port())
            out = self._sample.get_output_port()
        builder.ExportOutput(out, "measurement")
        builder.BuildInto(self)

    def set_initial_state(self, context, measurement) -> None:
        """Seeds the noise and fills the hold and delay line of this camera's ``context``."""
        measurement = np.asarray(measurement, dtype=float)
        if self._noise is not None:
            sub = self.GetMutableSubsystemContext(self._noise, context)
            self._noise.SetRandomContext(sub, RandomGenerator(self.seed))
        if self._sample is not None:
            self._sample.SetVectorState(self.GetMutableSubsystemContext(self._sample, context), measurement)
        if self._delay is not None:
            sub = self.GetMutableSubsystemContext(self._delay, context)
            sub.SetDiscreteState(np.tile(measurement, self.disturbances.delay_steps + 1))


def camera_name(j: int) -> str:
    return f"camera_{j + 1}"


def saturation_name(i: int) -> str:
    return f"saturation_{i + 1}"


# ---------------------------------------------------------------------------------------------
# Command-line flags (shared by ``flexform simulate`` and ``flexform sweep``).

FLAGS = (  # (flag, field, type, metavar)
    ("--viscous-friction", "viscous_friction", float, "B"),
    ("--coulomb-friction", "coulomb_friction", float, "F"),
    ("--coulomb-smoothing", "coulomb_smoothing", float, "V_EPS"),
    ("--stiffness-mismatch", "stiffness_mismatch", float, "FRACTION"),
    ("--length-mismatch", "length_mismatch", float, "FRACTION"),
    ("--camera-noise", "camera_noise", float, "STD"),
    ("--noise-seed", "noise_seed", int, "S"),
    ("--camera-rate", "camera_rate", float, "HZ"),
    ("--camera-delay", "camera_delay", float, "S"),
    ("--torque-limit", "torque_limit", float, "TAU"),
)


def add_disturbance_arguments(parser) -> None:
    """Adds the disturbance flags (one argument group, all default off) to an argparse parser."""
    group = parser.add_argument_group(
        "disturbances", "non-idealities of the closed loop, all off by default (they override the "
                        "scenario's disturbances field by field)")
    for flag, field, kind, metavar in FLAGS:
        unit, text = FIELDS[field]
        group.add_argument(flag, dest=f"disturbance_{field}", type=kind, default=None, metavar=metavar,
                           help=f"{text}" + (f" ({unit})" if unit else ""))


def disturbances_from_args(args, base: Disturbances | None = None) -> Disturbances | None:
    """The scenario's disturbances ``base`` with the flags given on the command line applied."""
    given = {field: getattr(args, f"disturbance_{field}") for _, field, _, _ in FLAGS
             if getattr(args, f"disturbance_{field}", None) is not None}
    if not given:
        return base
    data = (base or Disturbances()).to_dict(full=True)
    data.update(given)
    flags = {field: flag for flag, field, _, _ in FLAGS}
    try:
        return Disturbances(**data)
    except ValueError as exc:
        field, _, rest = str(exc).partition(": ")
        raise ValueError(f"{flags.get(field, field)}: {rest}") from None
