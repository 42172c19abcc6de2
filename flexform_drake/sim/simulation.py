"""Simulating a formation scenario with Drake's Simulator, and the result it returns."""

from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import EventStatus

from flexform_drake.model import formation, kinematics
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.systems.lyapunov import LyapunovMonitor, lyapunov_value, virtual_end_effectors

# Integrator defaults, chosen by fidelity (benchmarks/bench_defaults.py, docs/performance.md): the
# cheapest setting that ends paper Cases 1-3, both methods, within 1e-6 rad of a tight reference
# with |U + sum W_i - U(0)| <= 1e-6 U(0), and still does at 2x and 4x looser accuracy (RK5's final
# deviation is not monotone in the accuracy). RK5 at 5e-7 (compiled twin): worst 7.6e-8 rad,
# 1.9e-7 U(0). Its steps are bounded by stability (|lambda| ~ 25 /s near rest: ~0.1 s), not by the
# accuracy, so tighter costs little (2e-7: +1 % evaluations). RK3 needs 2.5e-7 for the same margin
# (+19 % evaluations); radau3 misses the energy balance (1e-4 U(0) at 1e-6). So RK5 at every size
# (no size uses radau3 by default); a radau3 run asked for by name gets its most faithful setting.
RADAU_MAX_MANIPULATORS = 0
DEFAULT_ACCURACY = {"runge_kutta5": 5e-7, "runge_kutta3": 2.5e-7, "radau3": 1e-6}
FALLBACK_ACCURACY = 1e-6
# The monitor evaluates U at most this many times per run (evenly in simulated time).
MONITOR_CHECKS = 500
# Largest integrator step (s). RK5's steps stay near its stability bound (~0.1 s) on the paper cases,
# so this cap binds only on slower teams and implicit schemes.
DEFAULT_MAX_STEP = 2.0


def default_integrator(num_manipulators: int) -> str:
    """The integrator ``simulate`` uses when none is given."""
    return "radau3" if num_manipulators <= RADAU_MAX_MANIPULATORS else "runge_kutta5"


def default_accuracy(integrator: str) -> float:
    return DEFAULT_ACCURACY.get(integrator, FALLBACK_ACCURACY)
# Convergence thresholds reported in the summary (the paper's "desired shape reached").
CONVERGED_FORMATION_ERROR = 1e-6
CONVERGED_VELOCITY = 1e-6


@dataclasses.dataclass
class SimulationResult:
    """Time series of one run. Arrays are indexed [sample, manipulator, ...].

    Attributes:
        scenario: the Scenario simulated.
        times: (T,) s, one sample per integrator step. states: (T, N, 4) [q (rad), q̇ (rad/s)].
        dissipated: (T, N) J, each controller's dissipated energy W_i.
        monitor: "ok", the Lyapunov monitor's failure message, or "reported: <message>" when a
            rise was only reported (report-only mode under disturbances).
        max_U_rise: largest rise of U over its running minimum seen by the monitor (J).
        wall_seconds: wall time of ``AdvanceTo``. steps: integrator steps taken.
        derivative_evaluations: number of time-derivative evaluations.
    """

    scenario: Scenario
    times: np.ndarray
    states: np.ndarray
    dissipated: np.ndarray
    monitor: str
    max_U_rise: float
    wall_seconds: float
    steps: int
    derivative_evaluations: int
    integrator: str
    accuracy: float
    dense: object = None  # PiecewisePolynomial of the diagram's continuous state (dense output)
    state_slices: tuple = ()  # per manipulator: (plant state index, controller W index) in ``dense``

    def resample(self, num: int = 1000, times=None) -> "SimulationResult":
        """The same run at ``times`` (default: ``num`` uniform times), for plotting: integrator
        steps grow long once the arms settle. Uses the integrator's dense output where Drake
        provides it (explicit Runge-Kutta schemes), otherwise a cubic spline through the steps.
        """
        times = np.linspace(self.times[0], self.times[-1], num) if times is None else np.asarray(times, float)
        if self.dense is not None:
            x = self.dense.vector_values(times).T
            states = np.stack([x[:, i:i + 4] for i, _ in self.state_slices], axis=1)
            dissipated = np.stack([x[:, w] for _, w in self.state_slices], axis=1)
        else:
            from scipy.interpolate import CubicSpline

            keep = np.concatenate([[True], np.diff(self.times) > 0])
            states = CubicSpline(self.times[keep], self.states[keep], axis=0)(times)
            dissipated = CubicSpline(self.times[keep], self.dissipated[keep], axis=0)(times)
        return dataclasses.replace(self, times=times, states=states, dissipated=dissipated)

    @functools.cached_property
    def U(self) -> np.ndarray:
        """(T,) the Lyapunov function of eq. (29) at every sample (J)."""
        return np.array([lyapunov_value(self.scenario, row) for row in self.states])

    @property
    def energy_balance(self) -> np.ndarray:
        """(T,) U + Σ W_i: constant (= U(0)) by eq. (31), up to integration error (J)."""
        return self.U + self.dissipated.sum(axis=1)

    @property
    def q(self) -> np.ndarray:
        return self.states[:, :, :2]

    @property
    def v(self) -> np.ndarray:
        return self.states[:, :, 2:]

    def _end_effectors(self, states) -> np.ndarray:
        """(T, N, 2) x_end of the rows of ``states`` (T, N, 4)."""
        ms = self.scenario.manipulators
        return np.array([[kinematics.end_effector_position(m, s[:2]) for m, s in zip(ms, row)] for row in states])

    def _distance_errors(self, x) -> np.ndarray:
        lengths = np.stack([np.linalg.norm(x[:, i] - x[:, j], axis=1) for i, j in self.scenario.graph.edges], axis=1)
        return lengths - self.scenario.desired_lengths

    @property
    def x_end(self) -> np.ndarray:
        """(T, N, 2) actual end-effector positions (m)."""
        return self._end_effectors(self.states)

    @property
    def x_hat(self) -> np.ndarray:
        """(T, N, 2) virtual end-effector positions (m), eqs. (16)-(19)."""
        return np.array([virtual_end_effectors(self.scenario, row) for row in self.states])

    def formation_errors(self, virtual: bool = False) -> np.ndarray:
        """(T, p|E|) e = f_G(x) - f_G(x*) of the actual (or virtual) end-effectors, eq. (24)."""
        sc = self.scenario
        xs = self.x_hat if virtual else self.x_end
        return np.array([formation.formation_error(sc.method, x, sc.graph.edges, sc.target) for x in xs])

    def distance_errors(self) -> np.ndarray:
        """(T, |E|) ||x_i^end - x_j^end|| - d_k, the inner-distance errors of Fig. 6 (m)."""
        return self._distance_errors(self.x_end)

    def summary(self) -> dict:
        """Plain-data summary (JSON-serialisable)."""
        sc = self.scenario
        final = self.states[-1]
        final_x_end = self._end_effectors(final[None])[0]  # only the last sample: no full time series
        U_initial = lyapunov_value(sc, self.states[0])
        U_final = lyapunov_value(sc, final)
        max_e = float(np.max(np.abs(formation.formation_error(sc.method, final_x_end, sc.graph.edges, sc.target))))
        max_v = float(np.max(np.abs(final[:, 2:])))
        passive = [float(final[i, j]) for i, m in enumerate(self.scenario.manipulators) for j in m.passive_joints]
        converged = max_e < CONVERGED_FORMATION_ERROR and max_v < CONVERGED_VELOCITY
        return {
            "scenario": self.scenario.name,
            "method": self.scenario.method.value,
            "duration": float(self.times[-1]),
            "final_q": final[:, :2].tolist(),
            "final_x_end": final_x_end.tolist(),
            "final_x_hat": virtual_end_effectors(sc, final).tolist(),
            "max_formation_error": max_e,
            "max_distance_error": float(np.max(np.abs(self._distance_errors(final_x_end[None])[0]))),
            "max_final_velocity": max_v,
            "max_final_passive_angle": float(np.max(np.abs(passive))) if passive else 0.0,
            "converged": bool(converged and (self.monitor == "ok" or self.monitor.startswith("reported"))),
            "U_initial": float(U_initial),
            "U_final": float(U_final),
            "max_U_rise": float(self.max_U_rise),
            "monitor": self.monitor,
            "integrator": self.integrator,
            "accuracy": self.accuracy,
            "wall_seconds": self.wall_seconds,
            "steps": self.steps,
            "derivative_evaluations": self.derivative_evaluations,
        }


def simulate(scenario: Scenario, *, duration: float | None = None, accuracy: float | None = None,
             integrator: str | None = None, max_step: float = DEFAULT_MAX_STEP, monitor: bool = True,
             monitor_period: float | None = None, monitor_rtol: float | None = None,
             monitor_enforce: bool | None = None, build=build_formation_diagram, **build_kwargs) -> SimulationResult:
    """Runs ``scenario`` with an error-controlled integrator and returns the logged result.

    Args:
        scenario: what to simulate; its ``duration`` and ``accuracy`` are the defaults.
        integrator: a Drake integrator scheme name ("radau3", "runge_kutta5", "runge_kutta3", ...);
            default ``default_integrator(N)``. accuracy: default the scenario's, else the integrator's.
        max_step: largest integrator step (s).
        monitor: stop with a failure when U rises (LyapunovMonitor), checking U every
            ``monitor_period`` simulated seconds (default duration / MONITOR_CHECKS) with relative
            tolerance ``monitor_rtol`` (default: the accuracy). ``monitor_enforce``: stop on a rise
            (default), or only report it — the default when disturbances other than friction
            are on (noise, sampling, delay, saturation, model mismatch: U need not decrease).
        build: diagram factory with the signature of ``build_formation_diagram``; ``build_kwargs``
            are passed to it (e.g. ``implementation="python"``).

    Returns:
        SimulationResult. When the monitor stops the run, the result ends there and
        ``monitor`` holds the reason.
    """
    duration = scenario.duration if duration is None else float(duration)
    integrator = integrator or default_integrator(scenario.num_manipulators)
    if accuracy is None:
        accuracy = scenario.accuracy if scenario.accuracy is not None else default_accuracy(integrator)
    accuracy = float(accuracy)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: must be positive, got {duration!r}")
    if not (0 < accuracy < 1):
        raise ValueError(f"accuracy: must lie in (0, 1), got {accuracy!r}")
    handles = build(scenario, **build_kwargs)
    simulator = Simulator(handles.diagram)
    root = simulator.get_mutable_context()
    handles.set_initial_state(root)
    try:
        ResetIntegratorFromFlags(simulator, integrator, max_step)
    except RuntimeError:
        raise ValueError(f"integrator: unknown scheme {integrator!r} "
                         "(e.g. radau3, runge_kutta5, runge_kutta3)") from None
    simulator.get_mutable_integrator().set_target_accuracy(accuracy)
    if monitor_enforce is None:  # the disturbances the factory actually wired (None: the paper's loop)
        d = handles.disturbances
        monitor_enforce = d is None or d.only_dissipative
    watcher = None
    if monitor:
        period = duration / MONITOR_CHECKS if monitor_period is None else float(monitor_period)
        watcher = LyapunovMonitor(port=handles.lyapunov.GetOutputPort("U"),
                                  subcontext_of=handles.lyapunov.GetMyContextFromRoot,
                                  accuracy=accuracy, rtol=monitor_rtol, period=period, enforce=monitor_enforce)
        watcher.attach(simulator)
    simulator.Initialize()
    integ = simulator.get_mutable_integrator()
    # Drake's implicit integrators abort in StopDenseIntegration after a rejected first step
    # (RemoveFinalSegment on an empty trajectory), so dense output is used for explicit ones only.
    use_dense = integrator.startswith(("runge_kutta", "bogacki"))
    if use_dense:
        integ.StartDenseIntegration()
    start = time.perf_counter()
    verdict = "ok"
    try:
        simulator.AdvanceTo(duration)
    except RuntimeError:
        # Drake raises (rather than returning kEventHandlerFailed) when a monitor fails.
        if watcher is None or watcher.failure is None:
            raise
        verdict = watcher.failure
    wall = time.perf_counter() - start
    dense = integ.StopDenseIntegration() if use_dense else None
    if verdict == "ok" and watcher is not None:
        watcher.period = 0.0
        if watcher.check(root).severity() == EventStatus.Severity.kFailed:
            verdict = watcher.failure
        elif watcher.failure is not None:  # report-only mode
            verdict = f"reported: {watcher.failure}"
    logs = [lg.FindLog(root) for lg in handles.state_loggers]
    times = logs[0].sample_times()
    states = np.stack([lg.data().T for lg in logs], axis=1)
    dissipated = np.stack([lg.FindLog(root).data()[0] for lg in handles.dissipation_loggers], axis=1)
    return SimulationResult(scenario=scenario, times=times, states=states, dissipated=dissipated, monitor=verdict,
                            max_U_rise=watcher.max_rise if watcher else float("nan"), wall_seconds=wall,
                            steps=int(integ.get_num_steps_taken()),
                            derivative_evaluations=int(integ.get_num_derivative_evaluations()),
                            integrator=integrator, accuracy=accuracy, dense=dense,
                            state_slices=_state_slices(handles))


def _state_slices(handles) -> tuple:
    """Where each plant's state and each controller's W sit in the diagram's continuous state."""
    diagram = handles.diagram
    context = diagram.CreateDefaultContext()
    size = context.num_continuous_states()
    context.SetContinuousState(np.arange(size, dtype=float))
    slices = []
    for plant, controller in zip(handles.plants, handles.controllers):
        first = int(plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context))[0])
        w = int(controller.GetOutputPort("dissipated_energy").Eval(controller.GetMyContextFromRoot(context))[0])
        slices.append((first, w))
    return tuple(slices)
