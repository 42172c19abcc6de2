"""Why the per-arm cost grows with N: one closed-loop derivative evaluation,
CPU µs per arm, for three layouts of about the same work:

- ``library``: ``build_formation_diagram`` as shipped: each arm's plant and controller a
  sub-Diagram with named ports (one sub-Diagram per arm), expression trees shared between arms of one
  shape (``symbolic_systems``).
- ``flat``: the same SymbolicVectorSystems, shared the same way, added straight to one builder
  (plant + Demultiplexer, Multiplexer + constants + law per arm): what the shape constraint
  forbids, since no system then is "the controller" with one named port per neighbour.
- ``drake``: no formation at all: a ring of N units of three trivial Drake leaves each
  (Integrator, Adder, Gain; each unit fed by its two ring neighbours), the framework's own cost.

Each configuration runs in a fresh process; the state changes before every evaluation, so
nothing is served from a cache. Repeats are interleaved and the table gives medians.

Run:  .venv/bin/python benchmarks/bench_nesting.py [--sizes 16 64 256] [--repeats 3] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
LAYOUTS = ("library", "flat", "drake")


def flat_diagram(scenario):
    """The team's SymbolicVectorSystems as top-level leaves (no per-arm sub-Diagrams)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, Multiplexer, SymbolicVectorSystem

    from flexform_drake.systems.controller import LocalFormation
    from flexform_drake.systems.symbolic import ArmShape, controller_expressions, controller_shape, plant_expressions

    builder = DiagramBuilder()
    state, camera, actuation = [], [], []
    for m in scenario.manipulators:
        x, u, dynamics, relative = plant_expressions(ArmShape.of(m), None)
        plant = builder.AddSystem(SymbolicVectorSystem(
            state=x, input=u, dynamics=dynamics, output=np.concatenate([x, relative[4:] + np.tile(m.base, 2)])))
        split = builder.AddSystem(Demultiplexer([4, 4]))
        builder.Connect(plant.get_output_port(), split.get_input_port())
        state.append(split.get_output_port(0))
        camera.append(split.get_output_port(1))
        actuation.append(plant.get_input_port())
    for i in range(scenario.num_manipulators):
        local = LocalFormation.from_scenario(scenario, i)
        y, c, w, torque, rate, bases = controller_expressions(*controller_shape(local))
        arms = [local.manipulator] + [m for _, m in local.neighbours]
        law = builder.AddSystem(SymbolicVectorSystem(state=w, input=np.concatenate([y, c]), dynamics=[rate],
                                                     output=torque))
        nb = [j for j, _ in local.neighbours]
        mux = builder.AddSystem(Multiplexer([4] * (1 + len(nb)) + [len(c)]))
        constants = builder.AddSystem(ConstantVectorSource(np.concatenate([arms[a].base for a in bases])))
        builder.Connect(constants.get_output_port(), mux.get_input_port(1 + len(nb)))
        builder.Connect(mux.get_output_port(0), law.get_input_port())
        builder.Connect(state[i], mux.get_input_port(0))
        for s, j in enumerate(nb):
            builder.Connect(camera[j], mux.get_input_port(1 + s))
        builder.Connect(law.get_output_port(), actuation[i])
    return builder.Build()


def drake_ring(n: int):
    """N units of Integrator(4) <- Adder(3) <- [-x, left neighbour, right neighbour]."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Adder, Gain, Integrator

    builder = DiagramBuilder()
    outputs, inputs = [], []
    for _ in range(n):
        integrator, adder, gain = (builder.AddSystem(Integrator(4)), builder.AddSystem(Adder(3, 4)),
                                   builder.AddSystem(Gain(-1.0, 4)))
        builder.Connect(adder.get_output_port(), integrator.get_input_port())
        builder.Connect(integrator.get_output_port(), gain.get_input_port())
        builder.Connect(gain.get_output_port(), adder.get_input_port(0))
        outputs.append(integrator.get_output_port())
        inputs.append((adder.get_input_port(1), adder.get_input_port(2)))
    for i in range(n):
        builder.Connect(outputs[(i - 1) % n], inputs[i][0])
        builder.Connect(outputs[(i + 1) % n], inputs[i][1])
    return builder.Build()


def child(n: int, layout: str) -> dict:
    from flexform_drake.scenario.teams import triangulated_strip
    from flexform_drake.sim.diagram import build_formation_diagram

    if layout == "drake":
        diagram = drake_ring(n)
        context = diagram.CreateDefaultContext()
        context.SetContinuousState(np.random.default_rng(0).uniform(-1, 1, context.num_continuous_states()))
    else:
        scenario = triangulated_strip(n, num_underactuated=3)
        if layout == "library":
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
    reps = max(20, 100000 // n)
    start = time.process_time()
    for _ in range(reps):
        x[0] += 1e-12  # a new state each time, so nothing is served from a cache
        context.SetContinuousState(x)
        diagram.CalcTimeDerivatives(context, derivatives)
    return {"n": n, "layout": layout, "us_per_arm": (time.process_time() - start) / reps / n * 1e6}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=HERE / "results")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1])))
        return
    runs = {}
    for _ in range(args.repeats):
        for n in args.sizes:
            for layout in LAYOUTS:
                out = subprocess.run([sys.executable, __file__, "--child", str(n), layout], capture_output=True,
                                     text=True, check=True).stdout
                runs.setdefault((n, layout), []).append(json.loads(out.strip().splitlines()[-1])["us_per_arm"])
    rows = {key: statistics.median(values) for key, values in runs.items()}
    lines = [f"CPU µs per arm (per unit for drake) of one derivative evaluation, medians of {args.repeats}; "
             f"measured {time.strftime('%Y-%m-%d %H:%M')}.", "",
             "| N | " + " | ".join(LAYOUTS) + " |", "|---:|" + "---:|" * len(LAYOUTS)]
    lines += [f"| {n} | " + " | ".join(f"{rows[(n, layout)]:.1f}" for layout in LAYOUTS) + " |" for n in args.sizes]
    lo, hi = min(args.sizes), max(args.sizes)
    lines.append(f"\ngrowth from N = {lo} to {hi}: " + ", ".join(
        f"{layout} {rows[(hi, layout)] / rows[(lo, layout)]:.2f}x" for layout in LAYOUTS))
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "nesting.md").write_text(text)


if __name__ == "__main__":
    main()
