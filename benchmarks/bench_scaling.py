"""Issue 5, target 2: cost per simulated second per manipulator for teams of N = 4 ... 256.

Teams are rigid triangulated strips (``flexform_drake.scenario.teams.triangulated_strip``): a mixed
team with 3 underactuated arms for the distance method and 2 for the displacement method,
10 s simulated with the default ``simulate`` path (monitor on). Each run is a fresh
subprocess, so its peak memory (ru_maxrss) and diagram build time are its own. The scipy
RK45 peer runs on the same scenario (rtol 1e-6, atol 1e-9).

Every size is run for several seeds of the strip (bases and q(0)) and the table shows medians:
with one seed the step count follows the random draw, not N. The integrator's error norm is
the largest error over all states, so one hard arm sets every step; in seed 0 the passive joints
start further from rest as N grows (0.017, 0.069, 0.165 rad at N = 16, 64, 256), which alone
raised the displacement runs' evaluations by 1.7x. Over seeds 0-7 at N = 16 the evaluations
range 1120-2163. The table also gives the cost per evaluation per arm, which is free of this
draw.

Run:  .venv/bin/python benchmarks/bench_scaling.py [--sizes 4 16 64 256] [--seeds 0 1 2] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DURATION = 10.0
UNDERACTUATED = {"distance": 3, "displacement": 2}


def child(method: str, n: int, which: str, seed: int) -> dict:
    """Runs one measurement in this process and returns its figures."""
    from flexform_drake.scenario.teams import triangulated_strip
    from flexform_drake.sim.diagram import build_formation_diagram
    from flexform_drake.sim.simulation import simulate

    scenario = triangulated_strip(n, num_underactuated=UNDERACTUATED[method], method=method, duration=DURATION,
                                  seed=seed)
    if which == "peer":
        sys.path.insert(0, str(HERE))
        import scipy_peer

        error, wall, evals, _ = scipy_peer.run(scenario, duration=DURATION, rtol=1e-6, atol=1e-9)
        out = {"wall": wall, "evals": evals, "error": error}
    else:
        start = time.perf_counter()
        build_formation_diagram(scenario)
        build = time.perf_counter() - start
        result = simulate(scenario)
        s = result.summary()
        out = {"wall": s["wall_seconds"], "evals": s["derivative_evaluations"], "steps": s["steps"],
               "error": s["max_formation_error"], "monitor": s["monitor"], "build": build,
               "integrator": result.integrator, "accuracy": result.accuracy}
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out.update(method=method, n=n, which=which, seed=seed, per_arm=out["wall"] / DURATION / n,
               per_eval_arm=out["wall"] / out["evals"] / n)
    return out


def measure(method: str, n: int, which: str, seed: int) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", method, str(n), which, str(seed)],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def medians(rows) -> list[dict]:
    """One row per (method, N, path): the median over seeds of every figure (and the per-arm range)."""
    groups = {}
    for r in rows:
        groups.setdefault((r["method"], r["n"], r["which"]), []).append(r)
    out = []
    for _, group in sorted(groups.items()):
        row = dict(group[0])
        for key in ("wall", "evals", "per_arm", "per_eval_arm", "peak_rss_mib", "build"):
            if key in row:
                row[key] = float(np.median([g[key] for g in group]))
        row["per_arm_range"] = (min(g["per_arm"] for g in group), max(g["per_arm"] for g in group))
        row["monitor"] = ", ".join(sorted({g.get("monitor", "") for g in group}))
        row["seeds"] = len(group)
        out.append(row)
    return out


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for method in UNDERACTUATED:
        for which, style in (("ours", "o-"), ("peer", "s--")):
            pts = sorted((r["n"], r["per_arm"]) for r in rows if r["method"] == method and r["which"] == which)
            if pts:
                label = f"{'flexform-drake' if which == 'ours' else 'scipy RK45 peer'}, {method}"
                ax.loglog(*zip(*pts), style, label=label)
    ax.set_xlabel("team size N")
    ax.set_ylabel("wall s per simulated s per manipulator")
    ax.set_title("Scaling on triangulated strips (10 s simulated)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def markdown(rows) -> str:
    import os
    import platform

    seeds = max(r["seeds"] for r in rows)
    lines = [f"Machine: {platform.machine()}, {os.cpu_count()} cores; measured {time.strftime('%Y-%m-%d %H:%M')}; "
             f"medians over {seeds} seeds of the strip.", "",
             "| method | N | path | integrator | build (s) | wall (s) | evaluations | wall / sim s / arm (range) | "
             "µs / evaluation / arm | peak RSS (MiB) | monitor |",
             "|---|---:|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lo, hi = r["per_arm_range"]
        lines.append(f"| {r['method']} | {r['n']} | {r['which']} | {r.get('integrator', 'RK45')} | "
                     f"{r.get('build', float('nan')):.2f} | {r['wall']:.2f} | {r['evals']:.0f} | "
                     f"{r['per_arm']:.2e} ({lo:.1e}-{hi:.1e}) | {r['per_eval_arm'] * 1e6:.1f} | "
                     f"{r['peak_rss_mib']:.0f} | {r.get('monitor', '')[:20]} |")
    for method in UNDERACTUATED:
        ours = {r["n"]: r for r in rows if r["method"] == method and r["which"] == "ours"}
        if 16 in ours and 256 in ours:
            growth = ours[256]["per_arm"] / ours[16]["per_arm"]
            per_eval = ours[256]["per_eval_arm"] / ours[16]["per_eval_arm"]
            lines.append(f"\n{method}: cost per arm grows {growth:.2f}x from N = 16 to N = 256 (target <= 1.5x); "
                         f"per evaluation per arm {per_eval:.2f}x, evaluations "
                         f"{ours[256]['evals'] / ours[16]['evals']:.2f}x.")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 64, 256])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="strip seeds per size")
    parser.add_argument("--peer-max", type=int, default=256, help="largest N for the scipy peer")
    parser.add_argument("--out", type=Path, default=HERE / "results")
    parser.add_argument("--child", nargs=4, metavar=("METHOD", "N", "WHICH", "SEED"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], int(args.child[1]), args.child[2], int(args.child[3]))))
        return
    runs = []
    for seed in args.seeds:
        for method in UNDERACTUATED:
            for n in args.sizes:
                for which in ("ours", "peer"):
                    if which == "peer" and n > args.peer_max:
                        continue
                    row = measure(method, n, which, seed)
                    print(json.dumps(row), flush=True)
                    runs.append(row)
    rows = medians(runs)
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown(rows)
    print(text)
    (args.out / "scaling.md").write_text(text)
    (args.out / "scaling.json").write_text(json.dumps(runs, indent=1))
    plot(rows, args.out / "scaling.png")


if __name__ == "__main__":
    main()
