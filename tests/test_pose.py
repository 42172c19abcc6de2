"""Certified S_W in pose space (analysis.pose): agreement with the joint-space certifier, the multistart and Newton.

Every budget here counts work (boxes, placements), never seconds.
"""

import math

import numpy as np
import pytest
from sw_points import in_box, multistart_points

from flexform_drake.analysis import certify, equations, pose, pose_equations, pose_geometry
from flexform_drake.analysis.intervals import arb, ball, precision
from flexform_drake.analysis.pose_pinning import anchored
from flexform_drake.model import kinematics
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import LinkParameters, Manipulator
from flexform_drake.scenario.paper import paper_case
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.scenario.teams import inverse_kinematics

BOXES = 50_000


def _x_hat_mid(shape) -> np.ndarray:
    return shape.x_hat.mean(axis=2)


def test_reachable_sets_are_the_circles_and_annuli_the_kinematics_sweep():
    rng = np.random.default_rng(0)
    for kind in ("fa", "ap", "pa"):
        m = Manipulator(kind=kind, base=(0.4, -1.1), beta=0.7, params=LinkParameters(L1=0.35, L2=0.55))
        w = pose_geometry.reachable_set(0, m)
        for _ in range(20):
            q = rng.uniform(-math.pi, math.pi, m.num_active)
            x = kinematics.virtual_end_effector_of_active(m, q)
            rho = float(np.linalg.norm(x - w.centre_float))
            lo, hi = w.radii_float
            assert lo - 1e-12 <= rho <= hi + 1e-12
            if kind != "fa":
                assert rho == pytest.approx(hi, abs=1e-12)
    # The PA circle is centred at the elbow at q_1 = 0: base + L1 (-sin beta, cos beta).
    pa = Manipulator(kind="pa", base=(0.0, 0.0), beta=0.7)
    np.testing.assert_allclose(pose_geometry.reachable_set(0, pa).centre_float,
                               kinematics.mid_joint_position(pa, [0.0, 0.0]), atol=1e-15)


def test_case4_certified_empty_and_the_joint_space_agrees():
    cert = pose.certify_pose(paper_case(4), max_boxes=BOXES)
    assert cert.status == "empty" and cert.formulation == "pose" and not cert.unresolved
    assert any("arm 4" in line for line in cert.diagnosis)
    assert certify.certify(paper_case(4), max_boxes=20_000).status == "empty"


def test_case3_four_joint_solutions_two_shapes_at_the_joint_space_x_hat():
    sc = paper_case(3)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    joint = certify.certify(sc, max_boxes=100_000)
    assert cert.status == joint.status == "finite"
    assert cert.num_joint_solutions == joint.num_joint_solutions == 4
    assert cert.num_shapes == joint.num_shapes == 2
    ours = sorted(tuple(_x_hat_mid(s)[0]) for s in cert.shapes)
    theirs = sorted({tuple(np.round(s.x_hat[0].mean(axis=1), 12)) for s in joint.solutions})
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    assert all(s.admissible_joint_solutions == s.num_joint_solutions == 2 for s in cert.shapes)  # A1-A3 proved
    for s in joint.solutions:  # each joint-space solution is one of ours, in its joint enclosure
        q = s.enclosure.mean(axis=1)
        assert sum(in_box(q, o.box) for o in cert.solutions) >= 1
        assert all(a["holds"] is True for a in s.assumptions)


def test_case2_displacement_exactly_eight_joint_solutions_two_shapes():
    sc = paper_case(2, "displacement")
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    assert cert.status == "finite" and cert.num_joint_solutions == 8 and cert.num_shapes == 2
    assert [f.label for f in cert.families] == ["S"]  # the displacement method: translates of x* only
    points = multistart_points(sc, starts=60)
    assert points
    for q in points:
        assert sum(in_box(q, s.box) for s in cert.solutions) >= 1
        x = equations.active_end_effectors(sc, q)
        assert min(np.max(np.abs(x - _x_hat_mid(s))) for s in cert.shapes) < 1e-8


@pytest.mark.slow
@pytest.mark.xdist_group("joint_space_case2")
def test_case2_displacement_agrees_with_the_joint_space_certificate(joint_space_case2_displacement):
    sc = paper_case(2, "displacement")
    cert, joint = pose.certify_pose(sc, max_boxes=BOXES), joint_space_case2_displacement
    assert (joint.status, joint.num_joint_solutions, joint.num_shapes) == ("finite", 8, 2)
    ours = sorted(tuple(_x_hat_mid(s)[0]) for s in cert.shapes)
    theirs = sorted({tuple(np.round(s.x_hat[0].mean(axis=1), 12)) for s in joint.solutions})
    np.testing.assert_allclose(ours, theirs, atol=1e-9)


@pytest.mark.parametrize("case", [3, 4])
def test_displacement_cases_3_and_4_certified_empty(case):
    assert pose.certify_pose(paper_case(case, "displacement"), max_boxes=BOXES).status == "empty"


def test_every_multistart_solution_of_case3_lies_on_a_certified_shape():
    sc = paper_case(3)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    points = multistart_points(sc, starts=200)
    assert len(points) > 50
    for q in points:
        x = equations.active_end_effectors(sc, q)
        assert min(np.max(np.abs(x - _x_hat_mid(s))) for s in cert.shapes) < 1e-8


def _pose_residual(sc, cert_family_template, anchor, v):
    """The pose equations at v = (theta, phi) as floats (one per other underactuated arm)."""
    sets = pose_geometry.reachable_sets(sc)
    x = pose_equations.positions_float(cert_family_template.points_float, sets, anchor, v[0], v[1])
    return np.array([np.sum((x[i] - sets[i].centre_float) ** 2) - sets[i].radii_float[1] ** 2
                     for i, s in enumerate(sets) if s.is_circle and i != anchor])


@pytest.mark.parametrize("case, method", [(3, "distance"), (2, "displacement")])
def test_newton_from_every_certified_solution_converges_inside_its_box(case, method):
    from flexform_drake.analysis.pose_families import exact_templates

    sc = paper_case(case, method)
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    template = exact_templates(sc.x_star)[0]
    anchor = anchored([i for i, m in enumerate(sc.manipulators) if m.kind.value != "fa"])[0]
    for shape in cert.shapes:
        box = shape.pose_box
        v = box.mean(axis=1) if method == "distance" else np.array([0.0, box[0].mean()])
        free = [0, 1] if method == "distance" else [1]
        for _ in range(40):
            e = _pose_residual(sc, template, anchor, v)
            h = 1e-7
            J = np.array([(_pose_residual(sc, template, anchor, v + h * np.eye(2)[k]) - e) / h for k in free]).T
            v[free] = v[free] - np.linalg.lstsq(J, e, rcond=None)[0]
            assert np.all((box[:, 0] <= v[free]) & (v[free] <= box[:, 1]))
        assert np.max(np.abs(_pose_residual(sc, template, anchor, v))) < 1e-12


def test_the_square_searches_the_mirror_and_both_flips_and_says_what_each_holds():
    cert = pose.certify_pose(paper_case(3), max_boxes=BOXES)
    families = {f.label: f for f in cert.families}
    assert set(families) == {"S", "mirror", "flip 1", "flip 2"}
    assert families["S"].status == "finite" and families["S"].num_shapes == 2
    assert families["mirror"].status in ("empty", "pruned")
    for label in ("flip 1", "flip 2"):  # vertex 4 reflected onto vertex 2: arms 2 and 4 would coincide
        assert families[label].status == "pruned" and "arms 2 and 4" in families[label].reason
    assert cert.flips_pruned == 2 and "Henneberg" in cert.coverage


def test_the_mirror_family_holds_the_reflected_shapes():
    """A team built on the mirror image of x*: S_W lies in the family "mirror" of x*."""
    sc = paper_case(3)
    reflected = sc.replace(x_star=np.asarray(sc.x_star) * [1.0, -1.0])
    ours, mirrored = pose.certify_pose(sc, max_boxes=BOXES), pose.certify_pose(reflected, max_boxes=BOXES)
    by_label = {f.label: f for f in mirrored.families}
    assert by_label["mirror"].num_shapes == 2 and by_label["S"].num_shapes == 0
    np.testing.assert_allclose(sorted(tuple(_x_hat_mid(s)[0]) for s in ours.shapes),
                               sorted(tuple(_x_hat_mid(s)[0]) for s in mirrored.shapes), atol=1e-9)


def _tangent_team() -> Scenario:
    """Three AP arms (reach 1.25 m, binary lengths): arms 1 and 2 point at each other with touching circles,
    so the one solution is a double root."""
    params = LinkParameters(L1=0.5, L2=0.75)
    manipulators = tuple(Manipulator(kind="ap", base=b, params=params) for b in [(0, 0), (3, 0), (1.5, 2)])
    return Scenario(manipulators=manipulators, graph=FormationGraph(3, [(0, 1), (1, 2), (0, 2)]),
                    x_star=[[1.25, 0.0], [1.75, 0.0], [2.25, 1.0]], name="tangent")


def test_a_tangent_configuration_is_unresolved_with_its_reason():
    sc = _tangent_team()
    q = np.array([-math.pi / 2, math.pi / 2, math.atan2(-0.75, -1.0)])
    assert np.max(np.abs(equations.residual(sc, q))) < 1e-15  # the solution exists and is a double root
    cert = pose.certify_pose(sc, max_boxes=20_000)
    assert cert.status == "unresolved"
    assert any(r.startswith("minimum width") for _, r in cert.unresolved)
    assert "not certified" in cert.summary() and cert.num_shapes == 0


def test_coincident_circles_of_case3_at_theta_0_are_handled():
    """Arms 2 and 3 of Case 3: base_3 - base_2 = x*_3 - x*_2, so at theta = 0 their circles in c coincide
    and the equation of arm 3 holds for every phi; both solutions sit at theta = 0 and are still isolated."""
    sc = paper_case(3)
    np.testing.assert_array_equal(sc.manipulators[2].base - sc.manipulators[1].base, sc.x_star[2] - sc.x_star[1])
    with precision(128):
        sets = pose_geometry.reachable_sets(sc)
    from flexform_drake.analysis.pose_families import exact_templates

    term = pose_equations.arm_terms(exact_templates(sc.x_star)[0].points, sets, 1)[2]
    for phi in np.linspace(-3, 3, 7):
        q = term.parts(arb(0), arb(float(phi)))[0] - sets[2].outer * sets[2].outer
        assert q.contains(0) and q.rad() < 1e-14
    cert = pose.certify_pose(sc, max_boxes=BOXES)
    assert cert.num_shapes == 2
    for s in cert.shapes:
        assert s.pose[0, 0] <= 0.0 <= s.pose[0, 1] and s.pose[0, 1] - s.pose[0, 0] < 1e-12


def test_joint_options_invert_the_forward_kinematics():
    rng = np.random.default_rng(3)
    from flexform_drake.analysis.pose_joints import joint_options

    for kind in ("fa", "ap", "pa"):
        m = Manipulator(kind=kind, base=(1.0, 0.5), beta=-0.4)
        w = pose_geometry.reachable_set(0, m)
        for _ in range(10):
            q = rng.uniform(-math.pi, math.pi, m.num_active)
            x = kinematics.virtual_end_effector_of_active(m, q)
            options = joint_options(m, (ball(x[0], x[0]), ball(x[1], x[1])), w.centre)
            assert len(options) == (2 if kind == "fa" else 1)
            assert any(in_box(q, o) for o in options)
            if kind != "fa":
                ref = inverse_kinematics(m.kind, m.params, m.base, m.beta, x)
                assert in_box(ref[list(m.active_joints)], options[0])


def test_unresolved_fraction_has_no_overflow_for_many_variables():
    cert = pose.certify_pose(paper_case(4), max_boxes=BOXES)
    lo, hi = np.zeros(600), np.full(600, 0.1)
    import dataclasses

    wide = dataclasses.replace(cert, status="unresolved", unresolved=(((lo, hi), "budget"),), num_variables=600)
    assert 0.0 <= wide.unresolved_fraction < 1e-300 or wide.unresolved_fraction == 0.0
