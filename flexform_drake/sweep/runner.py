"""Monte Carlo sweeps over scenario variations, run on Dask distributed, resumable.

A sweep is a base Scenario, a list of varied fields with their ranges, a number of samples and
a seed (a ``SweepSpec``). Sample k is fully determined by (spec, k): its seed is
``SeedSequence([seed, k])``, from which its random field values, its q(0) perturbation direction,
its camera-noise seed and (for ``team_size``) its team are drawn. Each sample is a plain,
picklable ``SampleTask`` (the base Scenario, the values, the settings); a worker process rebuilds
the scenario and its diagram from that data, simulates it and returns one row of plain numbers.

Range syntax (``--vary FIELD=RANGE``):

- ``lo:hi``: uniform in [lo, hi] (integers for ``team_size``), a fresh draw per sample;
- ``lo:hi:log``: log-uniform in [lo, hi] (lo > 0);
- ``a,b,c`` (or one value ``a``): a list; ``lo:hi:n`` / ``lo:hi:n:log``: n evenly / log-spaced
  values. Lists form a grid: the sweep runs ``--samples`` samples at every grid point
  (the product of all lists), so the total is samples x (product of list lengths).

Fields (``FIELDS``): ``q0_perturbation`` (radius r, rad: q(0) + r d with d uniform on the unit
sphere of R^{2N}), ``k_s``, ``k_d`` (one value for every edge / arm), the disturbance fields of
``disturbances.FIELDS`` (``viscous_friction``, ``camera_noise``, ...), and ``team_size`` (a
``teams.triangulated_strip`` of that size with the base scenario's share of underactuated arms,
method, gains and disturbances).

Outcome per sample (one row): initial/final/tail formation error (max |e_k|, eq. (24)), final
velocity, settling time (the first time after which max |e_k| stays below ``threshold``),
``converged`` (final max |e_k| and max |q̇| both below ``threshold``, no divergence), the largest
rise of U (eq. (29)) seen by the Lyapunov monitor and its verdict with the monitor's usual
tolerance (reported, not enforced: the monitor only stops runs that diverge, see
``divergence_guard``), ``diverged``,
wall time, sample id and seed.

Storage (``ResultStore``): the table (Parquet, or CSV when the path ends in .csv) plus a journal
``<output>.sweep.jsonl``: line 1 is the spec, then one line per finished sample, appended and
fsync'ed as each sample completes. The table is rewritten atomically (temporary file +
``os.replace``) every few seconds, at the end and on interruption. Rerunning with the same output
resumes: finished sample ids are read back and skipped; a journal written for a different spec
is refused with the list of differing fields.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import hashlib
import json
import math
import os
import socket
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from flexform_drake.model import formation, kinematics
from flexform_drake.scenario import disturbances as dist
from flexform_drake.scenario.scenario import Scenario

SPEC_VERSION = 1
DEFAULT_THRESHOLD = 1e-3  # max |e_k| (m^2 distance, m displacement) and max |q̇| (rad/s)
DEFAULT_SAMPLES = 16
# The monitor stops a run whose U rose above its running minimum by more than DIVERGENCE_FACTOR x
# max(U(0), E_ref), E_ref = Σ_i ½ (K_i1 + K_i2) (1 rad)² (the springs' energy at 1 rad): a divergence.
DIVERGENCE_FACTOR = 10.0
TAIL_FRACTION = 0.25  # tail_formation_error: time average of max |e_k| over this last share of the run
MAX_ERROR_SAMPLES = 4000  # formation errors are evaluated on at most this many logged samples
TABLE_INTERVAL = 5.0  # s between atomic rewrites of the table while a sweep runs
THREAD_ENVIRONMENT = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
# Background work of a LocalCluster (event-loop ticks, system and memory monitors, work stealing)
# took ~13 % of one core on the 2-core machine even when idle, and the workers' statistical
# profiler (a thread sampling the task's stack every 10 ms) slowed each sample by ~20 %. Sweep
# tasks are uniform and queued by the scheduler, so these settings cost nothing.
LOCAL_CLUSTER_CONFIG = {"distributed.admin.system-monitor.interval": "2s",
                        "distributed.admin.tick.interval": "200ms",
                        "distributed.worker.memory.monitor-interval": "1s",
                        "distributed.worker.profile.enabled": False,
                        "distributed.scheduler.work-stealing": False}


# ---------------------------------------------------------------------------------------------
# Fields and ranges.


@dataclasses.dataclass(frozen=True)
class FieldInfo:
    """A field a sweep can vary: values must be >= ``minimum`` (> with ``strict``)."""

    name: str
    help: str
    integer: bool = False
    minimum: float = 0.0
    strict: bool = False

    def check(self, x) -> str | None:
        """None if ``x`` is allowed, else what is wrong."""
        if x < self.minimum or (self.strict and x == self.minimum):
            bound = "positive" if self.strict and self.minimum == 0 else (
                f"> {_format(self.minimum)}" if self.strict else f">= {_format(self.minimum)}")
            return f"{self.name} must be {bound}, got {_format(x)}"
        return None


# Disturbance fields that must be > their minimum (the others only >=).
_STRICT = {"coulomb_smoothing", "camera_rate", "torque_limit", "stiffness_mismatch", "length_mismatch"}
_MINIMA = {"stiffness_mismatch": -1.0, "length_mismatch": -1.0}

FIELDS: dict[str, FieldInfo] = {
    "q0_perturbation": FieldInfo("q0_perturbation", "radius r (rad) of the perturbation q(0) + r d, "
                                 "d uniform on the unit sphere of R^{2N}"),
    "k_s": FieldInfo("k_s", "virtual spring stiffness k_S of every edge", strict=True),
    "k_d": FieldInfo("k_d", "damping gain k_D of every arm", strict=True),
    "team_size": FieldInfo("team_size", "number of arms of a triangulated strip (teams.triangulated_strip)",
                           integer=True, minimum=3),
}
for _name, (_unit, _help) in dist.FIELDS.items():
    if _name != "noise_seed":
        FIELDS[_name] = FieldInfo(_name, _help + (f" ({_unit})" if _unit else ""),
                                  minimum=_MINIMA.get(_name, 0.0), strict=_name in _STRICT)


@dataclasses.dataclass(frozen=True)
class Variation:
    """One ``--vary FIELD=RANGE``: random (uniform / log-uniform) or a list of values (a grid axis)."""

    field: str
    kind: str  # "uniform", "loguniform" or "list"
    lo: float | None = None
    hi: float | None = None
    values: tuple = ()

    @property
    def is_grid(self) -> bool:
        return self.kind == "list"

    @property
    def text(self) -> str:
        """Canonical RANGE text (what the spec stores)."""
        if self.kind == "list":
            return ",".join(_format(v) for v in self.values)
        return f"{_format(self.lo)}:{_format(self.hi)}" + (":log" if self.kind == "loguniform" else "")

    def draw(self, rng: np.random.Generator, integer: bool):
        if self.kind == "uniform":
            if integer:
                return int(rng.integers(int(self.lo), int(self.hi) + 1))
            return float(rng.uniform(self.lo, self.hi))
        x = math.exp(rng.uniform(math.log(self.lo), math.log(self.hi)))
        return int(round(x)) if integer else float(x)


def _format(x) -> str:
    return str(int(x)) if isinstance(x, (int, np.integer)) else repr(float(x))


def _fail(spec: str, message: str) -> ValueError:
    return ValueError(f"--vary {spec}: {message}")


def _parse_number(spec: str, text: str, info: FieldInfo):
    text = text.strip()
    if not text:
        raise _fail(spec, "empty value")
    try:
        x = float(text)
    except ValueError:
        raise _fail(spec, f"{text!r} is not a number") from None
    if not math.isfinite(x):
        raise _fail(spec, f"{text!r} is not finite")
    if info.integer:
        if x != int(x):
            raise _fail(spec, f"{info.name} takes integers, got {text!r}")
        x = int(x)
    problem = info.check(x)
    if problem:
        raise _fail(spec, problem)
    return x


def parse_variation(spec: str) -> Variation:
    """``FIELD=RANGE`` -> Variation; raises a one-line ValueError naming the problem."""
    field, sep, text = spec.partition("=")
    field = field.strip()
    if not sep or not field:
        raise _fail(spec, "expected FIELD=RANGE, e.g. k_s=0.2:0.8 or camera_noise=1e-4,1e-3")
    if field not in FIELDS:
        close = difflib.get_close_matches(field, list(FIELDS), n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise _fail(spec, f"unknown field {field!r}{hint}; fields: {', '.join(FIELDS)}")
    info = FIELDS[field]
    text = text.strip()
    if not text:
        raise _fail(spec, "empty range")
    if ":" in text:
        parts = text.split(":")
        if len(parts) not in (2, 3, 4):
            raise _fail(spec, f"malformed range {text!r} (expected lo:hi, lo:hi:log, lo:hi:n or lo:hi:n:log)")
        log = parts[-1].strip().lower() == "log"
        if log:
            parts = parts[:-1]
        if len(parts) not in (2, 3):
            raise _fail(spec, f"malformed range {text!r} (expected lo:hi, lo:hi:log, lo:hi:n or lo:hi:n:log)")
        lo, hi = (_parse_number(spec, p, info) for p in parts[:2])
        if hi < lo:
            raise _fail(spec, f"empty range: hi {_format(hi)} < lo {_format(lo)}")
        if log and lo <= 0:
            raise _fail(spec, f"a log range needs lo > 0, got {_format(lo)}")
        if len(parts) == 2:
            return Variation(field, "loguniform" if log else "uniform", lo, hi)
        count = parts[2].strip()
        if not count.isdigit() or int(count) < 1:
            raise _fail(spec, f"malformed range {text!r}: the third part must be a count n >= 1 or 'log'")
        n = int(count)
        values = np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)
        values = [int(round(v)) for v in values] if info.integer else [float(v) for v in values]
        return Variation(field, "list", values=tuple(dict.fromkeys(values)))
    items = text.split(",")
    if any(not item.strip() for item in items):
        raise _fail(spec, f"malformed list {text!r} (empty item)")
    values = tuple(dict.fromkeys(_parse_number(spec, item, info) for item in items))
    return Variation(field, "list", values=values)


# ---------------------------------------------------------------------------------------------
# The spec and its samples.


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name}: must be a positive integer, got {value!r}")
    return int(value)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep computes; equal specs give equal samples (ids, seeds and values).

    Args:
        scenario: the base Scenario (its disturbances included).
        vary: Variations (or ``FIELD=RANGE`` strings); each field at most once.
        samples: samples per grid point (> 0). seed: the sweep's seed.
        duration: simulated time per sample (default: the scenario's).
        threshold: convergence / settling threshold on max |e_k| and max |q̇|.
        integrator, accuracy: passed to ``simulate`` (default: its defaults).
        source: how the scenario was named (informational, not compared).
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
        if not isinstance(self.scenario, Scenario):
            raise ValueError(f"scenario: expected a Scenario, got {type(self.scenario).__name__}")
        vary = tuple(v if isinstance(v, Variation) else parse_variation(v) for v in self.vary)
        fields = [v.field for v in vary]
        repeated = sorted({f for f in fields if fields.count(f) > 1})
        if repeated:
            raise ValueError(f"--vary: field(s) given more than once: {', '.join(repeated)}")
        object.__setattr__(self, "vary", vary)
        object.__setattr__(self, "samples", _positive_int("--samples", self.samples))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"--seed: must be a non-negative integer, got {self.seed!r}")
        for name, value in (("--duration", self.duration), ("--threshold", self.threshold),
                            ("--accuracy", self.accuracy)):
            if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be positive and finite, got {value!r}")
        if self.accuracy is not None and not self.accuracy < 1:
            raise ValueError(f"--accuracy: must lie in (0, 1), got {self.accuracy!r}")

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
                shown = ", ".join(f"{f}={_format(x)}" for f, x in values.items())
                raise ValueError(f"--vary: the sample with {shown} is invalid: {exc}") from None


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


# ---------------------------------------------------------------------------------------------
# One sample, on a worker.


def max_formation_errors(scenario: Scenario, states: np.ndarray) -> np.ndarray:
    """max_k |e_k| of the actual end-effectors (eq. (24)) for states (T, N, 4)."""
    ms, edges, target = scenario.manipulators, scenario.graph.edges, scenario.target
    out = np.empty(len(states))
    for t, row in enumerate(states):
        x = np.array([kinematics.end_effector_position(m, s[:2]) for m, s in zip(ms, row)])
        out[t] = np.max(np.abs(formation.formation_error(scenario.method, x, edges, target)))
    return out


def settling_time(times: np.ndarray, errors: np.ndarray, threshold: float) -> float:
    """The first time after which ``errors`` stays below ``threshold``; NaN if it ends above."""
    above = np.flatnonzero(~(errors < threshold))
    if above.size == 0:
        return float(times[0])
    if above[-1] == len(errors) - 1:
        return float("nan")
    return float(times[above[-1] + 1])


def tail_average(times: np.ndarray, values: np.ndarray, fraction: float = TAIL_FRACTION) -> float:
    """Time average of ``values`` over the last ``fraction`` of [times[0], times[-1]] (trapezoid)."""
    start = times[-1] - fraction * (times[-1] - times[0])
    keep = times >= start
    t, v = times[keep], values[keep]
    if len(t) < 2 or t[-1] == t[0]:
        return float(values[-1])
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def monitor_verdict(max_rise: float, U_initial: float, accuracy: float, atol: float = 1e-14) -> str:
    """The LyapunovMonitor's verdict on a run's largest U rise, with its default tolerance."""
    tolerance = accuracy * U_initial + atol
    if not np.isfinite(max_rise):
        return "U is not finite"
    if max_rise <= tolerance:
        return "ok"
    return f"U rose by {max_rise:.3e} J (tolerance {tolerance:.1e} J)"


def outcome(result, threshold: float) -> dict:
    """The outcome columns of a row from a SimulationResult."""
    from flexform_drake.systems.lyapunov import lyapunov_value

    sc, times, states = result.scenario, result.times, result.states
    finite = bool(np.all(np.isfinite(states)))
    picks = np.unique(np.concatenate([np.linspace(0, len(times) - 1, min(len(times), MAX_ERROR_SAMPLES)).astype(int),
                                      [len(times) - 1]]))
    errors = max_formation_errors(sc, states[picks]) if finite else np.full(len(picks), np.nan)
    t = times[picks]
    U0 = float(lyapunov_value(sc, states[0]))
    U1 = float(lyapunov_value(sc, states[-1])) if finite else float("nan")
    final_velocity = float(np.max(np.abs(states[-1, :, 2:]))) if finite else float("nan")
    diverged = (not finite) or result.monitor != "ok" or float(times[-1]) < 0.999999 * sc.duration
    final_error = float(errors[-1])
    converged = bool(not diverged and final_error < threshold and final_velocity < threshold)
    return {
        "num_manipulators": sc.num_manipulators,
        "initial_formation_error": float(errors[0]),
        "final_formation_error": final_error,
        "tail_formation_error": tail_average(t, errors) if finite else float("nan"),
        "final_velocity": final_velocity,
        "settling_time": settling_time(t, errors, threshold) if not diverged else float("nan"),
        "converged": converged,
        "diverged": bool(diverged),
        "U_initial": U0,
        "U_final": U1,
        "max_U_rise": float(result.max_U_rise),
        "monitor": monitor_verdict(float(result.max_U_rise), U0, result.accuracy)
        if result.monitor == "ok" else result.monitor,
        "simulated_time": float(times[-1]),
        "steps": int(result.steps),
        "sim_wall_seconds": float(result.wall_seconds),
    }


OUTCOME_DEFAULTS = {
    "num_manipulators": -1, "initial_formation_error": float("nan"), "final_formation_error": float("nan"),
    "tail_formation_error": float("nan"), "final_velocity": float("nan"), "settling_time": float("nan"),
    "converged": False, "diverged": False, "U_initial": float("nan"), "U_final": float("nan"),
    "max_U_rise": float("nan"), "monitor": "", "simulated_time": 0.0, "steps": 0, "sim_wall_seconds": 0.0,
}


def divergence_guard(scenario: Scenario) -> tuple[float, float]:
    """(U(0), the ``monitor_rtol`` that makes the monitor stop only a diverging run).

    The monitor's tolerance is rtol U(0) + atol; the rtol returned makes it DIVERGENCE_FACTOR x
    max(U(0), E_ref), so a run that starts at rest on S_W (U(0) = 0) is guarded too.
    """
    from flexform_drake.systems.lyapunov import lyapunov_value

    U0 = float(lyapunov_value(scenario, scenario.initial_state.reshape(-1, 4)))
    reference = sum(0.5 * (m.params.K1 + m.params.K2) for m in scenario.manipulators)
    guard = DIVERGENCE_FACTOR * max(U0, reference)
    return U0, (guard / U0 if U0 > 0 else float("inf"))


def simulate_guarded(scenario: Scenario, **kwargs):
    """``simulation.simulate`` with the Lyapunov monitor as a divergence guard only (see ``outcome``)."""
    from flexform_drake.sim.simulation import simulate

    _, rtol = divergence_guard(scenario)
    return simulate(scenario, monitor=True, monitor_rtol=rtol, **kwargs)


def limit_threads() -> None:
    """One BLAS/OpenMP thread per process (set for LocalCluster workers before they start)."""
    for key, value in THREAD_ENVIRONMENT.items():
        os.environ.setdefault(key, value)


def run_sample(task: SampleTask) -> dict:
    """Simulates one sample and returns its row (inputs, outcome, bookkeeping); never raises
    for a failing simulation: the row's ``error`` says what went wrong."""
    limit_threads()
    start = time.perf_counter()
    row = {"sample_id": task.sample_id, "seed": task.seed, **task.values}
    row.update(OUTCOME_DEFAULTS)
    row["error"] = ""
    try:
        scenario = sample_scenario(task.scenario, task.values, task.seed)
        duration = task.duration if task.duration is not None else scenario.duration
        scenario = scenario.replace(duration=duration)
        result = simulate_guarded(scenario, integrator=task.integrator, accuracy=task.accuracy)
        row.update(outcome(result, task.threshold))
    except Exception as exc:  # noqa: BLE001 - a failed sample is a row, not a failed sweep
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
    row["wall_seconds"] = time.perf_counter() - start
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["spec_id"] = task.spec_id
    return row


# ---------------------------------------------------------------------------------------------
# Results on disk.


def journal_path(output: Path) -> Path:
    return output.with_name(output.name + ".sweep.jsonl")


def _spec_differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _spec_differences(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}")
    return out


class ResultStore:
    """The rows of one sweep on disk: the table at ``output`` and the journal next to it.

    Opening checks that an existing journal belongs to ``spec`` (else ValueError listing the
    differing fields) and takes an exclusive lock (a second sweep on the same output is refused).
    ``rows`` maps sample id -> row of every finished sample.
    """

    def __init__(self, output: str | Path, spec: SweepSpec, *, overwrite: bool = False):
        self.output = Path(output)
        self.format = "csv" if self.output.suffix.lower() == ".csv" else "parquet"
        self.journal = journal_path(self.output)
        self.spec = spec
        self.spec_dict = json.loads(json.dumps(spec.to_dict()))  # as it reads back from JSON
        if self.output.is_dir():
            raise ValueError(f"--out: {self.output} is a directory, expected a .parquet or .csv file")
        if overwrite:
            for path in (self.output, self.journal):
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
        if self.output.exists() and not self.journal.exists():
            raise ValueError(f"--out: {self.output} exists but has no {self.journal.name} (not a flexform sweep, "
                             "or its journal was deleted); choose another --out or use --overwrite")
        self.rows: dict[int, dict] = {}
        if self.journal.exists():
            self._read_journal()
        self.output.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.journal, "a+", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._lock()
        if self._file.tell() == 0:
            header = {"flexform_sweep": SPEC_VERSION, "spec_id": spec.fingerprint, "spec": self.spec_dict}
            self._append(header)
        self._last_table = 0.0
        self._dirty = False

    def _lock(self) -> None:
        import fcntl

        try:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.close()
            raise ValueError(f"--out: another sweep is writing {self.output} (its journal is locked)") from None

    def _read_journal(self) -> None:
        text = self.journal.read_text(encoding="utf-8")
        lines = text.split("\n")
        good = 0  # characters of complete, parseable lines
        header = None
        for k, line in enumerate(lines[:-1]):  # the part after the last newline is incomplete
            try:
                item = json.loads(line)
            except json.JSONDecodeError:
                break
            if k == 0:
                header = item
            else:
                self.rows[int(item["sample_id"])] = item
            good += len(line) + 1
        if header is None or "spec" not in header:
            if not text.strip():
                self.journal.unlink()
                return
            raise ValueError(f"--out: {self.journal} is not a flexform sweep journal; choose another --out "
                             "or use --overwrite")
        diffs = _spec_differences(header["spec"], self.spec_dict)
        if diffs:
            raise ValueError(f"--out: {self.output} holds a different sweep (spec differs in: {', '.join(diffs)}); "
                             "rerun with the original settings to resume, or choose another --out, or --overwrite")
        if good < len(text):  # an interrupted write: drop the partial line so appends stay valid
            with open(self.journal, "r+", encoding="utf-8") as f:
                f.truncate(len(text[:good].encode("utf-8")))

    def _append(self, item: dict) -> None:
        self._file.write(json.dumps(item, allow_nan=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def add(self, row: dict) -> None:
        """Records a finished row (journal first, durable), then the table at most every TABLE_INTERVAL s."""
        self._append(row)
        self.rows[int(row["sample_id"])] = row
        self._dirty = True
        if time.monotonic() - self._last_table >= TABLE_INTERVAL:
            self.write_table()

    def frame(self):
        import pandas as pd

        columns = (["sample_id"] + [v.field for v in self.spec.vary] + list(OUTCOME_DEFAULTS)
                   + ["error", "seed", "wall_seconds", "worker", "spec_id", "run_id", "finished_at"])
        df = pd.DataFrame([self.rows[k] for k in sorted(self.rows)])
        if df.empty:
            df = pd.DataFrame(columns=columns)
        extra = [c for c in df.columns if c not in columns]
        return df[[c for c in columns if c in df.columns] + extra].reset_index(drop=True)

    def write_table(self) -> Path:
        """Rewrites the table atomically (temporary file, then os.replace)."""
        df = self.frame()
        tmp = self.output.with_name(f".{self.output.name}.{os.getpid()}.tmp")
        if self.format == "csv":
            df.to_csv(tmp, index=False)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(df, preserve_index=False)
            meta = dict(table.schema.metadata or {})
            meta[b"flexform_sweep"] = json.dumps({"spec_id": self.spec.fingerprint, "spec": self.spec_dict}).encode()
            pq.write_table(table.replace_schema_metadata(meta), tmp)
        os.replace(tmp, self.output)
        self._last_table = time.monotonic()
        self._dirty = False
        return self.output

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def read_table(path: str | Path):
    """A sweep table (Parquet or CSV) as a pandas DataFrame."""
    import pandas as pd

    path = Path(path)
    if path.suffix.lower() == ".csv":
        return pd.read_csv(path, keep_default_na=False, na_values=["nan", "NaN"])
    return pd.read_parquet(path)


# ---------------------------------------------------------------------------------------------
# Running on Dask.


@dataclasses.dataclass
class SweepReport:
    """What a call of ``run_sweep`` did."""

    output: Path
    total: int
    reused: int  # rows already on disk when the sweep started
    computed: int  # rows computed by this call
    failed: list  # sample ids whose task failed on the cluster (not written; a rerun retries them)
    run_id: str
    wall_seconds: float
    interrupted: bool = False

    @property
    def done(self) -> int:
        return self.reused + self.computed

    def to_dict(self) -> dict:
        return {"output": str(self.output), "total": self.total, "reused": self.reused, "computed": self.computed,
                "done": self.done, "failed": self.failed, "run_id": self.run_id,
                "wall_seconds": self.wall_seconds, "interrupted": self.interrupted}


@contextlib.contextmanager
def connect(workers: int | None = None, scheduler: str | None = None):
    """A Dask ``Client``: to ``scheduler`` (tcp://HOST:PORT) or to a new LocalCluster of ``workers``
    single-threaded worker processes (default: the number of CPUs). Closed on exit."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        client = Client(scheduler, timeout="10s")
        try:
            yield client
        finally:
            client.close()
        return
    workers = workers or os.cpu_count() or 1
    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    environ.update(THREAD_ENVIRONMENT)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ, **LOCAL_CLUSTER_CONFIG}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def run_sweep(spec: SweepSpec, output: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, overwrite: bool = False,
              on_row: Callable[[dict], None] | None = None) -> SweepReport:
    """Runs the samples of ``spec`` not yet in ``output`` on Dask and stores every row as it finishes.

    Everything that can be checked is checked before any worker starts (ranges, corner
    scenarios, the output's spec and lock). ``workers``: LocalCluster size (ignored with
    ``scheduler``). Interrupting (KeyboardInterrupt) keeps every finished row; the report then
    has ``interrupted=True``. Rerunning resumes.
    """
    if workers is not None:
        workers = _positive_int("--workers", workers)
    spec.validate()
    store = ResultStore(output, spec, overwrite=overwrite)
    run_id = uuid.uuid4().hex[:12]
    start = time.perf_counter()
    reused = len(store.rows)
    todo = [k for k in range(spec.total) if k not in store.rows]
    report = SweepReport(Path(output), spec.total, reused, 0, [], run_id, 0.0)
    try:
        if todo:
            with connect(workers, scheduler) as client:
                report.interrupted = _gather(client, spec, todo, store, report, progress, on_row)
    finally:
        try:
            store.write_table()
        finally:
            store.close()
    report.wall_seconds = time.perf_counter() - start
    return report


def _gather(client, spec, todo, store, report, progress, on_row) -> bool:
    from distributed import as_completed
    from tqdm import tqdm

    tasks = [spec.task(k) for k in todo]
    keys = [f"flexform-sample-{spec.fingerprint}-{k}-{report.run_id}" for k in todo]
    futures = client.map(run_sample, tasks, key=keys, pure=False)
    sample_of = {f.key: k for f, k in zip(futures, todo)}
    bar = tqdm(total=spec.total, initial=report.reused, unit="sample", desc="sweep", disable=not progress,
               dynamic_ncols=True)
    try:
        for future in as_completed(futures):
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker: leave the sample for a rerun
                k = sample_of[future.key]
                report.failed.append(k)
                bar.write(f"sample {k}: {type(exc).__name__}: {exc}")
                continue
            finally:
                future.release()
            row["run_id"] = report.run_id
            row["finished_at"] = time.time()
            store.add(row)
            report.computed += 1
            bar.update(1)
            if on_row is not None:
                on_row(row)
    except KeyboardInterrupt:
        client.cancel(futures)
        return True
    finally:
        bar.close()
    return False


# ---------------------------------------------------------------------------------------------
# Noise scaling: the final formation error against the camera noise level.


def noise_scaling(scenario: Scenario, stds: Sequence[float], *, seeds: Sequence[int] = (0,),
                  duration: float | None = None, threshold: float = DEFAULT_THRESHOLD):
    """Simulates ``scenario`` with camera noise at each std (and each noise seed), in this process.

    Returns a pandas DataFrame with one row per (std, seed): camera_noise, noise_seed and the
    outcome columns of ``outcome`` (``tail_formation_error`` is the steady-state error level).
    """
    import pandas as pd

    rows = []
    base = scenario.disturbances or dist.Disturbances()
    for std in stds:
        for seed in seeds:
            data = dict(base.to_dict(full=True), camera_noise=float(std), noise_seed=int(seed))
            sc = scenario.replace(disturbances=dist.Disturbances(**data))
            if duration is not None:
                sc = sc.replace(duration=duration)
            result = simulate_guarded(sc)
            rows.append({"camera_noise": float(std), "noise_seed": int(seed), **outcome(result, threshold)})
    return pd.DataFrame(rows)


def plot_noise_scaling(table, ax=None, error: str = "tail_formation_error"):
    """Log-log plot of the formation error against the camera noise std, one point per sample,
    the median per noise level, and a least-squares slope (1 = error proportional to noise).

    ``table``: a sweep table (or ``noise_scaling`` output) with ``camera_noise`` and ``error``
    columns; rows without noise are left out. Returns the matplotlib Axes.
    """
    import matplotlib.pyplot as plt

    df = table[(table["camera_noise"] > 0) & np.isfinite(table[error]) & (table[error] > 0)]
    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 4.0))
    ax.loglog(df["camera_noise"], df[error], "o", alpha=0.45, label="samples")
    med = df.groupby("camera_noise")[error].median()
    ax.loglog(med.index, med.values, "s-", color="k", label="median")
    if len(med) >= 2:
        slope, intercept = np.polyfit(np.log(med.index.values), np.log(med.values), 1)
        xs = np.geomspace(med.index.min(), med.index.max(), 20)
        ax.loglog(xs, np.exp(intercept) * xs**slope, "--", color="C3", label=f"fit: slope {slope:.2f}")
    ax.set_xlabel("camera noise std (m)")
    ax.set_ylabel({"tail_formation_error": "steady-state max |e_k| (time average, last 25 %)",
                   "final_formation_error": "final max |e_k|"}.get(error, error))
    ax.set_title("formation error vs camera noise")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return ax


def log_log_slope(table, error: str = "tail_formation_error") -> float:
    """Least-squares slope of log(median error) against log(noise std) over the noise levels."""
    df = table[(table["camera_noise"] > 0) & np.isfinite(table[error]) & (table[error] > 0)]
    med = df.groupby("camera_noise")[error].median()
    if len(med) < 2:
        raise ValueError("camera_noise: need at least two noise levels for a slope")
    return float(np.polyfit(np.log(med.index.values), np.log(med.values), 1)[0])
