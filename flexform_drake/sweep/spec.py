"""What a sweep computes: ``SweepSpec`` (base scenario, variations, samples, seed, settings) and
the scenario of each sample.

Sample k is fully determined by (spec, k): its seed is ``SeedSequence([seed, k])``, from which its
random field values, its q(0) perturbation direction, its camera-noise seed and (for
``team_size``) its team are drawn. Each sample is a plain, picklable ``SampleTask`` (the base
Scenario, the values, the settings); a worker process rebuilds the scenario and its diagram from
that data (``outcome.run_sample``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np

from flexform_drake import checks
from flexform_drake.scenario import disturbances as dist
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sweep.fields import FIELDS, Variation, format_value, parse_variation

SPEC_VERSION = 1
DEFAULT_THRESHOLD = 1e-3  # max |e_k| (m^2 distance, m displacement) and max |q̇| (rad/s)
DEFAULT_SAMPLES = 16
MAX_TOTAL = checks.MAX_COUNT  # samples of one sweep (samples per grid point x grid points)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep computes; equal specs give equal samples (ids, seeds and values).

    Args:
        scenario: the base Scenario (its disturbances included).
        vary: Variations (or ``FIELD=RANGE`` strings); each field at most once.
        samples: samples per grid point (> 0). seed: the sweep's seed (>= 0).
        duration: simulated time per sample (s; default: the scenario's).
        threshold: convergence / settling threshold on max |e_k| and max |q̇|.
        integrator, accuracy: passed to ``simulate`` (default: its defaults).
        source: how the scenario was named (informational, not compared).

    Raises:
        ValueError: one line naming the argument (as its CLI flag) and what is wrong.
    """

    scenario: Scenario
    vary: tuple
    samples: int = DEFAULT_SAMPLES
    seed: int = 0
    duration: float | None = None
    threshold: float = DEFAULT_THRESHOLD
    integrator: str | None = None
    accuracy: float | None = None
    source: str = ""

    def __post_init__(self):
        checks.instance("scenario", self.scenario, Scenario, "a Scenario")
        if isinstance(self.vary, (str, Variation)):
            object.__setattr__(self, "vary", (self.vary,))
        checks.instance("vary", self.vary, (list, tuple), "a list of 'FIELD=RANGE' texts or Variations")
        vary = tuple(v if isinstance(v, Variation) else parse_variation(v) for v in self.vary)
        fields = [v.field for v in vary]
        repeated = sorted({f for f in fields if fields.count(f) > 1})
        if repeated:
            raise ValueError(f"vary: field(s) given more than once: {', '.join(repeated)}")
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("vary", vary)
        set_("samples", checks.positive_int("samples", self.samples))
        set_("seed", checks.seed("seed", self.seed))
        set_("duration", None if self.duration is None else checks.duration(self.duration))
        set_("threshold", checks.positive("threshold", self.threshold))
        set_("accuracy", checks.accuracy(self.accuracy))
        set_("integrator", checks.integrator("integrator", self.integrator))
        if self.total > MAX_TOTAL:
            raise ValueError(f"samples: the sweep would have {self.total} samples ({self.samples} per grid point x "
                             f"{self.grid_points} grid points); at most {MAX_TOTAL}")

    @property
    def grid(self) -> list[Variation]:
        return [v for v in self.vary if v.is_grid]

    @property
    def grid_points(self) -> int:
        return math.prod(len(v.values) for v in self.grid)

    @property
    def total(self) -> int:
        """Number of samples: samples per grid point x grid points."""
        return self.samples * self.grid_points

    def to_dict(self) -> dict:
        """Plain data identifying the sweep (stored with its results, compared on resume)."""
        from flexform_drake.scenario.files import scenario_to_dict

        d = self.scenario.disturbances
        return {
            "version": SPEC_VERSION,
            "scenario": scenario_to_dict(self.scenario),
            "disturbances": d.to_dict() if d is not None else {},
            "vary": {v.field: v.text for v in self.vary},
            "samples": self.samples,
            "seed": int(self.seed),
            "duration": self.duration,
            "threshold": self.threshold,
            "integrator": self.integrator,
            "accuracy": self.accuracy,
            "total": self.total,
        }

    @property
    def fingerprint(self) -> str:
        """12 hex digits of the SHA-256 of the canonical spec."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def sample_seed(self, k: int) -> int:
        return int(np.random.SeedSequence([int(self.seed), int(k)]).generate_state(1)[0])

    def sample_values(self, k: int) -> dict:
        """The varied fields' values of sample k (grid values, then random draws in field order)."""
        if not 0 <= k < self.total:
            raise ValueError(f"sample: id must lie in [0, {self.total}), got {k}")
        point, _ = divmod(k, self.samples)
        values = {}
        for v in reversed(self.grid):  # the last grid field varies fastest
            point, index = divmod(point, len(v.values))
            values[v.field] = v.values[index]
        rng = np.random.default_rng([self.sample_seed(k), 0])
        for v in self.vary:
            if not v.is_grid:
                values[v.field] = v.draw(rng, FIELDS[v.field].integer)
        return {v.field: values[v.field] for v in self.vary}

    def task(self, k: int) -> "SampleTask":
        return SampleTask(sample_id=k, seed=self.sample_seed(k), values=self.sample_values(k),
                          scenario=self.scenario, duration=self.duration, threshold=self.threshold,
                          integrator=self.integrator, accuracy=self.accuracy, spec_id=self.fingerprint)

    def validate(self, first: int = 8) -> None:
        """Builds (without simulating) the scenarios of the range corners and of the first
        samples, so that bad combinations (e.g. a camera delay without a camera rate) fail now."""
        corners = [{}]
        for v in self.vary:
            ends = v.values if v.is_grid else (v.lo, v.hi)
            corners = [dict(c, **{v.field: e}) for c in corners for e in dict.fromkeys((ends[0], ends[-1]))][:64]
        cases = [{f: int(x) if FIELDS[f].integer else x for f, x in c.items()} for c in corners]
        cases += [self.sample_values(k) for k in range(min(first, self.total))]
        for values in cases:
            try:
                sample_scenario(self.scenario, values, seed=0)
            except ValueError as exc:
                shown = ", ".join(f"{f}={format_value(x)}" for f, x in values.items())
                raise ValueError(f"vary: the sample with {shown} is invalid: {exc}") from None


@dataclasses.dataclass(frozen=True)
class SampleTask:
    """Everything a worker needs for one sample (plain, picklable data)."""

    sample_id: int
    seed: int
    values: dict
    scenario: Scenario
    duration: float | None
    threshold: float
    integrator: str | None
    accuracy: float | None
    spec_id: str


def perturb_q0(scenario: Scenario, radius: float, rng: np.random.Generator) -> Scenario:
    """q(0) + r d for every arm, d uniform on the unit sphere of R^{2N} (so ||Δq(0)|| = r)."""
    d = rng.standard_normal(2 * scenario.num_manipulators)
    d = d / np.linalg.norm(d)
    manipulators = tuple(m.replace(q0=m.q0 + radius * d[2 * i:2 * i + 2]) for i, m in enumerate(scenario.manipulators))
    return scenario.replace(manipulators=manipulators)


def sample_scenario(base: Scenario, values: dict, seed: int) -> Scenario:
    """The scenario of one sample: ``base`` with the varied ``values`` applied (deterministic in seed)."""
    rng = np.random.default_rng([int(seed), 1])  # stream 0 drew the values (SweepSpec.sample_values)
    team_seed, noise_seed = (int(s) for s in rng.integers(0, 2**31, 2))
    scenario = base
    if "team_size" in values:
        from flexform_drake.scenario.teams import triangulated_strip

        n = int(values["team_size"])
        share = base.num_underactuated / base.num_manipulators
        scenario = triangulated_strip(n, num_underactuated=int(round(share * n)), method=base.method, seed=team_seed,
                                      k_s=float(base.k_s[0]), k_d=float(base.k_d[0]), duration=base.duration,
                                      accuracy=base.accuracy).replace(disturbances=base.disturbances)
    gains = {k: float(values[k]) for k in ("k_s", "k_d") if k in values}
    disturbance_values = {k: v for k, v in values.items() if k in dist.FIELDS}
    d = scenario.disturbances
    if disturbance_values or (d is not None and d.camera_noise > 0):
        data = (d or dist.Disturbances()).to_dict(full=True)
        data.update(disturbance_values)
        data["noise_seed"] = noise_seed  # each sample draws its own camera noise
        gains["disturbances"] = dist.Disturbances(**data)
    if gains:
        scenario = scenario.replace(**gains)
    if values.get("q0_perturbation"):
        scenario = perturb_q0(scenario, float(values["q0_perturbation"]), rng)
    return scenario
