"""systems/templates.py: TemplateSystem classes defined without pydrake walking the call stack, with
the same names, modules and scopes as pydrake's own lookup gives, and pydrake's lookup kept when
its internals are not as expected."""

from __future__ import annotations

import inspect
import sys

import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common import cpp_template
from pydrake.symbolic import Expression
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from flexform_drake.systems import templates
from flexform_drake.systems.optional_input import ZeroWhenUnconnected, ZeroWhenUnconnected_, is_zero_when_unconnected


def _gain_template(name: str, define):
    """A one-port gain TemplateSystem named ``name``, defined by ``define(name)`` in this module."""
    made = []

    @define(name)
    def template(T):
        made.append(T)

        class Impl(LeafSystem_[T]):
            def _construct(self, gain=2.0, converter=None):
                LeafSystem_[T].__init__(self, converter)
                self.gain = gain
                u = self.DeclareVectorInputPort("u", 1)
                self.DeclareVectorOutputPort("y", 1, lambda c, y: y.SetFromVector(self.gain * u.Eval(c)))

            def _construct_copy(self, other, converter=None):
                Impl._construct(self, other.gain, converter=converter)

        return Impl

    return template, made


def _pydrake_define(name):
    return TemplateSystem.define(name, scope=sys.modules[__name__])


def _our_define(name):
    return templates.define(name, __name__)


def _described(template) -> list:
    """Per instantiation: its names and module, and those of its scalar-conversion methods and their scopes."""
    rows = []
    for param in template.param_list:
        cls, _ = template.get_instantiation(param)
        row = [param, cls.__name__, cls.__qualname__, cls.__module__]
        for method in (cls.ToScalarType, cls.ToScalarTypeMaybe):
            row += [method.name, method._scope, method.get_module_name(), str(method)]
            for scalar in method.param_list:
                instantiation = method[scalar]
                row += [scalar, instantiation.__name__, instantiation.__qualname__, instantiation.__module__]
        rows.append(row)
    return rows


def test_frame_module_is_what_inspect_finds_on_the_stack():
    def pydrake_lookup(frame=2):
        return inspect.getmodule(inspect.stack()[frame][0])

    def call(lookup, frame):
        return lookup(frame)

    for frame in (1, 2, 3, 4):  # (0 is each lookup's own frame)
        assert call(templates.frame_module, frame) is call(pydrake_lookup, frame)
    assert call(templates.frame_module, 2) is sys.modules[__name__]


def test_same_names_modules_and_scopes_as_pydrakes_lookup():
    theirs, their_made = _gain_template("PydrakeGain_", _pydrake_define)
    ours, our_made = _gain_template("OurGain_", _our_define)
    assert our_made == [float, AutoDiffXd, Expression]  # every scalar type made at once
    assert their_made == []  # pydrake makes them on first use
    described = [[str(v).replace("PydrakeGain_", "OurGain_") if isinstance(v, str) else v for v in row]
                 for row in _described(theirs)]
    assert _described(ours) == described
    assert ours._scope is theirs._scope is sys.modules[__name__]
    assert ours[None]().ToAutoDiffXd().gain == 2.0  # the classes work (scalar conversion included)


def test_the_library_templates_scopes_are_pydrakes():
    impl = ZeroWhenUnconnected_[float]
    assert impl is ZeroWhenUnconnected
    assert impl.ToScalarType._scope is sys.modules["pydrake.systems.scalar_conversion"]
    assert impl.__module__ == "flexform_drake.systems.optional_input"
    assert impl.ToScalarType[Expression].__module__ == "pydrake.systems.scalar_conversion"


def test_lookup_swapped_only_inside_and_restored_after_an_error():
    original = cpp_template._get_module_from_stack
    with pytest.raises(RuntimeError, match="inside"):
        with templates.frame_lookup() as swapped:
            assert swapped
            assert cpp_template._get_module_from_stack is templates.frame_module
            with templates.frame_lookup() as again:  # nested: still swapped, then the outer one restores
                assert again
            assert cpp_template._get_module_from_stack is templates.frame_module
            raise RuntimeError("inside")
    assert cpp_template._get_module_from_stack is original


@pytest.mark.parametrize("other", [lambda: None, lambda frame=1: None, lambda depth=2: None, "not callable"])
def test_pydrakes_lookup_kept_when_its_internals_differ(monkeypatch, other):
    monkeypatch.setattr(cpp_template, "_get_module_from_stack", other)
    with templates.frame_lookup() as swapped:
        assert not swapped
        assert cpp_template._get_module_from_stack is other
    assert cpp_template._get_module_from_stack is other


def test_no_lookup_to_swap(monkeypatch):
    monkeypatch.delattr(cpp_template, "_get_module_from_stack")
    with templates.frame_lookup() as swapped:
        assert not swapped
    assert not hasattr(cpp_template, "_get_module_from_stack")


def test_define_with_pydrakes_own_lookup(monkeypatch):
    """When the lookup cannot be swapped, ``define`` still makes the same classes (pydrake's lookup runs)."""
    calls = []

    def counted(frame=2, depth=None):  # another signature: not swapped
        calls.append(frame)
        return inspect.getmodule(inspect.stack()[frame][0])

    monkeypatch.setattr(cpp_template, "_get_module_from_stack", counted)
    ours, made = _gain_template("CountedGain_", _our_define)
    assert made == [float, AutoDiffXd, Expression]
    assert len(calls) == 6  # two scalar-conversion methods per scalar type, found on the stack
    assert all(row[5] is sys.modules["pydrake.systems.scalar_conversion"] for row in _described(ours))


def test_instantiations_are_every_scalar_types_class():
    classes = templates.instantiations(ZeroWhenUnconnected_)
    assert classes == tuple(ZeroWhenUnconnected_[T] for T in (float, AutoDiffXd, Expression))
    system = ZeroWhenUnconnected(2)
    for converted in (system, system.ToAutoDiffXd(), system.ToSymbolic()):
        assert is_zero_when_unconnected(converted)
        assert ZeroWhenUnconnected_.is_subclass_of_instantiation(type(converted))  # what pydrake says
    for other in (LeafSystem_[float](), object()):
        assert not is_zero_when_unconnected(other)
