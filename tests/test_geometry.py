"""The one convention every picture shares: the desired-shape fit (SO(2), no reflection), arms, W_i outlines."""

import dataclasses

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from flexform_drake.model import kinematics  # noqa: E402
from flexform_drake.model.parameters import Kind  # noqa: E402
from flexform_drake.scenario.paper import paper_case  # noqa: E402
from flexform_drake.sim.simulation import simulate  # noqa: E402
from flexform_drake.viz import drawing, figures, geometry  # noqa: E402


def _rotation(angle):
    return np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


def _pairwise(x):
    return np.linalg.norm(x[:, None] - x[None], axis=2)


def _orientation(p):
    """Signed areas of the triangles (p0, p1, pk): their signs are the orientation of the point set."""
    a = p[1:] - p[0]
    return a[0, 0] * a[1:, 1] - a[0, 1] * a[1:, 0]


@pytest.fixture(scope="module")
def short_run():
    return simulate(paper_case(2), duration=3.0)


def test_fit_recovers_a_rotation_and_translation(rng):
    ref = rng.uniform(-1, 1, (5, 2))
    moved = ref @ _rotation(2.1).T + [3.0, -1.0]
    np.testing.assert_allclose(geometry.rigid_fit(ref, moved), moved, atol=1e-12)


def test_fit_never_reflects(rng):
    ref = rng.uniform(-1, 1, (5, 2))
    mirrored = ref * [-1.0, 1.0]
    fit = geometry.rigid_fit(ref, mirrored)
    np.testing.assert_allclose(_orientation(fit), _orientation(ref), atol=1e-12)
    np.testing.assert_allclose(_pairwise(fit), _pairwise(ref), atol=1e-12)
    assert not np.allclose(fit, mirrored, atol=1e-3)  # a reflection would fit exactly


def test_fit_without_rotation_matches_centroids(rng):
    ref = rng.uniform(-1, 1, (4, 2))
    moved = ref @ _rotation(0.7).T + [1.0, 2.0]
    fit = geometry.rigid_fit(ref, moved, rotate=False)
    np.testing.assert_allclose(fit - ref, np.tile(moved.mean(0) - ref.mean(0), (4, 1)), atol=1e-12)


def test_fit_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match="^points:"):
        geometry.rigid_fit(np.zeros((4, 2)), np.zeros((3, 2)))


def test_desired_shape_rotates_only_for_the_distance_method():
    x = paper_case(2).x_star @ _rotation(0.5).T + [0.3, 0.1]
    np.testing.assert_allclose(geometry.desired_shape(paper_case(2), x), x, atol=1e-12)
    displacement = paper_case(2, "displacement")
    displaced = geometry.desired_shape(displacement, x)
    np.testing.assert_allclose(displaced - displaced[0], displacement.x_star - displacement.x_star[0],
                               atol=1e-12)  # x* translated, not rotated
    np.testing.assert_allclose(displaced.mean(axis=0), x.mean(axis=0), atol=1e-12)


def _desired_lines(lines, shape, edges):
    """The segments of ``lines`` that lie on the edges of ``shape``."""
    found = 0
    for i, j in edges:
        found += any(np.allclose(np.column_stack(ln.get_data()), shape[[i, j]], atol=1e-9) for ln in lines)
    return found


def test_mirrored_final_formation_gives_one_desired_shape_in_every_figure(short_run):
    """x* chosen as the mirror image of the final positions (same edge lengths, opposite orientation):
    a fit that allowed reflections would put it exactly on them. Every figure draws the SO(2) fit."""
    final = short_run.x_end[-1]
    mirrored = final * [-1.0, 1.0]
    run = dataclasses.replace(short_run, scenario=short_run.scenario.replace(x_star=mirrored))
    shape = geometry.desired_shape(run.scenario, final)
    np.testing.assert_allclose(_orientation(shape), _orientation(mirrored), atol=1e-9)
    assert np.max(np.linalg.norm(shape - final, axis=1)) > 0.05  # not the reflection onto the final positions

    fig5 = figures.plot_trajectories(run).axes[0]
    thick = [ln for ln in fig5.get_lines() if ln.get_linewidth() == 5]
    assert _desired_lines(thick, shape, run.scenario.graph.edges) == run.scenario.graph.num_edges
    ax = drawing.draw_formation(run.scenario, run, show_paths=False)
    stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
    np.testing.assert_allclose(np.column_stack(stars[0].get_data()), shape, atol=1e-12)
    plt.close("all")


def test_arm_points_are_base_elbow_and_end_effector():
    m = paper_case(3).manipulators[3]
    q = np.array([0.4, -1.1])
    pts = geometry.arm_points(m, q)
    np.testing.assert_array_equal(pts[0], m.base)
    np.testing.assert_allclose(pts[1], kinematics.mid_joint_position(m, q))
    np.testing.assert_allclose(pts[2], kinematics.end_effector_position(m, q))


def test_reachable_outlines_are_the_papers_circles():
    m_ap, m_pa = paper_case(3).manipulators[1], paper_case(3).manipulators[3]
    (ap,) = geometry.reachable_outline(m_ap)
    np.testing.assert_allclose(np.linalg.norm(ap - m_ap.base, axis=1), 0.8, rtol=1e-12)  # r = L1 + L2
    (pa,) = geometry.reachable_outline(m_pa)
    np.testing.assert_allclose(np.linalg.norm(pa - (m_pa.base + [0.0, 0.3]), axis=1), 0.5, rtol=1e-12)  # r = L2
    outer, inner = geometry.reachable_outline(paper_case(3).manipulators[0])
    np.testing.assert_allclose(np.linalg.norm(inner, axis=1), 0.2, rtol=1e-12)  # |L1 - L2|


def test_kind_labels():
    assert [geometry.kind_label(k) for k in Kind] == ["FA", "AP", "PA"]
    assert geometry.manipulator_label(2, paper_case(2).manipulators[2]) == "manipulator 3 (AP)"
