"""Monte Carlo sweeps over scenario variations, run on Dask distributed (or any Executor), resumable.

A sweep is a base Scenario, a list of varied fields with their ranges, a number of samples and a
seed (a ``SweepSpec``); ``run_sweep`` runs the samples not yet stored and writes one row per
sample to a Parquet/CSV table, its rows kept in an SQLite store next to it. Modules:

- ``fields``: the fields a sweep can vary and the ``FIELD=RANGE`` syntax (``parse_variation``);
- ``spec``: ``SweepSpec`` and the scenario of each sample (``sample_scenario``);
- ``outcome``: one sample on a worker (``run_sample``) and its row (``outcome``, settling, tail averages);
- ``store``: ``ResultStore`` (SQLite, lock, resume, export), ``read_table``;
- ``runner``: ``run_sweep``, ``SweepReport``, on an Executor of ``flexform_drake.executors``
  (``open_executor``: Dask, process pool or serial; re-exported here);
- ``noise``: ``noise_scaling``, ``plot_noise_scaling``, ``log_log_slope``.
"""

from flexform_drake.executors import (
    DEFAULT_CONNECT_TIMEOUT,
    LOCAL_CLUSTER_CONFIG,
    SerialExecutor,
    dask_client,
    open_executor,
)
from flexform_drake.sweep.fields import FIELDS, FieldInfo, Variation, parse_variation
from flexform_drake.sweep.noise import log_log_slope, noise_scaling, plot_noise_scaling
from flexform_drake.sweep.outcome import (
    OUTCOME_DEFAULTS,
    max_formation_errors,
    outcome,
    run_sample,
    settling_time,
    simulate_guarded,
    tail_average,
)
from flexform_drake.sweep.runner import SweepReport, run_sweep
from flexform_drake.sweep.spec import (
    DEFAULT_SAMPLES,
    DEFAULT_THRESHOLD,
    SampleTask,
    SweepSpec,
    perturb_q0,
    sample_scenario,
)
from flexform_drake.sweep.store import ResultStore, database_path, read_table, stored_rows

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT", "DEFAULT_SAMPLES", "DEFAULT_THRESHOLD", "FIELDS",
    "LOCAL_CLUSTER_CONFIG", "OUTCOME_DEFAULTS", "FieldInfo", "ResultStore", "SampleTask", "SerialExecutor",
    "SweepReport", "SweepSpec", "Variation", "dask_client", "database_path",
    "log_log_slope", "max_formation_errors", "noise_scaling", "open_executor",
    "outcome", "parse_variation", "perturb_q0", "plot_noise_scaling", "read_table", "run_sample", "run_sweep",
    "sample_scenario", "settling_time", "simulate_guarded", "stored_rows", "tail_average",
]
