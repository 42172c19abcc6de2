"""Sweeps: range syntax, deterministic samples, bad specs failing before any worker starts, a real
LocalCluster run checked row by row, resuming after an interruption, and the stored results."""

import contextlib
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flexform_drake import checks, sweep
from flexform_drake.cli import main
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.paper import paper_case

FLEXFORM = [str(Path(sys.executable).with_name("flexform"))]


@pytest.fixture
def no_cluster(monkeypatch):
    """Fails the test if anything creates a Dask Client or LocalCluster."""
    import distributed

    created = []

    def refuse(kind):
        def init(self, *args, **kwargs):
            created.append(kind)
            raise AssertionError(f"a {kind} was created")
        return init

    monkeypatch.setattr(distributed.Client, "__init__", refuse("Client"))
    monkeypatch.setattr(distributed.LocalCluster, "__init__", refuse("LocalCluster"))
    return created


# --- Ranges ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, kind, lo, hi, values", [
    ("k_s=0.2:0.8", "uniform", 0.2, 0.8, ()),
    ("camera_noise=1e-4:1e-2:log", "loguniform", 1e-4, 1e-2, ()),
    ("k_d=0.3,0.6, 0.9", "list", None, None, (0.3, 0.6, 0.9)),
    ("k_d=0.5", "list", None, None, (0.5,)),
    ("q0_perturbation=0:1:3", "list", None, None, (0.0, 0.5, 1.0)),
    ("camera_noise=1e-4:1e-2:3:log", "list", None, None, (1e-4, 1e-3, 1e-2)),
    ("team_size=4:64", "uniform", 4, 64, ()),
    ("team_size=4:16:3", "list", None, None, (4, 10, 16)),
])
def test_range_syntax(text, kind, lo, hi, values):
    v = sweep.parse_variation(text)
    assert (v.kind, v.lo, v.hi) == (kind, lo, hi)
    np.testing.assert_allclose(v.values, values)
    assert sweep.parse_variation(f"{v.field}={v.text}") == v  # the canonical text parses back


def test_team_size_draws_integers_in_the_closed_range():
    spec = sweep.SweepSpec(paper_case(2), ["team_size=4:6"], samples=60, seed=1)
    drawn = {spec.sample_values(k)["team_size"] for k in range(60)}
    assert drawn == {4, 5, 6} and all(isinstance(x, int) for x in drawn)


def test_samples_are_deterministic_and_grid_ordered():
    args = (paper_case(2), ["q0_perturbation=0:0.5", "k_d=0.3,0.6", "k_s=0.4,0.5,0.6"])
    spec = sweep.SweepSpec(*args, samples=3, seed=5)
    assert spec.total == 3 * 2 * 3
    again = sweep.SweepSpec(*args, samples=3, seed=5)
    other = sweep.SweepSpec(*args, samples=3, seed=6)
    values = [spec.sample_values(k) for k in range(spec.total)]
    assert values == [again.sample_values(k) for k in range(spec.total)]
    assert spec.fingerprint == again.fingerprint != other.fingerprint
    assert [v["q0_perturbation"] for v in values] != [other.sample_values(k)["q0_perturbation"]
                                                      for k in range(spec.total)]
    # samples run fastest, then the last grid field: (k_d, k_s) = (0.3, 0.4) x3, (0.3, 0.5) x3, ...
    assert [(v["k_d"], v["k_s"]) for v in values[:7]] == [(0.3, 0.4)] * 3 + [(0.3, 0.5)] * 3 + [(0.3, 0.6)]
    assert values[-1]["k_d"] == 0.6 and values[-1]["k_s"] == 0.6
    radii = [v["q0_perturbation"] for v in values]
    assert len(set(radii)) == len(radii) and 0 <= min(radii) and max(radii) <= 0.5


def test_a_sample_scenario_has_its_values():
    base = paper_case(2, disturbances=Disturbances(viscous_friction=0.01))
    values = {"q0_perturbation": 0.3, "k_s": 0.7, "camera_noise": 1e-3}
    sc = sweep.sample_scenario(base, values, seed=42)
    dq = np.concatenate([m.q0 - b.q0 for m, b in zip(sc.manipulators, base.manipulators)])
    assert np.linalg.norm(dq) == pytest.approx(0.3, rel=1e-12)
    np.testing.assert_array_equal(sc.k_s, 0.7)
    assert sc.disturbances.camera_noise == 1e-3 and sc.disturbances.viscous_friction == 0.01
    again = sweep.sample_scenario(base, values, seed=42)
    assert again.disturbances == sc.disturbances
    np.testing.assert_array_equal(again.initial_state, sc.initial_state)
    assert sweep.sample_scenario(base, values, seed=43).disturbances.noise_seed != sc.disturbances.noise_seed


def test_team_size_builds_a_strip_with_the_bases_share_of_underactuated_arms():
    sc = sweep.sample_scenario(paper_case(2, k_d=0.6), {"team_size": 8}, seed=3)
    assert sc.num_manipulators == 8 and sc.num_underactuated == 4
    np.testing.assert_array_equal(sc.k_d, 0.6)


def test_scenario_and_tasks_pickle():
    base = paper_case(3, disturbances=Disturbances(camera_noise=1e-3, torque_limit=2.0))
    spec = sweep.SweepSpec(base, ["k_s=0.2:0.8"], samples=2)
    task = pickle.loads(pickle.dumps(spec.task(1)))
    assert (task.sample_id, task.seed, task.values) == (1, spec.sample_seed(1), spec.sample_values(1))
    assert task.scenario.disturbances == base.disturbances
    np.testing.assert_array_equal(task.scenario.x_star, base.x_star)


# --- Bad specs fail at once -------------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["--vary", "k_q=0:1"], "--vary: 'k_q=0:1': unknown field 'k_q' (did you mean 'k_s'?)"),
    (["--vary", "q0_perturbation=0.5:0.1"], "--vary: 'q0_perturbation=0.5:0.1': empty range: hi 0.1 < lo 0.5"),
    (["--vary", "k_s="], "--vary: 'k_s=': empty range"),
    (["--vary", "k_s=0.1:0.5", "--samples", "0"], "--samples: must be at least 1, got 0"),
    (["--vary", "k_s=0.1:0.5", "--samples", "-3"], "--samples: must be at least 1, got -3"),
    (["--vary", "k_s=a:b"], "--vary: 'k_s=a:b': k_s: expected a number, got 'a'"),
    (["--vary", "k_s=0.1:0.5:2:3"], "--vary: 'k_s=0.1:0.5:2:3': malformed range"),
    (["--vary", "k_d=0.3,,0.5"], "--vary: 'k_d=0.3,,0.5': malformed list"),
    (["--vary", "k_s"], "--vary: 'k_s': expected FIELD=RANGE"),
    (["--vary", "team_size=2:8"], "--vary: 'team_size=2:8': team_size: must be >= 3, got 2"),
    (["--vary", "team_size=4.5:8"], "--vary: 'team_size=4.5:8': team_size: expected an integer, got '4.5'"),
    (["--vary", "camera_noise=0:1e-2:log"], "--vary: 'camera_noise=0:1e-2:log': a log range needs lo > 0"),
    (["--vary", "k_s=0.1:0.5", "--vary", "k_s=1"], "--vary: field(s) given more than once: k_s"),
    (["--vary", "camera_delay=0.1,0.2"], "--vary: the sample with camera_delay=0.1 is invalid: camera_delay: "
                                         "needs camera_rate"),
    ([], "--vary: give at least one FIELD=RANGE"),
    (["--vary", "k_s=0.1:0.5", "--workers", "0"], "--workers: must be at least 1, got 0"),
    (["--vary", "k_s=0.1:0.5", "--integrator", "bogus"], "--integrator: unknown choice 'bogus'"),
    (["--vary", "k_s=0.1:0.5", "--integrator", "runge_kuta3"], "--integrator: unknown choice 'runge_kuta3' (did you "
                                                               "mean 'runge_kutta3'?)"),
    (["--vary", "k_s=0.1:0.5", "--integrator", "explicit_euler"], "--integrator: 'explicit_euler' is fixed-step"),
    (["--vary", "k_s=0.1:0.5", "--scheduler", "http://127.0.0.1:8786"], "--scheduler: unsupported scheme 'http'"),
    (["--vary", "k_s=0.1:0.5", "--scheduler", "tcp://127.0.0.1"], "--scheduler: expected tcp://HOST:PORT with a "
                                                                  "port in 1..65535"),
    (["--vary", "k_s=0.1:0.5", "--connect-timeout", "0"], "--connect-timeout: must be positive, got 0"),
    (["--vary", "k_s=0.1:0.5", "--connect-timeout", "nan"], "--connect-timeout: must be finite, got nan"),
    (["--vary", "q0_perturbation=0:1:100000000"], "--vary: 'q0_perturbation=0:1:100000000': a list has at most 10000 "
                                                  "values"),
    (["--vary", "k_s=0.1:0.5", "--samples", "2000000"], "--samples: must be at most 1000000, got 2000000"),
    (["--vary", "k_d=1:2:5000", "--samples", "1000"], "--samples: the sweep would have 5000000 samples"),
    (["--vary", "k_s=0.1:0.5", "--duration", "1e308"], "--duration: must be at most MAX_DURATION = 10000 s"),
])
def test_bad_arguments_fail_at_once_and_change_nothing(argv, message, tmp_path, finished_sweep, capsys, no_cluster):
    """One line, exit 2, no cluster, no file written; an existing sweep's files stay byte-identical, with and
    without --overwrite."""
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    code = main(["sweep", "case2", "--out", str(fresh / "s.parquet")] + argv)
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"flexform sweep: error: {message}"), err
    assert err.count("\n") == 1
    assert list(fresh.iterdir()) == []  # nothing written
    (tmp_path / "old").mkdir()
    out = _copy_finished(finished_sweep, tmp_path / "old")
    before = _snapshot(tmp_path / "old")
    for extra in ([], ["--overwrite"]):
        assert main(["sweep", "case2", "--out", str(out)] + argv + extra) == 2
        assert capsys.readouterr().err == err
        assert _snapshot(tmp_path / "old") == before
    assert no_cluster == []


def test_resuming_with_a_different_spec_is_refused(tmp_path, capsys, no_cluster):
    out = tmp_path / "s.csv"
    with sweep.ResultStore(out, sweep.SweepSpec(paper_case(2), ["k_s=0.2:0.8"], samples=4)) as store:
        store.begin_run()
    code = main(["sweep", "case2", "--vary", "k_s=0.2:0.8", "--samples", "5", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert "holds a different sweep (spec differs in: samples, total)" in err and err.count("\n") == 1
    code = main(["sweep", "case2", "--vary", "k_s=0.2:0.9", "--samples", "4", "--out", str(out)])
    assert "spec differs in: vary.k_s" in capsys.readouterr().err and code == 2
    assert no_cluster == []


def test_an_output_not_written_by_a_sweep_is_not_touched(tmp_path, capsys, no_cluster):
    out = tmp_path / "mine.csv"
    out.write_text("precious\n")
    assert main(["sweep", "case2", "--vary", "k_s=0.2:0.8", "--out", str(out)]) == 2
    assert "exists but has no mine.csv.sweep.sqlite" in capsys.readouterr().err
    assert out.read_text() == "precious\n"


# --- Storage ---------------------------------------------------------------------------------------------


def _row(k, **extra):
    row = {"sample_id": k, "k_s": 0.5, **sweep.OUTCOME_DEFAULTS, "converged": True, "final_formation_error": 1e-5 * k,
           "error": "", "seed": 7, "run_id": "r"}
    return {**row, **extra}


def test_store_keeps_every_committed_row_and_exports_the_table(tmp_path):
    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.2:0.8"], samples=6)
    out = tmp_path / "s.parquet"
    with sweep.ResultStore(out, spec) as store:
        for k in (0, 3, 4):
            store.add(_row(k))
    assert not out.exists()  # the table is exported by write_table (run_sweep: at the end of a run)
    assert sorted(sweep.stored_rows(out)) == [0, 3, 4]
    with sweep.ResultStore(out, spec) as store:
        assert sorted(store.rows) == [0, 3, 4] and store.malformed == []
        store.add(_row(5))
        store.write_table()
    table = sweep.read_table(out)
    assert table["sample_id"].tolist() == [0, 3, 4, 5]
    assert json.loads(__import__("pyarrow.parquet").parquet.read_schema(out).metadata[b"flexform_sweep"])[
        "spec_id"] == spec.fingerprint
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.parquet", "s.parquet.sweep.sqlite"]  # no temporaries


class _InterruptAfterExecute:
    """A sqlite3 connection whose execute delivers SIGINT to this process right after it ran."""

    def __init__(self, db):
        self._db = db

    def execute(self, *args):
        result = self._db.execute(*args)
        os.kill(os.getpid(), signal.SIGINT)
        return result

    def __getattr__(self, name):
        return getattr(self._db, name)


def test_a_ctrl_c_while_a_row_is_stored_keeps_the_store_and_the_table_in_step(tmp_path):
    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.2:0.8"], samples=4)
    out = tmp_path / "s.csv"
    with sweep.ResultStore(out, spec) as store:
        store.add(_row(0))
        store._db = _InterruptAfterExecute(store._db)
        with pytest.raises(KeyboardInterrupt):
            store.add(_row(1))
        store._db = store._db._db
        assert sorted(store.rows) == [0, 1]  # the interrupt came after the row was in both
        store.write_table()
    assert sorted(sweep.read_table(out)["sample_id"]) == sorted(sweep.stored_rows(out)) == [0, 1]


def test_malformed_stored_rows_are_skipped_with_their_sample_id(tmp_path):
    import sqlite3

    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.2:0.8"], samples=8)
    out = tmp_path / "s.csv"
    with sweep.ResultStore(out, spec) as store:
        for k in range(6):
            store.add(_row(k))
    db = sqlite3.connect(sweep.database_path(out))
    with db:  # edited by hand
        db.execute("UPDATE samples SET row = ? WHERE sample_id = 1", ('{"note": "edited by hand"}',))
        db.execute("UPDATE samples SET row = ? WHERE sample_id = 2", ('{"sample_id": 2, "k_s": 0.5, "conv',))
        db.execute("UPDATE samples SET row = ? WHERE sample_id = 3", (json.dumps(_row(3, converged="yes")),))
        db.execute("UPDATE samples SET row = ? WHERE sample_id = 4", (json.dumps(_row(9)),))
        db.execute("INSERT INTO samples VALUES (100, ?)", (json.dumps(_row(100)),))
    db.close()
    with sweep.ResultStore(out, spec) as store:
        assert sorted(store.rows) == [0, 5]
        assert [k for k, _ in store.malformed] == [1, 2, 3, 4, 100]
        why = dict(store.malformed)
        assert why[1] == "its sample_id None differs from its key 1" and why[2].startswith("not JSON")
        assert why[3] == "column 'converged' holds 'yes'" and why[100] == "sample_id 100 lies outside [0, 8)"
        line = store.describe_malformed()
        assert "skipped 5 malformed stored row(s)" in line and "sample_id 1:" in line and "\n" not in line
        store.add(_row(1))  # a recomputed row replaces the malformed one
    with sweep.ResultStore(out, spec) as store:
        assert sorted(store.rows) == [0, 1, 5]


def test_a_resume_recomputes_malformed_rows_and_says_where_they_were(tmp_path):
    """The whole run_sweep path on a SerialExecutor (no cluster): fresh run, a hand-edited row, a resume."""
    import sqlite3

    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.4:0.6"], samples=3, duration=1.0)
    out = tmp_path / "s.csv"
    with sweep.open_executor(kind="serial") as pool:
        first = sweep.run_sweep(spec, out, executor=pool, progress=False)
        assert (first.computed, first.notices) == (3, [])
        db = sqlite3.connect(sweep.database_path(out))
        with db:
            db.execute("UPDATE samples SET row = ? WHERE sample_id = 1", ('{"note": "edited by hand"}',))
        db.close()
        again = sweep.run_sweep(spec, out, executor=pool, progress=False)
    assert (again.reused, again.computed) == (2, 1)
    assert len(again.notices) == 1 and "sample_id 1: its sample_id None differs from its key 1" in again.notices[0]
    table = sweep.read_table(out)
    assert table["sample_id"].tolist() == [0, 1, 2]
    assert table.loc[1, "run_id"] == again.run_id and table.loc[0, "run_id"] == first.run_id
    assert table.loc[1, "final_formation_error"] == pytest.approx(
        sweep.run_sample(spec.task(1))["final_formation_error"], rel=1e-12)


def test_a_second_sweep_on_the_same_output_is_refused(tmp_path):
    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.2:0.8"], samples=2)
    first = sweep.ResultStore(tmp_path / "s.csv", spec)
    try:
        with pytest.raises(ValueError, match="another sweep is writing"):
            sweep.ResultStore(tmp_path / "s.csv", spec)
    finally:
        first.close()


def test_settling_time_and_tail_average():
    t = np.linspace(0, 10, 11)
    e = np.array([5, 4, 3, 2e-3, 5e-4, 2e-3, 9e-4, 8e-4, 5e-4, 1e-4, 1e-5])
    assert sweep.settling_time(t, e, 1e-3) == 6.0  # 2e-3 at t = 5 is the last excursion
    assert np.isnan(sweep.settling_time(t, np.r_[e[:-1], 2e-3], 1e-3))
    assert sweep.settling_time(t, np.full(11, 1e-6), 1e-3) == 0.0
    assert sweep.tail_average(t, np.ones(11) * 3.0) == pytest.approx(3.0)
    assert sweep.tail_average(t, t, fraction=0.2) == pytest.approx(9.0)


def test_only_a_divergence_stops_a_sample_and_counts_as_diverged():
    """An over-estimated spring (f_K = +0.1) diverges (docs/sweep.md); camera noise makes U rise, which the
    monitor reports without stopping the run or calling it a divergence."""
    bad, noisy = (sweep.run_sample(sweep.SweepSpec(paper_case(2), [vary], samples=1, duration=20.0).task(0))
                  for vary in ("stiffness_mismatch=0.1", "camera_noise=0.01"))
    assert bad["diverged"] and not bad["converged"] and bad["monitor"].startswith("diverged: ")
    assert bad["simulated_time"] < 20.0 and np.isnan(bad["settling_time"])
    assert bad["max_U_rise"] > 100 * bad["U_initial"]  # the monitor's divergence bound, DIVERGENCE_FACTOR = 100
    assert noisy["monitor"].startswith("reported: ") and not noisy["diverged"]
    assert noisy["simulated_time"] == 20.0 and noisy["error"] == ""


# --- On a real LocalCluster ----------------------------------------------------------------------------


@pytest.mark.slow
def test_sweep_on_a_local_cluster_of_two_workers(tmp_path):
    """8 samples of Case 2 (30 s) through the default path: a new LocalCluster with 2 workers."""
    spec = sweep.SweepSpec(paper_case(2), ["q0_perturbation=0:0.2", "k_d=0.4,0.6"], samples=4, seed=3,
                           duration=30.0)
    out = tmp_path / "case2.parquet"
    report = sweep.run_sweep(spec, out, workers=2, progress=False)
    assert (report.total, report.reused, report.computed, report.failed, report.interrupted) == (8, 0, 8, [], False)
    table = sweep.read_table(out)
    assert table["sample_id"].tolist() == list(range(8))
    for column in ("q0_perturbation", "k_d", "converged", "initial_formation_error", "final_formation_error",
                   "settling_time", "max_U_rise", "monitor", "wall_seconds", "seed", "error"):
        assert column in table.columns
    for _, row in table.iterrows():
        assert row["q0_perturbation"] == spec.sample_values(row["sample_id"])["q0_perturbation"]
        assert row["k_d"] == spec.sample_values(row["sample_id"])["k_d"]
    assert (table["error"] == "").all() and not table["diverged"].any()
    # The flags follow from the numbers: converged = final max|e| and max|q̇| below the threshold.
    below = (table["final_formation_error"] < spec.threshold) & (table["final_velocity"] < spec.threshold)
    assert (table["converged"] == below).all()
    assert (table["settling_time"].isna() == ~below).all()
    assert ((table["settling_time"][below] > 0) & (table["settling_time"][below] <= 30.0)).all()
    assert table.loc[table["k_d"] == 0.4, "converged"].all()
    assert (table["final_formation_error"] < 1e-3 * table["initial_formation_error"]).all()
    assert (table["monitor"] == "ok").all() and (table["max_U_rise"] <= 1e-2 * table["U_initial"]).all()
    assert (table["U_final"] < 1e-6 * table["U_initial"]).all()
    assert (table["simulated_time"] == 30.0).all() and (table["wall_seconds"] > 0).all()
    # k_D = 0.6 over-damps Case 2: its runs settle later than with k_D = 0.4, as the slowest eigenvalue
    # of the linearization at S_W predicts (a check of the sweep against an independent computation).
    from flexform_drake.analysis import stability

    slowest = {kd: stability.analyse(paper_case(2, k_d=kd)).max_real_nonzero for kd in (0.4, 0.6)}
    assert slowest[0.6] > slowest[0.4]
    final = table.groupby("k_d")["final_formation_error"].median()
    assert final[0.6] > final[0.4]
    # Two worker processes shared the work, one thread each.
    assert table["worker"].nunique() == 2
    # A worker computed what this process computes for the same sample.
    again = sweep.run_sample(spec.task(5))
    assert again["final_formation_error"] == pytest.approx(table.loc[5, "final_formation_error"], rel=1e-9)
    # Rerunning finds everything done: nothing is computed twice.
    assert sweep.run_sweep(spec, out, workers=2, progress=False).computed == 0


HOLD_SAMPLES = """
import importlib
import time

_outcome = importlib.import_module("flexform_drake.sweep.outcome")  # (the package names a function outcome)
_runner = importlib.import_module("flexform_drake.sweep.runner")

_run_sample = _outcome.run_sample


def run_sample(task):
    while task.sample_id >= 3:  # held until the process is stopped
        time.sleep(1.0)
    return _run_sample(task)


_outcome.run_sample = _runner.run_sample = run_sample
"""


@pytest.mark.slow
@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill-overwrite"])
def test_interrupted_sweep_resumes_without_recomputing(tmp_path, how, finished_sweep):
    """Ctrl-C in a fresh sweep; kill -9 in an --overwrite run over an older sweep of another spec (whose
    table stays byte-identical until the new one is exported). Rerunning the same command resumes."""
    out = tmp_path / "resume.csv"
    cmd = FLEXFORM + ["sweep", "case2", "--vary", "q0_perturbation=0:0.3", "--samples", "16", "--duration", "10",
                      "--workers", "2", "--out", str(out), "--quiet", "--json"]
    old_table = None
    if how == signal.SIGKILL:
        import shutil

        shutil.copy(finished_sweep / "a.csv", out)
        shutil.copy(finished_sweep / "a.csv.sweep.sqlite", sweep.database_path(out))
        old_table, old_ids = out.read_bytes(), set(sweep.stored_rows(out))
        assert old_ids == {0}
        cmd.append("--overwrite")
    env = dict(os.environ, MPLBACKEND="Agg")
    # The interrupted run computes samples 0-2 and holds every later one until it is stopped (a
    # sitecustomize of the test's, loaded by the command and by its Dask workers): the signal comes
    # mid-sweep however fast the machine is.
    hold = tmp_path / "hold"
    hold.mkdir()
    (hold / "sitecustomize.py").write_text(HOLD_SAMPLES)
    held = dict(env, PYTHONPATH=os.pathsep.join([str(hold), *filter(None, [env.get("PYTHONPATH")])]))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=held,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(sweep.stored_rows(out)) < 3:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.1)
        proc.send_signal(how)
        _, err = proc.communicate(timeout=60)
    finally:
        with contextlib.suppress(ProcessLookupError):  # the held workers too, whatever the signal left
            os.killpg(proc.pid, signal.SIGKILL)
    if how == signal.SIGINT:
        assert proc.returncode == 130 and "rerun the same command to resume" in err
    else:
        assert proc.returncode == -signal.SIGKILL
    kept = sweep.stored_rows(out)
    assert sorted(kept) == [0, 1, 2]
    first_run = {r["run_id"] for r in kept.values()}
    assert len(first_run) == 1
    if old_table is None:  # Ctrl-C exported the table of the rows kept
        assert sorted(sweep.read_table(out)["sample_id"]) == sorted(kept)
    else:  # the old results are replaced as a whole, never mixed with the new ones
        assert out.read_bytes() == old_table
        assert "q0_perturbation" in kept[min(kept)] and all("k_s" not in r for r in kept.values())
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert (report["reused"], report["computed"], report["total"]) == (len(kept), 16 - len(kept), 16)
    table = sweep.read_table(out)
    assert sorted(table["sample_id"]) == list(range(16))  # none lost, none twice
    second = table[table["run_id"] == report["run_id"]]
    assert len(second) == 16 - len(kept) and set(second["sample_id"]).isdisjoint(kept)
    for k, row in kept.items():  # the rows kept at the interruption are the ones in the table
        stored = table[table["sample_id"] == k].iloc[0]
        assert stored["run_id"] in first_run and stored["finished_at"] == pytest.approx(row["finished_at"])
        assert stored["final_formation_error"] == pytest.approx(row["final_formation_error"], rel=1e-12)
    assert sorted(sweep.stored_rows(out)) == list(range(16))


@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster (2 workers) shared by the tests that connect with --scheduler."""
    import logging

    from distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                     silence_logs=logging.ERROR)
    yield c
    c.close()


@pytest.mark.slow
def test_noise_sweep_on_an_existing_scheduler_writes_the_log_log_plot(tmp_path, cluster, capsys):
    """``--scheduler`` (the code path for a user's own cluster): a camera-noise sweep near S_W and its plot."""
    from flexform_drake.analysis import stability
    from flexform_drake.scenario.files import save_scenario
    from flexform_drake.sim.simulation import simulate

    sc = paper_case(2)
    eq = stability.polish_equilibrium(sc, simulate(sc).states[-1])
    at_rest = sc.replace(name="case2-at-rest",
                         manipulators=tuple(m.replace(q0=e[:2]) for m, e in zip(sc.manipulators, eq)))
    path = save_scenario(at_rest, tmp_path / "case2-at-rest.yaml")
    out = tmp_path / "noise.csv"
    code = main(["sweep", str(path), "--vary", "camera_noise=1e-4:1e-2:3:log", "--samples", "2", "--duration", "5",
                 "--scheduler", cluster.scheduler_address, "--out", str(out), "--plot", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["computed"] == 6
    assert report["figures"] == [str(tmp_path / "noise_noise.png")] and Path(report["figures"][0]).stat().st_size
    table = sweep.read_table(out)
    median = table.groupby("camera_noise")["tail_formation_error"].median()
    assert np.all(np.diff(median.to_numpy()) > 0)
    assert 0.8 < sweep.log_log_slope(table) < 1.2


def test_a_team_size_sample_runs_a_strip():
    spec = sweep.SweepSpec(paper_case(2), ["team_size=4,5"], samples=1, duration=5.0)
    rows = [sweep.run_sample(spec.task(k)) for k in range(2)]
    assert [(r["team_size"], r["num_manipulators"], r["error"]) for r in rows] == [(4, 4, ""), (5, 5, "")]
    assert all(r["final_formation_error"] < r["initial_formation_error"] for r in rows)


@pytest.mark.slow
def test_roa_command_writes_the_plot_and_the_local_picture(tmp_path, cluster, capsys):
    out = tmp_path / "roa.parquet"
    code = main(["sweep", "case3", "--vary", "q0_perturbation=0:1", "--samples", "4", "--duration", "40",
                 "--scheduler", cluster.scheduler_address, "--out", str(out), "--roa", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["computed"] == 4
    assert report["figures"] == [str(tmp_path / "roa_roa.png")] and Path(report["figures"][0]).stat().st_size
    local = report["linearization"]
    assert local["locally_asymptotically_stable"] and local["sw_dimension"] == 0
    table = sweep.read_table(out)
    assert table["converged"].sum() == report["converged"]


# --- Boundaries: every failing command leaves the old results byte-identical ------------------------------

A_SPEC = ["case2", "--vary", "k_s=0.4:0.6", "--samples", "2", "--duration", "1"]


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory):
    """A sweep of A_SPEC (table + store) interrupted after 1 of its 2 samples, on a SerialExecutor."""
    directory = tmp_path_factory.mktemp("finished")
    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.4:0.6"], samples=2, duration=1.0, source="case2")

    def interrupt(row):
        raise KeyboardInterrupt

    with sweep.open_executor(kind="serial") as pool:
        report = sweep.run_sweep(spec, directory / "a.csv", executor=pool, progress=False, on_row=interrupt)
    assert report.interrupted and report.computed == 1 and len(sweep.read_table(directory / "a.csv")) == 1
    return directory


def _copy_finished(finished: Path, to: Path) -> Path:
    import shutil

    for path in finished.iterdir():
        shutil.copy2(path, to / path.name)
    return to / "a.csv"


def _snapshot(directory: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def _assert_refused(code, err, message):
    assert code == 2, err
    assert err.startswith("flexform sweep: error: ") and message in err, err
    assert len(err.splitlines()) <= 3 and "Traceback" not in err, err


@pytest.mark.parametrize("where, message", [
    ("file/a.csv", "--out: 'FILE' is a regular file, not a directory, got 'TMP/file/a.csv'"),
    ("dir.csv", "--out: expected a file, not a directory, got 'TMP/dir.csv'"),
    ("a.txt", "--out: expected a .parquet or .csv file, got 'TMP/a.txt'"),
    ("full.csv", "--out: expected a regular file, not a device, pipe or socket (a link to '/dev/full'), "
                 "got 'TMP/full.csv'"),
    ("b.csv", "--out: expected a file, not a directory, got 'TMP/b.csv.sweep.sqlite'"),
])
def test_bad_output_locations_are_refused_up_front(where, message, tmp_path, capsys, no_cluster):
    (tmp_path / "file").write_text("a file\n")
    (tmp_path / "dir.csv").mkdir()
    (tmp_path / "full.csv").symlink_to("/dev/full")
    (tmp_path / "b.csv.sweep.sqlite").mkdir()
    before = sorted(tmp_path.iterdir())
    code = main(["sweep"] + A_SPEC + ["--out", str(tmp_path / where)])
    reason, _, shown = message.replace("FILE", str(tmp_path / "file")).partition(", got 'TMP/")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith(f"flexform sweep: error: {reason}, got '") and err.endswith(f"{shown}\n"), err
    assert sorted(tmp_path.iterdir()) == before


def _flexform(args, timeout=60):
    env = dict(os.environ, MPLBACKEND="Agg")
    start = time.monotonic()
    done = subprocess.run(FLEXFORM + args, capture_output=True, text=True, env=env, timeout=timeout)
    return done, time.monotonic() - start


@pytest.fixture
def silent_server():
    """A TCP address that accepts connections and never answers (not a Dask scheduler)."""
    import socket

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    server.close()


def test_an_unreachable_scheduler_fails_in_bounded_time_and_changes_nothing(tmp_path, finished_sweep, silent_server,
                                                                           capsys):
    """--overwrite against a closed port with the documented default --connect-timeout (10 s); a resume against
    a server that accepts and never answers (1 s + the handshake grace); a fresh output: no file left."""
    out = _copy_finished(finished_sweep, tmp_path)
    before = _snapshot(tmp_path)
    # The program's own start-up on this machine (a refusal at the first check), so that the bound on a
    # refusal's wait scales with the machine instead of resting on a fixed number of seconds.
    control, startup = _flexform(["sweep"] + A_SPEC + ["--out", str(out), "--connect-timeout", "0"])
    assert control.returncode == 2 and "--connect-timeout:" in control.stderr, control.stderr
    cases = [(["case2", "--vary", "k_s=0.1:0.2", "--overwrite", "--scheduler", "tcp://127.0.0.1:1"],
              "--scheduler: cannot reach tcp://127.0.0.1:1 within 10 s", sweep.DEFAULT_CONNECT_TIMEOUT),
             (A_SPEC + ["--scheduler", silent_server, "--connect-timeout", "1"],
              f"--scheduler: {silent_server} accepted the connection but did not answer as a Dask scheduler", 1.0)]
    for args, message, wait in cases:
        done, elapsed = _flexform(["sweep"] + args + ["--out", str(out)])
        _assert_refused(done.returncode, done.stderr, message)
        assert wait <= elapsed < wait + 5 * startup + 5.0  # the timeout, plus start-up and connecting, no hang
        assert _snapshot(tmp_path) == before
    code = main(["sweep"] + A_SPEC + ["--out", str(tmp_path / "new" / "dir" / "b.csv"), "--scheduler",
                                      "tcp://127.0.0.1:1", "--connect-timeout", "1"])
    _assert_refused(code, capsys.readouterr().err, "cannot reach tcp://127.0.0.1:1 within 1 s")
    assert _snapshot(tmp_path) == before  # the store and the directories made for it are gone


def test_a_live_sweep_keeps_its_output_against_every_path(tmp_path, finished_sweep, capsys, no_cluster):
    """Another process holds the store (as a running sweep does): resume, --overwrite and a different spec
    are all refused, and nothing changes."""
    out = _copy_finished(finished_sweep, tmp_path)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from flexform_drake import sweep; "
         "from flexform_drake.scenario.paper import paper_case; "
         "s = sweep.ResultStore(sys.argv[1], sweep.SweepSpec(paper_case(2), ['k_s=0.4:0.6'], samples=2, "
         "duration=1.0)); print('locked', flush=True); sys.stdin.read()", str(out)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked", holder.communicate(timeout=30)[1]
        before = _snapshot(tmp_path)
        for extra in ([], ["--overwrite"], ["--vary", "k_d=0.5", "--overwrite"], ["--vary", "k_d=0.5"]):
            _assert_refused(main(["sweep"] + A_SPEC + ["--out", str(out)] + extra), capsys.readouterr().err,
                            "another sweep is writing")
            assert _snapshot(tmp_path) == before
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    assert no_cluster == []


def test_a_failed_export_keeps_the_old_table_and_leaves_no_temporary(tmp_path, finished_sweep, monkeypatch):
    import errno

    import pandas as pd

    out = _copy_finished(finished_sweep, tmp_path)
    before = _snapshot(tmp_path)

    def full_disk(self, path, *args, **kwargs):
        Path(path).write_text("partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_csv", full_disk)
    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.4:0.6"], samples=2, duration=1.0, source="case2")
    with sweep.ResultStore(out, spec) as store, pytest.raises(OSError, match="No space left on device; the rows are "
                                                               "kept in a.csv.sweep.sqlite"):
        store.write_table()
    assert _snapshot(tmp_path) == before


def test_executors_run_jobs_in_this_process_or_a_pool():
    import math

    with sweep.open_executor(kind="serial") as pool:
        assert isinstance(pool, sweep.SerialExecutor)
        assert pool.submit(math.sqrt, 4.0).result() == 2.0
        assert isinstance(pool.submit(math.sqrt, -1.0).exception(), ValueError)  # delivered, not raised
    with sweep.open_executor(kind="process", workers=2) as pool:
        assert list(pool.map(math.sqrt, [1.0, 4.0, 9.0])) == [1.0, 2.0, 3.0]
    for address, ok in (("tcp://10.0.0.1:8786", True), ("10.0.0.1:8786", True), ("tls://h:1", True),
                        ("http://h:1", False), ("tcp://h", False), ("tcp://h:0", False), ("tcp://:80", False)):
        if ok:
            assert checks.scheduler_address("scheduler", address) == address
        else:
            with pytest.raises(ValueError, match="^scheduler: "):
                checks.scheduler_address("scheduler", address)
    with pytest.raises(ValueError, match="kind: unknown choice 'threads'"):
        with sweep.open_executor(kind="threads"):
            pass


@pytest.mark.parametrize("kwargs, message", [
    ({"scenario": "case2"}, "scenario: expected a Scenario, got 'case2'"),
    ({"vary": 3}, "vary: expected a list of 'FIELD=RANGE' texts or Variations, got 3"),
    ({"samples": True}, "samples: expected an integer, got True"),
    ({"seed": -1}, "seed: must be at least 0, got -1"),
    ({"duration": 1e308}, "duration: must be at most MAX_DURATION"),
    ({"threshold": float("nan")}, "threshold: must be finite, got nan"),
    ({"accuracy": 2.0}, "accuracy: must lie in (0, 1), got 2.0"),
    ({"integrator": 3}, "integrator: expected one of"),
])
def test_the_python_api_names_the_bad_argument(kwargs, message):
    args = {"scenario": paper_case(2), "vary": ["k_s=0.2:0.8"], **kwargs}
    with pytest.raises(ValueError) as info:
        sweep.SweepSpec(**args)
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


def test_run_sweep_checks_its_arguments_before_any_work(tmp_path, no_cluster):
    spec = sweep.SweepSpec(paper_case(2), ["k_s=0.2:0.8"], samples=2)
    for kwargs, message in (({"workers": 0}, "workers: must be at least 1, got 0"),
                            ({"scheduler": "udp://h:1"}, "scheduler: unsupported scheme 'udp'"),
                            ({"connect_timeout": -1}, "connect_timeout: must be positive"),
                            ({"executor": object()}, "executor: expected a concurrent.futures.Executor")):
        with pytest.raises(ValueError, match="^" + message.replace("(", r"\(")):
            sweep.run_sweep(spec, tmp_path / "s.csv", progress=False, **kwargs)
    with pytest.raises(ValueError, match="^spec: expected a SweepSpec"):
        sweep.run_sweep("k_s=0.2:0.8", tmp_path / "s.csv")
    assert list(tmp_path.iterdir()) == [] and no_cluster == []
