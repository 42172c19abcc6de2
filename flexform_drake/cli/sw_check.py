"""What ``flexform simulate`` asks of S_W before it runs: one reachable point, or a reference shape.

A sample that finds no point of S_W is handed to the interval certifier (``analysis.certify``), so a
refusal says "certified empty" only when that is proved.
"""

from __future__ import annotations

import time

from flexform_drake.analysis import certify, reachable
from flexform_drake.cli import CommandError


def check_reachable(scenario, starts: int, seed: int, force: bool) -> dict | None:
    """One point of S_W (``reachable.find_one``); refuses (exit 1) when none is found, unless ``force``.

    Returns a JSON-ready record of the check, or None when ``starts`` is 0 (not checked).
    """
    if starts == 0:
        return None
    t0 = time.perf_counter()
    solution = reachable.find_one(scenario, starts=starts, seed=seed)
    record = {"starts": starts, "seed": seed, "found": solution is not None,
              "wall_seconds": time.perf_counter() - t0}
    if solution is None:
        # The sample found nothing; the interval certifier decides whether that is a proof.
        record["certified_empty"] = empty = _certified_empty(scenario)
        if not force:
            if empty:
                why = "S_W is certified empty (interval branch-and-bound, flexform reachable --certify)"
            elif empty is False:
                why = (f"no reachable desired shape found in {starts} starts, although S_W is certified "
                       "non-empty (try more --starts)")
            else:
                why = f"S_W is empty as far as {starts} starts show (not certified within {CERTIFY_SECONDS:g} s)"
            raise CommandError(f"{why} (paper Section 3.3); use --force to simulate anyway", 1)
        return record
    record.update(first_start=solution.first_start, x_hat=solution.x_hat.tolist(),
                  assumptions_hold=solution.assumptions_hold, failing=list(solution.failing),
                  margin=solution.margin)
    return record


CERTIFY_SECONDS = 10.0  # CPU budget of the emptiness certificate when the sample finds nothing


def _certified_empty(scenario) -> bool | None:
    """True/False when the certifier proves S_W empty/non-empty within CERTIFY_SECONDS, else None
    (also when python-flint is missing: the refusal then rests on the sample alone)."""
    try:
        return certify.certified_empty(scenario, CERTIFY_SECONDS)
    except RuntimeError:
        return None


def use_reference_shape(scenario, starts: int, seed: int):
    """``scenario`` with x* = the reference shape of S_W (``reachable.reference_shape``), and two
    JSON-ready records: the reference and the S_W check it implies.

    f_G(x_ref) = f_G(x*) on S_W, so the controllers' targets are unchanged; what the reference
    adds is a desired shape in absolute coordinates that the team can reach with A1-A3 holding,
    against which the final virtual end-effectors are compared.
    """
    if starts == 0:
        raise CommandError("starts: --reference-shape needs at least 1 start")
    result = reachable.solve_reachable(scenario, starts=starts, seed=seed)
    ref = reachable.reference_shape(result)
    if ref is None:
        if result.classification.kind == "empty":
            raise CommandError(f"S_W is empty: no reachable desired shape found in {starts} starts "
                               "(paper Section 3.3); no reference shape", 1)
        raise CommandError(f"reference-shape: A1-A3 fail at all {result.num_solutions} solutions found in "
                           f"{starts} starts; no reference shape", 1)
    record = {"x_hat": ref.x_hat.tolist(), "q": ref.q.tolist(), "margin": ref.margin,
              "solution_index": ref.solution_index, "classification": result.classification.text,
              "num_solutions": result.num_solutions, "starts": starts, "seed": seed,
              "wall_seconds": result.wall_seconds}
    solution = result.solutions[ref.solution_index]
    reach = {"starts": starts, "seed": seed, "found": True, "first_start": solution.first_start,
             "x_hat": ref.x_hat.tolist(), "assumptions_hold": True, "failing": [], "margin": ref.margin,
             "wall_seconds": result.wall_seconds}
    return scenario.replace(x_star=ref.x_hat, edge_lengths=None), record, reach
