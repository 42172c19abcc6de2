"""Paper Case 2 (distance, 100 s) at equal fidelity — every path scored by its final-q deviation
from the tight reference and timed at the loosest setting of its ladder that is within ``--fidelity`` (1e-7 rad).

Paths (benchmarks/paths.py): numpy RHS + solve_ivp (RK45, DOP853), numba RHS + solve_ivp (RK45, DOP853), a numba
Dormand-Prince loop; flexform-drake's default simulate() (the discrete twin, monitor on; also monitor off),
simulate() at the fidelity, the continuous twin through simulate() and in a bare Simulator, the interpreted diagram.
After calibration every path runs ``--repeats`` times, interleaved
(path 1, path 2, ..., path 1, ...) so all see the same machine load; the table gives medians. "wall" is the
integration (solve_ivp / the loop / Simulator.AdvanceTo); "call" the whole call (diagram build, compile or cache
load, logging, result).

Run:  .venv/bin/python benchmarks/bench_fidelity.py [--fidelity 1e-7] [--repeats 5] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numba_peer  # noqa: E402
import paths  # noqa: E402
import reference  # noqa: E402

from flexform_drake.scenario.paper import paper_case  # noqa: E402


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def measure(scenario, fidelity: float, repeats: int, interpreted: bool) -> list[dict]:
    numba_peer.warm_up(scenario)
    rows = paths.calibrated_entries(scenario, fidelity, reference.reference_q(scenario), interpreted)
    for _ in range(repeats):
        for row in rows:
            paths.time_entry(row, scenario)
    return [paths.reduce_entry(row) for row in rows]


def targets(rows, fidelity) -> list[str]:
    """The Case 2 targets, for simulate() at its defaults and at the loosest accuracy within the fidelity:
    its integration >= 2x faster than numba RHS + solve_ivp and within 3x of the numba Dormand-Prince loop."""
    numba_ivp = [r for r in rows if r["name"].startswith("numba RHS") and r["meets"]]
    loop = next((r for r in rows if r["name"] == "numba Dormand-Prince loop" and r["meets"]), None)
    lines = []
    for name in ("flexform-drake default simulate()", "flexform-drake simulate() at the fidelity"):
        ours = next((r for r in rows if r["name"] == name), None)
        if ours is None or not numba_ivp or loop is None:
            continue
        best = min(numba_ivp, key=lambda r: r["wall"])
        faster, behind = best["wall"] / ours["wall"], ours["wall"] / loop["wall"]
        met = ours["meets"]
        lines.append(f"- {name} ({ours['describe']}): **{faster:.2f}x** faster than {best['name']} (target >= 2: "
                     f"{'met' if faster >= 2 and met else 'not met'}), **{behind:.2f}x** the numba Dormand-Prince "
                     f"loop's wall (target <= 3: {'met' if behind <= 3 and met else 'not met'})"
                     f"{'' if met else '; it misses the fidelity'}; whole calls {best['call'] / ours['call']:.2f}x "
                     f"faster than that solve_ivp.")
    return [f"Targets at fidelity {fidelity:.0e} rad (integration wall times):", ""] + lines if lines else []


def markdown(rows, scenario, fidelity, repeats) -> str:
    default = next(r for r in rows if r["name"].startswith("flexform-drake default"))
    lines = [f"Paper {scenario.name}, {scenario.duration:g} s, fidelity {fidelity:.0e} rad (final q against the tight "
             f"reference), medians of {repeats} interleaved runs. Machine: {machine()}, shared with other jobs "
             f"(timings are noisy; the ratios are measured side by side); {time.strftime('%Y-%m-%d %H:%M')} UTC.", "",
             "| path | setting (loosest within the fidelity) | wall (s) | call (s) | derivative evaluations | "
             "final-q deviation (rad) | wall / default's wall | call / default's call |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        flag = "" if r["meets"] else " (misses the fidelity)"
        lines.append(f"| {r['name']} | {r['describe']}{flag} | {r['wall']:.4f} | {r['call']:.4f} | {r['evals']} | "
                     f"{r['deviation']:.1e} | {r['wall'] / default['wall']:.2f} | {r['call'] / default['call']:.2f} |")
    lines += [""] + targets(rows, fidelity)
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fidelity", type=float, default=1e-7)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-interpreted", action="store_true", help="leave out the interpreted diagram")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = parser.parse_args(argv)
    scenario = paper_case(2)
    rows = measure(scenario, args.fidelity, args.repeats, not args.no_interpreted)
    text = markdown(rows, scenario, args.fidelity, args.repeats)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fidelity.md").write_text(text)
    (args.out / "fidelity.json").write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
