"""Manipulator parameters: paper defaults, alphas, validation."""

import math

import numpy as np
import pytest

from flexform_drake.model import parameters
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator

FIELDS = ("m1", "m2", "I1", "I2", "L1", "L2", "l1", "l2", "K1", "K2")


def test_defaults_are_the_papers_section_4_values():
    p = LinkParameters()
    assert (p.m1, p.m2, p.l1, p.l2, p.L1, p.L2, p.I1, p.I2) == (0.7223, 1.2963, 0.1184, 0.2357, 0.3, 0.5,
                                                                0.0082, 0.0358)
    np.testing.assert_array_equal(p.stiffness, [5.0, 5.0])


def test_alphas_follow_the_formulas_under_eq_1():
    p = LinkParameters(m1=1.5, m2=2.5, I1=0.03, I2=0.07, L1=0.4, L2=0.6, l1=0.2, l2=0.35, K1=3.0, K2=4.0)
    assert p.alpha1 == pytest.approx(1.5 * 0.2**2 + 2.5 * 0.4**2 + 0.03, rel=1e-15)
    assert p.alpha2 == pytest.approx(2.5 * 0.35**2 + 0.07, rel=1e-15)
    assert p.alpha3 == pytest.approx(2.5 * 0.4 * 0.35, rel=1e-15)
    assert p.alphas == (p.alpha1, p.alpha2, p.alpha3)


def test_paper_alphas_are_distinct_so_pa_is_allowed():
    p = LinkParameters()
    assert p.alpha2 == pytest.approx(1.2963 * 0.2357**2 + 0.0358)
    assert p.alpha3 == pytest.approx(1.2963 * 0.3 * 0.2357)
    assert not math.isclose(p.alpha2, p.alpha3)
    Manipulator(kind="pa", base=[0, 0])  # does not raise


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("value", [0.0, -0.1])
def test_non_positive_parameter_is_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"^{field}: .*positive"):
        LinkParameters(**{field: value})


@pytest.mark.parametrize("field", FIELDS)
def test_nan_parameter_is_refused_naming_the_field(field):
    with pytest.raises(ValueError, match=rf"^{field}: .*finite"):
        LinkParameters(**{field: float("nan")})


@pytest.mark.parametrize("field", ["m1", "L2", "K1"])
def test_infinite_or_non_numeric_parameter_is_refused(field):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        LinkParameters(**{field: float("inf")})
    with pytest.raises(ValueError, match=rf"^{field}:"):
        LinkParameters(**{field: "heavy"})


@pytest.mark.parametrize("link", [1, 2])
def test_com_beyond_the_link_end_is_refused(link):
    L = getattr(LinkParameters(), f"L{link}")
    with pytest.raises(ValueError, match=rf"^l{link}: .*\(0, L{link}\]"):
        LinkParameters(**{f"l{link}": L * 1.01})


@pytest.mark.parametrize("link", [1, 2])
def test_com_at_the_link_end_is_allowed(link):
    L = getattr(LinkParameters(), f"L{link}")
    assert getattr(LinkParameters(**{f"l{link}": L}), f"l{link}") == L


def _params_with_alpha2_equal_alpha3() -> LinkParameters:
    base = LinkParameters()
    # m2 l2^2 + I2 == m2 L1 l2  <=>  I2 = m2 l2 (L1 - l2); exact in the sense of the check below.
    I2 = base.m2 * base.l2 * (base.L1 - base.l2)
    p = base.replace(I2=I2)
    assert p.alpha2 == pytest.approx(p.alpha3, rel=1e-14)
    return p


def test_pa_with_alpha2_equal_alpha3_is_refused_saying_why():
    p = _params_with_alpha2_equal_alpha3()
    with pytest.raises(ValueError, match=r"^params: PA .*alpha2 = alpha3.*Lemma 2\.2"):
        Manipulator(kind=Kind.PA, base=[0, 0], params=p)


@pytest.mark.parametrize("kind", ["ap", "fa"])
def test_alpha2_equal_alpha3_is_fine_for_other_kinds(kind):
    m = Manipulator(kind=kind, base=[0, 0], params=_params_with_alpha2_equal_alpha3())
    assert m.kind is Kind.parse(kind)


def test_pa_refusal_uses_a_relative_tolerance_not_exact_float_equality():
    p = _params_with_alpha2_equal_alpha3()
    nudged = p.replace(I2=p.I2 * (1 + 1e-3))
    assert Manipulator(kind="pa", base=[0, 0], params=nudged).kind is Kind.PA
    assert parameters.ALPHA_EQUALITY_RTOL < 1e-3


@pytest.mark.parametrize("text, kind", [("fa", Kind.FULLY_ACTUATED), ("AP", Kind.AP), ("pa", Kind.PA),
                                        ("fully_actuated", Kind.FULLY_ACTUATED), (Kind.AP, Kind.AP)])
def test_kind_parse_accepts_names(text, kind):
    assert Kind.parse(text) is kind


def test_unknown_kind_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"^kind: unknown manipulator kind 'xy'"):
        Manipulator(kind="xy", base=[0, 0])


@pytest.mark.parametrize("kind, active, passive", [(Kind.FULLY_ACTUATED, (0, 1), ()), (Kind.AP, (0,), (1,)),
                                                   (Kind.PA, (1,), (0,))])
def test_kind_says_which_joints_are_active(kind, active, passive):
    assert kind.active_joints == active
    assert kind.passive_joints == passive
    assert Manipulator(kind=kind, base=[0, 0]).num_active == len(active)


@pytest.mark.parametrize("field, value", [("base", [0.0]), ("base", [0.0, float("nan")]), ("q0", [1, 2, 3]),
                                          ("v0", [float("inf"), 0]), ("beta", float("nan")), ("beta", "north")])
def test_bad_manipulator_field_is_refused_naming_it(field, value):
    kwargs = dict(kind="fa", base=[0.0, 0.0])
    kwargs[field] = value
    with pytest.raises(ValueError, match=rf"^{field}:"):
        Manipulator(**kwargs)


def test_params_must_be_link_parameters():
    with pytest.raises(ValueError, match=r"^params:"):
        Manipulator(kind="fa", base=[0, 0], params={"m1": 1.0})


def test_unknown_field_in_replace_is_refused():
    with pytest.raises(ValueError, match=r"^parameters: unknown field.*mass"):
        LinkParameters().replace(mass=3.0)


def test_initial_state_stacks_q0_and_v0():
    m = Manipulator(kind="ap", base=[1, 2], q0=[0.1, 0.2], v0=[0.3, 0.4])
    np.testing.assert_array_equal(m.initial_state, [0.1, 0.2, 0.3, 0.4])
