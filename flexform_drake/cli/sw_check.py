"""What ``flexform simulate`` asks of S_W before it runs: one reachable point, or a reference shape.

The pose-space certifier (``analysis.pose``) runs first, before any multistart: it answers in well under
a second for any team size, and when it proves S_W empty the refusal names what cannot be met (the arm
whose W_i the shape cannot reach and by how much, or the pair of arms that cannot hold their distance).
Otherwise a sample looks for one point of S_W; a sample that finds nothing is handed to the joint-space
certifier, so a refusal says "certified empty" only when that is proved.
"""

from __future__ import annotations

import time

from flexform_drake.analysis import certify, pose, reachable
from flexform_drake.cli import CommandError

PRECHECK_BOXES = 50_000  # box budget per family of the pose certificate run before the sample


def precheck(scenario):
    """The pose-space certificate of S_W within PRECHECK_BOXES, or None without python-flint. A quick check
    (``describe=False``): a curve or a region is tested for emptiness only, so any team answers in seconds."""
    try:
        return pose.certify_pose(scenario, max_boxes=PRECHECK_BOXES, describe=False)
    except RuntimeError:  # python-flint missing: the sample alone decides
        return None


def refusal(cert) -> str:
    """The refusal of a certified-empty S_W: what cannot be met, on one line."""
    why = "; ".join(dict.fromkeys(cert.diagnosis)) or "every family of shapes is excluded by the interval search"
    return f"S_W is certified empty (interval branch-and-bound in pose space, flexform reachable --certify): {why}"


def check_reachable(scenario, starts: int, seed: int, force: bool) -> dict | None:
    """The pose certificate, then one point of S_W (``reachable.find_one``); refuses (exit 1) when S_W is
    certified empty or no point is found, unless ``force``.

    Returns a JSON-ready record of the check, or None when ``starts`` is 0 (not checked).
    """
    if starts == 0:
        return None
    t0 = time.perf_counter()
    cert = precheck(scenario)
    record = {"starts": starts, "seed": seed}
    if cert is not None:
        record["certificate"] = {"status": cert.status, "summary": cert.summary(), "diagnosis": list(cert.diagnosis)}
        if cert.status == "empty":
            record.update(found=False, certified_empty=True, wall_seconds=time.perf_counter() - t0)
            if not force:
                raise CommandError(f"{refusal(cert)} (paper Section 3.3); use --force to simulate anyway", 1)
            return record
    solution = reachable.find_one(scenario, starts=starts, seed=seed)
    record.update(found=solution is not None, wall_seconds=time.perf_counter() - t0)
    if solution is None:
        nonempty = cert is not None and cert.certified
        # The sample found nothing; a certifier decides whether that is a proof.
        record["certified_empty"] = empty = False if nonempty else _certified_empty(scenario)
        if not force:
            if empty:
                why = "S_W is certified empty (interval branch-and-bound, flexform reachable --certify)"
            elif empty is False:
                why = (f"no reachable desired shape found in {starts} starts, although S_W is certified "
                       "non-empty (try more --starts)")
            else:
                why = (f"S_W is empty as far as {starts} starts show (not certified within {CERTIFY_BOXES} boxes "
                       "per search)")
            raise CommandError(f"{why} (paper Section 3.3); use --force to simulate anyway", 1)
        return record
    record.update(first_start=solution.first_start, x_hat=solution.x_hat.tolist(),
                  assumptions_hold=solution.assumptions_hold, failing=list(solution.failing),
                  margin=solution.margin)
    return record


# Box budget per search of the joint-space emptiness certificate when the sample finds nothing (a work
# budget: the same answer on any machine; ~10 s of CPU on a 2-core 2026 machine at most).
CERTIFY_BOXES = 10_000


def _certified_empty(scenario) -> bool | None:
    """True/False when the joint-space certifier proves S_W empty/non-empty within CERTIFY_BOXES boxes per
    search, else None (also when python-flint is missing: the refusal then rests on the sample alone)."""
    try:
        return certify.certified_empty(scenario, None, max_boxes=CERTIFY_BOXES)
    except RuntimeError:
        return None


def use_reference_shape(scenario, starts: int, seed: int):
    """``scenario`` with x* = the reference shape of S_W (``reachable.reference_shape``), and two
    JSON-ready records: the reference and the S_W check it implies.

    f_G(x_ref) = f_G(x*) on S_W, so the controllers' targets are unchanged; what the reference
    adds is a desired shape in absolute coordinates that the team can reach with A1-A3 holding,
    against which the final virtual end-effectors are compared. A certified-empty S_W is refused first.
    ``starts`` >= 1 (``flexform simulate`` checks it with the other flags).
    """
    cert = precheck(scenario)
    if cert is not None and cert.status == "empty":
        raise CommandError(f"{refusal(cert)} (paper Section 3.3); no reference shape", 1)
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
