"""The result of one simulation run: logged time series, the monitor's verdict, a JSON summary."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

from flexform_drake.model import formation, kinematics
from flexform_drake.model.state import StateLayout, positions, velocities
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim import trajectory
from flexform_drake.systems.lyapunov import MonitorVerdict, lyapunov_value, virtual_end_effectors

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
        monitor: the Lyapunov monitor's MonitorVerdict (``systems.lyapunov``): status ok, stopped,
            reported or diverged, which check tripped, when, by how much.
        max_U_rise: largest rise of U over its running minimum seen by the monitor (J).
        energy_drift: largest energy-balance error |U + Σ W_i - U(0)| seen by the monitor (J).
        wall_seconds: wall time of ``AdvanceTo``. steps: integrator steps taken.
        derivative_evaluations: number of time-derivative evaluations.
    """

    scenario: Scenario
    times: np.ndarray
    states: np.ndarray
    dissipated: np.ndarray
    monitor: MonitorVerdict
    max_U_rise: float
    wall_seconds: float
    steps: int
    derivative_evaluations: int
    integrator: str
    accuracy: float
    dense: object = None  # PiecewisePolynomial of the diagram's continuous state (dense output)
    state_slices: tuple = ()  # per manipulator: (plant state index, controller W index) in ``dense``
    energy_drift: float = float("nan")
    path: str = ""  # which path ran (sim.path): "discrete twin", "continuous twin" or "interpreted diagram"

    def resample(self, num: int = 1000, times=None) -> "SimulationResult":
        """The same run at ``times`` (default: ``num`` uniform times), for plotting: integrator
        steps grow long once the arms settle. Uses the integrator's dense output where Drake
        provides it (explicit Runge-Kutta schemes), otherwise a cubic spline through the steps.
        """
        times = np.linspace(self.times[0], self.times[-1], num) if times is None else np.asarray(times, float)
        if self.dense is not None:
            x = self.dense.vector_values(times).T
            layout = StateLayout(tuple(self.state_slices))
            states, dissipated = layout.states(x), layout.dissipated(x)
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
        return positions(self.states)

    @property
    def v(self) -> np.ndarray:
        return velocities(self.states)

    def _end_effectors(self, states) -> np.ndarray:
        """(T, N, 2) x_end of the rows of ``states`` (T, N, 4)."""
        ms = self.scenario.manipulators
        return np.array([[kinematics.end_effector_position(m, positions(s)) for m, s in zip(ms, row)]
                         for row in states])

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

    def save(self, path) -> Path:
        """Writes the run's time series to ``path``: .csv, .npz or .parquet, by suffix.

        Columns t, q, q̇, x_end and W per arm, U, e per edge (``sim.trajectory`` lists them with
        units); .npz and .parquet also keep the scenario and the run's scalars, so that
        ``SimulationResult.load(path)`` gives this result back. Parquet needs pyarrow (the ``sweep``
        extra); without it the call raises a one-line ModuleNotFoundError naming it.
        """
        return trajectory.write_result(self, path)

    @staticmethod
    def load(path) -> "SimulationResult":
        """The result saved by ``save`` at ``path`` (.npz or .parquet), ready for the figure functions."""
        return trajectory.read_result(path)

    def to_dataframe(self):
        """The table ``save`` writes, as a pandas DataFrame (needs pandas, the ``sweep`` extra)."""
        return trajectory.to_dataframe(self)

    def summary(self) -> dict:
        """Plain-data summary (JSON-serialisable)."""
        sc = self.scenario
        final = self.states[-1]
        final_x_end = self._end_effectors(final[None])[0]  # only the last sample: no full time series
        U_initial = lyapunov_value(sc, self.states[0])
        U_final = lyapunov_value(sc, final)
        max_e = float(np.max(np.abs(formation.formation_error(sc.method, final_x_end, sc.graph.edges, sc.target))))
        max_v = float(np.max(np.abs(velocities(final))))
        passive = [float(final[i, j]) for i, m in enumerate(self.scenario.manipulators) for j in m.passive_joints]
        converged = max_e < CONVERGED_FORMATION_ERROR and max_v < CONVERGED_VELOCITY
        return {
            "scenario": self.scenario.name,
            "method": self.scenario.method.value,
            "duration": float(self.times[-1]),
            "final_q": positions(final).tolist(),
            "final_x_end": final_x_end.tolist(),
            "final_x_hat": virtual_end_effectors(sc, final).tolist(),
            "max_formation_error": max_e,
            "max_distance_error": float(np.max(np.abs(self._distance_errors(final_x_end[None])[0]))),
            "max_final_velocity": max_v,
            "max_final_passive_angle": float(np.max(np.abs(passive))) if passive else 0.0,
            "converged": bool(converged and not self.monitor.stopped_run),
            "U_initial": float(U_initial),
            "U_final": float(U_final),
            "max_U_rise": float(self.max_U_rise),
            "energy_drift": float(self.energy_drift),
            "monitor": self.monitor.to_dict(),
            "path": self.path,
            "integrator": self.integrator,
            "accuracy": self.accuracy,
            "wall_seconds": self.wall_seconds,
            "steps": self.steps,
            "derivative_evaluations": self.derivative_evaluations,
        }
