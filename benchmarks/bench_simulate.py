"""Issue 5, targets 1 and 3: paper Case 2 (100 s) — the default path against the scipy peer,
and the integrator / accuracy trade-off table.

Run:  .venv/bin/python benchmarks/bench_simulate.py [--repeats 3] [--out benchmarks/results]

Every configuration is run ``--repeats`` times, interleaved (ours, peer, ours, peer, ...), and
the median wall time is reported, so both sides see the same machine load.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import scipy_peer  # noqa: E402

from flexform_drake.scenario.paper import paper_case  # noqa: E402
from flexform_drake.sim.simulation import simulate  # noqa: E402

TARGET_ERROR = 1e-9
PEER_TOLERANCES = [(1e-4, 1e-7), (1e-5, 1e-8), (1e-6, 1e-9), (1e-7, 1e-10), (1e-8, 1e-11)]
DRAKE_TABLE = [("radau3", 1e-2), ("radau3", 1e-3), ("radau3", 1e-4), ("radau1", 1e-3),
               ("implicit_euler", 1e-4), ("runge_kutta3", 1e-6), ("runge_kutta3", 1e-8),
               ("bogacki_shampine3", 1e-8), ("runge_kutta5", 1e-6), ("runge_kutta5", 1e-7),
               ("runge_kutta5", 1e-8), ("runge_kutta5", 1e-9)]


def machine() -> str:
    import os

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def run_ours(scenario, **kwargs):
    start = time.perf_counter()
    result = simulate(scenario, **kwargs)
    total = time.perf_counter() - start
    s = result.summary()
    return {"wall": s["wall_seconds"], "total": total, "evals": s["derivative_evaluations"], "steps": s["steps"],
            "error": s["max_formation_error"], "monitor": s["monitor"], "max_U_rise": s["max_U_rise"],
            "final_q": np.array(s["final_q"]), "integrator": result.integrator, "accuracy": result.accuracy}


def run_peer(scenario, rtol, atol):
    error, wall, evals, q = scipy_peer.run(scenario, duration=scenario.duration, rtol=rtol, atol=atol)
    return {"wall": wall, "evals": evals, "error": error, "final_q": q}


def median(runs, key):
    return statistics.median(r[key] for r in runs)


def target_one(scenario, repeats):
    """The default ``simulate`` path against the cheapest scipy RK45 setting with error <= 1e-9."""
    peer_rows = []
    for rtol, atol in PEER_TOLERANCES:
        runs = [run_peer(scenario, rtol, atol) for _ in range(repeats)]
        peer_rows.append({"rtol": rtol, "atol": atol, "wall": median(runs, "wall"), "evals": runs[0]["evals"],
                          "error": runs[0]["error"]})
    meeting = [r for r in peer_rows if r["error"] <= TARGET_ERROR]
    best_peer = min(meeting, key=lambda r: r["wall"]) if meeting else None
    ours, peer = [], []
    for _ in range(repeats):  # interleaved, side by side
        ours.append(run_ours(scenario))
        if best_peer:
            peer.append(run_peer(scenario, best_peer["rtol"], best_peer["atol"]))
    row = {"ours_wall": median(ours, "wall"), "ours_total": median(ours, "total"), "ours_evals": ours[0]["evals"],
           "ours_error": ours[0]["error"], "ours_integrator": ours[0]["integrator"],
           "ours_accuracy": ours[0]["accuracy"], "monitor": ours[0]["monitor"]}
    if best_peer:
        row.update(peer_wall=median(peer, "wall"), peer_evals=peer[0]["evals"], peer_error=peer[0]["error"],
                   peer_rtol=best_peer["rtol"], peer_atol=best_peer["atol"])
        row["ratio"] = row["peer_wall"] / row["ours_wall"]
    return row, peer_rows


def integrator_table(scenario, repeats):
    reference = run_ours(scenario, integrator="runge_kutta5", accuracy=1e-11)["final_q"]
    rows = []
    for integrator, accuracy in DRAKE_TABLE:
        runs = [run_ours(scenario, integrator=integrator, accuracy=accuracy) for _ in range(repeats)]
        rows.append({"integrator": integrator, "accuracy": accuracy, "wall": median(runs, "wall"),
                     "evals": runs[0]["evals"], "steps": runs[0]["steps"], "error": runs[0]["error"],
                     "final_q_deviation": float(np.max(np.abs(runs[0]["final_q"] - reference))),
                     "monitor": runs[0]["monitor"], "max_U_rise": runs[0]["max_U_rise"]})
    return rows


def markdown(one, peer_rows, table) -> str:
    lines = [f"Machine: {machine()}; measured {time.strftime('%Y-%m-%d %H:%M')}.", "",
             "**Target 1** — paper Case 2, 100 s, final max formation error <= 1e-9, medians of interleaved runs:", "",
             "| path | setting | wall (s) | derivative evaluations | final max formation error |",
             "|---|---|---:|---:|---:|",
             f"| flexform-drake default | {one['ours_integrator']}, accuracy {one['ours_accuracy']:g} | "
             f"{one['ours_wall']:.3f} | {one['ours_evals']} | {one['ours_error']:.1e} |"]
    if "peer_wall" in one:
        lines.append(f"| scipy RK45 peer (cheapest meeting 1e-9) | rtol {one['peer_rtol']:g}, "
                     f"atol {one['peer_atol']:g} | {one['peer_wall']:.3f} | {one['peer_evals']} | "
                     f"{one['peer_error']:.1e} |")
        lines += ["", f"Ratio peer / flexform-drake: **{one['ratio']:.2f}x** (target >= 2x). "
                  f"Whole `simulate()` call including diagram build and logging: {one['ours_total']:.3f} s."]
    lines += ["", "scipy RK45 peer at each tolerance:", "",
              "| rtol | atol | wall (s) | rhs evaluations | final error |", "|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['rtol']:g} | {r['atol']:g} | {r['wall']:.3f} | {r['evals']} | {r['error']:.1e} |"
              for r in peer_rows]
    lines += ["", "**Target 3** — Drake integrators on Case 2 (100 s); deviation = max |q(100) - q_ref(100)| against "
              "RK5 at accuracy 1e-11 (Case 2 has a one-dimensional S_W, so inaccurate transients end elsewhere on it):",
              "", "| integrator | accuracy | wall (s) | steps | derivative evaluations | final formation error | "
              "final q deviation (rad) | monitor | max U rise (J) |", "|---|---:|---:|---:|---:|---:|---:|---|---:|"]
    lines += [f"| {r['integrator']} | {r['accuracy']:g} | {r['wall']:.3f} | {r['steps']} | {r['evals']} | "
              f"{r['error']:.1e} | {r['final_q_deviation']:.1e} | {r['monitor'][:30]} | {r['max_U_rise']:.1e} |"
              for r in table]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--skip-table", action="store_true")
    args = parser.parse_args(argv)
    scenario = paper_case(2)
    one, peer_rows = target_one(scenario, args.repeats)
    table = [] if args.skip_table else integrator_table(scenario, args.repeats)
    text = markdown(one, peer_rows, table)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "simulate.md").write_text(text)
    (args.out / "simulate.json").write_text(json.dumps({"target1": one, "peer": peer_rows, "integrators": table},
                                                       indent=1, default=float))


if __name__ == "__main__":
    main()
