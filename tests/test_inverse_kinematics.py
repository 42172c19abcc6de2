"""ff.inverse_kinematics (closed-form two-link IK) and ``q0: auto`` in scenario files."""

import math

import numpy as np
import pytest

import flexform_drake as ff
from flexform_drake.cli import main
from flexform_drake.model import kinematics
from flexform_drake.model.parameters import Kind, Manipulator
from flexform_drake.scenario.files import loads_scenario


def test_ik_inverts_the_forward_kinematics_for_both_elbows(random_manipulator, kind, rng):
    m = random_manipulator(kind)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 2)
        point = kinematics.end_effector_position(m, q)
        for elbow in kinematics.ELBOWS:
            solution = ff.inverse_kinematics(m, point, elbow=elbow)
            np.testing.assert_allclose(kinematics.end_effector_position(m, solution), point, atol=1e-12)
            assert (solution[1] >= 0) == (elbow == "positive")
            assert -math.pi < solution[0] <= math.pi and -math.pi <= solution[1] <= math.pi
        original = ff.inverse_kinematics(m, point, elbow="positive" if math.remainder(q[1], 2 * math.pi) >= 0
                                         else "negative")
        np.testing.assert_allclose(np.remainder(original - q + np.pi, 2 * np.pi) - np.pi, 0.0, atol=1e-9)


def test_q_zero_points_the_arm_along_plus_y():
    m = Manipulator(kind=Kind.FULLY_ACTUATED, base=[1.0, -2.0])
    np.testing.assert_allclose(kinematics.end_effector_position(m, [0.0, 0.0]), [1.0, -2.0 + 0.8], atol=1e-15)
    np.testing.assert_allclose(ff.inverse_kinematics(m, [1.0, -1.2]), [0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(ff.inverse_kinematics(m, [0.2, -2.0]), [math.pi / 2, 0.0], atol=1e-7)  # along -X


def test_ik_refuses_out_of_reach_points_and_unknown_elbows_in_one_line():
    m = Manipulator(kind=Kind.FULLY_ACTUATED, base=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"^point: \[1, 0\] is 1 m from the base, outside the arm's reach \[0\.2, "
                                         r"0\.8\] m$"):
        ff.inverse_kinematics(m, [1.0, 0.0])
    with pytest.raises(ValueError, match=r"^point: .* outside the arm's reach"):
        ff.inverse_kinematics(m, [0.1, 0.0])  # inside the inner radius |L1 - L2|
    with pytest.raises(ValueError, match=r"^elbow: unknown choice 'up'"):
        ff.inverse_kinematics(m, [0.5, 0.0], elbow="up")


def test_ik_at_full_stretch_has_one_solution():
    m = Manipulator(kind=Kind.FULLY_ACTUATED, base=[0.0, 0.0])
    (only,) = kinematics.inverse_kinematics_solutions(m, [0.0, 0.8])
    np.testing.assert_allclose(only, [0.0, 0.0], atol=1e-7)


TEAM = """
name: auto_team
manipulators:
  - {{kind: fa, base: [3.0, 0.0], q0: auto}}
  - {{kind: ap, base: [3.0, 2.0], q0: auto}}
  - {{kind: pa, base: [0.0, 2.0], q0: auto}}
graph:
  edges: [[1, 2], [2, 3], [3, 1]]
shape:
  x_star: [{first}, [2.6, 2.0], [0.0, 2.6]]
"""


def test_q0_auto_starts_every_arm_at_its_desired_position():
    sc = loads_scenario(TEAM.format(first="[2.5, 0.3]"))
    for m, x in zip(sc.manipulators, sc.x_star):
        np.testing.assert_allclose(kinematics.end_effector_position(m, m.q0), x, atol=1e-12)


def test_q0_auto_picks_the_solution_whose_virtual_end_effector_is_nearest_and_ties_to_the_positive_elbow():
    sc = loads_scenario(TEAM.format(first="[2.5, 0.3]"))
    fa, ap, pa = sc.manipulators
    assert fa.q0[1] >= 0  # fully actuated: both solutions put x̂ on x*; the positive elbow wins the tie
    for m, x in ((ap, sc.x_star[1]), (pa, sc.x_star[2])):
        others = [q for q in kinematics.inverse_kinematics_solutions(m, x) if not np.allclose(q, m.q0)]
        chosen = np.linalg.norm(kinematics.virtual_end_effector(m, m.q0) - x)
        assert all(chosen <= np.linalg.norm(kinematics.virtual_end_effector(m, q) - x) for q in others)


def test_q0_auto_out_of_reach_is_one_line_naming_the_arm():
    with pytest.raises(ValueError, match=r"^<text>: manipulators\[1\]\.q0: auto: manipulator 1 cannot reach its "
                                         r"desired position x\*_1: \[5, 0\.3\] is 2\.02237 m from the base"):
        loads_scenario(TEAM.format(first="[5.0, 0.3]"))


def test_cli_q0_auto_out_of_reach_is_one_line(tmp_path, capsys):
    path = tmp_path / "far.yaml"
    path.write_text(TEAM.format(first="[5.0, 0.3]"))
    assert main(["simulate", str(path), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert "manipulator 1 cannot reach its desired position x*_1" in err and "\n" not in err
