"""Reading a formation Diagram (built, or its root still a DiagramBuilder) for its compiled twin: leaves,
wiring and state layout.

Walks the Diagram's tree and resolves every input element of every leaf the twin compiles to
its source — another leaf's output element, a constant, or an output of a system the twin keeps
as it is — through ``connection_map``, the exported-port locators, Multiplexer, Demultiplexer,
PassThrough and ConstantVectorSource. The leaves are SymbolicVectorSystems (expressions recorded
beside them, ``systems/symbolic.py``) and leaves whose equations Drake's symbolic scalar
conversion gives (Saturation; the reference Python plants and controllers, templated on the
scalar type); systems directly in the root diagram that are neither (cameras: random and
discrete state) are *kept* (cloned).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.symbolic import Expression, MakeVectorVariable, Variable, Variables
from pydrake.systems.framework import Diagram, DiagramBuilder, InputPortIndex, OutputPortIndex, PortDataType
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    Multiplexer,
    PassThrough,
    SymbolicVectorSystem,
    VectorLogSink,
)

from flexform_drake.model.state import ARM_STATE_SIZE, StateLayout
from flexform_drake.sim import codegen
from flexform_drake.sim.signals import Constant, ExternalInput, ExternalPort, LeafOutput, state_element
from flexform_drake.sim.twin import Layout
from flexform_drake.systems.optional_input import is_zero_when_unconnected, optional_inputs
from flexform_drake.systems.symbolic import LeafExpressions, leaf_expressions


class NotCompilable(ValueError):
    """The diagram holds something the twin cannot read; the message says what."""


@dataclasses.dataclass(eq=False)
class Leaf:
    """A leaf the twin compiles: its expressions, state slice and input wiring.

    A SymbolicVectorSystem (expressions recorded beside it), or a leaf whose outputs and
    derivatives Drake's own symbolic scalar conversion gives (e.g. a Saturation:
    min(upper, max(lower, u)); a FlexibleJointManipulator);
    ``in_offsets`` / ``out_offsets``: where each port starts in the leaf's input / output vector.
    """

    system: object
    path: str
    expressions: object  # LeafExpressions
    first_state: int
    inputs: list = dataclasses.field(default_factory=list)  # one atom per input element
    in_offsets: tuple = (0,)
    out_offsets: tuple = (0,)


def describe(system) -> str:
    """'<path> (<type>)', the type without pydrake's template suffix (FormationController_𝓣float𝓤)."""
    kind = type(system).__name__.split("_𝓣")[0]
    return f"{system.GetSystemPathname().lstrip(':')} ({kind})"


def _offsets(ports) -> tuple:
    return tuple(int(v) for v in np.cumsum([0] + [p.size() for p in ports])[:-1])


def _converted_expressions(system):
    """LeafExpressions of a leaf from Drake's symbolic scalar conversion of it: its outputs and
    state derivatives with its inputs and continuous state as variables and its numeric
    parameters at their default values (as the diagram is simulated from a fresh context); None
    if it has discrete or abstract state, abstract ports or parameters, no symbolic support, or
    expressions the C generator cannot write. Typical: a Saturation (min(upper, max(lower, u))),
    the reference Python plants and controllers (templated on the scalar type)."""
    ports = [system.get_input_port(k) for k in range(system.num_input_ports())]
    ports += [system.get_output_port(k) for k in range(system.num_output_ports())]
    if not system.num_output_ports() or any(p.get_data_type() != PortDataType.kVectorValued for p in ports):
        return None
    try:
        with np.errstate(invalid="ignore"):  # numpy probes object arrays of Expressions with isnan
            return _convert(system)
    except (RuntimeError, TypeError, ValueError):  # no symbolic support, a non-symbolic calculation, ...
        return None


def _convert(system):
    context = system.CreateDefaultContext()
    if context.num_discrete_state_groups() or context.num_abstract_states() or context.num_abstract_parameters():
        return None
    symbolic = system.ToSymbolicMaybe()
    if symbolic is None:
        return None
    context = symbolic.CreateDefaultContext()
    time = Variable("t")
    context.SetTime(time)  # a leaf whose equations read the time (a Sine) is kept, not compiled
    x = MakeVectorVariable(context.num_continuous_states(), "x")
    if len(x):
        context.SetContinuousState(x)
    inputs = []
    for k in range(symbolic.num_input_ports()):
        u = MakeVectorVariable(symbolic.get_input_port(k).size(), f"u{k}")
        symbolic.get_input_port(k).FixValue(context, u)
        inputs.append(u)
    outputs = [symbolic.get_output_port(k).Eval(context) for k in range(symbolic.num_output_ports())]
    dynamics = symbolic.EvalTimeDerivatives(context).CopyToVector() if len(x) else np.zeros(0, dtype=object)
    used = Variables()
    for e in (*outputs, dynamics):
        for value in np.atleast_1d(e):
            used.insert(as_expression(value).GetVariables())
    if used.include(time):
        return None
    expressions = LeafExpressions(np.asarray(x, dtype=object),
                                  np.concatenate(inputs) if inputs else np.zeros(0, dtype=object),
                                  np.asarray(dynamics, dtype=object), np.concatenate(outputs))
    try:
        codegen.kernel("probe", expressions.state, expressions.input, expressions.output, expressions.dynamics)
    except codegen.UnsupportedExpression:
        return None
    return expressions


class Reader:
    """Resolves every leaf input element to its source, a ``signals.Signal``: a leaf's output
    element, a constant, or an element of the twin's external input (an output of a kept system).

    Systems directly in the root diagram that hold anything but symbolic leaves and routing
    (cameras, saturations, ...) are *kept*: the twin copies them and wires them as they were.

    ``root``: the root Diagram, or the DiagramBuilder that holds its systems before it is built
    (no exported inputs; the same systems, in the same order, and connections; the paths of
    systems then lack the root diagram's name).
    """

    ROUTING = (Multiplexer, Demultiplexer, PassThrough, ConstantVectorSource)

    def __init__(self, root: Diagram | DiagramBuilder, ignore=()):
        self.root = root
        self.parent = {}
        self.leaves = {}  # id(system) -> Leaf
        self.order = []
        self.kept = []  # systems of the root diagram copied into the twin as they are
        self.external = []  # ExternalPort per kept output the compiled part reads: the twin's inputs
        self._external = {}
        self._connections = {}  # id(diagram) -> {(id(system), input index): (system, output index)}
        self._exported = {}  # id(diagram) -> {(id(system), input index): diagram input index}
        self._contexts = []
        self._ignore = {id(s) for s in ignore}
        self._conversions = {}
        self._resolved, self._resolved_with = {}, 0  # (id(system), port) -> signals, for len(kept) kept systems
        self._walk(root)

    def _routing(self, system) -> bool:
        return isinstance(system, self.ROUTING) or is_zero_when_unconnected(system)

    def _readable(self, system) -> bool:
        if id(system) in self._ignore or isinstance(system, VectorLogSink) or self._routing(system):
            return True
        if isinstance(system, SymbolicVectorSystem):
            return leaf_expressions(self.parent[id(system)], system) is not None
        if isinstance(system, Diagram):
            for child in system.GetSystems():
                self.parent[id(child)] = system
            return all(self._readable(child) for child in system.GetSystems())
        return self._converted(system) is not None

    def _converted(self, system):
        if id(system) not in self._conversions:
            self._conversions[id(system)] = _converted_expressions(system)
        return self._conversions[id(system)]

    def _walk(self, diagram: Diagram) -> None:
        self._connections[id(diagram)] = {(id(s), int(i)): (src, int(o))
                                          for (s, i), (src, o) in diagram.connection_map().items()}
        self._exported[id(diagram)] = {(id(s), int(i)): k for k in range(diagram.num_input_ports())
                                       for s, i in diagram.GetInputPortLocators(InputPortIndex(k))}
        for system in diagram.GetSystems():
            self.parent[id(system)] = diagram
            if id(system) in self._ignore or isinstance(system, VectorLogSink):
                continue
            if diagram is self.root and not self._readable(system):
                self.kept.append(system)
            elif isinstance(system, Diagram):
                self._walk(system)
            elif isinstance(system, SymbolicVectorSystem):
                expressions = leaf_expressions(diagram, system)
                if expressions is None:
                    raise NotCompilable(f"{system.GetSystemPathname()}: a SymbolicVectorSystem whose expressions "
                                        "were not recorded (see systems/symbolic.py LeafExpressions)")
                leaf = Leaf(system, system.GetSystemPathname(), expressions, -1)
                self.leaves[id(system)] = leaf
                self.order.append(leaf)
            elif self._routing(system):
                continue
            elif self._converted(system) is not None:
                leaf = Leaf(system, system.GetSystemPathname(), self._converted(system), -1,
                             in_offsets=_offsets(system.get_input_port(k) for k in range(system.num_input_ports())),
                             out_offsets=_offsets(system.get_output_port(k) for k in range(system.num_output_ports())))
                self.leaves[id(system)] = leaf
                self.order.append(leaf)
            else:
                raise NotCompilable(f"{describe(system)} is not a symbolic system")

    def is_ignored(self, system) -> bool:
        """Whether ``system`` is one the twin was told to leave out (the Lyapunov function)."""
        return id(system) in self._ignore

    def feeds_anything(self, system) -> bool:
        """Whether an output of ``system`` (of the root diagram) is connected to any input."""
        return any(source is system for source, _ in self._connections[id(self.root)].values())

    def is_kept(self, system) -> bool:
        return any(system is k for k in self.kept)

    def output_atoms(self, system, port: int) -> list:
        """The ``signals.Signal`` of each element of output ``port`` of ``system`` (a shared list:
        resolved once per port while the kept systems stay the same)."""
        if len(self.kept) != self._resolved_with:
            self._resolved.clear()
            self._resolved_with = len(self.kept)
        key = (id(system), port)
        if key not in self._resolved:
            self._resolved[key] = self._resolve_output(system, port)
        return self._resolved[key]

    def _resolve_output(self, system, port: int) -> list:
        if self.is_kept(system):
            key = (id(system), port)
            if key not in self._external:
                size = system.get_output_port(port).size()
                first = sum(e.size for e in self.external)
                self.external.append(ExternalPort(system, port, first, size))
                self._external[key] = first
            first = self._external[key]
            return [ExternalInput(first + k) for k in range(system.get_output_port(port).size())]
        if isinstance(system, Diagram):
            inner, index = system.get_output_port_locator(OutputPortIndex(port))
            return self.output_atoms(inner, int(index))
        if id(system) in self.leaves:
            leaf = self.leaves[id(system)]
            first = leaf.out_offsets[port]
            return [LeafOutput(leaf, first + k) for k in range(system.get_output_port(port).size())]
        if isinstance(system, Multiplexer):
            return [a for k in range(system.num_input_ports()) for a in self.input_atoms(system, k)]
        if isinstance(system, Demultiplexer):
            start = sum(system.get_output_port(k).size() for k in range(port))
            return self.input_atoms(system, 0)[start:start + system.get_output_port(port).size()]
        if isinstance(system, PassThrough) or is_zero_when_unconnected(system):
            return self.input_atoms(system, 0)
        if isinstance(system, ConstantVectorSource):
            context = system.CreateDefaultContext()
            self._contexts.append(context)
            return [Constant(float(v)) for v in system.get_source_value(context).CopyToVector()]
        raise NotCompilable(f"{describe(system)} is not a symbolic system")

    def source_of(self, system, port: int):
        """(system, output port) feeding input ``port`` of ``system`` in its own diagram, or None."""
        return self._connections[id(self.parent[id(system)])].get((id(system), port))

    def input_atoms(self, system, port: int) -> list:
        diagram = self.parent[id(system)]
        source = self.source_of(system, port)
        if source is not None:
            return self.output_atoms(*source)
        k = self._exported[id(diagram)].get((id(system), port))
        if k is None or diagram is self.root:
            size = system.get_input_port(port).size()
            if system.get_input_port(port).get_name() in optional_inputs(system):
                return [Constant(0.0)] * size  # an optional input with no source reads zero
            raise NotCompilable(f"input port {system.get_input_port(port).get_name()!r} of "
                                f"{system.GetSystemPathname()} is not connected inside the diagram")
        return self.input_atoms(diagram, k)


def _leaf_offsets(diagram: Diagram, offsets: dict, first: int = 0) -> int:
    """Records in ``offsets`` where each leaf's continuous state starts in ``diagram``'s, and returns
    the index after the last: Drake lays a diagram's continuous state out as its subsystems' own,
    one after the other in the order they were added, recursively."""
    for system in diagram.GetSystems():
        if isinstance(system, Diagram):
            first = _leaf_offsets(system, offsets, first)
        else:
            offsets[id(system)] = first
            first += system.num_continuous_states()
    return first


def _state_index(reader: Reader, system, port_name: str) -> list[int]:
    """The continuous-state indices that output ``port_name`` of ``system`` passes through: each
    element must be a leaf's output that is one of that leaf's own state variables."""
    indices = []
    for signal in reader.output_atoms(system, system.GetOutputPort(port_name).get_index()):
        index = state_element(signal)
        if index is None:
            raise NotCompilable(f"{system.GetSystemPathname()}: output {port_name!r} is not a slice of the state")
        indices.append(index)
    return indices


def layout_of(handles, reader: Reader) -> Layout:
    """Each leaf's first state index, each manipulator's ``ArmSlot`` and the default state, read
    from the diagram's structure and the leaves' own default contexts (no context of the whole
    diagram is made)."""
    offsets = {}
    n = _leaf_offsets(reader.root, offsets)
    default = np.zeros(n)
    total = 0
    for leaf in reader.order:
        system = leaf.system
        if system.num_continuous_states() != len(leaf.expressions.state):
            raise NotCompilable(f"{leaf.path}: state size differs from its expressions'")
        leaf.first_state = offsets[id(system)]
        size = len(leaf.expressions.state)
        if size:
            context = system.CreateDefaultContext()
            if context.get_continuous_state().num_z() != size:
                raise NotCompilable(f"{leaf.path}: holds second-order (q, v) continuous state")
            default[leaf.first_state:leaf.first_state + size] = context.get_continuous_state_vector().CopyToVector()
        total += size
    if total != n:
        raise NotCompilable(f"{n - total} continuous states belong to systems other than symbolic leaves")
    slots = []
    for plant, controller in zip(handles.plants, handles.controllers, strict=True):
        state = _state_index(reader, plant, "state")
        if state != list(range(state[0], state[0] + ARM_STATE_SIZE)):
            raise NotCompilable(f"{plant.GetSystemPathname()}: its state is not one contiguous slice")
        slots.append((state[0], _state_index(reader, controller, "dissipated_energy")[0]))
    return Layout(n, StateLayout(tuple(slots)), tuple(default))


def check_expressions(leaf: Leaf) -> None:
    """The recorded expressions are this leaf's: each state's dynamics equals the leaf's own."""
    if not isinstance(leaf.system, SymbolicVectorSystem):
        return  # converted by Drake from the system itself
    e = leaf.expressions
    if len(e.input) != leaf.system.get_input_port(0).size() or len(e.output) != leaf.system.get_output_port(0).size():
        raise NotCompilable(f"{leaf.path}: recorded expressions do not match the leaf's port sizes")
    for v, f in zip(e.state, e.dynamics, strict=True):
        if not leaf.system.dynamics_for_variable(v).EqualTo(as_expression(f)):
            raise NotCompilable(f"{leaf.path}: recorded dynamics differ from the leaf's")


def as_expression(value) -> Expression:
    return value if isinstance(value, Expression) else Expression(value)
