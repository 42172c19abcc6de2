"""A Python sink beside the compiled twin: what a per-step U logger costs, twin against diagram.

Paper Case 2, 20 s, ``simulate()`` with the monitor on, interleaved --repeats times: the default
discrete twin, the continuous twin and the interpreted diagram (both with Drake's RK5 at the
default accuracy: the same integrator), the sink beside each twin through a ``SinkRelay``; prints
each run's wall seconds and the medians.

Run:  .venv/bin/python benchmarks/bench_sink.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics

from pydrake.systems.framework import DiagramBuilder, LeafSystem

from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.diagram import add_formation
from flexform_drake.sim.simulation import simulate


class ULog(LeafSystem):
    """Records (t, U) after every step: a plain Python LeafSystem, no scalar conversion."""

    def __init__(self):
        LeafSystem.__init__(self)
        self.DeclareVectorInputPort("U", 1)
        self.samples = []
        self.DeclarePerStepPublishEvent(
            lambda context: self.samples.append((context.get_time(), self.get_input_port().Eval(context)[0])))


def _build(scenario, sink):
    builder = DiagramBuilder()
    handles = add_formation(builder, scenario)
    builder.AddNamedSystem("u_log", sink)
    builder.Connect(handles.lyapunov.GetOutputPort("U"), sink.get_input_port())
    return handles.build(builder)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    scenario = paper_case(2)
    simulate(scenario, duration=1.0, build=lambda sc: _build(sc, ULog()))  # compile once (cached)
    runs = {"discrete twin": {}, "continuous twin": {"integrator": "runge_kutta5"},
            "diagram": {"integrator": "runge_kutta5", "compiled": False}}
    walls = {name: [] for name in runs}
    for _ in range(args.repeats):
        for name, options in runs.items():
            sink = ULog()
            result = simulate(scenario, duration=20.0, build=lambda sc, s=sink: _build(sc, s), **options)
            walls[name].append(result.wall_seconds)
            print(f"{name:16s} {result.wall_seconds:.3f} s  {len(sink.samples)} samples  ({result.path})")
    medians = {name: statistics.median(w) for name, w in walls.items()}
    print("median: " + ", ".join(f"{name} {m:.3f} s" for name, m in medians.items())
          + f"; diagram / continuous twin = {medians['diagram'] / medians['continuous twin']:.1f}")


if __name__ == "__main__":
    main()
