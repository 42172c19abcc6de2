"""Benchmark: certifying S_W (``analysis.certify``) for the paper's Cases 2-4 and random 4-6 arm teams.

Each row runs ``certify.certify`` once with a CPU-time budget and reports the status, the number
of certified joint-angle solutions and shapes, the boxes processed (explored / excluded / regular
/ unresolved), the share of the torus left unresolved, and wall and process-CPU seconds (the CPU
column is less sensitive to a shared machine). Rows:

- ``case4``, ``case3``: the paper's over-determined and square cases (expected: empty; 4 / 2).
- ``case2-displacement``: Case 2 with the displacement method (spanning-tree equations, square).
- ``case2``: the 1-dimensional case: slice points, then the rank certificate over the whole torus
  (``--case2-budget``, default 1800 s: the full curve certificate needs a few minutes of CPU).
- ``strip<n> seed s``: ``teams.triangulated_strip(n, num_underactuated=3, seed=s)`` for n = 4, 5, 6:
  rigid strips with 2n - 3 edges and 2n - 3 active joints (a square system of 5, 7, 9 unknowns).
- ``random3 seed s``: three AP/PA arms on a triangle with x* = x̂(q) for a random q (3 unknowns).

Run:  python benchmarks/bench_certify.py [--budget 120] [--case2-budget 1800] [--seeds 2] [--json]
Writes benchmarks/results/certify.json and certify.md.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from flexform_drake.analysis import certify, equations
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Manipulator
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.scenario.teams import triangulated_strip

RESULTS = Path(__file__).resolve().parent / "results"


def random_triangle_team(seed: int) -> Scenario:
    """Three AP/PA arms around a triangle, x* = x̂(q) for a random q (the test suite's property-test team)."""
    rng = np.random.default_rng(seed)
    angles = np.arange(3) * 2 * math.pi / 3 + rng.uniform(-0.3, 0.3, 3)
    manipulators = tuple(Manipulator(kind=str(k), base=1.6 * np.array([math.cos(a), math.sin(a)]))
                         for k, a in zip(rng.choice(["ap", "pa"], size=3), angles))
    probe = Scenario(manipulators=manipulators, graph=FormationGraph(3, [(0, 1), (1, 2), (0, 2)]),
                     x_star=[[0, 0], [1, 0], [0, 1]])
    q = rng.uniform(-math.pi, math.pi, equations.num_variables(probe))
    return probe.replace(x_star=equations.active_end_effectors(probe, q), name=f"random3-{seed}")


def run_row(label: str, scenario: Scenario, budget: float) -> dict:
    cpu, wall = time.process_time(), time.perf_counter()
    cert = certify.certify(scenario, budget_seconds=budget)
    d = cert.to_dict()
    row = {"row": label, "kinds": "".join(m.kind.value[0] if m.kind.value != "fa" else "F"
                                          for m in scenario.manipulators),
           "unknowns": cert.num_variables, "equations": cert.num_equations, "status": cert.status,
           "solutions": cert.num_joint_solutions, "shapes": cert.num_shapes, "slice_points": len(cert.slice_points),
           "explored": cert.boxes_explored, "excluded": cert.boxes_excluded, "regular": cert.boxes_regular,
           "unresolved": len(cert.unresolved), "unresolved_fraction": cert.unresolved_fraction,
           "unresolved_reasons": d["unresolved_reasons"], "budget_s": budget,
           "wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu}
    print(f"{label:18s} {row['kinds']:7s} n={row['unknowns']} m={row['equations']} {cert.summary()}  "
          f"[cpu {row['cpu_s']:.1f} s]", flush=True)
    return row


def markdown(rows: list[dict]) -> str:
    head = ("| row | kinds | n | m | status | solutions / shapes | slice pts | boxes explored | regular | "
            "unresolved (share of torus) | wall s | CPU s |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {r['row']} | {r['kinds']} | {r['unknowns']} | {r['equations']} | {r['status']} | "
        f"{r['solutions']} / {r['shapes']} | {r['slice_points']} | {r['explored']} | {r['regular']} | "
        f"{r['unresolved']} ({r['unresolved_fraction']:.2g}) | {r['wall_s']:.1f} | {r['cpu_s']:.1f} |\n"
        for r in rows)
    return ("# Certified S_W (`benchmarks/bench_certify.py`)\n\nkinds: F fully actuated, a AP, p PA. "
            "Budget per row in CPU seconds; a row that hits it answers `unresolved`.\n\n" + head + body)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=120.0, help="CPU-time budget per row (s)")
    parser.add_argument("--case2-budget", type=float, default=1800.0, help="budget of the Case 2 row (s)")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per random team size")
    parser.add_argument("--sizes", type=int, nargs="*", default=[4, 5, 6], help="strip team sizes")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON too")
    args = parser.parse_args(argv)
    rows = [run_row("case4", paper_case(4), args.budget), run_row("case3", paper_case(3), args.budget),
            run_row("case2-displacement", paper_case(2, "displacement"), args.budget),
            run_row("case2", paper_case(2), args.case2_budget)]
    for seed in range(args.seeds):
        rows.append(run_row(f"random3 seed {seed}", random_triangle_team(seed), args.budget))
    for n in args.sizes:
        for seed in range(args.seeds):
            rows.append(run_row(f"strip{n} seed {seed}", triangulated_strip(n, num_underactuated=3, seed=seed),
                                args.budget))
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "certify.json").write_text(json.dumps(rows, indent=1) + "\n")
    (RESULTS / "certify.md").write_text(markdown(rows))
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
