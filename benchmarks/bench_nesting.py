"""Why the per-arm cost grows with N (issue 5, target 2): the same SymbolicVectorSystems, wired
as the library does (each arm's plant and controller a sub-Diagram with named ports) and wired
flat (the leaves added straight to one builder, as no named-port wrapper allows).

Measures the CPU time of one closed-loop time-derivative evaluation per arm, in a fresh process
per configuration.

Run:  .venv/bin/python benchmarks/bench_nesting.py [--sizes 16 64 256]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np


def flat_diagram(scenario):
    """The team with plants and controllers as top-level leaves (no per-arm sub-Diagrams)."""
    from pydrake.symbolic import MakeVectorVariable
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Demultiplexer, Multiplexer, SymbolicVectorSystem

    from flexform_drake import kinematics
    from flexform_drake.controller import LocalFormation, control_torque, dissipation_rate
    from flexform_drake.dynamics import acceleration
    from flexform_drake.plant import full_torque

    builder = DiagramBuilder()
    state, camera, actuation = [], [], []
    with np.errstate(invalid="ignore"):
        for m in scenario.manipulators:
            x, u = MakeVectorVariable(4, "x"), MakeVectorVariable(m.num_active, "u")
            vdot = acceleration(m.params, x[:2], x[2:], full_torque(m, u))
            plant = builder.AddSystem(SymbolicVectorSystem(
                state=x, input=u, dynamics=np.concatenate([x[2:], vdot]),
                output=np.concatenate([x, kinematics.camera_measurement(m, x[:2])])))
            split = builder.AddSystem(Demultiplexer([4, 4]))
            builder.Connect(plant.get_output_port(), split.get_input_port())
            state.append(split.get_output_port(0))
            camera.append(split.get_output_port(1))
            actuation.append(plant.get_input_port())
        for i in range(scenario.num_manipulators):
            local = LocalFormation.from_scenario(scenario, i)
            nb = [j for j, _ in local.neighbours]
            y, w = MakeVectorVariable(4 + 4 * len(nb), "y"), MakeVectorVariable(1, "W")
            torque = control_torque(local, y[:4], {j: y[4 + 4 * s:8 + 4 * s] for s, j in enumerate(nb)})
            law = builder.AddSystem(SymbolicVectorSystem(state=w, input=y, dynamics=[dissipation_rate(local, y[:4])],
                                                         output=torque))
            mux = builder.AddSystem(Multiplexer([4] * (1 + len(nb))))
            builder.Connect(mux.get_output_port(0), law.get_input_port())
            builder.Connect(state[i], mux.get_input_port(0))
            for s, j in enumerate(nb):
                builder.Connect(camera[j], mux.get_input_port(1 + s))
            builder.Connect(law.get_output_port(), actuation[i])
    return builder.Build()


def child(n: int, layout: str) -> dict:
    from flexform_drake.diagram import build_formation_diagram
    from flexform_drake.teams import triangulated_strip

    scenario = triangulated_strip(n, num_underactuated=3)
    if layout == "nested":
        handles = build_formation_diagram(scenario, log=False)
        diagram = handles.diagram
        context = diagram.CreateDefaultContext()
        handles.set_initial_state(context)
    else:
        diagram = flat_diagram(scenario)
        context = diagram.CreateDefaultContext()
        context.SetContinuousState(np.concatenate([np.r_[m.q0, m.v0] for m in scenario.manipulators]
                                                  + [np.zeros(n)]))
    derivatives = diagram.AllocateTimeDerivatives()
    x = context.get_continuous_state_vector().CopyToVector()
    reps = max(20, 200000 // n)
    start = time.process_time()
    for _ in range(reps):
        x[0] += 1e-12  # a new state each time, so nothing is served from a cache
        context.SetContinuousState(x)
        diagram.CalcTimeDerivatives(context, derivatives)
    return {"n": n, "layout": layout, "us_per_arm": (time.process_time() - start) / reps / n * 1e6}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1])))
        return
    rows = {}
    for n in args.sizes:
        for layout in ("nested", "flat"):
            out = subprocess.run([sys.executable, __file__, "--child", str(n), layout], capture_output=True,
                                 text=True, check=True).stdout
            rows[(n, layout)] = json.loads(out.strip().splitlines()[-1])["us_per_arm"]
    print("| N | nested (library) µs/arm | flat µs/arm |\n|---:|---:|---:|")
    for n in args.sizes:
        print(f"| {n} | {rows[(n, 'nested')]:.1f} | {rows[(n, 'flat')]:.1f} |")
    lo, hi = min(args.sizes), max(args.sizes)
    print(f"\ngrowth from N = {lo} to {hi}: nested {rows[(hi, 'nested')] / rows[(lo, 'nested')]:.2f}x, "
          f"flat {rows[(hi, 'flat')] / rows[(lo, 'flat')]:.2f}x")


if __name__ == "__main__":
    main()
