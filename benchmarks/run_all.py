"""Runs every benchmark in turn (`make bench`); each writes its tables under benchmarks/results/.

    .venv/bin/python benchmarks/run_all.py            # all of them (about an hour on 2 cores)
    .venv/bin/python benchmarks/run_all.py simulate   # only the named ones

The machine is shared and noisy: each benchmark interleaves the runs it compares and reports
medians or ratios measured side by side in one run, never a number from another session.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = {
    "defaults": ["bench_defaults.py"],  # the default integrator, accuracy and max step, by fidelity
    "fidelity": ["bench_fidelity.py"],  # Case 2 at equal fidelity, every path
    "scaling": ["bench_fidelity_scaling.py"],  # N = 4 ... 256 at equal fidelity, twin build
    "twin": ["bench_twin.py"],  # the compiled twin's build, run and per-evaluation costs
    "build": ["bench_build.py"],  # the whole call, scenario -> SimulationResult, N = 16 ... 1024
    "nesting": ["bench_nesting.py"],  # where the per-arm growth comes from
    "reachable": ["bench_reachable.py"],  # the reachable-shape search
    "sweep": ["bench_sweep.py"],  # Dask sweeps
    "sample": ["bench_sweep.py", "--overhead", "100", "--sweep", "1000", "--duration", "100"],  # cost per sample
    "certify": ["bench_certify.py"],  # interval certificates of S_W, pose space and joint space side by side
}


def main(argv: list[str]) -> int:
    names = argv or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        print(f"run_all: unknown benchmark(s) {unknown}; choose from {list(BENCHMARKS)}", file=sys.stderr)
        return 2
    status = 0
    for name in names:
        script = HERE / BENCHMARKS[name][0]
        if not script.exists():
            print(f"== {name}: {script.name} is missing", flush=True)
            status = 1
            continue
        print(f"== {name}: {script.name}", flush=True)
        status |= subprocess.call([sys.executable, str(script), *BENCHMARKS[name][1:]])
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
