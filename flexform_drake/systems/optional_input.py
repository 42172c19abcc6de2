"""Input ports that read zero while nothing is connected to them.

Drake refuses to evaluate an unconnected input port. A plant's ``external_torque`` is optional
(most diagrams push nothing), so the plants read it through ``reads_zero_when_unconnected`` (a
LeafSystem checks ``HasValue``) or, inside a Diagram, through ``ZeroWhenUnconnected``, a
pass-through that gives zeros while its input has no source. A system lists such ports in its
``optional_inputs`` attribute; the compiled twin reads an unconnected one as the constant 0.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem_

from flexform_drake.systems import templates


def optional_inputs(system) -> tuple[str, ...]:
    """Names of the input ports of ``system`` that read zero when unconnected."""
    return tuple(getattr(system, "optional_inputs", ()))


def value_or_zero(port, context) -> np.ndarray:
    """The value of input ``port`` in ``context``, or zeros of its size when nothing feeds it."""
    if port.HasValue(context):
        return port.Eval(context)
    return np.zeros(port.size())


@templates.define("ZeroWhenUnconnected_", __name__)
def ZeroWhenUnconnected_(T):

    class Impl(LeafSystem_[T]):
        """y = u when input ``u`` has a source, else y = 0.

        Ports:
            u (input, ``size``), y (output, ``size``): same units. With nothing connected the
            output is computed once per context (it depends on the input port only).
        """

        def _construct(self, size: int, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.size = int(size)
            self._input = self.DeclareVectorInputPort("u", self.size)
            self.DeclareVectorOutputPort("y", self.size, self._calc,
                                         prerequisites_of_calc={self.input_port_ticket(self._input.get_index())})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.size, converter=converter)

        def _calc(self, context, output):
            output.SetFromVector(value_or_zero(self._input, context))

    return Impl


ZeroWhenUnconnected = ZeroWhenUnconnected_[None]


_ZERO_WHEN_UNCONNECTED = templates.instantiations(ZeroWhenUnconnected_)


def is_zero_when_unconnected(system) -> bool:
    """Whether ``system`` is a ZeroWhenUnconnected (of any scalar type)."""
    return isinstance(system, _ZERO_WHEN_UNCONNECTED)
