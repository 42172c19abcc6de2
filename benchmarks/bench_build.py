"""The whole call, scenario -> SimulationResult: ``ff.simulate(triangulated_strip(N, num_underactuated=3),
duration=10)`` at the library's defaults (compiled twin, monitor on), for N = 16 ... 1024.

Per N: the warm call (same process, the twin's library cached, medians of runs interleaved over the sizes):
the default one, which recalls the twin from the scenario without building the diagram (``sim.recall``), and
beside it, interleaved, the same call through a factory of the caller's (``build=``), which builds the
interpreted diagram and reads it for the twin (the path of every call that cannot recall). For the recalled
call: its integration (``result.wall_seconds``: Initialize + AdvanceTo); for the built call its two largest
parts, timed one by one in the same process: building the diagram and the twin (reading the diagram, loading
the cached library, the twin's Diagram). The first call runs in a fresh process with an empty cache directory
(C generation and the compiler included; imports and the scenario not). Also: validating the scenario (the
rigidity test) and the cost per arm per simulated second of the whole call. Writes build.md/.json under
``--out`` and the plot docs/img/build_scaling.png.

With ``--baseline DIR`` (a source tree of another revision: ``git archive REV | tar -x -C DIR``) the two
trees are also run side by side, each N in a fresh process per tree and repeat, interleaved (tree A, tree B,
tree A, ...): the scenario, the first call in the process (the twin's library cached from earlier runs) and
the second (warm) call. Writes build_baseline.md/.json.

With ``--baseline DIR --first-calls`` it runs only first calls, each in a fresh process with an empty
cache directory, interleaved over the two trees (``--repeats`` each): the whole call and its parts, timed
by wrapping the library's own functions (a part a tree lacks counts zero): importing ``sim.simulation``
(the first ``ff.simulate``), the diagram (``add_formation`` and the root's ``build``), reading it for the
twin (``compile._read``), writing the C sources (inside ``each_source``), compiling (``toolchain._compile``
less the sources written in it) and the rest (the twin's Diagram, the integration, the result). Writes
build_first_calls.md/.json.

With ``--profile N`` it writes the cProfile of one warm call at N, recalled (build_profile_<N>.txt) and
built (build_profile_<N>_built.txt): where the time of the whole call goes.

Run:  .venv/bin/python benchmarks/bench_build.py [--sizes 16 64 256 1024] [--repeats 3] [--baseline DIR]
      .venv/bin/python benchmarks/bench_build.py --baseline DIR --first-calls --sizes 256 1024 --repeats 5
      .venv/bin/python benchmarks/bench_build.py --profile 256
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fidelity import machine  # noqa: E402
from report import save_per_arm_plot  # noqa: E402

import flexform_drake as ff  # noqa: E402
from flexform_drake.scenario.teams import triangulated_strip  # noqa: E402
from flexform_drake.sim.compile import compile_formation  # noqa: E402
from flexform_drake.sim.diagram import build_formation_diagram  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DURATION = 10.0
IN_PROCESS = """
import json, sys, time
import flexform_drake as ff
from flexform_drake.scenario.teams import triangulated_strip
start = time.perf_counter()
scenario = triangulated_strip({n}, num_underactuated=3)
made = time.perf_counter() - start
start = time.perf_counter()
ff.simulate(scenario, duration={duration})
first = time.perf_counter() - start
start = time.perf_counter()
result = ff.simulate(scenario, duration={duration})
print(json.dumps({{"scenario": made, "first": first, "warm": time.perf_counter() - start,
                  "wall": result.wall_seconds}}))
"""
FIRST_CALL = """
import json, sys, time
import flexform_drake as ff
from flexform_drake.scenario.teams import triangulated_strip
scenario = triangulated_strip({n}, num_underactuated=3)
start = time.perf_counter()
result = ff.simulate(scenario, duration={duration})
print(json.dumps({{"call": time.perf_counter() - start, "wall": result.wall_seconds}}))
"""

FIRST_PARTS = """
import json, time
import flexform_drake as ff
from flexform_drake.scenario.teams import triangulated_strip
scenario = triangulated_strip({n}, num_underactuated=3)
parts = dict(diagram=0.0, read=0.0, sources=0.0, compile=0.0)

def timed(owner, name, part):
    function = getattr(owner, name, None)
    if function is None:
        return
    def wrapped(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            parts[part] += time.perf_counter() - start
    setattr(owner, name, wrapped)

start = time.perf_counter()
from flexform_drake.sim import simulation
parts["import"] = time.perf_counter() - start
from flexform_drake.sim import compile, diagram, toolchain
timed(diagram, "add_formation", "diagram")
timed(diagram.FormationDiagram, "build", "diagram")
timed(compile, "_read", "read")
timed(toolchain, "_compile", "compile")
each_source = compile._Reading.each_source

def each_source_timed(self):
    items = each_source(self)
    while True:
        start = time.perf_counter()
        item = next(items, None)
        parts["sources"] += time.perf_counter() - start
        if item is None:
            return
        yield item

compile._Reading.each_source = each_source_timed
start = time.perf_counter()
result = simulation.simulate(scenario, duration={duration})
parts["call"] = time.perf_counter() - start + parts["import"]
parts["compile"] -= parts["sources"]
parts["rest"] = parts["call"] - sum(parts[k] for k in ("import", "diagram", "read", "sources", "compile"))
print(json.dumps(dict(parts, path=result.path)))
"""
PARTS = ("call", "import", "diagram", "read", "sources", "compile", "rest")


def _run_in(path: Path, script: str, cache: str) -> dict:
    """The last line of ``script`` run by a fresh Python on the source tree ``path`` with the twin cache
    ``cache``, as JSON."""
    env = dict(os.environ, PYTHONPATH=str(path), FLEXFORM_CACHE_DIR=cache)
    run = subprocess.run([sys.executable, "-W", "ignore", "-c", script], env=env, cwd=path, capture_output=True,
                         text=True, check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


def first_calls(sizes, repeats, baseline: Path) -> dict:
    """Per tree and N, the first call's parts in fresh processes with empty caches, interleaved over the trees."""
    trees = {"baseline": baseline.resolve(), "this tree": ROOT}
    out = {tree: {n: [] for n in sizes} for tree in trees}
    for _ in range(repeats):
        for n in sizes:
            for tree, path in trees.items():
                with tempfile.TemporaryDirectory() as cache:
                    out[tree][n].append(_run_in(path, FIRST_PARTS.format(n=n, duration=DURATION), cache))
    return out


def _head(description: str, columns: list[str]) -> list[str]:
    """The lines of a table's description and head, columns N and tree first."""
    return [description, "", "| N | tree | " + " | ".join(columns) + " |", "|---:|---|" + "---:|" * len(columns)]


def first_calls_markdown(runs: dict, baseline: Path) -> str:
    repeats = len(next(iter(runs["this tree"].values())))
    lines = _head(f"First call, fresh process, empty cache: this tree and the baseline tree {baseline}, "
                  f"interleaved, medians of {repeats} (min in brackets); parts timed by wrapping the library's "
                  f"functions (see the module's docstring). Machine: {machine()}, shared; 1-minute load at the end "
                  f"{os.getloadavg()[0]:.1f}; {time.strftime('%Y-%m-%d %H:%M')} UTC.",
                  ["first call (s)", "import", "diagram", "read", "sources", "compile", "rest"])
    for n in runs["this tree"]:
        for tree in ("baseline", "this tree"):
            rows = runs[tree][n]
            cells = [f"{statistics.median(r[k] for r in rows):.3f}" for k in PARTS]
            cells[0] = f"{statistics.median(r['call'] for r in rows):.2f} [{min(r['call'] for r in rows):.2f}]"
            lines.append(f"| {n} | {tree} | " + " | ".join(cells) + " |")
        ratio = statistics.median(r["call"] for r in runs["this tree"][n]) / statistics.median(
            r["call"] for r in runs["baseline"][n])
        lines.append(f"| {n} | this tree / baseline | {ratio:.2f} | | | | | | |")
    return "\n".join(lines) + "\n"


def side_by_side(sizes, repeats, baseline: Path) -> dict:
    """Each tree's scenario, first and warm call per N, fresh processes interleaved over trees and sizes."""
    trees = {"baseline": baseline.resolve(), "this tree": ROOT}
    out = {tree: {n: [] for n in sizes} for tree in trees}
    with tempfile.TemporaryDirectory() as caches:
        for _ in range(repeats):
            for n in sizes:
                for tree, path in trees.items():
                    out[tree][n].append(_run_in(path, IN_PROCESS.format(n=n, duration=DURATION),
                                                str(Path(caches) / tree.replace(" ", "_"))))
    return out


def baseline_markdown(runs: dict, baseline: Path) -> str:
    keys = ("scenario", "first", "warm", "wall")
    lines = _head(f"Side by side: this tree and the baseline tree {baseline} (each N in a fresh process per tree "
                  f"and repeat, interleaved; medians of {len(next(iter(runs['this tree'].values())))}; the twin's "
                  f"library compiled in the first repeat and cached after). Machine: {machine()}, shared (noisy); "
                  f"{time.strftime('%Y-%m-%d %H:%M')} UTC.",
                  ["scenario (s)", "first call in process (s)", "warm call (s)", "integration (s)"])
    for n in runs["this tree"]:
        for tree in ("baseline", "this tree"):
            m = {k: statistics.median(r[k] for r in runs[tree][n]) for k in keys}
            lines.append(f"| {n} | {tree} | {m['scenario']:.3f} | {m['first']:.2f} | {m['warm']:.3f} | "
                         f"{m['wall']:.3f} |")
    return "\n".join(lines) + "\n"


def scenario_of(n: int):
    return triangulated_strip(n, num_underactuated=3)


def first_call(n: int) -> dict:
    """The first call in a fresh process with an empty twin cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, FLEXFORM_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
        out = subprocess.run([sys.executable, "-c", FIRST_CALL.format(n=n, duration=DURATION)], env=env,
                             capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def built(scenario, **kwargs):
    """``build_formation_diagram`` as a factory of the caller's: the twin is never recalled."""
    return build_formation_diagram(scenario, **kwargs)


def warm_call(scenario, build=build_formation_diagram) -> dict:
    start = time.perf_counter()
    result = ff.simulate(scenario, duration=DURATION, build=build)
    call = time.perf_counter() - start
    return {"call": call, "wall": result.wall_seconds, "status": result.monitor.status}


def parts(scenario) -> dict:
    """The host's parts, one by one: diagram, twin (cached library), and validation of the scenario."""
    start = time.perf_counter()
    handles = build_formation_diagram(scenario)
    built = time.perf_counter()
    twin = compile_formation(handles)
    done = time.perf_counter()
    start_validate = time.perf_counter()
    scenario.graph.is_infinitesimally_rigid(scenario.x_star)
    validate = time.perf_counter() - start_validate
    return {"diagram": built - start, "twin": done - built, "twin_cached": bool(twin is not None and twin.cached),
            "rigidity": validate}


def profile(n: int, out: Path) -> None:
    """The cProfile of one warm whole call at ``n`` (cumulative and own time, the top 40 each): the default
    call (the twin recalled, build_profile_<n>.txt) and the built one (build_profile_<n>_built.txt)."""
    scenario = scenario_of(n)
    warm_call(scenario)
    out.mkdir(parents=True, exist_ok=True)
    for suffix, build, what in (("", build_formation_diagram, "the twin recalled"),
                                ("_built", built, "the diagram built and read for the twin")):
        warm_call(scenario, build=build)
        profiler = cProfile.Profile()
        profiler.enable()
        row = warm_call(scenario, build=build)
        profiler.disable()
        text = io.StringIO()
        text.write(f"Warm whole call at N = {n}, {what}: {row['call']:.3f} s, integration {row['wall']:.3f} s "
                   f"(under cProfile). Machine: {machine()}, shared, 1-minute load {os.getloadavg()[0]:.1f}; "
                   f"{time.strftime('%Y-%m-%d %H:%M')} UTC.\n\n")
        for order in ("cumulative", "tottime"):
            pstats.Stats(profiler, stream=text).strip_dirs().sort_stats(order).print_stats(40)
        (out / f"build_profile_{n}{suffix}.txt").write_text(text.getvalue())
        print(text.getvalue()[:2000])


def measure(sizes, repeats) -> list[dict]:
    rows = []
    for n in sizes:
        start = time.perf_counter()
        scenario = scenario_of(n)
        made = time.perf_counter() - start
        rows.append({"n": n, "scenario_s": made, "first": first_call(n), "scenario": scenario,
                     "warm": [], "built": [], "parts": []})
        warm_call(scenario)  # the twin's library in the cache, the memos warm
    for _ in range(repeats):  # interleaved over the sizes
        for row in rows:
            row["warm"].append(warm_call(row["scenario"]))
            row["built"].append(warm_call(row["scenario"], build=built))
            row["parts"].append(parts(row["scenario"]))
    for row in rows:
        del row["scenario"]
        for key in ("call", "wall"):
            row[key] = statistics.median(w[key] for w in row["warm"])
        for key in ("diagram", "twin", "rigidity"):
            row[key] = statistics.median(p[key] for p in row["parts"])
        row["built_call"] = statistics.median(w["call"] for w in row["built"])
        row["built_over_call"] = row["built_call"] / row["call"]
        row["host"] = row["call"] - row["wall"]
        row["per_arm_second"] = row["call"] / (row["n"] * DURATION)
        row["call_over_wall"] = row["call"] / row["wall"]
    return rows


def markdown(rows, repeats) -> str:
    lines = [f"Whole call `ff.simulate(triangulated_strip(N, num_underactuated=3), duration={DURATION:g})` at the "
             f"defaults (compiled twin, monitor on); warm: medians of {repeats} runs interleaved over N, the twin's "
             f"library cached: recalled from the scenario (the default), and built (the diagram built and read for "
             f"the twin: a factory of the caller's), interleaved; first: a fresh process, empty cache (C "
             f"generation and compiler included); diagram and twin: the built call's parts. "
             f"Machine: {machine()}, shared (noisy); {time.strftime('%Y-%m-%d %H:%M')} UTC.", "",
             "| N | first call (s) | warm call, recalled (s) | integration (s) | call / integration | "
             "warm call, built (s) | built / recalled | diagram (s) | twin, cached (s) | "
             "µs per arm per simulated s (recalled) | µs per arm per simulated s (built) | "
             "scenario + validation (s) | rigidity test (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['n']} | {r['first']['call']:.2f} | {r['call']:.3f} | {r['wall']:.3f} | "
                     f"{r['call_over_wall']:.2f} | {r['built_call']:.3f} | {r['built_over_call']:.2f} | "
                     f"{r['diagram']:.3f} | {r['twin']:.3f} | {1e6 * r['per_arm_second']:.1f} | "
                     f"{1e6 * r['built_call'] / (r['n'] * DURATION):.1f} | {r['scenario_s']:.3f} | "
                     f"{r['rigidity']:.4f} |")
    per_arm = [r["per_arm_second"] for r in rows]
    lines += ["", f"Cost per arm per simulated second of the warm whole call (recalled): max / min over N = "
                  f"{max(per_arm) / min(per_arm):.2f}. 1-minute load at the end: {os.getloadavg()[0]:.1f}."]
    return "\n".join(lines) + "\n"


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    n = [r["n"] for r in rows]
    curves = (("call", "whole call (warm, recalled)", "-o"), ("built_call", "whole call (warm, built)", "-D"),
              ("wall", "integration (Initialize + AdvanceTo)", "-s"),
              ("diagram", "diagram build (built call)", ":^"),
              ("twin", "twin read, cached library (built call)", ":v"))
    for key, label, style in curves:
        ax.plot(n, [1e6 * r[key] / (r["n"] * DURATION) for r in rows], style, label=label)
    ax.plot(n, [1e6 * r["first"]["call"] / (r["n"] * DURATION) for r in rows], "--x", label="first call (compiler)")
    save_per_arm_plot(fig, ax, path, xlabel="arms N (triangulated strip, 3 underactuated)",
                      title=f"ff.simulate, {DURATION:g} s simulated, defaults", fontsize=8)


def _write(out: Path, name: str, text: str, data) -> None:
    """Prints ``text`` and writes it as ``out/name.md``, ``data`` as ``out/name.json``."""
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text(text)
    (out / f"{name}.json").write_text(json.dumps(data, indent=1))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="*", default=[16, 64, 256, 1024])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--plot", type=Path, default=ROOT / "docs" / "img" / "build_scaling.png")
    parser.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                        help="also run this source tree of another revision side by side (only that)")
    parser.add_argument("--first-calls", action="store_true",
                        help="with --baseline: only first calls with empty caches, with their parts")
    parser.add_argument("--profile", type=int, default=None, metavar="N",
                        help="only write the cProfile of one warm call at N")
    args = parser.parse_args(argv)
    if args.profile is not None:
        profile(args.profile, args.out)
        return
    if args.baseline is not None:
        first = args.first_calls
        runs = (first_calls if first else side_by_side)(args.sizes, args.repeats, args.baseline)
        _write(args.out, "build_first_calls" if first else "build_baseline",
               (first_calls_markdown if first else baseline_markdown)(runs, args.baseline), runs)
        return
    rows = measure(args.sizes, args.repeats)
    _write(args.out, "build", markdown(rows, args.repeats), rows)
    plot(rows, args.plot)


if __name__ == "__main__":
    main()
