"""The compiled twin (flexform_drake/sim/compile.py): build cost, run time and fidelity.

Three measurements, printed as tables (and written as JSON with --out):

1. build: for triangulated strips of N = 4, 16, 64, 256 (N // 4 underactuated), the time to
   generate the C sources and to compile them into a fresh (empty) cache directory, then a
   second build of the same shape (cache hit: generation only, no compiler). The compiler's
   wall time depends on the machine's load; its CPU time is printed too.
2. run: paper Case 2 (distance), RK5 at accuracy 1e-6, 100 s, in Drake's Simulator: the twin
   and the interpreted diagram, both bare (no monitor) and through ``simulate()`` (monitor on),
   interleaved, medians of --repeats runs; the final-q difference between the two and each one's
   deviation from the tight reference (benchmarks/reference.py).
3. per evaluation: one ẋ = f(x) as the raw C call, as the twin LeafSystem's CalcTimeDerivatives
   and as the interpreted diagram's, for each N; and the C call with -O1 and -O2.
4. energy: for ``triangulated_strip(N, num_underactuated=3)``, N = --energy-sizes, the time to write
   energy.c (U of eq. (29), its rate and the powers, nothing remembered from an earlier call) and
   one call of its ``flexform_energy_rate`` (through ctypes, a few tenths of a µs of it the call
   itself); at N = --monitor-size, the monitor's cost: ``simulate(accuracy=5e-4)`` with the monitor
   on minus off (``wall_seconds``, median of --monitor-repeats differences of consecutive runs).
   With --energy-baseline REV the same for revision REV of the package, side by side: each tree in
   a worker process of its own (benchmarks/energy_worker.py), the runs interleaved, medians; the
   two sources' outputs are compared at random states.

Run:  .venv/bin/python benchmarks/bench_twin.py [--sizes 4 16 64 256] [--repeats 5] [--out benchmarks/results]
      .venv/bin/python benchmarks/bench_twin.py --sections energy --energy-baseline main~1

Use from code:  twin = compile_formation(build_formation_diagram(scenario)) (None: interpreted fallback);
Simulator(twin.diagram); twin.set_initial_state(context); twin.lyapunov_rates(context).
"""

from __future__ import annotations

import argparse
import ctypes
import io
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from flexform_drake.scenario.paper import paper_case  # noqa: E402
from flexform_drake.scenario.teams import triangulated_strip  # noqa: E402
from flexform_drake.sim import compile as twin_module  # noqa: E402
from flexform_drake.sim import csources, toolchain  # noqa: E402
from flexform_drake.sim.diagram import build_formation_diagram  # noqa: E402
from flexform_drake.sim.simulation import simulate  # noqa: E402
from flexform_drake.sim.twin import CompiledLibrary  # noqa: E402


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def strip(n: int):
    return triangulated_strip(n, num_underactuated=n // 4)


def build_row(n: int) -> dict:
    t = time.perf_counter()
    handles = build_formation_diagram(strip(n))
    diagram = time.perf_counter() - t
    csources._KERNEL_MEMO.clear()  # cold: no kernel text remembered from an earlier size
    with tempfile.TemporaryDirectory() as cache:
        cpu = _children_cpu()
        first = twin_module.compile_formation(handles, cache_dir=cache)
        compiler_cpu = _children_cpu() - cpu
        second = twin_module.compile_formation(build_formation_diagram(strip(n)), cache_dir=cache)
    sources, _, _ = twin_module.generate_sources(handles)
    return {"N": n, "diagram_s": diagram, "read_s": first.timings["read"],
            "compile_s": first.timings["compile"], "compiler_cpu_s": compiler_cpu,
            "uncached_s": first.timings["total"], "cached_s": second.timings["total"], "cache_hit": second.cached,
            "lines": sum(len(s.splitlines()) for s in sources.values()),
            "kernels": sum(len(re.findall(r"void k\d+\(const double \*restrict s", text))
                           for name, text in sources.items() if name.startswith("rhs"))}


def _bare_run(diagram, set_state, duration, accuracy):
    simulator = Simulator(diagram)
    set_state(simulator.get_mutable_context())
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 2.0)
    simulator.get_mutable_integrator().set_target_accuracy(accuracy)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    x = simulator.get_context().get_continuous_state_vector().CopyToVector()
    return wall, x, simulator.get_integrator().get_num_derivative_evaluations()


def run_rows(repeats: int, duration: float = 100.0, accuracy: float = 1e-6) -> dict:
    scenario = paper_case(2)
    handles = build_formation_diagram(scenario)
    twin = twin_module.compile_formation(handles)
    slices = twin.state_slices
    walls = {"twin_bare": [], "interpreted_bare": [], "twin_simulate": [], "interpreted_simulate": []}
    for _ in range(repeats):  # interleaved
        w, x_twin, evals_twin = _bare_run(twin.diagram, twin.set_initial_state, duration, accuracy)
        walls["twin_bare"].append(w)
        w, x_diagram, evals_diagram = _bare_run(handles.diagram, handles.set_initial_state, duration, accuracy)
        walls["interpreted_bare"].append(w)
        for compiled, key in ((True, "twin_simulate"), (False, "interpreted_simulate")):
            r = simulate(scenario, duration=duration, integrator="runge_kutta5", accuracy=accuracy, compiled=compiled)
            walls[key].append(r.wall_seconds)
    q = {name: np.array([x[i:i + 2] for i, _ in slices]) for name, x in (("twin", x_twin), ("interp", x_diagram))}
    row = {k: statistics.median(v) for k, v in walls.items()}
    row.update(speedup_bare=row["interpreted_bare"] / row["twin_bare"],
               speedup_simulate=row["interpreted_simulate"] / row["twin_simulate"],
               final_q_difference=float(np.max(np.abs(q["twin"] - q["interp"]))),
               evaluations_twin=evals_twin, evaluations_interpreted=evals_diagram)
    try:
        import reference

        ref = reference.reference_q(scenario, duration)
        row.update(twin_vs_reference=reference.deviation(q["twin"], ref),
                   interpreted_vs_reference=reference.deviation(q["interp"], ref))
    except Exception as error:  # the reference needs numba or scipy's slower peer; report, do not fail
        row["reference_error"] = f"{type(error).__name__}: {error}"
    return row


def _per_call(f, number=2000) -> float:
    return min(timeit.repeat(f, number=number, repeat=7)) / number


def eval_row(n: int) -> dict:
    scenario = paper_case(2) if n == 4 else strip(n)
    handles = build_formation_diagram(scenario)
    twin = twin_module.compile_formation(handles)
    x = twin.initial_state()
    lib = twin.library
    xdot = np.zeros_like(x)
    xa, ya = x.ctypes.data, xdot.ctypes.data
    context = twin.system.CreateDefaultContext()
    context.SetContinuousState(x)
    derivatives = twin.system.AllocateTimeDerivatives()
    d_context = handles.diagram.CreateDefaultContext()
    handles.set_initial_state(d_context)
    d_derivatives = handles.diagram.AllocateTimeDerivatives()
    row = {"N": n, "c_us": 1e6 * _per_call(lambda: lib.rhs_function(xa, ya)),
           "twin_leaf_us": 1e6 * _per_call(lambda: twin.system.CalcTimeDerivatives(context, derivatives)),
           "interpreted_us": 1e6 * _per_call(lambda: handles.diagram.CalcTimeDerivatives(d_context, d_derivatives),
                                             number=max(20, 2000 // n))}
    sources, _, _ = twin_module.generate_sources(handles)
    for flag in ("-O1", "-O2"):
        saved = toolchain.CFLAGS
        toolchain.CFLAGS = (flag, *saved[1:])
        try:
            with tempfile.TemporaryDirectory() as cache:
                cpu = _children_cpu()
                path, _ = toolchain.build_library(sources, cache)
                row[f"compiler_cpu{flag}_s"] = _children_cpu() - cpu
                other = CompiledLibrary(path, lib.num_states, lib.external_size, lib.signal_size)
                row[f"c{flag}_us"] = 1e6 * _per_call(lambda: other.rhs_function(xa, ya))  # noqa: B023
        finally:
            toolchain.CFLAGS = saved
    return row


class _Worker:
    """benchmarks/energy_worker.py for the strip of ``n`` arms, importing the package from ``tree``."""

    def __init__(self, tree: Path, n: int, cache: str):
        env = {**os.environ, "PYTHONPATH": str(tree), toolchain.CACHE_ENV: cache}
        self._process = subprocess.Popen([sys.executable, str(HERE / "energy_worker.py"), str(n)], env=env,
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._read()

    def _read(self) -> dict:
        line = self._process.stdout.readline()
        if not line:
            raise RuntimeError(f"energy worker exited with {self._process.wait()}")
        return json.loads(line)

    def ask(self, **command) -> dict:
        self._process.stdin.write(json.dumps(command) + "\n")
        self._process.stdin.flush()
        return self._read()

    def close(self) -> None:
        self._process.stdin.write(json.dumps({"do": "quit"}) + "\n")
        self._process.stdin.close()
        self._process.wait()


def _export(revision: str, directory: str) -> Path:
    """The package as it is at git ``revision``, unpacked under ``directory``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", revision, "flexform_drake"],
                             check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(directory, filter="data")
    return Path(directory)


def _energy_function(rhs: dict, energy: str, directory: str):
    path, _ = toolchain.build_library(rhs | {"energy.c": energy}, directory)
    function = ctypes.CDLL(str(path)).flexform_energy_rate
    function.argtypes, function.restype = (ctypes.c_void_p,) * 3, None
    return function


def energy_rows(sizes, repeats: int, baseline: str | None, monitor_size: int,
                monitor_repeats: int) -> tuple[list[dict], list[dict]]:
    """The energy rows (see the module's docstring) and the monitor's rows."""
    rows, monitor = [], []
    with tempfile.TemporaryDirectory() as scratch:
        trees = {"this tree": ROOT} | ({baseline: _export(baseline, f"{scratch}/baseline")} if baseline else {})
        for n in sizes:
            workers = {name: _Worker(tree, n, f"{scratch}/cache-{k}") for k, (name, tree) in enumerate(trees.items())}
            seconds = {name: [] for name in workers}
            for _ in range(repeats):  # interleaved
                for name, worker in workers.items():
                    seconds[name].append(worker.ask(do="generate")["seconds"])
            rhs = twin_module.generate_sources(build_formation_diagram(triangulated_strip(n, num_underactuated=3)))
            rhs_units = {unit: text for unit, text in rhs[0].items() if unit.startswith("rhs")}
            functions = {}
            for k, (name, worker) in enumerate(workers.items()):
                worker.ask(do="source", path=f"{scratch}/energy{k}.c")
                functions[name] = _energy_function(rhs_units, Path(f"{scratch}/energy{k}.c").read_text(),
                                                   f"{scratch}/lib{n}-{k}")
            rng = np.random.default_rng(n)
            x, xdot = rng.uniform(-1.0, 1.0, rhs[1].num_states), rng.uniform(-1.0, 1.0, rhs[1].num_states)
            outs = {name: np.zeros(5) for name in functions}
            for name, f in functions.items():
                f(x.ctypes.data, xdot.ctypes.data, outs[name].ctypes.data)
            reference = outs["this tree"]
            number = max(20, 20000 // n)
            calls = {name: [] for name in functions}
            xa, ya = x.ctypes.data, xdot.ctypes.data
            for _ in range(7):  # interleaved
                for name, f in functions.items():
                    out = outs[name].ctypes.data
                    calls[name].append(1e6 * timeit.timeit(lambda: f(xa, ya, out), number=number) / number)  # noqa: B023
            for name in workers:
                difference = np.abs(outs[name] - reference) / np.maximum(np.abs(reference), reference[3])
                rows.append({"N": n, "tree": name, "generate_s": statistics.median(seconds[name]),
                             "energy_rate_us": statistics.median(calls[name]),
                             "max_rel_difference": float(np.max(difference))})
            if n == monitor_size:
                walls = {(name, on): [] for name in workers for on in (True, False)}
                for worker in workers.values():
                    worker.ask(do="simulate", monitor=True, accuracy=5e-4)  # compiles the twin
                for r in range(monitor_repeats):  # interleaved, on and off in turn first
                    for name, worker in workers.items():
                        for on in (r % 2 == 0, r % 2 == 1):
                            walls[name, on].append(worker.ask(do="simulate", monitor=on, accuracy=5e-4)["wall_seconds"])
                for name in workers:
                    on, off = walls[name, True], walls[name, False]
                    monitor.append({"N": n, "tree": name, "monitor_on_s": statistics.median(on),
                                    "monitor_off_s": statistics.median(off),
                                    "monitor_cost_ms": 1e3 * statistics.median(a - b for a, b in zip(on, off))})
            for worker in workers.values():
                worker.close()
    return rows, monitor


def table(rows: list[dict], keys: list[str]) -> str:
    def cell(v):
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(cell(r.get(k, "")) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 64, 256])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sections", nargs="+", default=["build", "run", "eval", "energy"],
                        choices=["build", "run", "eval", "energy"])
    parser.add_argument("--energy-sizes", type=int, nargs="+", default=[16, 256, 1024])
    parser.add_argument("--energy-baseline", default=None, help="git revision to compare the energy rows with")
    parser.add_argument("--monitor-size", type=int, default=256)
    parser.add_argument("--monitor-repeats", type=int, default=15)
    parser.add_argument("--out", default=None, help="directory for bench_twin.json")
    args = parser.parse_args(argv)
    results = {}
    if "build" in args.sections:
        builds = results["build"] = [build_row(n) for n in args.sizes]
        print("## Build (generate + compile), uncached and cached\n")
        print(table(builds, ["N", "diagram_s", "read_s", "compile_s", "compiler_cpu_s", "uncached_s", "cached_s",
                             "cache_hit", "lines", "kernels"]))
    if "run" in args.sections:
        run = results["run"] = run_rows(args.repeats)
        print("\n## Case 2, RK5 accuracy 1e-6, 100 s (medians of interleaved runs, wall s)\n")
        print(table([run], ["twin_bare", "interpreted_bare", "speedup_bare", "twin_simulate", "interpreted_simulate",
                            "speedup_simulate", "final_q_difference", "twin_vs_reference", "interpreted_vs_reference"]))
    if "eval" in args.sections:
        evals = results["evaluation"] = [eval_row(n) for n in args.sizes]
        print("\n## One derivative evaluation (µs)\n")
        print(table(evals, ["N", "c_us", "twin_leaf_us", "interpreted_us", "c-O1_us", "c-O2_us", "compiler_cpu-O1_s",
                            "compiler_cpu-O2_s"]))
    if "energy" in args.sections:
        energy, monitor = energy_rows(args.energy_sizes, args.repeats, args.energy_baseline, args.monitor_size,
                                      args.monitor_repeats)
        results.update(energy=energy, monitor=monitor)
        print("\n## energy.c: writing it and one flexform_energy_rate call (medians of interleaved runs)\n")
        print(table(energy, ["N", "tree", "generate_s", "energy_rate_us", "max_rel_difference"]))
        print(f"\n## The monitor's cost at N = {args.monitor_size}, simulate(accuracy=5e-4), wall_seconds\n")
        print(table(monitor, ["N", "tree", "monitor_on_s", "monitor_off_s", "monitor_cost_ms"]))
    if args.out:
        path = Path(args.out) / "bench_twin.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(results, indent=2))
        print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
