"""The default integrator, accuracy and max step, chosen by fidelity.

For every candidate (integrator, accuracy, max step) and every paper case 1-3, distance (100 s) and
displacement (1000 s), ``simulate`` runs with the monitor on; each run is scored by its final-q and final-q̇
deviations from the tight reference (benchmarks/reference.py: numba Dormand-Prince at rtol 1e-12) and by its
energy balance max_t |U + Σ W_i - U(0)| / U(0). A candidate passes when every case is within 1e-6 rad, 1e-6 rad/s
and 1e-6 U(0). The q̇ limit matters: an explicit scheme whose step sits at its stability bound (RK5 near rest:
~0.1-0.2 s) chatters there, leaving |q̇| ~ 1e-5 rad/s where the reference is at rest to 1e-11; a max step below
the bound removes it.
Drake's RK5 deviation is not monotone in the accuracy, so a candidate counts as robust (``margin``) only when
the same integrator and max step also pass at ~2x and ~4x looser accuracy. Wall = Σ AdvanceTo over the six cases
(median over ``--repeats`` passes: the machine is shared). The discrete twin (``checks.DISCRETE_SCHEME``)
and the continuous twin (RK5) at their cheapest settings with margin are then timed side by side (``compare``):
the faster one at equal fidelity is simulate()'s default path.

Run:  .venv/bin/python benchmarks/bench_defaults.py [--interpreted] [--repeats 1] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import inspect
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference  # noqa: E402

from flexform_drake import checks  # noqa: E402
from flexform_drake.scenario.paper import paper_case  # noqa: E402
from flexform_drake.sim.simulation import simulate  # noqa: E402

DEVIATION_LIMIT = 1e-6  # rad
ENERGY_LIMIT = 1e-6  # relative to U(0)
VELOCITY_LIMIT = 1e-6  # rad/s: the final q̇ too (an explicit scheme at its stability bound chatters near rest)
CASES = [(n, m) for m in ("distance", "displacement") for n in (1, 2, 3)]
RK5_ACCURACIES = (4e-5, 2e-5, 1e-5, 4e-6, 2e-6, 1e-6, 5e-7, 2e-7, 1e-7)
DISCRETE_ACCURACIES = (8e-6, 4e-6, 2e-6, 1e-6, 5e-7, 2.5e-7, 1.25e-7)
CANDIDATES = ([(checks.DISCRETE_SCHEME, a, 0.1) for a in DISCRETE_ACCURACIES]
              + [("runge_kutta5", a, h) for h in (2.0, 0.15, 0.12, 0.1) for a in RK5_ACCURACIES]
              + [("runge_kutta3", a, 2.0) for a in (4e-6, 2e-6, 1e-6, 5e-7, 2.5e-7, 1e-7)]
              + [("radau3", a, 2.0) for a in (4e-5, 2e-5, 1e-5, 4e-6, 2e-6, 1e-6)])
# radau1 (measured once, compiled twin): at 2e-6 and 1e-6 it misses both limits by far (1e-4 rad, 3e-3 U(0)) with
# 1.4-1.9 million evaluations for the six runs, so it is not in the table.


def sim_kwargs(interpreted: bool) -> dict:
    """``compiled=False`` when asked for and when simulate() knows the switch (the compiled twin)."""
    if "compiled" in inspect.signature(simulate).parameters:
        return {"compiled": not interpreted}
    return {}


def run_case(case, method, integrator, accuracy, max_step, extra) -> dict:
    scenario = paper_case(case, method)
    result = simulate(scenario, integrator=integrator, accuracy=accuracy, max_step=max_step, **extra)
    s = reference.score(result)
    monitor = result.monitor
    status = getattr(monitor, "status", monitor)
    return {"case": scenario.name, "wall": float(result.wall_seconds), "evals": int(result.derivative_evaluations),
            "steps": int(result.steps), "deviation": s["deviation"], "velocity": s["velocity"], "energy": s["energy"],
            "monitor": str(status),
            "t_end": float(result.times[-1])}


def measure(candidates, repeats, extra) -> list[dict]:
    rows = []
    for integrator, accuracy, max_step in candidates:
        passes = [[run_case(c, m, integrator, accuracy, max_step, extra) for c, m in CASES] for _ in range(repeats)]
        runs = passes[0]
        walls = [sum(r["wall"] for r in p) for p in passes]
        ok = all(r["deviation"] <= DEVIATION_LIMIT and r["velocity"] <= VELOCITY_LIMIT and r["energy"] <= ENERGY_LIMIT
                 and r["monitor"] == "ok" and r["t_end"] >= reference_duration(r["case"]) for r in runs)
        row = {"integrator": integrator, "accuracy": accuracy, "max_step": max_step,
               "wall": statistics.median(walls), "evals": sum(r["evals"] for r in runs),
               "worst_deviation": max(r["deviation"] for r in runs),
               "worst_velocity": max(r["velocity"] for r in runs),
               "worst_energy": max(r["energy"] for r in runs), "passes": ok, "runs": runs}
        rows.append(row)
        print(f"{integrator:>18} {accuracy:8.1e} max_step {max_step:4g}: wall {row['wall']:7.3f} s, "
              f"evals {row['evals']:7d}, worst dev {row['worst_deviation']:.1e} rad, "
              f"{row['worst_velocity']:.1e} rad/s, energy {row['worst_energy']:.1e}, {'PASS' if ok else 'fail'}",
              flush=True)
    for row in rows:  # robust: the same integrator and max step also pass at ~2x and ~4x looser accuracy
        same = [r for r in rows if r["integrator"] == row["integrator"] and r["max_step"] == row["max_step"]]
        looser = [[r for r in same if lo < r["accuracy"] / row["accuracy"] <= hi] for lo, hi in ((1.5, 2.6), (3, 5.1))]
        row["margin"] = row["passes"] and all(group and all(r["passes"] for r in group) for group in looser)
    return rows


def reference_duration(name: str) -> float:
    return 1000.0 if name.endswith("displacement") else 100.0


def markdown(rows, label) -> str:
    lines = [f"Defaults by fidelity ({label}); measured {time.strftime('%Y-%m-%d %H:%M')} UTC on a shared 2-core "
             "machine. Six runs per row: paper Cases 1-3, distance 100 s and displacement 1000 s, monitor on. "
             "Pass: every final q within 1e-6 rad and q̇ within 1e-6 rad/s of the tight reference and energy "
             "balance <= 1e-6 U(0); "
             "margin: the same integrator also passes at ~2x and ~4x looser accuracy.", "",
             "| integrator | accuracy | max step (s) | Σ wall (s) | Σ evaluations | worst final-q deviation (rad) | "
             "worst final-q̇ deviation (rad/s) | worst energy balance / U(0) | pass | margin |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for r in rows:
        lines.append(f"| {r['integrator']} | {r['accuracy']:.1e} | {r['max_step']:g} | {r['wall']:.3f} | {r['evals']} "
                     f"| {r['worst_deviation']:.1e} | {r['worst_velocity']:.1e} | {r['worst_energy']:.1e} | "
                     f"{'yes' if r['passes'] else 'no'} | "
                     f"{'yes' if r['margin'] else 'no'} |")
    for b in cheapest(rows).values():
        lines += ["", f"Cheapest with margin for {b['integrator']} (fewest evaluations): accuracy {b['accuracy']:.1e}, "
                  f"max step {b['max_step']:g} s ({b['evals']} evaluations for the six runs)."]
    return "\n".join(lines) + "\n"


def cheapest(rows) -> dict:
    """Per integrator, the candidate with margin that takes the fewest evaluations."""
    best = {}
    for r in rows:
        if r["margin"] and (r["integrator"] not in best or r["evals"] < best[r["integrator"]]["evals"]):
            best[r["integrator"]] = r
    return best


def compare(rows, repeats, extra) -> str:
    """The discrete twin against the continuous twin (RK5), each at its cheapest setting with margin: Σ wall of
    the six runs, interleaved passes, medians. This is what picks simulate()'s default path."""
    best = cheapest(rows)
    picks = [best[k] for k in (checks.DISCRETE_SCHEME, "runge_kutta5") if k in best]
    if len(picks) < 2:
        return ""
    walls = {r["integrator"]: [] for r in picks}
    for _ in range(repeats):
        for r in picks:
            runs = [run_case(c, m, r["integrator"], r["accuracy"], r["max_step"], extra) for c, m in CASES]
            walls[r["integrator"]].append(sum(run["wall"] for run in runs))
    med = {k: statistics.median(v) for k, v in walls.items()}
    d, c = med[checks.DISCRETE_SCHEME], med["runge_kutta5"]
    return (f"\nThe two paths at equal fidelity, Σ wall of the six runs, medians of {repeats} interleaved passes: "
            f"discrete twin ({checks.DISCRETE_SCHEME} {best[checks.DISCRETE_SCHEME]['accuracy']:.1e}) {d:.3f} s, "
            f"continuous twin (runge_kutta5 {best['runge_kutta5']['accuracy']:.1e}, max step "
            f"{best['runge_kutta5']['max_step']:g} s) {c:.3f} s: the {'discrete' if d < c else 'continuous'} twin "
            f"is {max(d, c) / min(d, c):.2f}x faster.\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--interpreted", action="store_true", help="run the interpreted diagram (compiled=False)")
    parser.add_argument("--integrators", nargs="*", default=None, help="only these integrators")
    parser.add_argument("--max-steps", nargs="*", type=float, default=None, help="only these max steps (s)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = parser.parse_args(argv)
    candidates = [c for c in CANDIDATES if (args.integrators is None or c[0] in args.integrators)
                  and (args.max_steps is None or c[2] in args.max_steps)]
    extra = sim_kwargs(args.interpreted)
    label = "interpreted diagram" if extra.get("compiled") is False or not extra else "compiled twin"
    rows = measure(candidates, args.repeats, extra)
    text = markdown(rows, label) + compare(rows, max(args.repeats, 3), extra)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "defaults_interpreted" if label.startswith("interpreted") else "defaults"
    (args.out / f"{stem}.md").write_text(text)
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
