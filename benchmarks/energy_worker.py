"""A worker for bench_twin.py's energy rows, run in a given source tree (PYTHONPATH=<tree>), so that
one benchmark run can compare the compiled U of eq. (29) of two revisions side by side.

    python benchmarks/energy_worker.py N      # then one JSON command per line on stdin

It builds ``triangulated_strip(N, num_underactuated=3)`` and its twin's reading once, then answers
each command with one JSON line:

- ``{"do": "generate"}``: writes energy.c once, with nothing remembered from an earlier call;
  ``{"seconds": ...}``, the time of that item of ``compile._read(handles).each_source()``;
- ``{"do": "source", "path": P}``: writes energy.c to P; ``{}``;
- ``{"do": "simulate", "monitor": bool, "accuracy": a}``: ``simulate`` of the strip;
  ``{"wall_seconds": ...}``;
- ``{"do": "quit"}``.
"""

from __future__ import annotations

import importlib
import json
import sys
import time

from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim import codegen
from flexform_drake.sim import compile as twin_module
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.sim.simulation import simulate


def _forget() -> None:
    """Clears whatever the tree remembers of energy sources written before (a cold generation)."""
    memo = getattr(twin_module, "_ENERGY_MEMO", None)
    if memo is not None:
        memo.clear()
    try:
        module = importlib.import_module("flexform_drake.sim.energy_source")
    except ImportError:
        return
    for value in vars(module).values():
        if callable(getattr(value, "cache_clear", None)):
            value.cache_clear()


def _energy_item(reading) -> tuple[float, str]:
    """(seconds, text) of the energy.c item of ``reading.each_source()``."""
    last = time.perf_counter()
    for name, text, *_ in reading.each_source():  # (name, text) or (name, text, flags)
        now = time.perf_counter()
        if name == "energy.c":
            return now - last, text
        last = now
    raise RuntimeError("no energy.c among the sources")


def main(argv: list[str]) -> int:
    n = int(argv[0])
    codegen.raise_recursion_limit()
    scenario = triangulated_strip(n, num_underactuated=3)
    reading = twin_module._read(build_formation_diagram(scenario))
    print(json.dumps({"ready": n}), flush=True)
    for line in sys.stdin:
        command = json.loads(line)
        if command["do"] == "generate":
            _forget()
            reply = {"seconds": _energy_item(reading)[0]}
        elif command["do"] == "source":
            with open(command["path"], "w") as f:
                f.write(_energy_item(reading)[1])
            reply = {}
        elif command["do"] == "simulate":
            result = simulate(scenario, accuracy=command["accuracy"], monitor=command["monitor"])
            reply = {"wall_seconds": result.wall_seconds}
        else:
            return 0
        print(json.dumps(reply), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
