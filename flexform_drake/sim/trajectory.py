"""A run's time series as one table, written to and read back from .csv, .npz and .parquet files.

Columns, in this order (manipulators and edges numbered from 1, as in the paper):

    t                      s      the sample times (the integrator's steps)
    q_<i>_1, q_<i>_2       rad    joint angles of manipulator i
    qdot_<i>_1, qdot_<i>_2 rad/s  joint velocities
    x_end_<i>_x, _y        m      end-effector position x_i^end, eq. (3)
    W_<i>                  J      controller i's dissipated energy W_i, eq. (31)
    U                      J      the Lyapunov function of eq. (29)
    e_<k>                  m²     distance method: formation error of edge k, eq. (24)
    e_<k>_x, e_<k>_y       m      displacement method: the two components of edge k's error

q, q̇ and W are the logged states; x_end, U and e are computed from them by the library's
kinematics (``model.kinematics``), Lyapunov function (``systems.lyapunov``) and formation error
(``model.formation``). A file also holds the scenario (its YAML text) and the run's scalars
(monitor verdict, integrator, accuracy, steps, ...), so that ``read_result`` gives back a
``SimulationResult`` equal to the saved one, bit for bit, which every figure function accepts.

.npz files hold one array per column plus ``metadata`` (a JSON string); .parquet files one column
per column and the same JSON under the schema metadata key ``flexform``; .csv files a header row and
``repr``-exact numbers, without the metadata (they are for other tools; ``read_result`` refuses them).
Parquet and ``to_dataframe`` need pyarrow and pandas (``pip install 'flexform-drake[sweep]'``).
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path

import numpy as np

from flexform_drake import checks
from flexform_drake.model.formation import Method

SUFFIXES = (".csv", ".npz", ".parquet")
READABLE_SUFFIXES = (".npz", ".parquet")
METADATA_KEY = "flexform"
FORMAT_VERSION = 1
# The SimulationResult fields kept in a file besides the scenario and the logged arrays.
SCALAR_FIELDS = ("max_U_rise", "energy_drift", "wall_seconds", "steps", "derivative_evaluations", "integrator",
                 "accuracy", "path")


def state_columns(num_manipulators: int) -> list[str]:
    """Names of the logged columns, per manipulator: q (2), q̇ (2); then W per manipulator."""
    arms = range(1, num_manipulators + 1)
    per_arm = [f"{name}_{i}_{j}" for i in arms for name in ("q", "qdot") for j in (1, 2)]
    return per_arm + [f"W_{i}" for i in arms]


def columns(scenario) -> list[str]:
    """Every column name of a run of ``scenario``, in table order (see the module docstring)."""
    n = scenario.num_manipulators
    names = ["t"]
    for i in range(1, n + 1):
        names += [f"q_{i}_1", f"q_{i}_2", f"qdot_{i}_1", f"qdot_{i}_2", f"x_end_{i}_x", f"x_end_{i}_y", f"W_{i}"]
    names.append("U")
    edges = range(1, scenario.graph.num_edges + 1)
    if scenario.method is Method.DISPLACEMENT:
        names += [f"e_{k}_{c}" for k in edges for c in ("x", "y")]
    else:
        names += [f"e_{k}" for k in edges]
    return names


def table(result) -> dict[str, np.ndarray]:
    """Column name -> (T,) float array, in ``columns`` order."""
    n = result.scenario.num_manipulators
    out = {"t": np.asarray(result.times, dtype=float)}
    x_end = result.x_end
    for i in range(n):
        a = i + 1
        out[f"q_{a}_1"], out[f"q_{a}_2"] = result.q[:, i, 0], result.q[:, i, 1]
        out[f"qdot_{a}_1"], out[f"qdot_{a}_2"] = result.v[:, i, 0], result.v[:, i, 1]
        out[f"x_end_{a}_x"], out[f"x_end_{a}_y"] = x_end[:, i, 0], x_end[:, i, 1]
        out[f"W_{a}"] = result.dissipated[:, i]
    out["U"] = np.asarray(result.U, dtype=float)
    errors = result.formation_errors()
    for name, column in zip(columns(result.scenario)[-errors.shape[1]:], errors.T, strict=True):
        out[name] = column
    return {name: np.ascontiguousarray(out[name], dtype=float) for name in columns(result.scenario)}


def metadata(result) -> dict:
    """The plain data a file keeps besides the columns: the scenario's YAML text, the verdict, the scalars."""
    from flexform_drake.scenario.files import dumps_scenario

    scalars = {name: getattr(result, name) for name in SCALAR_FIELDS if hasattr(result, name)}
    for name in ("steps", "derivative_evaluations"):
        scalars[name] = int(scalars[name])
    for name in ("max_U_rise", "energy_drift", "wall_seconds", "accuracy"):
        scalars[name] = float(scalars[name])
    verdict = result.monitor.to_dict() if hasattr(result.monitor, "to_dict") else {"message": str(result.monitor)}
    return {"format": FORMAT_VERSION, "scenario": dumps_scenario(result.scenario), "monitor": verdict, **scalars}


def _suffix(path, allowed) -> str:
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise checks.CheckTypeError(f"path: expected a file path, got {checks.show(path)}")
    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise ValueError(f"path: expected a {', '.join(allowed)} file, got {str(path)!r}")
    return suffix


def require(module: str, suffix: str):
    """``module`` imported, or a one-line ModuleNotFoundError naming it and the extra that provides it."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError:
        raise ModuleNotFoundError(f"{suffix}: needs the package {module!r} (pip install 'flexform-drake[sweep]')",
                                  name=module) from None


def check_writable_format(path) -> str:
    """The suffix of ``path`` if ``write_result`` can write it here (its package installed), else one line."""
    suffix = _suffix(path, SUFFIXES)
    if suffix == ".parquet":
        require("pyarrow", "parquet")
    return suffix


def write_result(result, path) -> Path:
    """Writes ``result``'s table to ``path`` in the format its suffix names (.csv, .npz or .parquet)."""
    suffix = check_writable_format(path)
    path = Path(path)
    data = table(result)
    meta = json.dumps(metadata(result))
    if suffix == ".npz":
        with open(path, "wb") as f:  # a file object: numpy would append .npz to a temporary name
            np.savez(f, metadata=np.array(meta), **data)
    elif suffix == ".parquet":
        pa = require("pyarrow", "parquet")
        import pyarrow.parquet as pq

        pq.write_table(pa.table(data).replace_schema_metadata({METADATA_KEY: meta}), path)
    else:
        names = list(data)
        rows = np.column_stack([data[name] for name in names])
        with open(path, "w", encoding="utf-8") as f:
            f.write(",".join(names) + "\n")
            for row in rows:
                f.write(",".join(repr(float(v)) for v in row) + "\n")
    return path


def to_dataframe(result):
    """``table(result)`` as a pandas DataFrame; ``attrs["flexform"]`` holds ``metadata(result)``."""
    pd = require("pandas", "to_dataframe")
    frame = pd.DataFrame(table(result))
    frame.attrs[METADATA_KEY] = metadata(result)
    return frame


def _read_columns(path: Path, suffix: str) -> tuple[dict, dict]:
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            data = {name: f[name] for name in f.files}
        meta = data.pop("metadata", None)
        text = None if meta is None else str(meta[()])
    else:
        require("pyarrow", "parquet")
        import pyarrow.parquet as pq

        tab = pq.read_table(path)
        raw = (tab.schema.metadata or {}).get(METADATA_KEY.encode())
        text = None if raw is None else raw.decode()
        data = {name: tab.column(name).to_numpy() for name in tab.column_names}
    if text is None:
        raise ValueError(f"path: {str(path)!r} holds no flexform metadata (not written by SimulationResult.save)")
    return data, json.loads(text)


def read_result(path):
    """The SimulationResult saved at ``path`` (.npz or .parquet): same scenario, times, states, W and scalars.

    The computed columns (x_end, U, e) are not read: the result computes them again from the states.
    """
    from flexform_drake.scenario.files import loads_scenario
    from flexform_drake.sim.result import SimulationResult
    from flexform_drake.systems.lyapunov import MonitorVerdict

    suffix = _suffix(path, READABLE_SUFFIXES)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"path: no such file {str(path)!r}")
    data, meta = _read_columns(path, suffix)
    scenario = loads_scenario(meta["scenario"], str(path))
    n = scenario.num_manipulators
    missing = [name for name in ["t", *state_columns(n)] if name not in data]
    if missing:
        raise ValueError(f"path: {str(path)!r} lacks the columns {', '.join(missing)}")
    states = np.stack([np.column_stack([data[f"{name}_{i}_{j}"] for name in ("q", "qdot") for j in (1, 2)])
                       for i in range(1, n + 1)], axis=1)
    dissipated = np.column_stack([data[f"W_{i}"] for i in range(1, n + 1)])
    return SimulationResult(scenario=scenario, times=np.asarray(data["t"], dtype=float), states=states,
                            dissipated=dissipated, monitor=MonitorVerdict(**meta["monitor"]),
                            **{name: meta[name] for name in SCALAR_FIELDS if name in meta})
