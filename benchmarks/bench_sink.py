"""A Python sink beside the compiled twin: what a per-step U logger costs, twin against diagram.

Paper Case 2, 20 s, ``simulate()`` with its defaults (monitor on), once on the compiled twin (the
sink runs beside it through a ``SinkRelay``) and once on the interpreted diagram, interleaved,
--repeats times each; prints the wall seconds of each run and the median ratio.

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
    walls = {True: [], False: []}
    for _ in range(args.repeats):
        for compiled in (True, False):
            sink = ULog()
            result = simulate(scenario, duration=20.0, compiled=compiled, build=lambda sc, s=sink: _build(sc, s))
            walls[compiled].append(result.wall_seconds)
            print(f"{'twin' if compiled else 'diagram':8s} {result.wall_seconds:.3f} s  {len(sink.samples)} samples")
    ratio = statistics.median(walls[False]) / statistics.median(walls[True])
    print(f"median: twin {statistics.median(walls[True]):.3f} s, diagram {statistics.median(walls[False]):.3f} s, "
          f"diagram / twin = {ratio:.1f}")


if __name__ == "__main__":
    main()
