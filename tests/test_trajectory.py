"""Trajectories out: SimulationResult.save / load / to_dataframe and ``flexform simulate --trajectory``."""

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from flexform_drake.cli import main
from flexform_drake.model import kinematics
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.scenario import scenario_differences
from flexform_drake.sim import trajectory
from flexform_drake.sim.result import SimulationResult
from flexform_drake.sim.simulation import simulate
from flexform_drake.systems.lyapunov import lyapunov_value

FLEXFORM = Path(sys.executable).with_name("flexform")


@pytest.fixture(scope="module")
def run():
    return simulate(paper_case(2), duration=3.0)


@pytest.fixture(scope="module")
def displacement_run():
    return simulate(paper_case(2, "displacement"), duration=1.0)


@pytest.mark.parametrize("suffix", [".npz", ".parquet"])
def test_a_saved_run_loads_back_bit_for_bit(run, tmp_path, suffix):
    path = run.save(tmp_path / f"run{suffix}")
    loaded = SimulationResult.load(path)
    assert scenario_differences(loaded.scenario, run.scenario) == []
    for name in ("times", "states", "dissipated"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(run, name))
    assert loaded.monitor == run.monitor
    assert loaded.summary() == run.summary()


def test_columns_are_named_per_arm_and_per_edge(run):
    names = trajectory.columns(run.scenario)
    assert names[:8] == ["t", "q_1_1", "q_1_2", "qdot_1_1", "qdot_1_2", "x_end_1_x", "x_end_1_y", "W_1"]
    assert names[4 * 7 + 1] == "U"
    assert names[-5:] == ["e_1", "e_2", "e_3", "e_4", "e_5"]
    assert list(run.to_dataframe().columns) == names


def test_displacement_errors_have_two_columns_per_edge(displacement_run):
    names = trajectory.columns(displacement_run.scenario)
    assert names[-2:] == ["e_5_x", "e_5_y"]
    np.testing.assert_array_equal(displacement_run.to_dataframe()[names[-10:]].to_numpy(),
                                  displacement_run.formation_errors())


def test_computed_columns_are_the_librarys_kinematics_and_U(run):
    frame = run.to_dataframe()
    k = len(run.times) // 2
    m3 = run.scenario.manipulators[2]
    np.testing.assert_array_equal(frame[["x_end_3_x", "x_end_3_y"]].to_numpy()[k],
                                  kinematics.end_effector_position(m3, run.states[k, 2, :2]))
    assert frame["U"].iloc[k] == lyapunov_value(run.scenario, run.states[k])
    np.testing.assert_array_equal(frame["W_4"].to_numpy(), run.dissipated[:, 3])
    assert frame.attrs["flexform"]["integrator"] == run.integrator


def test_csv_has_the_same_columns_and_exact_numbers(run, tmp_path):
    path = run.save(tmp_path / "run.csv")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == trajectory.columns(run.scenario)
    values = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(values, run.to_dataframe().to_numpy())


def test_load_refuses_csv_and_other_suffixes_in_one_line(run, tmp_path):
    with pytest.raises(ValueError, match=r"^path: expected a \.npz, \.parquet file, got '.*run\.csv'$"):
        SimulationResult.load(tmp_path / "run.csv")
    with pytest.raises(ValueError, match=r"^path: expected a \.csv, \.npz, \.parquet file"):
        run.save(tmp_path / "run.txt")


def test_load_names_a_missing_file_and_a_foreign_npz(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"^path: no such file"):
        SimulationResult.load(tmp_path / "none.npz")
    np.savez(tmp_path / "other.npz", t=np.arange(3.0))
    with pytest.raises(ValueError, match=r"holds no flexform metadata"):
        SimulationResult.load(tmp_path / "other.npz")


def test_parquet_without_pyarrow_is_one_line_naming_the_package(run, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow now raises ModuleNotFoundError
    with pytest.raises(ModuleNotFoundError, match=r"^parquet: needs the package 'pyarrow' \(pip install"):
        run.save(tmp_path / "run.parquet")
    assert not (tmp_path / "run.parquet").exists()


def test_a_loaded_run_replots(run, tmp_path):
    from flexform_drake.viz.figures import make_figures

    loaded = SimulationResult.load(run.save(tmp_path / "run.npz"))
    figures = make_figures(loaded, samples=None)
    U_line = figures["lyapunov"].axes[0].get_lines()[0]
    np.testing.assert_array_equal(U_line.get_ydata(), run.U)


# --- the CLI -------------------------------------------------------------------------------------


def test_cli_trajectory_writes_a_file_that_loads_back(tmp_path, capsys):
    path = tmp_path / "out" / "case2.npz"
    assert main(["simulate", "case2", "--duration", "2", "--no-figures", "--json", "--trajectory", str(path)]) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["trajectory"] == str(path)
    loaded = SimulationResult.load(path)
    assert loaded.times[-1] == 2.0 and loaded.summary()["max_formation_error"] == summary["max_formation_error"]


def test_cli_refuses_a_bad_trajectory_suffix_before_any_work(tmp_path, capsys):
    assert main(["simulate", "case2", "--no-figures", "--trajectory", str(tmp_path / "run.txt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("flexform simulate: error: --trajectory: expected a .csv or .npz or .parquet file")
    assert "\n" not in err
