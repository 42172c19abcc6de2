"""Scenarios: the paper's Cases 1-4 and validation of inconsistent set-ups."""

import math

import numpy as np
import pytest

from flexform_drake.model.formation import Method
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
from flexform_drake.scenario.paper import paper_case, paper_cases
from flexform_drake.scenario.scenario import Scenario

FA, AP, PA = Kind.FULLY_ACTUATED, Kind.AP, Kind.PA
SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
CYCLE = [(0, 1), (1, 2), (2, 3), (3, 0)]


def _team(n=4, kinds=None):
    kinds = kinds or ["fa"] * n
    return tuple(Manipulator(kind=k, base=[3.0 * (i % 2), 2.0 * (i // 2)]) for i, k in enumerate(kinds))


def _raises_one_line(field, fn, **kwargs):
    with pytest.raises(ValueError, match=rf"^{field}:") as info:
        fn(**kwargs)
    assert "\n" not in str(info.value)
    return str(info.value)


@pytest.mark.parametrize("case, kinds", [(1, (FA, FA, FA, AP)), (2, (FA, FA, AP, PA)), (3, (FA, AP, AP, PA)),
                                         (4, (AP, AP, AP, PA))])
def test_paper_case_has_the_papers_kinds(case, kinds):
    assert tuple(m.kind for m in paper_case(case).manipulators) == kinds


@pytest.mark.parametrize("case, k_s, k_d", [(2, 0.5, 0.4), (3, 0.4, 0.5)])
def test_paper_case_has_the_papers_gains(case, k_s, k_d):
    sc = paper_case(case)
    np.testing.assert_array_equal(sc.k_s, np.full(5, k_s))
    np.testing.assert_array_equal(sc.k_d, np.full(4, k_d))


def test_paper_case_set_up_is_section_4(case2):
    sc = case2
    assert sc.method is Method.DISTANCE
    assert sc.duration == 100.0
    np.testing.assert_array_equal([m.base for m in sc.manipulators], [[0, 0], [3, 0], [3, 2], [0, 2]])
    assert all(m.beta == 0.0 for m in sc.manipulators)
    np.testing.assert_allclose([m.q0 for m in sc.manipulators],
                               [[-math.pi / 2, math.pi / 3], [math.pi / 3, -math.pi / 3],
                                [math.pi / 3, -math.pi / 3], [-math.pi / 6, -math.pi / 3]], rtol=0, atol=0)
    np.testing.assert_array_equal([m.v0 for m in sc.manipulators], np.zeros((4, 2)))
    assert all(m.params == LinkParameters() for m in sc.manipulators)
    assert sc.graph.edges == ((0, 1), (1, 2), (2, 3), (3, 0), (0, 2))


def test_paper_desired_shape_is_a_square_of_side_2(case2):
    np.testing.assert_allclose(case2.desired_lengths, [2, 2, 2, 2, 2 * math.sqrt(2)], rtol=1e-15)


@pytest.mark.parametrize("name", ["case1", "Case2", "case3", "case4", 3])
def test_paper_case_by_name_or_number(name):
    key = name if isinstance(name, int) else int(str(name)[-1])
    assert paper_case(name).name == f"case{key}"


def test_paper_cases_lists_all_four():
    assert tuple(paper_cases()) == ("case1", "case2", "case3", "case4")


def test_paper_case_displacement_method():
    sc = paper_case(2, method="displacement")
    assert sc.method is Method.DISPLACEMENT
    assert sc.name == "case2-displacement"
    assert sc.target.shape == (5, 2)
    np.testing.assert_allclose(sc.target[0], sc.x_star[0] - sc.x_star[1], rtol=0, atol=0)
    # still the square of side 2 (its orientation matters for this method, see scenario.py)
    np.testing.assert_allclose(sc.desired_lengths, [2, 2, 2, 2, 2 * math.sqrt(2)], rtol=1e-14)


def test_paper_case_overrides_replace_fields():
    sc = paper_case(2, k_d=0.9, duration=5.0)
    np.testing.assert_array_equal(sc.k_d, np.full(4, 0.9))
    assert sc.duration == 5.0


@pytest.mark.parametrize("case", ["case5", 0, "two", None])
def test_unknown_paper_case_is_refused(case):
    _raises_one_line("case", paper_case, case=case)


def test_unknown_method_is_refused():
    _raises_one_line("method", paper_case, case=2, method="angle")


def test_distance_target_is_squared_lengths(case2):
    np.testing.assert_allclose(case2.target.reshape(-1), [4, 4, 4, 4, 8], rtol=1e-15)


def test_gains_per_edge_and_per_manipulator_are_kept():
    sc = paper_case(2, k_s=[0.1, 0.2, 0.3, 0.4, 0.5], k_d=[1, 2, 3, 4])
    np.testing.assert_array_equal(sc.k_s, [0.1, 0.2, 0.3, 0.4, 0.5])
    np.testing.assert_array_equal(sc.k_d, [1, 2, 3, 4])


def test_graph_and_manipulator_count_must_agree():
    msg = _raises_one_line("graph", Scenario, manipulators=_team(3), graph=FormationGraph(4, CYCLE + [(0, 2)]),
                           x_star=SQUARE[:3])
    assert "4 nodes" in msg and "3 manipulators" in msg


def test_distance_method_on_non_rigid_framework_is_refused():
    msg = _raises_one_line("graph", Scenario, manipulators=_team(), graph=FormationGraph(4, CYCLE), x_star=SQUARE)
    assert "infinitesimally rigid" in msg


def test_distance_method_on_degenerate_x_star_is_refused():
    collinear = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    _raises_one_line("graph", Scenario, manipulators=_team(), graph=FormationGraph(4, CYCLE + [(0, 2)]),
                     x_star=collinear)


def test_displacement_method_on_disconnected_graph_is_refused():
    msg = _raises_one_line("graph", Scenario, manipulators=_team(), graph=FormationGraph(4, [(0, 1), (2, 3)]),
                           method="displacement", x_star=SQUARE)
    assert "not connected" in msg


def test_displacement_method_on_non_rigid_but_connected_graph_is_fine():
    sc = Scenario(manipulators=_team(), graph=FormationGraph(4, [(0, 1), (1, 2), (2, 3)]),
                  method="displacement", x_star=SQUARE)
    assert sc.method is Method.DISPLACEMENT


@pytest.mark.parametrize("field, value", [("k_s", -0.5), ("k_s", 0.0), ("k_d", -0.4), ("k_d", float("nan")),
                                          ("k_s", [0.5, 0.5, -0.5, 0.5, 0.5]), ("k_d", [0.4, 0.4, 0.4, 0.0])])
def test_non_positive_gains_are_refused(field, value):
    _raises_one_line(field, paper_case, case=2, **{field: value})


@pytest.mark.parametrize("field, value", [("k_s", [0.5, 0.5]), ("k_d", [0.4] * 5), ("k_s", "stiff")])
def test_gain_of_the_wrong_size_is_refused(field, value):
    _raises_one_line(field, paper_case, case=2, **{field: value})


def test_missing_x_star_is_refused():
    msg = _raises_one_line("x_star", Scenario, manipulators=_team(), graph=FormationGraph(4, CYCLE + [(0, 2)]))
    assert "missing" in msg


@pytest.mark.parametrize("x_star", [SQUARE[:3], np.zeros((4, 3)), [[0, 0], [1, 0], [1, 1], [0, float("nan")]],
                                    "square"])
def test_bad_x_star_is_refused(x_star):
    _raises_one_line("x_star", paper_case, case=2, x_star=x_star)


def test_coincident_neighbours_in_x_star_are_refused():
    x = SQUARE.copy()
    x[1] = x[0]
    with pytest.raises(ValueError, match=r"^(x_star|graph):"):
        paper_case(2, x_star=x)


def test_x_star_and_edge_lengths_together_are_refused():
    _raises_one_line("edge_lengths", paper_case, case=2, edge_lengths=[2, 2, 2, 2, 2 * math.sqrt(2)])


def test_edge_lengths_are_realised_as_a_framework():
    lengths = [2, 2, 2, 2, 2 * math.sqrt(2)]
    sc = paper_case(2, x_star=None, edge_lengths=lengths)
    np.testing.assert_allclose(sc.desired_lengths, lengths, rtol=1e-9)
    assert sc.graph.is_infinitesimally_rigid(sc.x_star)


def test_unrealisable_edge_lengths_are_refused():
    # 1-2-3 triangle with sides 1, 1, 5 violates the triangle inequality.
    _raises_one_line("edge_lengths", Scenario, manipulators=_team(3),
                     graph=FormationGraph(3, [(0, 1), (1, 2), (2, 0)]), edge_lengths=[1, 1, 5])


def test_edge_lengths_with_displacement_method_are_refused():
    _raises_one_line("edge_lengths", paper_case, case=2, method="displacement", x_star=None, edge_lengths=[2] * 5)


@pytest.mark.parametrize("field, value", [("duration", 0.0), ("duration", -1.0), ("duration", "long"),
                                          ("accuracy", 0.0), ("accuracy", 1.5), ("accuracy", float("inf"))])
def test_bad_simulation_settings_are_refused(field, value):
    _raises_one_line(field, paper_case, case=2, **{field: value})


def test_manipulators_must_be_manipulators():
    _raises_one_line("manipulators", Scenario, manipulators=[{"kind": "fa"}] * 4,
                     graph=FormationGraph(4, CYCLE + [(0, 2)]), x_star=SQUARE)
    _raises_one_line("manipulators", Scenario, manipulators=[], graph=FormationGraph(4, CYCLE), x_star=SQUARE)


def test_graph_must_be_a_formation_graph():
    _raises_one_line("graph", Scenario, manipulators=_team(), graph=CYCLE, x_star=SQUARE)


def test_replace_revalidates(case2):
    assert case2.replace(k_d=0.7).k_d[0] == 0.7
    with pytest.raises(ValueError, match=r"^k_d:"):
        case2.replace(k_d=-0.7)


def test_initial_state_stacks_every_manipulator(case2):
    np.testing.assert_array_equal(case2.initial_state,
                                  np.concatenate([m.initial_state for m in case2.manipulators]))
    assert case2.num_underactuated == 2
