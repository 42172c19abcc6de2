"""A fixed-step run of a formation diagram (or its twin), for tests that compare trajectories step by step."""

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

FIXED_STEP = 2e-3  # s, runge_kutta2 (fixed step in Drake)


def fixed_step_logs(handles, duration: float):
    """(times (T,), states (T, N, 4), dissipated (T, N)) of ``handles`` run with runge_kutta2 at FIXED_STEP."""
    simulator = Simulator(handles.diagram)
    root = simulator.get_mutable_context()
    handles.set_initial_state(root)
    ResetIntegratorFromFlags(simulator, "runge_kutta2", FIXED_STEP)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    logs = [lg.FindLog(root) for lg in handles.state_loggers]
    states = np.stack([lg.data().T for lg in logs], axis=1)
    dissipated = np.stack([lg.FindLog(root).data()[0] for lg in handles.dissipation_loggers], axis=1)
    return logs[0].sample_times(), states, dissipated
