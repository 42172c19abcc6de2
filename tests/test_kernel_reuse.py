"""codegen.kernel walks a kernel's expressions once per structure: leaves that differ only in their
outputs' constant terms (arms of one shape at their bases), or in the sines and cosines they share, get
their text without walking their expressions again (the same text, their own offsets); anything else
that differs (a variable, -0.0 against 0.0) is walked anew."""

import numpy as np
import pytest
from pydrake.symbolic import Expression, Variable, cos, sin
from pydrake.symbolic import min as symbolic_min

from flexform_drake.scenario.teams import triangulated_strip
from flexform_drake.sim import codegen
from flexform_drake.systems.symbolic import SymbolicManipulator


@pytest.fixture
def walks(monkeypatch):
    """How many expressions the emitter walked (a fresh memo of kernels)."""
    monkeypatch.setattr(codegen, "_WALKS", {})
    count = []
    call = codegen.Emitter.__call__

    def counted(self, e):
        count.append(e)
        return call(self, e)

    monkeypatch.setattr(codegen.Emitter, "__call__", counted)
    return count


def _plant_outputs(i):
    plant = SymbolicManipulator(triangulated_strip(4, num_underactuated=0).manipulators[i])
    e = plant.leaf_expressions["dynamics"]
    return e, plant.manipulator.base


def test_arms_of_one_shape_share_a_text_with_their_own_offsets(walks, monkeypatch):
    (first, base_a), (second, base_b) = _plant_outputs(0), _plant_outputs(1)
    assert not np.array_equal(base_a, base_b) and first.output is not second.output
    a = codegen.kernel("KERNEL", first.state, first.input, first.output)
    walked = len(walks)
    b = codegen.kernel("KERNEL", second.state, second.input, second.output)
    assert len(walks) == walked  # reused: nothing walked
    assert b.source == a.source and b.trig == a.trig
    np.testing.assert_array_equal(b.offsets[4:] - a.offsets[4:], np.tile(base_b - base_a, 2))
    monkeypatch.setattr(codegen, "_WALKS", {})
    fresh = codegen.kernel("KERNEL", second.state, second.input, second.output)
    assert fresh.source == b.source and np.array_equal(fresh.offsets, b.offsets)  # as if written anew


def test_what_differs_otherwise_is_written_anew(walks):
    x, y = Variable("x"), Variable("x")  # two variables of one name
    first = codegen.kernel("KERNEL", [x], [], [sin(x) + 1.0])
    assert codegen.kernel("KERNEL", [y], [], [sin(y) + 1.0]).source == first.source  # its own state
    assert len(walks) == 2
    with pytest.raises(codegen.UnsupportedExpression, match="neither a state nor an input"):
        codegen.kernel("KERNEL", [x], [], [sin(y) + 1.0])  # y is not x's state: not a reuse
    assert codegen.kernel("KERNEL", [x], [], [cos(x) + 1.0]).source != first.source
    negative = codegen.kernel("KERNEL", [x], [], [symbolic_min(Expression(x), Expression(-0.0)) + 2.0])
    positive = codegen.kernel("KERNEL", [x], [], [symbolic_min(Expression(x), Expression(0.0)) + 3.0])
    assert "-0.0" in negative.source and "-0.0" not in positive.source
    assert codegen.kernel("KERNEL", [x], [], [sin(x) + 1.0], [sin(x)]).source != first.source  # derivatives


def test_the_same_leaf_with_shared_sines_and_cosines_reuses_its_walk(walks, monkeypatch):
    e, _ = _plant_outputs(0)
    plain = codegen.kernel("KERNEL", e.state, e.input, e.output)
    walked = len(walks)
    modes = tuple("out" if k % 2 == 0 else None for k in range(len(plain.trig)))
    shared = codegen.kernel("KERNEL", e.state, e.input, e.output, shared=modes)
    assert len(walks) == walked and len(plain.trig) >= 2
    assert shared.source != plain.source and "u[g[" in shared.source
    monkeypatch.setattr(codegen, "_WALKS", {})
    assert codegen.kernel("KERNEL", e.state, e.input, e.output, shared=modes).source == shared.source
