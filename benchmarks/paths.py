"""The ways to integrate one scenario that benchmarks/bench_fidelity*.py compare, each a ``Path`` with a ladder of
settings from loose to tight; ``calibrate`` picks, per path, the loosest setting whose final q is within a
fidelity of the tight reference (benchmarks/reference.py), and so is the next tighter one's, so paths are timed
at equal fidelity.

Peers (written from the paper's equations, no library code): numpy RHS + solve_ivp, numba RHS + solve_ivp (RK45
and DOP853, atol = 1e-3 rtol), the numba Dormand-Prince loop. Library: ``simulate()`` on its default path (monitor
on: the discrete twin when it exists; also with the monitor off, to show its cost), the continuous twin
(``integrator="runge_kutta5"``) through simulate() and alone in a bare Simulator (no monitor, no loggers), and the
interpreted diagram (``simulate(compiled=False)``, monitor on). Each
run returns {"wall": integration seconds, "call": seconds of the whole call (build, compile, run, results),
"evals", "q"}.
"""

from __future__ import annotations

import dataclasses
import inspect
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path as FilePath

import numpy as np

sys.path.insert(0, str(FilePath(__file__).resolve().parent))
import numba_peer  # noqa: E402
import reference  # noqa: E402
import scipy_peer  # noqa: E402

from flexform_drake.sim.simulation import simulate  # noqa: E402

PEER_LADDER = (1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 3e-8, 1e-8, 3e-9, 1e-9, 3e-10, 1e-10, 3e-11, 1e-11)
# The library's ladder starts as loose as the peers' (1e-3), so that every path may go as loose as it can.
LIBRARY_LADDER = (1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6, 5e-7, 2e-7, 1e-7, 5e-8, 2e-8, 1e-8,
                  5e-9, 2e-9, 1e-9)
HAS_COMPILED = "compiled" in inspect.signature(simulate).parameters
CONTINUOUS_SCHEME = "runge_kutta5"  # the continuous twin's integrator (Drake's), as simulate() falls back to


@dataclasses.dataclass
class Path:
    name: str
    kind: str  # "peer" or "library"
    run: Callable  # run(scenario, setting) -> dict
    ladder: tuple  # settings, loose to tight; (None,) for a fixed setting
    describe: Callable = str  # setting -> text


def _timed(function):
    start = time.perf_counter()
    out = function()
    out["call"] = time.perf_counter() - start
    return out


def numpy_ivp(method):
    def run(scenario, rtol):
        def go():
            error, wall, evals, q = scipy_peer.run(scenario, duration=scenario.duration, rtol=rtol, atol=1e-3 * rtol,
                                                   method=method)
            return {"wall": wall, "evals": evals, "q": q}
        return _timed(go)
    return run


def numba_ivp(method):
    def run(scenario, rtol):
        def go():
            wall, evals, q = numba_peer.run_solve_ivp(scenario, rtol=rtol, atol=1e-3 * rtol, method=method)
            return {"wall": wall, "evals": evals, "q": q}
        return _timed(go)
    return run


def numba_loop(scenario, rtol):
    def go():
        wall, evals, q = numba_peer.run_loop(scenario, rtol=rtol, atol=1e-3 * rtol)
        return {"wall": wall, "evals": evals, "q": q}
    return _timed(go)


def library(compiled: bool | None, monitor: bool = True, integrator: str | None = None):
    """simulate() at ``accuracy`` (None: the default path's own integrator and accuracy); ``integrator``: a
    scheme (default: simulate()'s, the discrete twin; a Drake scheme runs the continuous twin)."""
    extra = {} if compiled is None or not HAS_COMPILED else {"compiled": compiled}
    extra["monitor"] = monitor
    if integrator is not None:
        extra["integrator"] = integrator

    def run(scenario, accuracy):
        def go():
            result = simulate(scenario, accuracy=accuracy, **extra)
            status = getattr(result.monitor, "status", result.monitor)
            return {"wall": float(result.wall_seconds), "evals": int(result.derivative_evaluations),
                    "q": reference.final_q(result), "setting": f"{result.integrator} {result.accuracy:.2g}",
                    "monitor": str(status)}
        return _timed(go)
    return run


def twin_bare(scenario, accuracy, cache_dir=None):
    """The continuous twin alone in a Simulator: Drake's RK5 at ``accuracy``, no monitor, no loggers."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

    from flexform_drake.sim import config as sim_config
    from flexform_drake.sim.compile import compile_formation
    from flexform_drake.sim.diagram import build_formation_diagram

    start = time.perf_counter()
    twin = compile_formation(build_formation_diagram(scenario, log=False), cache_dir=cache_dir)
    if twin is None:
        raise RuntimeError("no compiled twin")
    simulator = Simulator(twin.diagram)
    root = simulator.get_mutable_context()
    twin.set_initial_state(root)
    ResetIntegratorFromFlags(simulator, CONTINUOUS_SCHEME, sim_config.DEFAULT_MAX_STEP)
    simulator.get_mutable_integrator().set_target_accuracy(accuracy)
    simulator.Initialize()
    t0 = time.perf_counter()
    simulator.AdvanceTo(scenario.duration)
    wall = time.perf_counter() - t0
    x = twin.system.GetMyContextFromRoot(root).get_continuous_state_vector().CopyToVector()
    q = np.array([x[first:first + 2] for first, _ in twin.state_slices])
    return {"wall": wall, "call": time.perf_counter() - start, "q": q,
            "evals": int(simulator.get_integrator().get_num_derivative_evaluations())}


def all_paths(interpreted: bool = True) -> list[Path]:
    rtol = "rtol {:.0e}".format
    acc = "accuracy {:.0e}".format
    paths = [Path("numpy RHS + solve_ivp RK45", "peer", numpy_ivp("RK45"), PEER_LADDER, rtol),
             Path("numpy RHS + solve_ivp DOP853", "peer", numpy_ivp("DOP853"), PEER_LADDER, rtol),
             Path("numba RHS + solve_ivp RK45", "peer", numba_ivp("RK45"), PEER_LADDER, rtol),
             Path("numba RHS + solve_ivp DOP853", "peer", numba_ivp("DOP853"), PEER_LADDER, rtol),
             Path("numba Dormand-Prince loop", "peer", numba_loop, PEER_LADDER, rtol),
             Path("flexform-drake default simulate()", "library", library(None), (None,), lambda s: "defaults"),
             Path("default simulate(), monitor off", "library", library(None, monitor=False), (None,),
                  lambda s: "defaults"),
             Path("flexform-drake simulate() at the fidelity", "library", library(None), LIBRARY_LADDER, acc)]
    if HAS_COMPILED:
        continuous = library(None, integrator=CONTINUOUS_SCHEME)
        paths += [Path("continuous twin simulate() (RK5 default)", "library", continuous, (None,), str),
                  Path("continuous twin simulate() at the fidelity", "library", continuous, LIBRARY_LADDER, acc),
                  Path("continuous twin, bare Simulator", "library", twin_bare, LIBRARY_LADDER, acc)]
        if interpreted:
            paths.append(Path("interpreted diagram simulate(compiled=False)", "library",
                              library(False, integrator=CONTINUOUS_SCHEME), LIBRARY_LADDER, acc))
    return paths


def calibrate(path: Path, scenario, fidelity: float, q_ref) -> tuple:
    """(setting, run) for the loosest setting of ``path.ladder`` within ``fidelity`` rad of ``q_ref`` whose next
    tighter setting is too (final deviations are not monotone in the tolerance: one lucky setting is not taken);
    the tightest tried when none is (its run says how far it got). A fixed path's one setting is taken as it is."""
    runs = []
    for setting in path.ladder:
        out = path.run(scenario, setting)
        out["deviation"] = reference.deviation(out["q"], q_ref)
        runs.append((setting, out))
        if len(path.ladder) == 1:
            return runs[0]
        if len(runs) >= 2 and all(o["deviation"] <= fidelity for _, o in runs[-2:]):
            return runs[-2]
    return runs[-1]


def calibrated_entries(scenario, fidelity: float, q_ref, interpreted: bool = True, label: str = "") -> list[dict]:
    """One timing entry per path of ``all_paths``, at the setting ``calibrate`` picks; paths that cannot run
    here (e.g. no C compiler for the twin) are skipped with a printed reason."""
    entries = []
    for path in all_paths(interpreted):
        try:
            setting, first = calibrate(path, scenario, fidelity, q_ref)
        except RuntimeError as error:
            print(f"{label}skipped {path.name}: {error}", flush=True)
            continue
        entries.append({"path": path, "name": path.name, "kind": path.kind, "setting": setting,
                        "describe": first.get("setting") or path.describe(setting), "deviation": first["deviation"],
                        "evals": first["evals"], "meets": first["deviation"] <= fidelity, "walls": [], "calls": []})
        print(f"{label}calibrated {path.name}: {entries[-1]['describe']}, deviation {first['deviation']:.1e}",
              flush=True)
    return entries


def time_entry(entry: dict, scenario) -> None:
    """One more timed run of ``entry`` at its calibrated setting (wall and whole-call seconds)."""
    out = entry["path"].run(scenario, entry["setting"])
    entry["walls"].append(out["wall"])
    entry["calls"].append(out["call"])


def reduce_entry(entry: dict) -> dict:
    """Medians of the timed runs; the path object is dropped so that the entry is JSON-ready."""
    entry["wall"] = statistics.median(entry["walls"])
    entry["call"] = statistics.median(entry["calls"])
    del entry["path"]
    return entry
