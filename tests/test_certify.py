"""Certified S_W in joint space (analysis.certify): proofs checked against the multistart and against Newton.

Every budget here counts work (boxes), never seconds."""

import json
import math

import numpy as np
import pytest
from sw_points import in_box, multistart_points

from flexform_drake import cli
from flexform_drake.analysis import boxsearch, certify, equations, intervals
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import LinkParameters, Manipulator
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.scenario import Scenario

TRIANGLE = [(0, 1), (1, 2), (0, 2)]


def _newton(scenario, box, steps=30):
    """Gauss-Newton from the box's midpoint; the zero it converges to, or None if it leaves the box."""
    q = box.mean(axis=1)
    for _ in range(steps):
        e = equations.residual(scenario, q)
        if np.max(np.abs(e)) < 1e-14:
            break
        q = q - np.linalg.lstsq(equations.residual_jacobian(scenario, q), e, rcond=None)[0]
        if not np.all((box[:, 0] <= q) & (q <= box[:, 1])):
            return None
    return q if np.max(np.abs(equations.residual(scenario, q))) < 1e-12 else None


def _random_team(seed: int) -> Scenario:
    """Three AP/PA arms on a triangle with x* = x̂(q) for a random q: S_W is finite and not empty."""
    rng = np.random.default_rng(seed)
    angles = np.arange(3) * 2 * math.pi / 3 + rng.uniform(-0.3, 0.3, 3)
    manipulators = tuple(Manipulator(kind=str(k), base=1.6 * np.array([math.cos(a), math.sin(a)]))
                         for k, a in zip(rng.choice(["ap", "pa"], size=3), angles))
    probe = Scenario(manipulators=manipulators, graph=FormationGraph(3, TRIANGLE), x_star=[[0, 0], [1, 0], [0, 1]])
    q = rng.uniform(-math.pi, math.pi, equations.num_variables(probe))
    return probe.replace(x_star=equations.active_end_effectors(probe, q), name=f"random{seed}")


def _tangent_team() -> Scenario:
    """Three AP arms (reach 1.25 m, exact binary lengths): arms 1 and 2 must point at each other with
    their circles tangent, so the one solution is a double (singular) root."""
    params = LinkParameters(L1=0.5, L2=0.75)
    manipulators = tuple(Manipulator(kind="ap", base=b, params=params) for b in [(0, 0), (3, 0), (1.5, 2)])
    return Scenario(manipulators=manipulators, graph=FormationGraph(3, TRIANGLE),
                    x_star=[[1.25, 0.0], [1.75, 0.0], [2.25, 1.0]], name="tangent")


def test_interval_equations_enclose_the_float_and_autodiff_equations():
    sc = paper_case(2)
    eqs = certify.interval_equations(sc)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 6)
        box = [intervals.ball(v - 1e-9, v + 1e-9) for v in q]
        for ball, value in zip(eqs.residual_at(box), equations.residual(sc, q)):
            assert ball.contains(float(value))
        for ball, value in zip(eqs.jacobian_at(box), equations.residual_jacobian(sc, q).flat):
            assert ball.contains(float(value))
        for ball, value in zip(eqs.end_effectors.evaluate(box), equations.active_end_effectors(sc, q).flat):
            assert ball.contains(float(value))


def test_square_is_tight_where_a_product_is_not():
    x = intervals.ball(-1.0, 2.0)
    assert intervals.lower(intervals.square(x)) >= -1e-300
    assert intervals.upper(intervals.square(x)) <= 4.0 * (1 + 1e-7)  # arb radii carry 30 bits
    assert intervals.lower(x * x) < -1.0  # the overestimate the tight square avoids


def test_case4_certified_empty():
    cert = certify.certify(paper_case(4), max_boxes=20_000)
    assert cert.status == "empty"
    assert cert.num_joint_solutions == 0 and not cert.unresolved
    assert cert.summary().startswith("certified empty")
    assert certify.certified_empty(paper_case(4), None, max_boxes=20_000) is True


def test_case3_exactly_four_joint_solutions_two_shapes_matching_the_multistart():
    sc = paper_case(3)
    cert = certify.certify(sc, max_boxes=100_000)
    assert cert.status == "finite"
    assert cert.num_joint_solutions == 4 and cert.num_shapes == 2
    points = multistart_points(sc, starts=120)
    assert points
    for q in points:  # every multistart solution is inside a certified box
        assert sum(in_box(q, s.box) for s in cert.solutions) == 1
    for s in cert.solutions:  # every certified box holds a multistart solution
        assert any(in_box(q, s.box) for q in points)
        assert all(a["holds"] is True for a in s.assumptions)
    x1 = sorted({tuple(np.round(s.x_hat[0].mean(axis=1), 5)) for s in cert.solutions})
    np.testing.assert_allclose(x1, [(0.21451, -0.15165), (0.42770, 0.55899)], atol=1e-5)


def test_case2_certified_slice_points_and_an_unresolved_remainder_within_a_box_budget():
    sc = paper_case(2)
    cert = certify.certify(sc, max_boxes=30_000)  # the full curve certificate of the joint space needs millions
    assert cert.status == "unresolved" and {r for _, r in cert.unresolved} == {"budget"}
    assert cert.slice_fixed == {0: -0.7}
    assert cert.slice_complete and len(cert.slice_points) == 4  # exactly 4 points on the slice q_11 = -0.7
    for s in cert.slice_points:  # nonsingular: the 5 x 5 Jacobian of the free angles is invertible
        q = s.enclosure.mean(axis=1)
        assert np.max(np.abs(equations.residual(sc, q))) < 1e-12
        assert np.linalg.cond(equations.residual_jacobian(sc, q)[:, 1:]) < 1e6
    assert 0 < cert.unresolved_fraction <= 1 and "not certified" in cert.summary()
    assert certify.certified_empty(sc, None, max_boxes=30_000) is False  # stops at the first slice point


def test_certified_empty_is_none_when_nothing_is_shown():
    assert certify.certified_empty(_tangent_team(), None, max_boxes=20_000) is None


def test_a_singular_root_is_unresolved_not_counted():
    sc = _tangent_team()
    q = np.array([-math.pi / 2, math.pi / 2, math.atan2(-0.75, -1.0)])
    assert np.max(np.abs(equations.residual(sc, q))) < 1e-15  # the solution exists ...
    assert np.linalg.matrix_rank(equations.residual_jacobian(sc, q), tol=1e-9) < 3  # ... and is singular
    cert = certify.certify(sc, max_boxes=50_000)
    assert cert.status == "unresolved"
    assert any(r.startswith("minimum width") for _, r in cert.unresolved)
    assert any(in_box(q, np.column_stack(b)) for b, _ in cert.unresolved)
    assert "certified" not in cert.summary().replace("not certified", "")


@pytest.mark.parametrize("seed", range(6))
def test_random_teams_multistart_and_certificate_agree(seed):
    sc = _random_team(seed)
    cert = certify.certify(sc, max_boxes=50_000)
    assert cert.status == "finite"
    for q in multistart_points(sc, starts=60, seed=seed):
        assert any(in_box(q, s.box) for s in cert.solutions)
    for s in cert.solutions:  # no certified box is empty: Newton converges inside it, into the tight enclosure
        q = _newton(sc, s.box)
        assert q is not None
        assert np.all((s.enclosure[:, 0] - 1e-12 <= q) & (q <= s.enclosure[:, 1] + 1e-12))
        assert np.max(s.enclosure[:, 1] - s.enclosure[:, 0]) < 1e-9
    assert certify.certified_empty(sc, None, max_boxes=50_000) is False


def test_roots_across_the_seam_are_merged():
    a = boxsearch.RootBox(np.array([[math.pi - 1e-3, math.pi + 1e-3]]), np.array([[math.pi - 1e-15, math.pi]]), True)
    b = boxsearch.RootBox(np.array([[-math.pi - 1e-3, -math.pi + 1e-3]]),
                          np.array([[-math.pi - 1e-15, -math.pi + 1e-15]]), True)
    c = boxsearch.RootBox(np.array([[0.9, 1.1]]), np.array([[1.0, 1.0]]), True)
    assert boxsearch.same_root_on_torus(a, b) is True
    assert boxsearch.same_root_on_torus(a, c) is False
    kept, ambiguous = boxsearch.merge_roots([a, b, c])
    assert len(kept) == 2 and not ambiguous


def test_budget_exhausted_answers_unresolved_with_the_boxes_left():
    cert = certify.certify(paper_case(3), max_boxes=200)
    assert cert.status == "unresolved"
    assert cert.boxes_explored == 200 and cert.unresolved
    assert {r for _, r in cert.unresolved} == {"budget"}


def test_bad_arguments_name_the_argument():
    with pytest.raises(ValueError, match="budget_seconds"):
        certify.seconds_budget(-1)  # the validator the certifiers call
    with pytest.raises(ValueError, match="max_boxes"):
        certify.certify(paper_case(4), max_boxes=0)
    with pytest.raises(ValueError, match="scenario"):
        certify.certify("case4")


def test_without_python_flint_one_line_reason(monkeypatch, capsys):
    from flexform_drake.analysis import pose  # noqa: F401  (loaded with flint: only the guard sees it hidden)
    from flexform_drake.cli import reachable as _  # noqa: F401

    monkeypatch.setattr(intervals, "arb", None)
    with pytest.raises(RuntimeError, match="python-flint"):
        certify.certify(paper_case(4))
    code = cli.main(["reachable", "case4", "--starts", "5", "--certify", "--json"])
    err = capsys.readouterr().err
    assert code == 2 and "python-flint" in err and err.count("\n") == 1


def test_cli_certificate_json_and_exit_code(capsys):
    code = cli.main(["reachable", "case4", "--starts", "20", "--certify", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 1
    cert = data["certificate"]
    for key in ("status", "joint_solutions", "num_joint_solutions", "num_shapes", "boxes_explored",
                "boxes_unresolved", "seconds", "method", "families", "diagnosis"):
        assert key in cert
    assert cert["status"] == "empty" and cert["method"] == "krawczyk-arb" and cert["formulation"] == "pose"
    assert data["num_starts"] == 0  # proved empty first: no multistart


def test_cli_bad_budget_exits_2(capsys):
    code = cli.main(["reachable", "case4", "--starts", "5", "--certify", "--budget-seconds", "0"])
    assert code == 2 and "--budget-seconds: must be positive, got 0" in capsys.readouterr().err


def test_displacement_certifies_a_spanning_tree():
    sc = paper_case(2, "displacement")
    edges = certify.certified_edges(sc)
    assert len(edges) == sc.num_manipulators - 1 and set(edges) <= set(sc.graph.edges)
    assert certify.certified_edges(paper_case(2)) == tuple(paper_case(2).graph.edges)
    for case in (3, 4):  # the multistart finds none either (best max|e| 0.03 m for Case 3)
        assert certify.certify(paper_case(case, "displacement"), max_boxes=50_000).status == "empty"


@pytest.mark.slow
@pytest.mark.xdist_group("joint_space_case2")
def test_displacement_case2_exactly_eight_joint_solutions_two_shapes(joint_space_case2_displacement):
    sc = paper_case(2, "displacement")
    cert = joint_space_case2_displacement
    assert cert.status == "finite" and cert.num_joint_solutions == 8 and cert.num_shapes == 2
    points = multistart_points(sc, starts=100)
    assert points and all(any(in_box(q, s.box) for s in cert.solutions) for q in points)
    for s in cert.solutions:  # all 10 edge equations hold at the tree system's solutions
        assert np.max(np.abs(equations.residual(sc, _newton(sc, s.box)))) < 1e-12


def test_figure_draws_one_rectangle_per_certified_box():
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from flexform_drake.analysis import reachable
    from flexform_drake.viz import certified_figure

    sc = _random_team(1)
    cert = certify.certify(sc, max_boxes=50_000)
    fig = certified_figure.figure_2_certified([reachable.solve_reachable(sc, starts=20)], [cert])
    (ax,) = [a for a in fig.axes if a.get_visible()]
    assert sum(isinstance(p, Rectangle) for p in ax.patches) == cert.num_joint_solutions > 0
    assert "certified: exactly" in ax.get_title()
    plt.close(fig)


def test_cli_all_certify_json_and_certified_figure(capsys, tmp_path):
    code = cli.main(["reachable", "--all", "--starts", "10", "--certify", "--json", "--out", str(tmp_path)])
    data = json.loads(capsys.readouterr().out)
    assert code == 0
    statuses = {c["scenario"]: c["certificate"]["status"] for c in data["cases"]}
    assert statuses == {"case1": "manifold", "case2": "curve", "case3": "finite", "case4": "empty"}
    assert data["figure"].endswith("fig2_certified.png") and (tmp_path / "fig2_certified.png").stat().st_size > 0
