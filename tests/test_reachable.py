"""The set S_W of desired and reachable shapes (paper Section 3.3, Remarks 3.1-3.2, Fig. 2)."""

import math

import numpy as np
import pytest

from flexform_drake.analysis import dimension, equations, program, reachable
from flexform_drake.analysis.program import MultistartProgram
from flexform_drake.model import formation, kinematics
from flexform_drake.model.parameters import Kind
from flexform_drake.scenario.paper import PAPER_X_STAR, paper_case
from flexform_drake.systems.plant import FlexibleJointManipulator

# The paper's desired square, axis-aligned (manipulator i at the corner nearest its base). The
# displacement tests pin it: for that method S_W depends on the orientation of x*.
SQUARE = np.array(PAPER_X_STAR, dtype=float)


def displacement_case(case, x_star=SQUARE):
    return paper_case(case, "displacement", x_star=x_star)


@pytest.fixture(scope="module")
def case3_result():
    return reachable.solve_reachable(paper_case(3), starts=200, seed=0)


@pytest.fixture(scope="module")
def case2_displacement_result():
    return reachable.solve_reachable(displacement_case(2), starts=120, seed=0)


def _plant_end_effectors(scenario, q):
    """x_end of every arm at joint angles q (N, 2), read from the plant's output port."""
    out = []
    for m, qi in zip(scenario.manipulators, q, strict=True):
        plant = FlexibleJointManipulator(m)
        context = plant.CreateDefaultContext()
        plant.set_initial_state(context, q=qi, v=np.zeros(2))
        out.append(plant.GetOutputPort("end_effector_position").Eval(context))
    return np.array(out)


# --- classification (Remarks 3.1 and 3.2) ---------------------------------------------------

def test_case1_distance_is_two_dimensional():
    result = reachable.solve_reachable(paper_case(1), starts=40, seed=1)
    assert result.classification.kind == "d-dimensional"
    assert result.classification.dimension == 2
    assert result.num_solutions > 20


def test_case2_distance_is_one_dimensional():
    result = reachable.solve_reachable(paper_case(2), starts=40, seed=1)
    assert result.classification.kind == "d-dimensional"
    assert result.classification.dimension == 1


def test_case3_distance_is_finite_and_each_solution_found_repeatedly(case3_result):
    cl = case3_result.classification
    assert cl.kind == "finite" and cl.dimension == 0
    assert cl.num_solutions == case3_result.num_solutions >= 1
    assert all(s.found_by > 1 for s in case3_result.solutions)
    assert not cl.possibly_incomplete
    assert cl.text == f"finite: {cl.num_solutions} isolated solution" + ("s" if cl.num_solutions > 1 else "")


def test_case3_simulation_ends_at_one_of_its_solutions(case3_result):
    from flexform_drake.sim.simulation import simulate

    final = simulate(paper_case(3)).x_hat[-1]
    gaps = [np.max(np.abs(s.x_hat - final)) for s in case3_result.solutions]
    assert min(gaps) < 1e-6


def test_case4_distance_finds_none_in_2000_starts():
    result = reachable.solve_reachable(paper_case(4), starts=2000, seed=0)
    assert result.num_starts == 2000
    assert result.classification.kind == "empty"
    assert result.classification.text == "empty (none found in 2000 starts)"
    # Not a near miss at the tolerance: the closest any start came is far from zero.
    assert result.best_residual > 1e3 * result.tolerances.residual


def test_displacement_case1_is_one_dimensional():
    result = reachable.solve_reachable(displacement_case(1), starts=20, seed=0)
    assert result.classification.kind == "d-dimensional"
    assert result.classification.dimension == 1


def test_displacement_case2_is_finite(case2_displacement_result):
    assert case2_displacement_result.classification.kind == "finite"
    assert case2_displacement_result.num_solutions >= 1


def test_displacement_case1_is_empty_once_the_square_is_turned_by_one_degree():
    # x̂ = x* + c. Arm 4 (AP) puts c on the circle |c - (x_4^base - x*_4)| = L1 + L2, arm 1 needs
    # |c| <= L1 + L2 and arm 2 needs |c - (x_2^base - x*_2)| <= L1 + L2. With x* turned by +1 deg the
    # first two leave only points with c_X < 0.02 m and the third needs c_X >= 0.2 m: S_W is empty,
    # and the axis-aligned square's S_W lies on the boundary (it is not robust).
    turn = np.radians(1.0)
    rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    result = reachable.solve_reachable(displacement_case(1, SQUARE @ rotation.T), starts=100, seed=0)
    assert result.classification.kind == "empty"
    assert result.best_residual > 1e3 * result.tolerances.residual


def test_expected_dimension_follows_remarks():
    # n - (2N - 3) for distance, n - (2N - 2) for displacement; n = N + N1.
    for case, n in ((1, 7), (2, 6), (3, 5), (4, 4)):
        assert equations.num_variables(paper_case(case)) == n
        assert equations.independent_equations(paper_case(case)) == 5
        assert equations.independent_equations(displacement_case(case)) == 6


# --- the solutions are solutions --------------------------------------------------------------

@pytest.mark.parametrize("case, method", [(1, "distance"), (2, "distance"), (3, "distance"),
                                          (2, "displacement")])
def test_every_solution_satisfies_the_constraints_with_the_plant_kinematics(case, method):
    scenario = paper_case(case) if method == "distance" else displacement_case(case)
    result = reachable.solve_reachable(scenario, starts=30, seed=2)
    assert result.solutions
    x_star = scenario.x_star
    for s in result.solutions:
        k = 0
        x_hat = []
        for m in scenario.manipulators:
            x_hat.append(kinematics.virtual_end_effector_of_active(m, s.q_active[k:k + m.num_active]))
            k += m.num_active
        x_hat = np.array(x_hat)
        np.testing.assert_allclose(s.x_hat, x_hat, atol=1e-12)
        # The plant (passive joints at 0) puts its end-effector at x̂.
        np.testing.assert_allclose(_plant_end_effectors(scenario, equations.full_joint_angles(scenario, s.q_active)),
                                   x_hat, atol=1e-12)
        for i, j in scenario.graph.edges:
            if method == "distance":
                err = np.sum((x_hat[i] - x_hat[j]) ** 2) - np.sum((x_star[i] - x_star[j]) ** 2)
            else:
                err = np.max(np.abs((x_hat[i] - x_hat[j]) - (x_star[i] - x_star[j])))
            assert abs(err) < 1e-8


def test_solution_angles_are_wrapped(case3_result):
    for s in case3_result.solutions:
        assert np.all(s.q_active > -math.pi) and np.all(s.q_active <= math.pi)


def test_wrap_angles_maps_into_half_open_interval():
    q = np.array([-math.pi, math.pi, 3 * math.pi, -0.5, 7.0])
    w = equations.wrap_angles(q)
    np.testing.assert_allclose(w, [math.pi, math.pi, math.pi, -0.5, 7.0 - 2 * math.pi], atol=1e-12)


def test_residual_jacobian_matches_central_differences(rng):
    scenario = paper_case(2)
    q = rng.uniform(-math.pi, math.pi, equations.num_variables(scenario))
    J = equations.residual_jacobian(scenario, q)
    h = 1e-6
    fd = np.column_stack([(equations.residual(scenario, q + h * e) - equations.residual(scenario, q - h * e)) / (2 * h)
                          for e in np.eye(len(q))])
    np.testing.assert_allclose(J, fd, atol=1e-7)


def test_probe_agrees_with_the_rank_at_regular_solutions():
    scenario = paper_case(2)
    result = reachable.solve_reachable(scenario, starts=10, seed=3)
    program = MultistartProgram(scenario)
    for s in result.solutions[:3]:
        assert s.dimension_source == "rank"
        assert dimension.probe_dimension(program, s.q_active) == s.dimension == 1


def test_displacement_case1_solutions_are_singular_and_the_rank_only_bounds_the_dimension():
    # x̂ = x* + c with |c| = L1 + L2 (arm 4 is AP), so arm 1 is fully stretched: A1 fails and
    # de/dq^a loses rank; the rank says 2, the probe measures the true 1.
    scenario = displacement_case(1)
    result = reachable.solve_reachable(scenario, starts=10, seed=0)
    reach = scenario.manipulators[0].params.L1 + scenario.manipulators[0].params.L2
    for s in result.solutions:
        assert np.linalg.norm(s.x_hat[0] - scenario.manipulators[0].base) == pytest.approx(reach, abs=1e-8)
        assert dimension.rank_dimension(scenario, s.q_active)[0] == 2
        assert s.dimension_source == "probe" and s.dimension == 1
        assert "A1 (manipulator 1)" in s.failing


# --- Assumption 3.1 and the reference shape ------------------------------------------------------

def test_assumption_margins_measure_distance_to_the_singular_angles():
    scenario = paper_case(3)  # fa, ap, ap, pa; beta = 0
    q_active = np.array([0.3, math.pi - 0.2, math.pi / 2 + 0.05, -0.01, math.pi / 2])
    checks = equations.check_assumptions(scenario, q_active)
    assert [c.assumption for c in checks] == ["A1", "A2", "A2", "A3"]
    np.testing.assert_allclose([c.margin for c in checks], [0.2, 0.05, 0.01, 0.0], atol=1e-12)
    assert [c.holds for c in checks] == [True, True, True, False]


def test_assumption_margins_include_beta():
    scenario = paper_case(3)
    beta = 0.4
    scenario = scenario.replace(manipulators=tuple(m.replace(beta=beta) for m in scenario.manipulators))
    checks = equations.check_assumptions(scenario, np.zeros(5))
    np.testing.assert_allclose([c.margin for c in checks], [beta, beta, beta, beta], atol=1e-12)


def test_displacement_case2_violates_A1_at_manipulator_2(case2_displacement_result):
    # Bases 2 and 3 differ by x*_2 - x*_3, so |x̂_2 - x_2^base| = |x̂_3 - x_3^base| = L1 + L2 (arm 3 is AP):
    # arm 2 is fully stretched at every point of S_W and there is no reference shape.
    for s in case2_displacement_result.solutions:
        assert s.failing == ("A1 (manipulator 2)",)
    assert reachable.reference_shape(case2_displacement_result) is None


def test_reference_shape_has_the_largest_margin_among_admissible_solutions(case3_result):
    ref = reachable.reference_shape(case3_result)
    assert ref is not None
    admissible = [s for s in case3_result.solutions if s.assumptions_hold]
    assert ref.margin == max(s.margin for s in admissible)
    chosen = case3_result.solutions[ref.solution_index]
    np.testing.assert_array_equal(ref.x_hat, chosen.x_hat)
    # Passive joints at 0, active ones from q^a.
    for i, m in enumerate(case3_result.scenario.manipulators):
        for j in m.passive_joints:
            assert ref.q[i, j] == 0.0
    assert np.max(np.abs(equations.residual(case3_result.scenario, ref.q_active))) < 1e-8


def test_reference_shape_of_empty_set_is_none():
    result = reachable.solve_reachable(paper_case(4), starts=5, seed=0)
    assert reachable.reference_shape(result) is None


# --- counting confidence ------------------------------------------------------------------------

def test_finite_set_seen_once_is_possibly_incomplete():
    result = reachable.solve_reachable(paper_case(3), starts=1, seed=0)
    assert result.classification.kind == "finite"
    assert result.solutions[0].found_by == 1
    assert result.classification.possibly_incomplete
    assert "possibly incomplete" in result.classification.text


def test_starts_since_last_new_counts_from_the_first_finder(case3_result):
    last = max(s.first_start for s in case3_result.solutions)
    assert case3_result.classification.starts_since_last_new == case3_result.num_starts - 1 - last
    assert sum(s.found_by for s in case3_result.solutions) == case3_result.num_converged


# --- reproducibility, parallelism, solvers -------------------------------------------------------

def test_same_seed_same_result_and_workers_do_not_change_it():
    scenario = paper_case(3)
    a = reachable.solve_reachable(scenario, starts=24, seed=7)
    b = reachable.solve_reachable(scenario, starts=24, seed=7, workers=2)
    assert [s.found_by for s in a.solutions] == [s.found_by for s in b.solutions]
    for sa, sb in zip(a.solutions, b.solutions, strict=True):
        np.testing.assert_array_equal(sa.x_hat, sb.x_hat)


def test_different_seed_different_starts():
    scenario = paper_case(3)
    assert not np.array_equal(program.random_starts(scenario, 5, 0), program.random_starts(scenario, 5, 1))


@pytest.mark.parametrize("solver, formulation", [("ipopt", "constraints"), ("snopt", "least_squares")])
def test_other_solvers_find_the_same_case3_solutions(case3_result, solver, formulation):
    if solver not in program.available_solvers():
        pytest.skip(f"{solver} not available")
    other = reachable.solve_reachable(paper_case(3), starts=30, seed=0, solver=solver, formulation=formulation)
    assert other.solver == solver
    assert other.classification.kind == "finite"
    for s in other.solutions:
        assert min(np.max(np.abs(s.x_hat - r.x_hat)) for r in case3_result.solutions) < 1e-6


def test_ipopt_gets_least_squares_when_equations_outnumber_unknowns():
    if "ipopt" not in program.available_solvers():
        pytest.skip("ipopt not available")
    # Displacement Case 2: 10 equations, 6 unknowns; IPOPT refuses more equalities than variables.
    assert program.effective_formulation(displacement_case(2), "ipopt", "constraints") == "least_squares"
    assert program.effective_formulation(paper_case(3), "ipopt", "constraints") == "constraints"  # 5 and 5
    assert program.effective_formulation(displacement_case(2), "snopt", "constraints") == "constraints"


def test_auto_solver_prefers_snopt():
    assert program.resolve_solver("auto") == program.available_solvers()[0]


# --- find_one / is_reachable ---------------------------------------------------------------------

def test_find_one_returns_the_first_solution_of_the_start_sequence(case3_result):
    found = reachable.find_one(paper_case(3), starts=50, seed=0)
    assert found is not None
    first = min(case3_result.solutions, key=lambda s: s.first_start)
    assert found.first_start == first.first_start
    np.testing.assert_allclose(found.x_hat, first.x_hat, atol=1e-9)


def test_is_reachable_true_for_case3_false_for_case4():
    assert reachable.is_reachable(paper_case(3), starts=20)
    assert not reachable.is_reachable(paper_case(4), starts=100)


# --- bad input -----------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, field", [
    ({"starts": 0}, "starts"), ({"starts": 2.5}, "starts"), ({"workers": 0}, "workers"),
    ({"seed": -1}, "seed"), ({"solver": "cplex"}, "solver"), ({"formulation": "magic"}, "formulation"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}: "):
        reachable.solve_reachable(paper_case(3), **kwargs)


@pytest.mark.parametrize("kwargs, field", [({"residual": 0.0}, "residual"), ({"dedup": float("nan")}, "dedup"),
                                           ({"singular": -1.0}, "singular")])
def test_bad_tolerances_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^tolerances.{field}: "):
        reachable.Tolerances(**kwargs)


def test_tolerances_must_be_a_tolerances_value():
    with pytest.raises(TypeError, match=r"^tolerances: "):
        reachable.solve_reachable(paper_case(3), tolerances={"residual": 1e-9})


def test_find_one_rejects_zero_starts():
    with pytest.raises(ValueError, match=r"^starts: "):
        reachable.find_one(paper_case(3), starts=0)


def test_a_scenario_is_required():
    with pytest.raises(ValueError, match=r"^scenario: "):
        reachable.solve_reachable("case3")


def test_kinds_order_active_variables_per_manipulator():
    scenario = paper_case(2)  # fa, fa, ap, pa
    slices = equations.active_slices(scenario)
    assert [(s.start, s.stop) for s in slices] == [(0, 2), (2, 4), (4, 5), (5, 6)]
    q = equations.full_joint_angles(scenario, np.arange(1.0, 7.0))
    np.testing.assert_array_equal(q, [[1, 2], [3, 4], [5, 0], [0, 6]])
    assert [m.kind for m in scenario.manipulators] == [Kind.FULLY_ACTUATED, Kind.FULLY_ACTUATED, Kind.AP, Kind.PA]


def test_distance_solutions_need_not_be_translations_of_x_star():
    # Sanity of the formulation: S_W (distance) contains rotated shapes, e.g. in Case 1.
    scenario = paper_case(1)
    result = reachable.solve_reachable(scenario, starts=20, seed=0)
    z = lambda x: x[1] - x[0]  # noqa: E731
    angles = [math.atan2(*z(s.x_hat)[::-1]) for s in result.solutions]
    assert np.ptp(angles) > 0.1
    for s in result.solutions:
        e = formation.formation_error(scenario.method, s.x_hat, scenario.graph.edges, scenario.target)
        assert np.max(np.abs(e)) < 1e-8
