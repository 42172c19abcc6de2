"""The pose certifier on generated teams, a curve and a region, and from the CLI: unreachable shapes refused
first, large teams answered with a small certificate. Budgets count work, never seconds."""

import json
import math

import numpy as np
import pytest
from sw_points import multistart_points

from flexform_drake import cli
from flexform_drake.analysis import equations, pose, reachable
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Manipulator
from flexform_drake.scenario.files import save_scenario
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.scenario.teams import triangulated_strip

BOXES = 50_000


def _theta(scenario, x_hat) -> float:
    """The rotation that carries x*_2 - x*_1 onto x̂_2 - x̂_1."""
    a, b = np.asarray(scenario.x_star[1]) - scenario.x_star[0], x_hat[1] - x_hat[0]
    return math.remainder(math.atan2(b[1], b[0]) - math.atan2(a[1], a[0]), 2 * math.pi)


def _within(theta, branches, pad=1e-9) -> bool:
    """theta lies in the closure of one of the branch intervals (mod 2 pi)."""
    for (lo, hi), _ in branches:
        for shift in (-2 * math.pi, 0.0, 2 * math.pi):
            if lo[0] - pad <= theta + shift <= hi[1] + pad:
                return True
    return False


@pytest.mark.parametrize("n, seed", [(4, 0), (5, 1), (6, 2), (7, 3)])
def test_random_mixed_teams_every_multistart_solution_is_a_certified_shape(n, seed):
    sc = triangulated_strip(n, num_underactuated=3, seed=seed)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    assert cert.status == "finite" and cert.num_shapes >= 1  # x* itself is reachable by construction
    points = multistart_points(sc, starts=40, seed=seed)
    assert points
    for q in points:
        x = equations.active_end_effectors(sc, q)
        assert min(np.max(np.abs(x - s.x_hat.mean(axis=2))) for s in cert.shapes) < 1e-8


def test_case2_curve_every_multistart_sample_lies_over_a_certified_branch():
    sc = paper_case(2)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    assert cert.status == "curve" and cert.dimension == 1
    (family,) = [f for f in cert.families if f.branches]
    assert family.label == "S" and [c for _, c in family.branches] == [2, 1]
    result = reachable.solve_reachable(sc, starts=60, seed=1)
    assert result.num_solutions > 10
    for s in result.solutions:
        assert _within(_theta(sc, s.x_hat), family.branches)


def test_case1_region_every_multistart_sample_lies_over_a_certified_interval():
    sc = paper_case(1)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    assert cert.status == "manifold" and cert.dimension == 2
    (family,) = [f for f in cert.families if f.branches]
    result = reachable.solve_reachable(sc, starts=40, seed=1)
    assert result.num_solutions > 10
    for s in result.solutions:
        assert _within(_theta(sc, s.x_hat), family.branches)


def _hexbig(scale: float = 2.6) -> Scenario:
    """Six arms on a hexagon of radius 1.2 m; the desired hexagon (radius ``scale``) is rigid (a fan of
    diagonals from arm 1)."""
    angles = np.arange(6) * math.pi / 3
    ring = np.column_stack([np.cos(angles), np.sin(angles)])
    kinds = ("fa", "ap", "fa", "pa", "fa", "ap")
    edges = [(i, (i + 1) % 6) for i in range(6)] + [(0, 2), (0, 3), (0, 4)]
    return Scenario(manipulators=tuple(Manipulator(kind=k, base=1.2 * p) for k, p in zip(kinds, ring)),
                    graph=FormationGraph(6, edges), x_star=scale * ring, name="hexbig")


def test_an_unreachable_hexagon_is_refused_before_any_multistart_naming_the_arm(tmp_path, capsys, monkeypatch):
    path = save_scenario(_hexbig(), tmp_path / "hexbig.yaml")

    def no_sampling(*args, **kwargs):
        raise AssertionError("the multistart ran although S_W is certified empty")

    monkeypatch.setattr(reachable, "find_one", no_sampling)
    monkeypatch.setattr(reachable, "solve_reachable", no_sampling)
    assert cli.main(["simulate", str(path), "--no-figures"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "S_W is certified empty" in err
    assert "arms 1 and 3" in err and "apart" in err  # the pair of arms that cannot hold their distance
    assert cli.main(["reachable", str(path)]) == 1
    out = capsys.readouterr().out
    assert out.startswith("S_W is certified empty") and "arm" in out


def test_the_hexagon_diagnosis_names_the_arm_and_the_distance_it_misses_by():
    cert = pose.certify_pose(_hexbig(), max_boxes=BOXES)
    assert cert.status == "empty"
    assert cert.boxes_explored < 5_000  # the work it took, counted
    (s_reason,) = [f.reason for f in cert.families if f.label == "S"]
    assert s_reason.startswith("arm") and " m" in s_reason
    assert pose.certify_pose(_hexbig(scale=1.2), max_boxes=BOXES).status != "empty"  # the right size is reachable


@pytest.mark.parametrize("n", [256, 1024])
@pytest.mark.parametrize("underactuated", [3, 4])
def test_a_large_strip_answers_with_a_small_certificate(tmp_path, capsys, n, underactuated):
    path = save_scenario(triangulated_strip(n, num_underactuated=underactuated), tmp_path / "strip.yaml")
    code = cli.main(["reachable", str(path), "--certify", "--json", "--starts", "0"])  # the certificate alone
    out = capsys.readouterr().out
    assert code == 0
    cert = json.loads(out)["certificate"]
    assert cert["status"] == ("finite" if underactuated == 3 else "unresolved")
    assert len(json.dumps(cert)) < 20_000  # counts, not boxes
    assert cert["flips_pruned"] > 0 and cert["flips_searched"] > 0
    if underactuated == 4:  # over-determined: at most one shape per box, which floating point cannot prove
        assert cert["unresolved_reasons"] == {"at most one solution (over-determined)": cert["boxes_unresolved"]}
        (reason,) = {f["reason"] for f in cert["families"] if f["status"] == "unresolved"}
        assert reason.startswith("over-determined (3 equations in 2 unknowns)") and "not robust" in reason


def test_fig2_from_the_certificate_points_curves_region_and_nothing():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PathCollection

    from flexform_drake.viz import certified_figure

    cases = [paper_case(k) for k in (1, 2, 3, 4)]
    results = [reachable.solve_reachable(sc, starts=20, seed=0) for sc in cases]
    certs = [pose.certify_pose(sc, max_boxes=BOXES) for sc in cases]
    fig = certified_figure.figure_2_certified(results, certs)
    region, curve, points, empty = [a for a in fig.axes if a.get_visible()]
    red = [ln for ln in curve.lines if ln.get_color() == certified_figure.RED]
    assert len(red) == 3  # Case 2: two branches over the first interval, one over the second
    assert len([ln for ln in points.lines if ln.get_marker() == "o"]) == 2  # Case 3: the two shapes
    assert any(isinstance(c, PathCollection) and len(c.get_offsets()) > 1000 for c in region.collections)
    assert not [ln for ln in empty.lines if ln.get_color() == certified_figure.RED]
    assert "certified empty" in empty.get_title()
    plt.close(fig)


def test_the_quick_check_before_a_simulation_is_bounded_work_for_a_region_of_many_arms():
    from flexform_drake.analysis import pose_sweep

    sc = triangulated_strip(16, num_underactuated=1)  # a region: its full description costs ~200k boxes
    cert = pose.certify_pose(sc, max_boxes=BOXES, describe=False)
    assert cert.status == "unresolved" and "quick check" in cert.summary()
    assert cert.boxes_explored <= pose_sweep.QUICK_BOXES * len(cert.families)
    assert pose.certify_pose(paper_case(4), max_boxes=BOXES, describe=False).status == "empty"


def _annuli_meet(sc, theta, step=0.01) -> bool:
    """A float grid of c (about the template's mean) with every arm strictly inside its annulus at theta."""
    y = np.asarray(sc.x_star, dtype=float)
    y = y - y.mean(axis=0)
    R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    bases = np.array([m.base for m in sc.manipulators], dtype=float)
    lo, hi = bases.min(axis=0) - 1.0, bases.max(axis=0) + 1.0
    cx, cy = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step))
    ok = np.ones(cx.shape, dtype=bool)
    for m, p in zip(sc.manipulators, y @ R.T):
        rho = np.hypot(cx + p[0] - m.base[0], cy + p[1] - m.base[1])
        ok &= (rho > abs(m.params.L1 - m.params.L2)) & (rho < m.params.L1 + m.params.L2)
    return bool(ok.any())


@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_a_fully_actuated_team_is_certified_over_theta_pieces_that_a_float_grid_confirms(method):
    sc = triangulated_strip(5, method=method)  # no underactuated arm
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    assert cert.status == "manifold" and cert.dimension == (3 if method == "distance" else 2)
    assert "non-empty open region" in cert.summary()
    s_family = next(f for f in cert.families if f.label == "S")
    assert ("dimension 3 in (theta, c)" if method == "distance" else "dimension 2 in c") in s_family.reason
    verdicts = [v for *_, v in s_family.pieces]
    assert "non-empty" in verdicts and (method == "displacement" or "empty" in verdicts)
    for lo, hi, verdict in s_family.pieces:
        if verdict != "undecided":
            assert _annuli_meet(sc, 0.5 * (lo + hi)) == (verdict == "non-empty"), (lo, hi, verdict)


def test_a_fully_actuated_team_out_of_reach_is_certified_empty_by_a_pair_of_arms():
    sc = triangulated_strip(5, method="displacement")
    far = sc.replace(x_star=np.asarray(sc.x_star) * 3.0)  # the shape stretched beyond a pair of annuli
    cert = pose.certify_pose(far, max_boxes=BOXES)
    assert cert.status == "empty" and any("apart" in line for line in cert.diagnosis)


@pytest.mark.parametrize("case", [2, 3])
def test_every_solution_of_2000_starts_lies_on_the_certified_set_within_1e_8(case):
    from flexform_drake.analysis.pose_membership import CertifiedSet

    sc = paper_case(case)
    certified = CertifiedSet(sc, pose.certify_pose(sc, max_boxes=BOXES))
    points = multistart_points(sc, starts=2000, seed=0)
    assert len(points) > 1500
    shapes = [equations.active_end_effectors(sc, q) for q in points]
    assert max(certified.distance(x) for x in shapes) < 1e-8
    moved = np.array(shapes[0], dtype=float)
    moved[0] += [1e-6, -1e-6]  # one arm off the shape: no longer on S_W
    assert certified.distance(moved) > 1e-8


def test_reachable_certify_json_of_a_fully_actuated_team_lists_the_theta_pieces(tmp_path, capsys):
    path = save_scenario(triangulated_strip(5), tmp_path / "fa5.yaml")
    assert cli.main(["reachable", str(path), "--certify", "--json", "--starts", "0"]) == 0
    cert = json.loads(capsys.readouterr().out)["certificate"]
    assert (cert["status"], cert["dimension"]) == ("manifold", 3)
    (s_family,) = [f for f in cert["families"] if f["label"] == "S"]
    assert {p["S_W"] for p in s_family["pieces"]} >= {"non-empty", "empty"}
    assert all(-math.pi <= p["theta"][0] <= p["theta"][1] <= math.pi for p in s_family["pieces"])


def test_a_curve_whose_crossing_is_first_isolated_in_a_wide_box_is_still_described_whole():
    """A 9-arm strip with 2 underactuated arms: the crossing of the curve with arm 7's outer limit is first proved
    unique in a box 0.07 rad wide, where the Krawczyk operator cannot contract; its enclosure is narrowed by the
    sign of the crossing equation, so no interval end hides part of the curve."""
    from flexform_drake.analysis.pose_membership import CertifiedSet

    sc = triangulated_strip(9, num_underactuated=2, seed=5)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    assert cert.status == "curve"
    (family,) = [f for f in cert.families if f.branches]
    assert all(e[1] - e[0] < 1e-9 for (lo, hi), _ in family.branches for e in (lo, hi))
    certified = CertifiedSet(sc, cert)
    points = multistart_points(sc, starts=200, seed=0)
    assert len(points) > 20
    assert max(certified.distance(equations.active_end_effectors(sc, q)) for q in points) < 1e-8
