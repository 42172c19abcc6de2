"""Sweep throughput on Dask, 2 workers against 1 (target: >= 1.7x on a 2-core machine), and the cost per sample.

Run:  .venv/bin/python benchmarks/bench_sweep.py [--samples 64] [--duration 30] [--repeats 2] [--out benchmarks/results]
      .venv/bin/python benchmarks/bench_sweep.py --store 300 --journal-from f4cb77d --repeats 3   (store cost per row)
      .venv/bin/python benchmarks/bench_sweep.py --executor 2000 --repeats 3   (executor vs client.map per task)
      .venv/bin/python benchmarks/bench_sweep.py --overhead 200 --sweep 1000 --duration 100   (cost per sample)

The sweep is 64 samples of paper Case 2 (30 s simulated each, q(0) perturbed by a radius drawn in
[0, 0.1] rad so that every sample is a distinct run of similar cost), through the same code path
as ``flexform sweep`` (``sweep.run_sweep``: SQLite store, table, progress bookkeeping). For each worker
count a LocalCluster is started and warmed up (every worker imports pydrake and simulates once),
then ``run_sweep`` is timed against it via its scheduler address; cluster start-up is reported
separately. Worker counts are interleaved (1, 2, 1, 2, ...) so both see the same machine load,
and the median over repeats is reported. ``parallelism`` is the sum of the samples' own wall
times divided by the sweep's wall time (how many samples ran at once, on average); the workers'
and the parent's (scheduler, client, store) CPU seconds show where the time went: the same
samples cost more CPU when both cores are busy (shared caches and memory bandwidth of the VM).
A plain multiprocessing pool running the same samples gives the machine's own ceiling.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from flexform_drake import sweep
from flexform_drake.scenario.paper import paper_case

TARGET = 1.7


def _warm_up():
    from flexform_drake.scenario.paper import paper_case
    from flexform_drake.sim.simulation import simulate

    simulate(paper_case(2, duration=1.0))
    return os.getpid()


def cpu_times() -> list[int]:
    """The aggregate 'cpu' line of /proc/stat (user nice system idle iowait irq softirq steal ...)."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return []


def steal_share(before: list[int], after: list[int]) -> float:
    """Share of CPU time the hypervisor gave to other guests (steal) between two cpu_times()."""
    if len(before) < 8 or len(after) < 8:
        return float("nan")
    delta = [a - b for a, b in zip(after, before)]
    return delta[7] / max(sum(delta[:8]), 1)


def plain_processes(spec: sweep.SweepSpec, workers: int) -> dict:
    """The machine's own ceiling: the same samples in a multiprocessing pool, no Dask, no storage."""
    import multiprocessing

    tasks = [spec.task(k) for k in range(spec.total)]
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        pool.map(_warm_up_index, range(workers))
        stat = cpu_times()
        start = time.perf_counter()
        rows = pool.map(sweep.run_sample, tasks, chunksize=1)
        wall = time.perf_counter() - start
    return {"workers": workers, "wall": wall, "throughput": spec.total / wall, "steal": steal_share(stat, cpu_times()),
            "sample_wall_mean": sum(r["wall_seconds"] for r in rows) / len(rows)}


def _cpu_seconds() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _warm_up_index(_):
    return _warm_up()


def measure(spec: sweep.SweepSpec, workers: int, directory: Path, tag: str) -> dict:
    start = time.perf_counter()
    with sweep.dask_client(workers) as client:
        pids = client.run(_warm_up)
        startup = time.perf_counter() - start
        load = os.getloadavg()[0]
        out = directory / f"bench_{tag}_{workers}w.parquet"
        stat = cpu_times()
        workers_cpu, parent_cpu = client.run(_cpu_seconds), _cpu_seconds()
        report = sweep.run_sweep(spec, out, scheduler=client.scheduler.address, progress=False)
        parent_cpu = _cpu_seconds() - parent_cpu
        workers_cpu = sum(client.run(_cpu_seconds)[k] - workers_cpu[k] for k in workers_cpu)
        steal = steal_share(stat, cpu_times())
    table = sweep.read_table(out)
    assert report.computed == spec.total and (table["error"] == "").all(), "a sample failed"
    return {"workers": workers, "worker_pids": len(set(pids.values())), "wall": report.wall_seconds,
            "throughput": spec.total / report.wall_seconds, "startup": startup, "load_before": load,
            "load_after": os.getloadavg()[0], "steal": steal, "workers_cpu": workers_cpu, "parent_cpu": parent_cpu,
            "sample_wall_mean": float(table["wall_seconds"].mean()),
            "parallelism": float(table["wall_seconds"].sum() / report.wall_seconds),
            "converged": int(table["converged"].sum())}


def _row(k: int) -> dict:
    return {"sample_id": k, "q0_perturbation": 0.05, **sweep.OUTCOME_DEFAULTS, "error": "", "seed": 7,
            "wall_seconds": 0.3, "worker": "host:1", "spec_id": "x", "run_id": "r", "finished_at": 0.0}


def _journal_module(rev: str):
    """The sweep runner of git revision ``rev`` (the JSONL journal's ResultStore), loaded from git."""
    import importlib.util
    import subprocess

    text = subprocess.run(["git", "show", f"{rev}:flexform_drake/sweep/runner.py"], capture_output=True, text=True,
                          check=True, cwd=Path(__file__).resolve().parent).stdout
    path = Path(tempfile.mkdtemp()) / "journal_runner.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("journal_runner", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["journal_runner"] = module
    spec.loader.exec_module(module)
    return module


def store_cost(rows: int, repeats: int, journal_rev: str | None) -> None:
    """ms per stored row (committed + synced), reopening + reading back, exporting the table: the
    SQLite store against (with ``journal_rev``) the JSONL journal of that revision, interleaved."""
    kinds = {"sqlite": sweep}
    if journal_rev:
        kinds["journal"] = _journal_module(journal_rev)
    for r in range(repeats):
        for name, module in kinds.items():
            spec = module.SweepSpec(paper_case(2), ["q0_perturbation=0:0.1"], samples=rows)
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "s.parquet"
                store = module.ResultStore(out, spec)
                if name == "journal":
                    store._last_table = float("inf")  # its periodic table rewrite off: the row cost alone
                start = time.perf_counter()
                for k in range(rows):
                    store.add(_row(k))
                add = (time.perf_counter() - start) / rows
                store.close()
                start = time.perf_counter()
                store = module.ResultStore(out, spec)
                assert len(store.rows) == rows
                read = time.perf_counter() - start
                start = time.perf_counter()
                store.write_table()
                export = time.perf_counter() - start
                store.close()
            print(f"repeat {r + 1}, {name}: {1e3 * add:.2f} ms per row, reopen + read {1e3 * read:.1f} ms, "
                  f"export {1e3 * export:.1f} ms ({rows} rows)", flush=True)


def _inc(x):
    return x + 1


def executor_overhead(tasks: int, repeats: int) -> None:
    """ms per trivial task on a 1-worker LocalCluster: client.map + as_completed against the
    concurrent.futures executor the sweep uses (client.get_executor), interleaved."""
    import concurrent.futures as cf

    from distributed import as_completed

    with sweep.dask_client(1) as client:
        client.submit(_inc, 0).result()
        for r in range(repeats):
            start = time.perf_counter()
            for f in as_completed(client.map(_inc, range(tasks), pure=False), loop=client.loop):
                f.result()
                f.release()
            dask_map = (time.perf_counter() - start) / tasks
            pool = client.get_executor(pure=False)
            start = time.perf_counter()
            for f in cf.as_completed([pool.submit(_inc, i) for i in range(tasks)]):
                f.result()
            executor = (time.perf_counter() - start) / tasks
            print(f"repeat {r + 1}: client.map {1e3 * dask_map:.2f} ms per task, get_executor {1e3 * executor:.2f} "
                  f"ms per task ({tasks} tasks)", flush=True)


def _built(scenario, **kwargs):
    """``build_formation_diagram`` as a factory of the caller's: the twin is never recalled."""
    from flexform_drake.sim.diagram import build_formation_diagram

    return build_formation_diagram(scenario, **kwargs)


def sample_overhead(samples: int, duration: float, sweep_samples: int, workers: int, out: Path) -> None:
    """The cost of one sample beyond its integration, and a sweep of ``sweep_samples`` on ``workers``.

    ``sweep.run_sample`` runs the sample as a sweep's worker does (the default ``simulate`` path: the
    compiled twin, the monitor reporting), in this process after one warm-up sample; per sample, the
    integration is ``sim_wall_seconds`` (Initialize + AdvanceTo) and the rest of its wall time is the
    overhead: drawing the scenario, the twin (recalled from the scenario, its library cached: no diagram
    is built), the monitor, the result and the row. Beside it, interleaved sample by sample, the same
    ``simulate`` call recalled and built (through a factory of the caller's, ``build=``, which builds
    the interpreted diagram and reads it for the twin); the built path's parts are then timed one by one
    (diagram; twin). The sweep is ``run_sweep`` on a warmed-up LocalCluster of ``workers``, as ``measure``
    runs it.
    """
    from flexform_drake.sim.compile import compile_formation
    from flexform_drake.sim.diagram import build_formation_diagram

    spec = sweep.SweepSpec(paper_case(2), ["q0_perturbation=0:0.1"], samples=samples, seed=2024, duration=duration)
    sweep.run_sample(spec.task(0))
    rows = [sweep.run_sample(spec.task(k)) for k in range(samples)]
    assert all(r["error"] == "" for r in rows), "a sample failed"
    walls = [r["wall_seconds"] for r in rows]
    sims = [r["sim_wall_seconds"] for r in rows]
    over = [w - s for w, s in zip(walls, sims)]
    recalled, rebuilt = [], []
    for k in range(min(samples, 50)):  # the call recalled and built, interleaved
        task = spec.task(k)
        sample = sweep.sample_scenario(task.scenario, task.values, task.seed).replace(duration=duration)
        for calls, build in ((recalled, build_formation_diagram), (rebuilt, _built)):
            start = time.perf_counter()
            sweep.simulate_guarded(sample, build=build)
            calls.append(time.perf_counter() - start)
    scenario = paper_case(2, duration=duration)
    diagram, twin = [], []
    for _ in range(20):
        start = time.perf_counter()
        handles = build_formation_diagram(scenario)
        built = time.perf_counter()
        compile_formation(handles)
        diagram.append(built - start)
        twin.append(time.perf_counter() - built)
    stamp = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    med = statistics.median
    lines = [f"Machine: {machine}, shared (1-minute load {os.getloadavg()[0]:.1f}); measured {stamp}.", "",
             f"One sample of paper Case 2 ({duration:g} s simulated, q(0) perturbed by up to 0.1 rad), "
             f"`sweep.run_sample` in one process, {samples} samples after a warm-up (medians):", "",
             "| sample wall (s) | integration (s) | overhead (s) | overhead share | simulate, recalled (s) | "
             "simulate, built (s) | built path: diagram (s) | built path: twin, cached (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|",
             f"| {med(walls):.4f} | {med(sims):.4f} | {med(over):.4f} | {med(over) / med(walls):.0%} | "
             f"{med(recalled):.4f} | {med(rebuilt):.4f} | {med(diagram):.4f} | {med(twin):.4f} |"]
    result = {"machine": machine, "measured": stamp, "samples": samples, "duration": duration,
              "sample_wall": med(walls), "integration": med(sims), "overhead": med(over),
              "recalled": med(recalled), "built": med(rebuilt), "diagram": med(diagram), "twin": med(twin)}
    if sweep_samples:
        big = sweep.SweepSpec(paper_case(2), ["q0_perturbation=0:0.1"], samples=sweep_samples, seed=2024,
                              duration=duration)
        with tempfile.TemporaryDirectory() as tmp:
            m = measure(big, workers, Path(tmp), "overhead")
        result["sweep"] = m
        lines += ["", f"{sweep_samples} samples on {workers} Dask workers (`run_sweep`, warmed-up LocalCluster): "
                      f"**{m['wall']:.1f} s** ({m['throughput']:.1f} samples/s, mean sample wall "
                      f"{m['sample_wall_mean']:.3f} s, parallelism {m['parallelism']:.2f}, CPU steal "
                      f"{100 * m['steal']:.0f} %, load {m['load_before']:.1f} -> {m['load_after']:.1f})."]
    text = "\n".join(lines)
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_overhead.md").write_text(text + "\n")
    (out / "sweep_overhead.json").write_text(json.dumps(result, indent=1) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=int, default=None, metavar="ROWS",
                        help="only measure the store's cost per row (SQLite; with --journal-from REV also the "
                             "JSONL journal of that git revision, e.g. f4cb77d)")
    parser.add_argument("--journal-from", default=None, metavar="REV")
    parser.add_argument("--executor", type=int, default=None, metavar="TASKS",
                        help="only measure the Dask executor's cost per task against client.map")
    parser.add_argument("--overhead", type=int, default=None, metavar="SAMPLES",
                        help="only measure the cost of a sample beyond its integration (and, with --sweep, a sweep)")
    parser.add_argument("--sweep", type=int, default=0, metavar="SAMPLES",
                        help="with --overhead: also time a sweep of this many samples on --workers workers")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--no-plain", dest="plain", action="store_false",
                        help="skip the plain multiprocessing ceiling measurement")
    args = parser.parse_args(argv)
    if args.store is not None:
        store_cost(args.store, args.repeats, args.journal_from)
        return 0
    if args.executor is not None:
        executor_overhead(args.executor, args.repeats)
        return 0
    if args.overhead is not None:
        sample_overhead(args.overhead, args.duration, args.sweep, args.workers, args.out)
        return 0
    spec = sweep.SweepSpec(paper_case(2), ["q0_perturbation=0:0.1"], samples=args.samples, seed=2024,
                           duration=args.duration)
    runs = {1: [], 2: []}
    plain = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for workers in (1, 2):
                m = measure(spec, workers, Path(tmp), f"r{r}")
                runs[workers].append(m)
                print(f"repeat {r + 1}, Dask, {workers} worker(s): {m['wall']:.2f} s, {m['throughput']:.2f} samples/s, "
                      f"parallelism {m['parallelism']:.2f}, load {m['load_before']:.2f} -> {m['load_after']:.2f}, "
                      f"steal {100 * m['steal']:.0f} %", flush=True)
            if args.plain:
                for workers in (1, 2):
                    m = plain_processes(spec, workers)
                    plain[workers].append(m)
                    print(f"repeat {r + 1}, plain pool, {workers} process(es): {m['wall']:.2f} s, "
                          f"{m['throughput']:.2f} samples/s, steal {100 * m['steal']:.0f} %", flush=True)
    med = {w: {k: statistics.median(m[k] for m in runs[w]) for k in ("wall", "throughput", "startup",
                                                                       "sample_wall_mean", "parallelism", "steal",
                                                                       "workers_cpu", "parent_cpu")}
           for w in runs}
    ratios = [b["throughput"] / a["throughput"] for a, b in zip(runs[1], runs[2])]
    ratio = statistics.median(ratios)
    plain_ratios = [b["throughput"] / a["throughput"] for a, b in zip(plain[1], plain[2])]
    stamp = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    loads = ", ".join(f"{m['load_before']:.2f}" for w in (1, 2) for m in runs[w])
    lines = [f"Machine: {machine}; measured {stamp}; 1-minute load average before each run: {loads}.",
             "",
             f"{spec.total} samples of paper Case 2 ({args.duration:g} s simulated each, q(0) perturbed by up to "
             f"0.1 rad), `sweep.run_sweep` on a warmed-up LocalCluster; medians of {args.repeats} interleaved "
             "repeats:",
             "",
             "| workers | wall (s) | samples/s | mean sample wall (s) | parallelism | workers' CPU (s) | "
             "parent's CPU (s) | CPU steal | cluster start-up + warm-up (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for w in (1, 2):
        m = med[w]
        lines.append(f"| {w} | {m['wall']:.2f} | {m['throughput']:.2f} | {m['sample_wall_mean']:.3f} | "
                     f"{m['parallelism']:.2f} | {m['workers_cpu']:.1f} | {m['parent_cpu']:.2f} | "
                     f"{100 * m['steal']:.0f} % | {m['startup']:.2f} |")
    lines += ["", f"Throughput ratio 2 / 1 workers: **{ratio:.2f}x** (per repeat: "
              f"{', '.join(f'{x:.2f}' for x in ratios)}; target >= {TARGET}x)."]
    if plain_ratios:
        lines += ["", "The machine's own ceiling, the same samples in a plain multiprocessing pool (no Dask, no "
                  f"storage): 2 / 1 processes **{statistics.median(plain_ratios):.2f}x** (per repeat: "
                  f"{', '.join(f'{x:.2f}' for x in plain_ratios)}); mean sample wall "
                  f"{statistics.median(m['sample_wall_mean'] for m in plain[1]):.3f} s with 1 process, "
                  f"{statistics.median(m['sample_wall_mean'] for m in plain[2]):.3f} s with 2."]
    lines += ["", "CPU steal is the share of time the hypervisor ran other guests on this VM's CPUs "
              "(/proc/stat); with steal above a few per cent the ratio measures the host's load, not the sweep."]
    text = "\n".join(lines)
    print()
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sweep.md").write_text(text + "\n")
    (args.out / "sweep.json").write_text(json.dumps(
        {"machine": machine, "measured": stamp, "samples": spec.total, "duration": args.duration,
         "runs": runs, "median": med, "ratio": ratio, "ratios": ratios, "plain": plain, "plain_ratios": plain_ratios,
         "target": TARGET}, indent=1) + "\n")
    return 0 if ratio >= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
