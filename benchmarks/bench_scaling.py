"""Issue 5, target 2: cost per simulated second per manipulator for teams of N = 4 ... 256.

Teams are rigid triangulated strips (``flexform_drake.teams.triangulated_strip``): a mixed
team with 3 underactuated arms for the distance method and 2 for the displacement method,
10 s simulated with the default ``simulate`` path (monitor on). Each run is a fresh
subprocess, so its peak memory (ru_maxrss) and diagram build time are its own. The scipy
RK45 peer runs on the same scenario (rtol 1e-6, atol 1e-9).

Run:  .venv/bin/python benchmarks/bench_scaling.py [--sizes 4 16 64 256] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DURATION = 10.0
UNDERACTUATED = {"distance": 3, "displacement": 2}


def child(method: str, n: int, which: str) -> dict:
    """Runs one measurement in this process and returns its figures."""
    from flexform_drake.diagram import build_formation_diagram
    from flexform_drake.simulation import simulate
    from flexform_drake.teams import triangulated_strip

    scenario = triangulated_strip(n, num_underactuated=UNDERACTUATED[method], method=method, duration=DURATION)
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
    out.update(method=method, n=n, which=which, per_arm=out["wall"] / DURATION / n)
    return out


def measure(method: str, n: int, which: str) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", method, str(n), which],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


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

    lines = [f"Machine: {platform.machine()}, {os.cpu_count()} cores; measured {time.strftime('%Y-%m-%d %H:%M')}.", "",
             "| method | N | path | integrator | build (s) | wall (s) | evaluations | wall / sim s / arm | "
             "peak RSS (MiB) | monitor |", "|---|---:|---|---|---:|---:|---:|---:|---:|---|"]
    for r in sorted(rows, key=lambda r: (r["method"], r["n"], r["which"])):
        lines.append(f"| {r['method']} | {r['n']} | {r['which']} | {r.get('integrator', 'RK45')} | "
                     f"{r.get('build', float('nan')):.2f} | {r['wall']:.2f} | {r['evals']} | {r['per_arm']:.2e} | "
                     f"{r['peak_rss_mib']:.0f} | {r.get('monitor', '')[:20]} |")
    for method in UNDERACTUATED:
        per = {r["n"]: r["per_arm"] for r in rows if r["method"] == method and r["which"] == "ours"}
        if 16 in per and 256 in per:
            lines.append(f"\n{method}: cost per arm grows {per[256] / per[16]:.2f}x from N = 16 to N = 256 "
                         "(target <= 1.5x).")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 64, 256])
    parser.add_argument("--peer-max", type=int, default=256, help="largest N for the scipy peer")
    parser.add_argument("--out", type=Path, default=HERE / "results")
    parser.add_argument("--child", nargs=3, metavar=("METHOD", "N", "WHICH"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], int(args.child[1]), args.child[2])))
        return
    rows = []
    for method in UNDERACTUATED:
        for n in args.sizes:
            for which in ("ours", "peer"):
                if which == "peer" and n > args.peer_max:
                    continue
                row = measure(method, n, which)
                print(json.dumps(row), flush=True)
                rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown(rows)
    print(text)
    (args.out / "scaling.md").write_text(text)
    (args.out / "scaling.json").write_text(json.dumps(rows, indent=1))
    plot(rows, args.out / "scaling.png")


if __name__ == "__main__":
    main()
