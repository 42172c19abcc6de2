"""The performance targets, each with its measured figure, from the JSON that bench_defaults.py, bench_fidelity.py and
bench_fidelity_scaling.py wrote (no new measurement): the summary tables of docs/performance.md.

Run:  .venv/bin/python benchmarks/report.py [--results benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEFAULT = "flexform-drake default simulate()"
TWIN = "compiled twin, bare Simulator"


def _best(entries, prefix):
    meeting = [e for e in entries if e["name"].startswith(prefix) and e["meets"]]
    return min(meeting, key=lambda e: e["wall"]) if meeting else None


def scaling_table(rows) -> str:
    lines = ["| N | default simulate() | twin, bare Simulator | best numpy + solve_ivp | best numba + solve_ivp | "
             "numba loop | default + uncached build | twin build uncached / cached (s) | diagram build (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        n, paths = row["n"], row["paths"]
        us = {}
        for key, prefix in (("default", DEFAULT), ("twin", TWIN), ("numpy", "numpy RHS"), ("numba", "numba RHS"),
                            ("loop", "numba Dormand")):
            e = _best(paths, prefix)
            us[key] = f"{1e6 * e['per_arm_second']:.0f}" if e else "misses"
        b = row.get("build") or {}
        default = _best(paths, DEFAULT)
        with_build = (f"{1e6 * (default['wall'] + b['uncached']['total']) / (n * 10.0):.0f}" if b and default
                      else "-")
        build = f"{b['uncached']['twin']:.2f} / {b['cached']['twin']:.2f}" if b else "-"
        diagram = f"{b['uncached']['diagram']:.2f}" if b else "-"
        lines.append(f"| {n} | {us['default']} | {us['twin']} | {us['numpy']} | {us['numba']} | {us['loop']} | "
                     f"{with_build} | {build} | {diagram} |")
    return "\n".join(lines)


def targets(defaults, fidelity, scaling) -> str:
    out = []
    if defaults:
        chosen = [r for r in defaults if r["margin"]]
        b = min(chosen, key=lambda r: r["evals"]) if chosen else None
        if b:
            out.append(f"- Default within 1e-6 rad (Cases 1-3, both methods): worst {b['worst_deviation']:.1e} rad "
                       f"(q̇: {b.get('worst_velocity', float('nan')):.1e} rad/s) at {b['integrator']} "
                       f"{b['accuracy']:.0e}, max step {b['max_step']:g} s — met. Energy balance <= 1e-6 U(0): "
                       f"worst {b['worst_energy']:.1e} U(0) — met.")
    if fidelity:
        default = next(e for e in fidelity if e["name"] == DEFAULT)
        twin = next((e for e in fidelity if e["name"] == TWIN), None)
        numba = _best(fidelity, "numba RHS")
        if numba:
            ratio = numba["wall"] / default["wall"]
            text = (f"- Case 2 at fidelity 1e-7, >= 2x faster than numba RHS + solve_ivp: default simulate() "
                    f"{default['wall']:.3f} s vs {numba['wall']:.3f} s = {ratio:.2f}x — "
                    f"{'met' if ratio >= 2 and default['meets'] else 'not met'}")
            if twin:
                text += f"; the twin in a bare Simulator {twin['wall']:.3f} s = {numba['wall'] / twin['wall']:.2f}x"
            out.append(text + ".")
    if scaling:
        small = [r for r in scaling if r["n"] <= 16 and r.get("build")]
        if small:
            worst = max(r["build"]["uncached"]["twin"] for r in small)
            worst_total = max(r["build"]["uncached"]["total"] for r in small)
            out.append(f"- Twin build + compile <= 1 s for N <= 16: worst {worst:.2f} s uncached (with the diagram "
                       f"build {worst_total:.2f} s) — {'met' if worst <= 1 else 'not met'}; cached: "
                       f"{max(r['build']['cached']['twin'] for r in small):.2f} s.")
        by_n = {r["n"]: r for r in scaling}
        if 16 in by_n and 256 in by_n:
            a, b = _best(by_n[16]["paths"], DEFAULT), _best(by_n[256]["paths"], DEFAULT)
            if a and b:
                growth = b["per_arm_second"] / a["per_arm_second"]
                out.append(f"- Cost per arm per simulated second, N = 16 -> 256, within 1.5x: {growth:.2f}x — "
                           f"{'met' if growth <= 1.5 else 'not met'}.")
        lost = []
        for r in scaling:
            default = _best(r["paths"], DEFAULT)
            peers = [e for e in r["paths"] if e["kind"] == "peer" and e["meets"]]
            faster = [e for e in peers if default and e["wall"] < default["wall"]]
            if faster:
                top = min(faster, key=lambda e: e["wall"])
                lost.append(f"N={r['n']}: {len(faster)} of {len(peers)} peers faster (most: {top['name']}, "
                            f"{default['wall'] / top['wall']:.1f}x)")
        out.append("- Faster than every peer at every N: " + ("met." if not lost else "not met; " + "; ".join(lost)
                                                               + "."))
        if 256 in by_n and by_n[256].get("build"):
            b = by_n[256]["build"]["uncached"]
            out.append(f"- Build <= 5 s at N = 256 uncached: twin {b['twin']:.2f} s, with the diagram build "
                       f"{b['total']:.2f} s — {'met' if b['total'] <= 5 else 'twin met, with the diagram not met'}.")
    return "\n".join(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, default=Path(__file__).resolve().parent / "results")
    args = parser.parse_args(argv)

    def load(name):
        path = args.results / name
        return json.loads(path.read_text()) if path.exists() else None

    defaults, fidelity, scaling = load("defaults.json"), load("fidelity.json"), load("scaling_fidelity.json")
    print(targets(defaults, fidelity, scaling))
    if scaling:
        print("\nµs of wall time per arm per simulated second (fidelity 1e-7):\n")
        print(scaling_table(scaling))


def save_per_arm_plot(fig, ax, path: Path, *, xlabel: str, title: str, **legend) -> None:
    """Finishes a log-log plot of wall µs per arm per simulated second against N and saves it."""
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("wall µs per arm per simulated second")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(**legend)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
