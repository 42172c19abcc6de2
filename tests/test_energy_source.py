"""The compiled U of eq. (29), its rate and the monitor's powers (sim/energy_source.py), one kernel per kind.

``flexform_energy_rate`` is compared at random states and random ẋ with the library's Python
values: U with ``lyapunov_value``, U̇ with ∂U/∂x by AutoDiff and by Drake's symbolic Jacobian of
the whole team's U (``SymbolicGradient``), U̇_ideal, the scale and the friction power with
``rates_from_states`` / ``friction_power``: paper cases, both methods, random mixed teams, friction.
"""

import ctypes
import re

import numpy as np
import pytest
from twin_checks import twin_of

from flexform_drake.model.dynamics import friction_power
from flexform_drake.model.state import velocities
from flexform_drake.scenario.paper import paper_case, paper_cases
from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim import compile as twin_module
from flexform_drake.sim import energy_source, fingerprint, toolchain
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.systems.lyapunov import SymbolicGradient, lyapunov_value, rates_from_states

FRICTION = {"viscous_friction": 0.05, "coulomb_friction": 0.03}


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):  # one session-wide temporary cache, not the user's
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path_factory.getbasetemp() / "twin-cache"))


def _energy_rate(handles):
    """(layout of the twin's state, its size, x, ẋ -> the 5 outputs of its ``flexform_energy_rate``)."""
    twin = twin_of(handles)
    function = ctypes.CDLL(str(twin.library.path)).flexform_energy_rate
    function.argtypes, function.restype = (ctypes.c_void_p,) * 3, None

    def rate(x, xdot):
        out = np.zeros(5)
        function(x.ctypes.data, xdot.ctypes.data, out.ctypes.data)
        return out

    return twin.state_slices, twin.library.num_states, rate


def _assert_rates_equal_python(handles, rng, samples=3, symbolic=False):
    layout, n, rate = _energy_rate(handles)
    sc, frictions = handles.scenario, handles.frictions
    gradient = SymbolicGradient(sc) if symbolic else None
    for _ in range(samples):
        x = rng.uniform(-np.pi, np.pi, n) * rng.uniform(0.2, 1.0, n)
        xdot = rng.uniform(-3.0, 3.0, n)
        states, derivatives = layout.states(x), layout.states(xdot)
        U, U_dot, ideal, scale, power = rate(x, xdot)
        expected = rates_from_states(sc, states, derivatives, frictions, gradient)
        assert U == pytest.approx(lyapunov_value(sc, states), rel=1e-12)
        assert U == pytest.approx(expected[0], rel=1e-12)
        assert U_dot == pytest.approx(expected[1], rel=0, abs=1e-12 * expected.scale)
        assert ideal == pytest.approx(expected[2], rel=1e-12, abs=1e-12 * expected.scale)
        assert scale == pytest.approx(expected.scale, rel=1e-12)
        friction = sum(float(friction_power(f, velocities(s))) for f, s in zip(frictions, states) if f is not None)
        assert power == pytest.approx(friction, rel=1e-12, abs=1e-12 * expected.scale)
        if friction:
            assert power > 0.0


@pytest.mark.parametrize("method", ["distance", "displacement"])
@pytest.mark.parametrize("case", paper_cases())
def test_energy_rate_of_the_paper_cases_equals_the_library_values(case, method, rng):
    _assert_rates_equal_python(build_formation_diagram(paper_case(case, method)), rng, symbolic=case == "case2")


@pytest.mark.parametrize("method", ["distance", "displacement"])
def test_energy_rate_of_a_random_mixed_team_equals_the_library_values(random_scenario, method, rng):
    """Random kinds (FA, AP, PA), link parameters, β and bases: every parameter enters as a table entry."""
    sc = random_scenario(7, method=method)
    assert len(energy_source.kinds(sc, [None] * 7)) > 1
    _assert_rates_equal_python(build_formation_diagram(sc), rng, symbolic=True)


@pytest.mark.parametrize("friction", [FRICTION, {"viscous_friction": 0.05}, {"coulomb_friction": 0.03}],
                         ids=["viscous-and-coulomb", "viscous", "coulomb"])
def test_energy_rate_with_friction_equals_the_library_values(friction, rng):
    sc = triangulated_strip(7, num_underactuated=3, seed=2)
    _assert_rates_equal_python(build_formation_diagram(sc, disturbances=friction), rng)


def _kernels(source: str) -> dict[str, str]:
    """The kernel functions of an energy source, in order: name -> text."""
    return {name: text for text, name in re.findall(r"(static void (\w+)\(.*?\n}\n)", source, flags=re.S)}


def test_the_kernels_are_written_once_per_kind_whatever_the_team_size():
    energy_source.arm_kernel.cache_clear()
    energy_source.edge_kernel.cache_clear()
    kernels = {}
    for n in (16, 64):
        handles = build_formation_diagram(triangulated_strip(n, num_underactuated=3))
        sources, _, _ = twin_module.generate_sources(handles)
        kernels[n] = _kernels(sources["energy.c"])
    assert list(kernels[16]) == ["arm0", "arm1", "arm2", "edge"]  # FA, AP, PA; one edge kernel
    assert kernels[64] == kernels[16]
    assert energy_source.arm_kernel.cache_info().misses == 3  # the symbolic work: once per kind, not per arm
    assert energy_source.edge_kernel.cache_info().misses == 1


def _variants():
    base = paper_case(2)
    arms = list(base.manipulators)
    yield "k_d of one arm", base.replace(k_d=[0.4, 0.4, 0.41, 0.4]), None
    yield "k_s of one edge", base.replace(k_s=[0.5] * (len(base.graph.edges) - 1) + [0.6]), None
    yield "a base", base.replace(manipulators=[arms[0].replace(base=arms[0].base + 0.01), *arms[1:]]), None
    yield "a beta", base.replace(manipulators=[*arms[:3], arms[3].replace(beta=0.1)]), None
    yield "a mass", base.replace(manipulators=[arms[0].replace(params=arms[0].params.replace(m2=1.3)), *arms[1:]]), None
    yield "a spring", base.replace(manipulators=[*arms[:2], arms[2].replace(params=arms[2].params.replace(K2=5.5)),
                                                 arms[3]]), None
    yield "x*", base.replace(x_star=np.asarray(base.x_star) * 1.01), None
    yield "the method", paper_case(2, "displacement"), None
    yield "friction", base, FRICTION
    yield "a friction coefficient", base, {**FRICTION, "coulomb_friction": 0.04}


def test_the_cache_key_changes_whenever_the_energy_source_does():
    def source_and_key(sc, friction=None):
        handles = build_formation_diagram(sc, disturbances=friction)
        reading = twin_module._read(handles)
        key = fingerprint.energy_key(sc, handles.frictions, reading.layout)
        return energy_source.energy_source(sc, handles.frictions, reading.layout), key

    plain = source_and_key(paper_case(2))
    for name, sc, friction in _variants():
        changed = source_and_key(sc, friction)
        assert changed[0] != plain[0], f"the energy source ignores {name}"
        assert changed[1] != plain[1], name
    moved = paper_case(2).replace(manipulators=[m.replace(q0=m.q0 + 0.1) for m in paper_case(2).manipulators])
    assert source_and_key(moved) == plain  # initial states are no part of the source
    assert "sim" in fingerprint._CODE  # the generator's own text is in the code fingerprint
