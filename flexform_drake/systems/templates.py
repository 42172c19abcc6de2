"""pydrake ``TemplateSystem`` classes defined with every scalar type at once, without pydrake walking
the call stack.

pydrake makes a template's class for a scalar type (float, AutoDiffXd, Expression) on first use.
Each one gets two ``TemplateMethod`` objects (``ToScalarType``, ``ToScalarTypeMaybe``) made
without a scope, so pydrake looks up the module that makes them with
``cpp_template._get_module_from_stack``: ``inspect.stack()``, which reads every frame of the
stack with its source line. Inside an import or a deep call stack that costs milliseconds per
call. ``frame_lookup`` swaps in a lookup of the same frame's module that reads that one frame
only (``frame_module``); ``define`` is ``TemplateSystem.define`` under it, with every instantiation
made at once, so that no later first use (a system's construction) walks the stack either.

If pydrake's internals are not what this expects (no such function, another signature),
nothing is swapped and pydrake's own lookup runs.
"""

from __future__ import annotations

import contextlib
import inspect
import sys

from pydrake.common import cpp_template
from pydrake.systems.scalar_conversion import TemplateSystem

__all__ = ["define", "frame_lookup", "frame_module", "instantiations"]

_LOOKUP = "_get_module_from_stack"


def frame_module(frame: int = 2):
    """The module of the frame ``frame`` levels above this call (0: this call's own frame), as
    ``inspect.getmodule(inspect.stack()[frame][0])`` called in its place, without making the stack."""
    caller = sys._getframe(frame)
    module = sys.modules.get(caller.f_globals.get("__name__"))
    if module is not None and getattr(module, "__file__", None) == caller.f_code.co_filename:
        return module
    return inspect.getmodule(caller)


def _swappable(lookup) -> bool:
    """Whether ``lookup`` is the function ``frame_module`` can stand in for: one argument ``frame``
    with the default 2."""
    if not callable(lookup):
        return False
    try:
        parameters = list(inspect.signature(lookup).parameters.values())
    except (TypeError, ValueError):
        return False
    return [(p.name, p.default) for p in parameters] == [("frame", 2)]


@contextlib.contextmanager
def frame_lookup():
    """Within it, pydrake finds a template's module with ``frame_module``; yields whether it does
    (False: pydrake's internals differ and its own lookup runs). The lookup is restored on exit."""
    original = getattr(cpp_template, _LOOKUP, None)
    if not _swappable(original):
        yield False
        return
    setattr(cpp_template, _LOOKUP, frame_module)
    try:
        yield True
    finally:
        setattr(cpp_template, _LOOKUP, original)


def define(name: str, module_name: str):
    """``TemplateSystem.define(name, scope=<the module named module_name>)``, the decorated function's
    classes made for every scalar type at once, under ``frame_lookup``."""
    template_of = TemplateSystem.define(name, scope=sys.modules[module_name])

    def decorator(instantiate):
        with frame_lookup():
            template = template_of(instantiate)
            for param in template.param_list:
                template.get_instantiation(param)
        return template

    return decorator


def instantiations(template) -> tuple[type, ...]:
    """The classes of every instantiation of ``template`` (one per scalar type, in pydrake's order),
    for ``isinstance`` tests: those ``define`` made, made now if they are not yet."""
    return tuple(template.get_instantiation(param)[0] for param in template.param_list)
