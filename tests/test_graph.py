"""Formation graph: incidence matrix, neighbours, rigidity, connectivity, bad input."""

import numpy as np
import pytest

from flexform_drake.model.graph import FormationGraph
from flexform_drake.scenario.paper import PAPER_INCIDENCE, PAPER_X_STAR
from flexform_drake.scenario.teams import strip_edges, strip_positions

PAPER_B = np.array([[1, 0, 0, -1, 1],
                    [-1, 1, 0, 0, 0],
                    [0, -1, 1, 0, -1],
                    [0, 0, -1, 1, 0]], dtype=float)
SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
CYCLE = [(0, 1), (1, 2), (2, 3), (3, 0)]


def test_builtin_incidence_is_the_papers_B():
    np.testing.assert_array_equal(np.array(PAPER_INCIDENCE, dtype=float), PAPER_B)
    np.testing.assert_array_equal(np.array(PAPER_X_STAR), SQUARE)


def test_paper_B_gives_the_papers_edges():
    g = FormationGraph.from_incidence(PAPER_B)
    assert g.num_nodes == 4
    assert g.edges == ((0, 1), (1, 2), (2, 3), (3, 0), (0, 2))


def test_incidence_round_trip_B_edges_B():
    np.testing.assert_array_equal(FormationGraph.from_incidence(PAPER_B).incidence_matrix(), PAPER_B)


def test_incidence_round_trip_edges_B_edges(rng):
    n = 7
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    chosen = [pairs[k] for k in rng.choice(len(pairs), size=10, replace=False)]
    edges = [(j, i) if rng.random() < 0.5 else (i, j) for i, j in chosen]
    g = FormationGraph(n, edges)
    assert FormationGraph.from_incidence(g.incidence_matrix()).edges == tuple(edges)


def test_incidence_columns_follow_eq_9():
    B = FormationGraph(3, [(2, 0)]).incidence_matrix()
    np.testing.assert_array_equal(B[:, 0], [-1.0, 0.0, 1.0])  # tail +1, head -1


@pytest.mark.parametrize("i, expected", [(0, (1, 2, 3)), (1, (0, 2)), (2, (0, 1, 3)), (3, (0, 2))])
def test_neighbours_of_the_paper_graph(i, expected):
    assert FormationGraph.from_incidence(PAPER_B).neighbours(i) == expected


def test_incident_edges_carry_the_sign_of_B():
    g = FormationGraph.from_incidence(PAPER_B)
    for i in range(4):
        for k, other, sign in g.incident_edges(i):
            assert PAPER_B[i, k] == sign
            assert PAPER_B[other, k] == -sign
        assert len(g.incident_edges(i)) == np.count_nonzero(PAPER_B[i])


SOLVERS = ("dense", "sparse")


@pytest.mark.parametrize("solver", SOLVERS)
def test_paper_square_with_diagonal_is_infinitesimally_rigid(solver):
    assert FormationGraph.from_incidence(PAPER_B).is_infinitesimally_rigid(SQUARE, solver=solver)


@pytest.mark.parametrize("solver", SOLVERS)
def test_square_without_diagonal_is_not_infinitesimally_rigid(solver):
    assert not FormationGraph(4, CYCLE).is_infinitesimally_rigid(SQUARE, solver=solver)


@pytest.mark.parametrize("solver", SOLVERS)
def test_collinear_triangle_is_not_infinitesimally_rigid(solver):
    g = FormationGraph(3, [(0, 1), (1, 2), (2, 0)])
    assert g.is_infinitesimally_rigid([[0, 0], [1, 0], [0, 1]], solver=solver)
    assert not g.is_infinitesimally_rigid([[0, 0], [1, 0], [2, 0]], solver=solver)


@pytest.mark.parametrize("solver", SOLVERS)
def test_coincident_points_are_not_infinitesimally_rigid(solver):
    assert not FormationGraph(3, [(0, 1), (1, 2), (2, 0)]).is_infinitesimally_rigid(np.ones((3, 2)), solver=solver)


@pytest.mark.filterwarnings("ignore:graph. no edge touches node 0")  # random graphs may skip node 0
def test_sparse_rigidity_test_agrees_with_the_dense_svd_on_random_frameworks(rng):
    verdicts = []
    for trial in range(120):
        n = int(rng.integers(4, 40))
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        m = min(len(pairs), int(rng.integers(2 * n - 3, 2 * n + 6)))
        g = FormationGraph(n, [pairs[k] for k in rng.choice(len(pairs), size=m, replace=False)])
        x = rng.normal(size=(n, 2))
        if trial % 3 == 0:
            x[: n // 2, 1] = 0.0  # half of the points on one line: rank drops for some graphs
        if trial % 4 == 0:
            x = np.round(x)  # coincident points and exact collinearities
        dense = g.is_infinitesimally_rigid(x, solver="dense")
        assert g.is_infinitesimally_rigid(x, solver="sparse") == dense, (n, m, trial)
        verdicts.append(dense)
    assert any(verdicts) and not all(verdicts)  # both answers were exercised


def test_a_1024_arm_strip_is_rigid_and_loses_rigidity_with_a_redundant_edge():
    n = 1024
    x = strip_positions(n)
    assert FormationGraph(n, strip_edges(n)).is_infinitesimally_rigid(x)
    # (0, 3) is redundant in the rigid first quadrilateral: dropping a brace elsewhere leaves a flex.
    edges = [e for e in strip_edges(n) if e != (n // 2, n // 2 + 2)] + [(0, 3)]
    assert not FormationGraph(n, edges).is_infinitesimally_rigid(x)


def test_sparse_rigidity_matrix_equals_the_dense_one(rng):
    g = FormationGraph.from_incidence(PAPER_B)
    x = rng.normal(size=(4, 2))
    np.testing.assert_array_equal(g.sparse_rigidity_matrix(x).toarray(), g.rigidity_matrix(x))


def test_unknown_rigidity_solver_is_refused():
    with pytest.raises(ValueError, match="solver"):
        FormationGraph(4, CYCLE).is_infinitesimally_rigid(SQUARE, solver="qr")


def test_rigidity_matrix_is_the_jacobian_of_squared_distances(rng):
    g = FormationGraph.from_incidence(PAPER_B)
    x = rng.normal(size=(4, 2))

    def f(flat):
        y = flat.reshape(4, 2)
        return np.array([np.sum((y[i] - y[j]) ** 2) for i, j in g.edges])

    eps = 1e-6
    numeric = np.column_stack([(f(x.ravel() + eps * e) - f(x.ravel() - eps * e)) / (2 * eps) for e in np.eye(8)])
    R = g.rigidity_matrix(x)
    assert R.shape == (5, 8)
    np.testing.assert_allclose(R, numeric, rtol=0, atol=1e-8)


def test_connectivity():
    assert FormationGraph(4, CYCLE).is_connected()
    assert FormationGraph(4, [(0, 1), (2, 3)]).is_connected() is False
    assert FormationGraph(3, [(0, 1)]).is_connected() is False  # node 2 isolated


@pytest.mark.parametrize("column, why", [
    ([1, 1, 0, 0], "two +1"),
    ([1, 0, 0, 0], "no -1"),
    ([2, -2, 0, 0], "not +-1"),
    ([1, -1, -1, 0], "three entries"),
    ([0, 0, 0, 0], "empty"),
    ([0.5, -1, 0, 0], "fraction"),
])
def test_incidence_column_that_is_not_one_plus_one_minus_is_refused(column, why):
    B = PAPER_B.copy()
    B[:, 2] = column
    with pytest.raises(ValueError, match=r"^B: incidence column 3 must hold exactly one \+1 and one -1"):
        FormationGraph.from_incidence(B)


@pytest.mark.parametrize("B", [np.ones(4), np.zeros((1, 3)), np.zeros((4, 0)), [["a", "b"], ["c", "d"]]])
def test_incidence_of_the_wrong_shape_or_type_is_refused(B):
    with pytest.raises(ValueError, match=r"^B: the incidence matrix"):
        FormationGraph.from_incidence(B)


def test_self_loop_is_refused():
    with pytest.raises(ValueError, match=r"^edges: edge 2 is a self-loop on manipulator 3"):
        FormationGraph(3, [(0, 1), (2, 2)])


@pytest.mark.parametrize("second", [(0, 1), (1, 0)], ids=["same direction", "reversed"])
def test_duplicate_edge_is_refused_in_either_direction(second):
    with pytest.raises(ValueError, match=r"^edges: edge 3 .* is a duplicate"):
        FormationGraph(3, [(0, 1), (1, 2), second])


@pytest.mark.parametrize("edge", [(0, 3), (-1, 1), (0, 10)])
def test_node_index_out_of_range_is_refused(edge):
    with pytest.raises(ValueError, match=r"^edges: edge 1 .* but there are 3"):
        FormationGraph(3, [edge])


@pytest.mark.parametrize("edge", [(0,), (0, 1, 2), ("a", 1), (0.5, 1)])
def test_malformed_edge_is_refused(edge):
    with pytest.raises(ValueError, match=r"^edges: edge 1 must be a pair of node indices"):
        FormationGraph(3, [edge])


@pytest.mark.parametrize("n, reason", [(1, "must be at least 2"), (0, "must be at least 2"),
                                       (2.0, "expected an integer"), (True, "expected an integer"),
                                       ("4", "expected an integer"), (2000, "must be at most 1024")])
def test_bad_number_of_nodes_is_refused(n, reason):
    with pytest.raises(ValueError, match=rf"^num_nodes: {reason}, got "):
        FormationGraph(n, [(0, 1)])


def test_graph_without_edges_is_refused():
    with pytest.raises(ValueError, match=r"^edges: needs at least one edge"):
        FormationGraph(3, [])
