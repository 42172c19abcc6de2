"""Running a system the compiled twin cannot copy beside it: a sink that only reads the loop.

The twin keeps the systems of a diagram it does not compile by copying them (Drake's ``Clone``).
A plain Python LeafSystem cannot be copied (it has no scalar conversion), yet many such systems
only read the loop: loggers, monitors, visualizers. Such a *sink* stays the user's own object:
``SinkRelay`` stands in for it in the twin's Diagram, with the same input ports wired to the
twin's outputs, and drives the sink with a Simulator of its own over a context of its own, in
step with the twin: after every step of the twin's integrator (a per-step publish event) the
sink's inputs are set to their values at the step's end and the sink's Simulator is advanced to
that time, so the sink's own events (initialization, per-step, periodic, publish or update) run
in order, on the sink object the user holds.

Timing: per-step events of the sink see the values of every step of the simulation (the
continuous twin: every integrator step; the discrete twin: every period, whose state changes once
per period). On the continuous twin, a sink that states the period of its periodic events in an
attribute ``publish_period`` (s, offset 0; as ``FormationVisualizer`` does) makes the simulation
stop at those times too, so its periodic events see the values there; otherwise a periodic event
that falls inside an integrator step runs at its own time with the values of the step's end, at
most one step (``max_step``) later. For exact samples without that, give the sink scalar
conversion (a ``TemplateSystem``: the twin copies it and simulates it with its events) or declare
per-step events.

Only sinks qualify: no output of the system is connected, it has no continuous state and only
vector-valued inputs. Anything else that the twin can neither compile nor copy makes it fall back
to the interpreted diagram (``sim.compile``).
"""

from __future__ import annotations

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem, PortDataType


class SinkRelay(LeafSystem):
    """Stands in for ``sink`` in the twin's Diagram and drives it in step with the twin.

    Ports: one vector input per input port of ``sink``, with its name and size. No outputs.

    Raises:
        ValueError: ``sink`` has continuous state or an abstract-valued input (the message says which).
    """

    def __init__(self, sink):
        LeafSystem.__init__(self)
        self.sink = sink
        if sink.CreateDefaultContext().num_continuous_states():
            raise ValueError(f"{sink.get_name()}: has continuous state; only a stateless or discrete sink can "
                             "run beside the twin")
        ports = [sink.get_input_port(k) for k in range(sink.num_input_ports())]
        abstract = [p.get_name() for p in ports if p.get_data_type() != PortDataType.kVectorValued]
        if abstract:
            raise ValueError(f"{sink.get_name()}: input port {abstract[0]!r} is abstract-valued; only vector inputs "
                             "can be relayed from the twin")
        self._inputs = [self.DeclareVectorInputPort(p.get_name(), p.size()) for p in ports]
        self._start = None
        self._context = None
        self._simulator = None
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePerStepPublishEvent(self._advance)
        period = getattr(sink, "publish_period", None)
        if period:  # the twin's simulation stops where the sink's periodic events fall
            self.DeclarePeriodicPublishEvent(float(period), 0.0, self._advance)

    def start_from(self, sink_context) -> None:
        """The sink's state at t = 0: a copy of ``sink_context`` (its context in the interpreted
        diagram's initial context); used by the next initialization."""
        self._start = sink_context.Clone()

    def _set_inputs(self, context) -> None:
        for mine, theirs in zip(self._inputs, range(self.sink.num_input_ports())):
            if mine.HasValue(context):
                self.sink.get_input_port(theirs).FixValue(self._context, mine.Eval(context))

    def _initialize(self, context):
        self._simulator = Simulator(self.sink)
        self._context = self._simulator.get_mutable_context()
        if self._start is not None:
            self._context.SetStateAndParametersFrom(self._start)
        self._context.SetTime(context.get_time())
        self._set_inputs(context)
        self._simulator.Initialize()

    def _advance(self, context):
        if self._simulator is None:
            self._initialize(context)
        self._set_inputs(context)
        if context.get_time() > self._context.get_time():
            self._simulator.AdvanceTo(context.get_time())
