"""Benchmark: certifying S_W in pose space (``analysis.pose``) for the paper's cases and for strips up to 1024 arms.

Rows, each run ``--repeats`` times, the rows interleaved (row 1, row 2, ..., row 1, row 2, ...), median CPU
seconds reported (process time; wall time too):

- ``caseK`` / ``caseK-displacement``: the paper's Cases 1-4 with both methods (target: certified, <= 0.1 s each);
- ``stripN-3u``: ``teams.triangulated_strip(N, num_underactuated=3)``, N = 16, 64, 256, 1024 (a finite S_W;
  target <= 1 s at N = 1024, the cost linear in N); ``stripN-4u``: with 4 underactuated arms, placed by
  construction so that x* is reachable (an over-determined system with a solution to rounding: at most one
  shape per box, which floating point cannot prove); ``stripN-4u-moved``: the same with the base of one
  underactuated arm moved by 5 cm (S_W typically empty: certified);
- ``--joint``: the joint-space certifier (``analysis.certify``) on Cases 4, 3 and 2-displacement, the
  independent cross-check, run once each within the same session (the ratio is at equal answers);
- ``--multistart STARTS`` (default 2000; 0 skips it): every converged start of the multistart on Cases 1-3
  and 2-displacement checked against the certified set (``analysis.pose_membership``): the count of starts,
  of converged ones (max |e| < 1e-9) and the largest distance to the certified set (target <= 1e-8).

The flips searched (vertex placements) and pruned (patterns) are counted per row, and the exponent of
seconds ~ N^k is fitted over the strips.

Run:  python benchmarks/bench_certify.py [--repeats 3] [--sizes 16 64 256 1024] [--joint] [--multistart 2000] [--json]
Writes benchmarks/results/certify.json and certify.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from flexform_drake.analysis import certify, equations, pose, program
from flexform_drake.analysis.pose_membership import CertifiedSet
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.teams import triangulated_strip

RESULTS = Path(__file__).resolve().parent / "results"


def _moved(scenario, shift=0.05):
    """The scenario with the base of its second underactuated arm moved by ``shift`` m along x."""
    k = [i for i, m in enumerate(scenario.manipulators) if m.kind.value != "fa"][1]
    arms = list(scenario.manipulators)
    arms[k] = arms[k].replace(base=np.asarray(arms[k].base) + [shift, 0.0])
    return scenario.replace(manipulators=tuple(arms), name=scenario.name + "-moved")


def rows_to_run(sizes) -> list:
    rows = [(f"case{k}{'' if m == 'distance' else '-displacement'}", paper_case(k, m))
            for m in ("distance", "displacement") for k in (1, 2, 3, 4)]
    for n in sizes:
        rows.append((f"strip{n}-3u", triangulated_strip(n, num_underactuated=3)))
        rows.append((f"strip{n}-4u", triangulated_strip(n, num_underactuated=4)))
        rows.append((f"strip{n}-4u-moved", _moved(triangulated_strip(n, num_underactuated=4))))
    return rows


def measure(label, scenario, certifier) -> dict:
    cpu, wall = time.process_time(), time.perf_counter()
    cert = certifier(scenario)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    joint = cert.num_joint_solutions
    status = cert.status
    if status == "unresolved" and any(f.reason.startswith("over-determined") for f in cert.families):
        status = "unresolved (over-determined: at most one shape per box, not provable)"
    return {"row": label, "N": scenario.num_manipulators, "status": status, "shapes": cert.num_shapes,
            "joint_solutions": joint if joint < 10**6 else f"2^{joint.bit_length() - 1}",
            "boxes": cert.boxes_explored, "flips_searched": cert.flips_searched,
            "flips_pruned": (cert.flips_pruned if cert.flips_pruned < 10**6
                             else f"~2^{cert.flips_pruned.bit_length() - 1}"),
            "families": len(cert.families), "cpu_s": cpu, "wall_s": wall, "summary": cert.summary()}


def on_certified_set(label, scenario, starts: int) -> dict:
    """The multistart's converged solutions against the certified set: count and largest distance (m)."""
    certified = CertifiedSet(scenario, pose.certify_pose(scenario))
    qs, res = program.run_starts(scenario, "auto", "constraints", program.random_starts(scenario, starts, 0), 1, False)
    shapes = [equations.active_end_effectors(scenario, q) for q, r in zip(qs, res) if r < 1e-9]
    return {"row": label, "starts": starts, "converged": len(shapes),
            "max_distance": max((certified.distance(x) for x in shapes), default=float("nan"))}


def markdown(rows, joint, exponent, meta, multistart=()) -> str:
    out = [f"# Certified S_W (`benchmarks/bench_certify.py`)\n\n{meta['date']}, {meta['machine']}; median of "
           f"{meta['repeats']} interleaved runs per row (CPU seconds of the process; wall in the JSON).\n",
           "| row | N | status | shapes | joint solutions | boxes | flips searched / pruned | CPU s |",
           "|---|---:|---|---:|---:|---:|---|---:|"]
    for r in rows:
        out.append(f"| {r['row']} | {r['N']} | {r['status']} | {r['shapes']} | {r['joint_solutions']} | {r['boxes']} | "
                   f"{r['flips_searched']} / {r['flips_pruned']} | {r['cpu_s']:.3f} |")
    if exponent:
        out.append("\nStrips, CPU seconds ~ N^k over N = " + ", ".join(str(n) for n in exponent["sizes"]) + ": "
                   + "; ".join(f"{k}: k = {v:.2f}" for k, v in exponent["k"].items()) + ".")
    if joint:
        out += ["\nJoint-space certifier (`analysis.certify`, the cross-check), same session:\n",
                "| row | status | joint solutions / shapes | boxes | CPU s | pose-space CPU s |",
                "|---|---|---|---:|---:|---:|"]
        for r in joint:
            out.append(f"| {r['row']} | {r['status']} | {r['joint_solutions']} / {r['shapes']} | {r['boxes']} | "
                       f"{r['cpu_s']:.2f} | {r['pose_cpu_s']:.3f} |")
    if multistart:
        out += ["\nEvery converged multistart solution against the certified set (`analysis.pose_membership`):\n",
                "| row | starts | converged (max \\|e\\| < 1e-9) | max distance to the certified set (m) |",
                "|---|---:|---:|---:|"]
        for r in multistart:
            out.append(f"| {r['row']} | {r['starts']} | {r['converged']} | {r['max_distance']:.2e} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per row, interleaved (median reported)")
    parser.add_argument("--sizes", type=int, nargs="*", default=[16, 64, 256, 1024], help="strip team sizes")
    parser.add_argument("--joint", action="store_true", help="also the joint-space certifier on Cases 4, 3, 2-disp.")
    parser.add_argument("--multistart", type=int, default=2000,
                        help="starts checked against the certified set (0: skip)")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON too")
    args = parser.parse_args(argv)
    rows = rows_to_run(args.sizes)
    runs: dict = {label: [] for label, _ in rows}
    for _ in range(args.repeats):
        for label, sc in rows:
            runs[label].append(measure(label, sc, pose.certify_pose))
    table = []
    for label, _ in rows:
        r = dict(runs[label][0])
        r["cpu_s"] = statistics.median(x["cpu_s"] for x in runs[label])
        r["wall_s"] = statistics.median(x["wall_s"] for x in runs[label])
        table.append(r)
        print(f"{label:22s} {r['status'].split(' ')[0]:10s} shapes {r['shapes']:<3} boxes {r['boxes']:<6} "
              f"flips {r['flips_searched']}/{r['flips_pruned']}  cpu {r['cpu_s']:.3f} s", flush=True)
    exponent = {}
    if len(args.sizes) > 1:
        exponent = {"sizes": args.sizes, "k": {}}
        for suffix in ("3u", "4u", "4u-moved"):
            xs = [math.log(n) for n in args.sizes]
            ys = [math.log(next(r["cpu_s"] for r in table if r["row"] == f"strip{n}-{suffix}")) for n in args.sizes]
            exponent["k"][suffix] = float(np.polyfit(xs, ys, 1)[0])
    joint = []
    if args.joint:
        pose_cpu = {r["row"]: r["cpu_s"] for r in table}
        for label, sc in (("case4", paper_case(4)), ("case3", paper_case(3)),
                          ("case2-displacement", paper_case(2, "displacement"))):
            r = measure(label, sc, lambda s: certify.certify(s, max_boxes=2_000_000))
            r["pose_cpu_s"] = pose_cpu[label]
            joint.append(r)
            print(f"joint {label:18s} {r['summary']}  cpu {r['cpu_s']:.2f} s", flush=True)
    multistart = []
    if args.multistart:
        for label, sc in (("case1", paper_case(1)), ("case2", paper_case(2)), ("case3", paper_case(3)),
                          ("case2-displacement", paper_case(2, "displacement"))):
            multistart.append(on_certified_set(label, sc, args.multistart))
            r = multistart[-1]
            print(f"multistart {label:18s} {r['converged']}/{r['starts']} converged, "
                  f"max distance {r['max_distance']:.2e} m", flush=True)
    meta = {"date": datetime.date.today().isoformat(),
            "machine": f"{os.cpu_count()}-core {platform.machine()} ({platform.processor() or platform.system()}), "
                       "shared", "repeats": args.repeats}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "certify.json").write_text(json.dumps({"meta": meta, "rows": table, "exponent": exponent,
                                                      "joint": joint, "multistart": multistart}, indent=1,
                                                     default=str) + "\n")
    (RESULTS / "certify.md").write_text(markdown(table, joint, exponent, meta, multistart))
    if args.json:
        print(json.dumps(table, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
