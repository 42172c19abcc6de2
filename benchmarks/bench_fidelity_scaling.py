"""Scaling at equal fidelity — rigid triangulated strips of N = 4, 16, 64, 256 arms (3
underactuated, distance method, 10 s simulated), every path timed at the loosest setting of its ladder whose final
q is within ``--fidelity`` of the tight reference (as bench_fidelity.py), medians of runs interleaved over every
size and path (so the ratios between sizes are measured side by side as well).

Reported per N: wall (integration) and call for every path, the cost per arm per simulated second, the library's
default path with the twin build included, and the twin build alone — uncached (a fresh cache directory: C
generation + compiler) and cached (the library loaded from the cache). Writes scaling_fidelity.md/.json under
``--out`` and the plot docs/img/scaling_fidelity.png.

Run:  .venv/bin/python benchmarks/bench_fidelity_scaling.py [--sizes 4 16 64 256] [--repeats 3] [--interpreted-max 16]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numba_peer  # noqa: E402
import paths  # noqa: E402
import reference  # noqa: E402
from bench_fidelity import machine  # noqa: E402
from report import save_per_arm_plot  # noqa: E402

from flexform_drake.scenario.teams import triangulated_strip  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DURATION = 10.0


def build_times(scenario) -> dict:
    """Seconds to build the diagram and its twin: uncached (fresh cache dir) and cached (the same dir again)."""
    from flexform_drake.sim.compile import compile_formation
    from flexform_drake.sim.diagram import build_formation_diagram

    out = {}
    with tempfile.TemporaryDirectory() as cache:
        for label in ("uncached", "cached"):
            start = time.perf_counter()
            handles = build_formation_diagram(scenario)
            built = time.perf_counter()
            twin = compile_formation(handles, cache_dir=cache)
            done = time.perf_counter()
            out[label] = {"diagram": built - start, "twin": done - built, "total": done - start,
                          "cached": bool(twin is not None and twin.cached)}
            if twin is not None and label == "uncached":
                out["timings"] = dict(twin.timings)
    return out


def measure(sizes, fidelity, repeats, interpreted_max) -> list[dict]:
    rows = []
    for n in sizes:
        scenario = triangulated_strip(n, num_underactuated=3, method="distance", duration=DURATION, seed=0)
        numba_peer.warm_up(scenario)
        q_ref = reference.reference_q(scenario)
        build = build_times(scenario) if paths.HAS_COMPILED else {}
        entries = paths.calibrated_entries(scenario, fidelity, q_ref, interpreted=n <= interpreted_max,
                                           label=f"N={n} ")
        rows.append({"n": n, "build": build, "paths": entries, "scenario": scenario})
    # Timed runs interleaved over every size and path (the per-arm ratio between sizes is side by side too).
    for _ in range(repeats):
        for row in rows:
            for e in row["paths"]:
                paths.time_entry(e, row["scenario"])
    for row in rows:
        for e in row["paths"]:
            paths.reduce_entry(e)
            e["per_arm_second"] = e["wall"] / (row["n"] * DURATION)
        del row["scenario"]
    return rows


def markdown(rows, fidelity, repeats) -> str:
    lines = [f"Triangulated strips (3 underactuated arms, distance method, {DURATION:g} s, seed 0), fidelity "
             f"{fidelity:.0e} rad, medians of {repeats} interleaved runs. Machine: {machine()}, shared (noisy); "
             f"{time.strftime('%Y-%m-%d %H:%M')} UTC.", "",
             "| N | path | setting | wall (s) | call (s) | µs per arm per simulated s | deviation (rad) | "
             "wall / default's |", "|---:|---|---|---:|---:|---:|---:|---:|"]
    for row in rows:
        default = next(e for e in row["paths"] if e["name"].startswith("flexform-drake default"))
        for e in row["paths"]:
            flag = "" if e["meets"] else " (misses)"
            lines.append(f"| {row['n']} | {e['name']} | {e['describe']}{flag} | {e['wall']:.4f} | {e['call']:.4f} | "
                         f"{1e6 * e['per_arm_second']:.1f} | {e['deviation']:.1e} | "
                         f"{e['wall'] / default['wall']:.2f} |")
    if rows and rows[0]["build"]:
        lines += ["", "Twin build (diagram build + C generation + compile; cached: the same source again):", "",
                  "| N | diagram (s) | twin uncached (s) | of which read / compile (s) | total uncached (s) | "
                  "twin cached (s) | total cached (s) |", "|---:|---:|---:|---:|---:|---:|---:|"]
        for row in rows:
            b = row["build"]
            t = b.get("timings", {})
            lines.append(f"| {row['n']} | {b['uncached']['diagram']:.3f} | {b['uncached']['twin']:.3f} | "
                         f"{t.get('read', float('nan')):.3f} / {t.get('compile', float('nan')):.3f} | "
                         f"{b['uncached']['total']:.3f} | {b['cached']['twin']:.3f} | {b['cached']['total']:.3f} |")
    return "\n".join(lines) + "\n"


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.8))
    ax.set_prop_cycle(color=plt.cm.tab20.colors)  # one colour per path: there are more than ten
    kinds = {e["name"]: e["kind"] for r in rows for e in r["paths"]}
    for name in dict.fromkeys(e["name"] for r in rows for e in r["paths"]):
        pts = [(r["n"], 1e6 * e["per_arm_second"]) for r in rows for e in r["paths"] if e["name"] == name]
        ax.plot(*zip(*pts), marker="o", linestyle="--" if kinds[name] == "peer" else "-", label=name)
    defaults = [(r["n"], next(e for e in r["paths"] if e["name"].startswith("flexform-drake default"))) for r in rows]
    ax.plot([n for n, _ in defaults], [1e6 * e["call"] / (n * DURATION) for n, e in defaults], marker="D",
            linestyle="-.", color="0.3", label="default simulate(): whole call (build, cached twin, run, result)")
    if rows[0]["build"]:
        pts = [(n, 1e6 * (e["wall"] + r["build"]["uncached"]["total"]) / (n * DURATION))
               for (n, e), r in zip(defaults, rows)]
        ax.plot(*zip(*pts), marker="s", linestyle=":", color="k", label="default simulate() + uncached build")
    save_per_arm_plot(fig, ax, path, xlabel="arms N",
                      title="Equal fidelity: final q within 1e-7 rad of the tight reference",
                      fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="*", default=[4, 16, 64, 256])
    parser.add_argument("--fidelity", type=float, default=1e-7)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--interpreted-max", type=int, default=16, help="run the interpreted diagram up to this N")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--plot", type=Path, default=ROOT / "docs" / "img" / "scaling_fidelity.png")
    args = parser.parse_args(argv)
    rows = measure(args.sizes, args.fidelity, args.repeats, args.interpreted_max)
    text = markdown(rows, args.fidelity, args.repeats)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scaling_fidelity.md").write_text(text)
    (args.out / "scaling_fidelity.json").write_text(json.dumps(rows, indent=1, default=str))
    plot(rows, args.plot)


if __name__ == "__main__":
    main()
