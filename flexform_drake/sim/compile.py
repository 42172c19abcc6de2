"""The compiled twin of a formation diagram: one C function ẋ = f(x), run as one Drake LeafSystem.

The block diagram stays the model (one plant and one controller per arm, wired along the graph);
the twin is how it is simulated fast. ``compile_formation`` reads a built FormationDiagram:

- the **wiring** from the Diagram itself: ``connection_map``, exported-port locators, through
  Multiplexer / Demultiplexer / PassThrough / ConstantVectorSource, down to the leaves;
- the **equations** from the SymbolicVectorSystem leaves' own expressions (``LeafExpressions``
  kept beside each leaf in ``systems/symbolic.py``), never re-derived;
- the **state layout** from the Diagram's own context (each leaf's slice of the continuous state).

The C is written by ``codegen.py`` (expressions to kernels: each distinct subexpression once,
leaves with the same expressions share one kernel) and ``csources.py`` (one function
``flexform_rhs(x, xdot)`` over that layout from a table of kernel calls); here
``flexform_energy`` adds U of eq. (29), its exact rate U̇ = ∂U/∂x · f(x) and the ideal rate of
eq. (31). ``toolchain.py`` compiles it with the system C compiler and caches the library by the
hash of its source; ``twin.py`` wraps it in a Diagram with the same state layout, loggers and
``U`` output that ``simulate()`` reads.

Stateless leaves whose outputs Drake's symbolic scalar conversion gives (torque saturations) are
compiled from those expressions. Other systems directly in the root diagram (cameras with noise,
sampling or delay) are *kept*: copied (Drake's ``Clone``) into the twin's Diagram and wired to
it as they were, their state copied from the interpreted diagram's initial context.

Fallback: with no compiler, a failed compilation, or a diagram holding systems the twin can
neither read nor keep (systems with continuous state that are not symbolic: the Python
implementation, a user's own controller; systems that cannot be cloned), ``compile_formation``
prints one line saying why and returns None; the caller runs the diagram.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.systems.framework import Diagram, InputPortIndex, OutputPortIndex, PortDataType
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    Multiplexer,
    PassThrough,
    SymbolicVectorSystem,
    VectorLogSink,
)

from flexform_drake.model.dynamics import friction_torque
from flexform_drake.sim import codegen, csources, toolchain
from flexform_drake.sim.twin import CompiledFormation, CompiledLibrary, Layout, Wiring, twin_diagram
from flexform_drake.systems.controller import LocalFormation, dissipation_rate
from flexform_drake.systems.lyapunov import lyapunov_value
from flexform_drake.systems.symbolic import LeafExpressions, leaf_expressions


class NotCompilable(ValueError):
    """The diagram holds something the twin cannot read; the message says what."""


# What the twin reads of a FormationDiagram.
HANDLES = ("diagram", "scenario", "plants", "controllers", "lyapunov", "state_loggers", "disturbances",
           "set_initial_state")


# --- Reading the diagram ---------------------------------------------------------------------------

@dataclasses.dataclass(eq=False)
class _Leaf:
    """A leaf the twin compiles: its expressions, state slice and input wiring.

    A SymbolicVectorSystem (expressions recorded beside it), or a stateless leaf whose outputs
    Drake's own symbolic scalar conversion gives (e.g. a Saturation: min(max(u, lower), upper));
    ``in_offsets`` / ``out_offsets``: where each port starts in the leaf's input / output vector.
    """

    system: object
    path: str
    expressions: object  # LeafExpressions
    first_state: int
    inputs: list = dataclasses.field(default_factory=list)  # one atom per input element
    in_offsets: tuple = (0,)
    out_offsets: tuple = (0,)


def _offsets(ports) -> tuple:
    return tuple(int(v) for v in np.cumsum([0] + [p.size() for p in ports])[:-1])


def _converted_expressions(system):
    """LeafExpressions of a stateless, parameter-free leaf with vector ports from Drake's symbolic
    scalar conversion (its outputs with its inputs as variables), or None if it has none or the
    C generator cannot write them."""
    ports = [system.get_input_port(k) for k in range(system.num_input_ports())]
    ports += [system.get_output_port(k) for k in range(system.num_output_ports())]
    if any(p.get_data_type() != PortDataType.kVectorValued for p in ports):
        return None
    try:
        context = system.CreateDefaultContext()
        if (context.num_continuous_states() or context.num_discrete_state_groups() or context.num_abstract_states()
                or context.num_numeric_parameter_groups()
                or context.num_abstract_parameters() or not system.num_output_ports()):
            return None
        symbolic = system.ToSymbolicMaybe()
        if symbolic is None:
            return None
        context = symbolic.CreateDefaultContext()
        inputs = []
        for k in range(symbolic.num_input_ports()):
            u = MakeVectorVariable(symbolic.get_input_port(k).size(), f"u{k}")
            symbolic.get_input_port(k).FixValue(context, u)
            inputs.append(u)
        outputs = [symbolic.get_output_port(k).Eval(context) for k in range(symbolic.num_output_ports())]
    except (RuntimeError, TypeError, ValueError):  # abstract ports, no symbolic support, ...
        return None
    expressions = LeafExpressions(np.zeros(0, dtype=object), np.concatenate(inputs) if inputs else np.zeros(0, object),
                                  np.zeros(0, dtype=object), np.concatenate(outputs))
    try:
        codegen.kernel("probe", expressions.state, expressions.input, expressions.output)
    except codegen.UnsupportedExpression:
        return None
    return expressions


class _Reader:
    """Resolves every leaf input element to its source: ("y", leaf, k) an output element,
    ("c", value) a constant, ("e", k) element k of the twin's external input (an output of a kept system).

    Systems directly in the root diagram that hold anything but symbolic leaves and routing
    (cameras, saturations, ...) are *kept*: the twin copies them and wires them as they were.
    """

    ROUTING = (Multiplexer, Demultiplexer, PassThrough, ConstantVectorSource)

    def __init__(self, root: Diagram, ignore=()):
        self.root = root
        self.parent = {}
        self.leaves = {}  # id(system) -> _Leaf
        self.order = []
        self.kept = []  # systems of the root diagram copied into the twin as they are
        self.external = []  # (kept system, output port index, first element, size): the twin's inputs
        self._external = {}
        self._connections = {}  # id(diagram) -> {(id(system), input index): (system, output index)}
        self._exported = {}  # id(diagram) -> {(id(system), input index): diagram input index}
        self._contexts = []
        self._ignore = {id(s) for s in ignore}
        self._conversions = {}
        self._walk(root)

    def _readable(self, system) -> bool:
        if id(system) in self._ignore or isinstance(system, (VectorLogSink, *self.ROUTING)):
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
                leaf = _Leaf(system, system.GetSystemPathname(), expressions, -1)
                self.leaves[id(system)] = leaf
                self.order.append(leaf)
            elif isinstance(system, self.ROUTING):
                continue
            elif self._converted(system) is not None:
                leaf = _Leaf(system, system.GetSystemPathname(), self._converted(system), -1,
                             in_offsets=_offsets(system.get_input_port(k) for k in range(system.num_input_ports())),
                             out_offsets=_offsets(system.get_output_port(k) for k in range(system.num_output_ports())))
                self.leaves[id(system)] = leaf
                self.order.append(leaf)
            else:
                raise NotCompilable(f"{system.GetSystemPathname()} ({type(system).__name__}) is not a symbolic system")

    def is_kept(self, system) -> bool:
        return any(system is k for k in self.kept)

    def output_atoms(self, system, port: int) -> list:
        if self.is_kept(system):
            key = (id(system), port)
            if key not in self._external:
                size = system.get_output_port(port).size()
                first = sum(e[3] for e in self.external)
                self.external.append((system, port, first, size))
                self._external[key] = first
            first = self._external[key]
            return [("e", first + k) for k in range(system.get_output_port(port).size())]
        if isinstance(system, Diagram):
            inner, index = system.get_output_port_locator(OutputPortIndex(port))
            return self.output_atoms(inner, int(index))
        if id(system) in self.leaves:
            leaf = self.leaves[id(system)]
            first = leaf.out_offsets[port]
            return [("y", leaf, first + k) for k in range(system.get_output_port(port).size())]
        if isinstance(system, Multiplexer):
            return [a for k in range(system.num_input_ports()) for a in self.input_atoms(system, k)]
        if isinstance(system, Demultiplexer):
            start = sum(system.get_output_port(k).size() for k in range(port))
            return self.input_atoms(system, 0)[start:start + system.get_output_port(port).size()]
        if isinstance(system, PassThrough):
            return self.input_atoms(system, 0)
        if isinstance(system, ConstantVectorSource):
            context = system.CreateDefaultContext()
            self._contexts.append(context)
            return [("c", float(v)) for v in system.get_source_value(context).CopyToVector()]
        raise NotCompilable(f"{system.GetSystemPathname()} ({type(system).__name__}) is not a symbolic system")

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
            raise NotCompilable(f"input port {system.get_input_port(port).get_name()!r} of "
                                f"{system.GetSystemPathname()} is not connected inside the diagram")
        return self.input_atoms(diagram, k)


@dataclasses.dataclass
class Kept:
    """A system of the root diagram the twin keeps as it is: a copy of it (``clone``) and its wiring.

    ``inputs``: per input port, ("twin", atoms) fed by the compiled part, ("kept", k, port) fed by
    kept system k's output port, or None if unconnected.
    """

    original: object
    clone: object
    inputs: list


def _kept_systems(reader: _Reader) -> list[Kept]:
    """Copies of the kept systems (Drake's ``Clone``: scalar conversion) and where their inputs come from."""
    kept = []
    for system in reader.kept:
        name = f"{system.GetSystemPathname()} ({type(system).__name__})"
        if system.CreateDefaultContext().num_continuous_states():
            raise NotCompilable(f"{name} is not a symbolic system and has continuous state")
        try:
            clone = system.Clone()
        except (RuntimeError, TypeError, ValueError):
            clone = None
        if clone is None:
            raise NotCompilable(f"{name} cannot be copied into the twin (it does not support scalar conversion)")
        clone.set_name(system.get_name())
        kept.append(Kept(system, clone, []))
    for k in kept:
        for port in range(k.original.num_input_ports()):
            source = reader.source_of(k.original, port)
            if source is None:
                k.inputs.append(None)
            elif reader.is_kept(source[0]):
                k.inputs.append(("kept", next(i for i, o in enumerate(kept) if o.original is source[0]), source[1]))
            else:
                k.inputs.append(("twin", reader.output_atoms(*source)))
    return kept


def _layout(handles, reader: _Reader) -> Layout:
    """Each leaf's first state index and each manipulator's slice, from the diagram's own context."""
    diagram = handles.diagram
    context = diagram.CreateDefaultContext()
    n = context.num_continuous_states()
    context.SetContinuousState(np.arange(n, dtype=float))
    total = 0
    for leaf in reader.order:
        indices = leaf.system.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector()
        if len(indices) != len(leaf.expressions.state) or np.any(np.diff(indices) != 1):
            raise NotCompilable(f"{leaf.path}: state layout is not one contiguous slice")
        leaf.first_state = int(indices[0]) if len(indices) else 0
        total += len(indices)
    if total != n:
        raise NotCompilable(f"{n - total} continuous states belong to systems other than symbolic leaves")
    slices = []
    for plant, controller in zip(handles.plants, handles.controllers, strict=True):
        first = int(plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context))[0])
        w = int(controller.GetOutputPort("dissipated_energy").Eval(controller.GetMyContextFromRoot(context))[0])
        slices.append((first, w))
    return Layout(n, tuple(slices))


def _check_expressions(leaf: _Leaf) -> None:
    """The recorded expressions are this leaf's: each state's dynamics equals the leaf's own."""
    if not isinstance(leaf.system, SymbolicVectorSystem):
        return  # converted by Drake from the system itself
    e = leaf.expressions
    if len(e.input) != leaf.system.get_input_port(0).size() or len(e.output) != leaf.system.get_output_port(0).size():
        raise NotCompilable(f"{leaf.path}: recorded expressions do not match the leaf's port sizes")
    for v, f in zip(e.state, e.dynamics, strict=True):
        if not leaf.system.dynamics_for_variable(v).EqualTo(_expression(f)):
            raise NotCompilable(f"{leaf.path}: recorded dynamics differ from the leaf's")


def _expression(value) -> Expression:
    return value if isinstance(value, Expression) else Expression(value)


# --- C sources --------------------------------------------------------------------------------------

# Energy sources of scenarios seen before in this process: (id(scenario), layout, frictions) ->
# (scenario kept alive, source). U depends on nothing else, so a rebuild skips its generation.
_ENERGY_MEMO: dict[tuple, tuple] = {}


def _energy_source(handles, layout: Layout) -> str:
    frictions = tuple(getattr(plant, "friction", None) for plant in handles.plants)
    key = (id(handles.scenario), layout, frictions)
    hit = _ENERGY_MEMO.get(key)
    if hit is None or hit[0] is not handles.scenario:
        if len(_ENERGY_MEMO) >= 64:
            _ENERGY_MEMO.clear()
        hit = _ENERGY_MEMO[key] = (handles.scenario, _write_energy_source(handles, layout))
    return hit[1]


def _write_energy_source(handles, layout: Layout) -> str:
    """C for ``flexform_energy(x, out)``: out = [U, U̇, U̇_ideal, scale] as ``LyapunovRates``.

    U of eq. (29) is the library's ``lyapunov_value`` on symbolic states. U̇ = Σ_k ∂U/∂x_k ẋ_k
    with the compiled ẋ, and ∂U/∂x by the chain rule written out over U's own expression
    (reverse mode, ``Emitter.gradient``), term by term of the sum (each term depends on a few
    states). U̇_ideal = -Σ_i k_D ||q̇_i^a||² (``dissipation_rate``, eq. (31)) minus the friction
    power q̇ · τ_f(q̇) of the plants' friction. scale = Σ_k |∂U/∂x_k ẋ_k| + Σ |q̇ K q| + damping
    + |friction power|: the size of what the evaluation of U̇ cancels (as the interpreted one).
    """
    sc = handles.scenario
    x = MakeVectorVariable(layout.num_states, "x")
    states = np.array([x[first:first + 4] for first, _ in layout.state_slices])
    with np.errstate(invalid="ignore"):
        U = _expression(lyapunov_value(sc, states))
        damping, power, springs = Expression(0.0), Expression(0.0), Expression(0.0)
        for i, (s, plant) in enumerate(zip(states, handles.plants, strict=True)):
            damping = damping + dissipation_rate(LocalFormation.from_scenario(sc, i), s)
            friction = getattr(plant, "friction", None)
            if friction is not None and not friction.is_zero:
                tau = friction_torque(friction, s[2:4])
                power = power + (s[2] * tau[0] + s[3] * tau[1])
            stiffness = sc.manipulators[i].params.stiffness
            springs = springs + abs(s[2] * stiffness[0] * s[0]) + abs(s[3] * stiffness[1] * s[1])
    n = layout.num_states
    sums = csources.SumWriter({v.get_id(): k for k, v in enumerate(x)})
    for value, gradient in ((U, True), (damping, False), (power, False), (springs, False)):
        sums.add(value, gradient)
    body = "\n  ".join([f"double g[{n}] = {{0}};", "double acc[4];", "sums(x, acc, g);",
                        "double rate = 0.0, scale = 0.0;",
                        f"for (int k = 0; k < {n}; ++k) {{ rate += g[k] * xdot[k]; scale += fabs(g[k] * xdot[k]); }}",
                        "out[0] = acc[0];", "out[1] = rate;", "out[2] = -(acc[1] + acc[2]);",
                        "out[3] = scale + acc[3] + acc[1] + fabs(acc[2]);"])
    return ("#include <math.h>\n"
            "void flexform_eval(const double *restrict x, const double *restrict e, double *restrict xdot,\n"
            "                   double *restrict sig_out);\n"
            + sums.source()
            + "void flexform_energy(const double *restrict x, const double *restrict e, double *restrict out) {\n"
            f"  double xdot[{n}];\n  flexform_eval(x, e, xdot, 0);\n  {body}\n}}\n")


def _wiring(reader: _Reader, kept: list[Kept], index: dict) -> Wiring:
    """The twin's ports towards the kept systems, with the inputs each output depends on."""
    block = {}
    for p, (_, _, first, size) in enumerate(reader.external):
        block.update({k: p for k in range(first, first + size)})
    depends = {}

    def leaf_depends(leaf) -> set:
        if id(leaf) not in depends:
            depends[id(leaf)] = set()
            if csources.leaf_feedthrough(leaf.expressions):
                depends[id(leaf)] = set().union(*(atom_depends(a) for a in leaf.inputs))
        return depends[id(leaf)]

    def atom_depends(atom) -> set:
        return leaf_depends(atom[1]) if atom[0] == "y" else {block[atom[1]]} if atom[0] == "e" else set()

    def row(atom):
        return index[id(atom[1])] + atom[2] if atom[0] == "y" else index["e"] + atom[1] if atom[0] == "e" else None

    wiring = Wiring(kept=kept, signal_size=index["size"])
    for system, port, _, size in reader.external:
        wiring.inputs.append((f"from_{system.get_name()}_{system.get_output_port(port).get_name()}", size))
        wiring.input_sources.append((next(i for i, k in enumerate(kept) if k.original is system), port))
    for k in kept:
        for port, source in enumerate(k.inputs):
            if source is not None and source[0] == "twin":
                atoms = source[1]
                wiring.outputs.append((f"to_{k.original.get_name()}_{k.original.get_input_port(port).get_name()}",
                                       [row(a) for a in atoms], [a[1] if a[0] == "c" else 0.0 for a in atoms],
                                       sorted(set().union(*(atom_depends(a) for a in atoms)))))
    return wiring


def generate_sources(handles) -> tuple[dict[str, str], Layout, Wiring]:
    """The C sources of the twin of ``handles`` (a FormationDiagram), its state layout and its wiring
    to the systems it keeps as they are.

    Raises:
        NotCompilable: the diagram holds systems the twin cannot read or keep (the message names one).
    """
    missing = [name for name in HANDLES if not hasattr(handles, name)]
    if missing:
        raise NotCompilable(f"{type(handles).__name__} has no {', '.join(missing)} (not a FormationDiagram)")
    if handles.diagram is None:
        raise NotCompilable("the FormationDiagram has no built diagram (it was added into a caller's builder)")
    reader = _Reader(handles.diagram, ignore=[handles.lyapunov])
    kept = _kept_systems(reader)
    layout = _layout(handles, reader)
    for leaf in reader.order:
        _check_expressions(leaf)
        leaf.inputs = [a for k in range(leaf.system.num_input_ports()) for a in reader.input_atoms(leaf.system, k)]
    if not reader.order:
        raise NotCompilable("the diagram holds no symbolic systems")
    codegen.raise_recursion_limit()
    try:
        external = sum(e[3] for e in reader.external)
        rhs, index = csources.rhs_source(reader.order, layout.num_states, external)
        energy = _energy_source(handles, layout)
        wiring = _wiring(reader, kept, index)
    except codegen.UnsupportedExpression as error:
        raise NotCompilable(str(error)) from None
    return {"rhs.c": rhs, "energy.c": energy}, layout, wiring


def compile_formation(handles, *, cache_dir=None, quiet: bool = False) -> CompiledFormation | None:
    """The compiled twin of ``handles`` (a built FormationDiagram), or None if it cannot be made.

    Args:
        handles: what ``build_formation_diagram`` returned (with a built diagram).
        cache_dir: where compiled libraries are cached (default: $FLEXFORM_CACHE_DIR, else the
            user cache directory). A library whose source was compiled before is reused.
        quiet: do not print the one-line notice when falling back.

    Returns:
        CompiledFormation, or None (after one line on stderr saying why) when the diagram holds
        systems the twin cannot read or no C compiler works: run ``handles.diagram`` instead.
    """
    start = time.perf_counter()
    try:
        sources, layout, wiring = generate_sources(handles)
        generated = time.perf_counter()
        path, compiled = toolchain.build_library(sources, cache_dir)
        library = CompiledLibrary(path, layout.num_states, wiring.external_size, wiring.signal_size)
        done = time.perf_counter()
        try:
            diagram, system, state_loggers, dissipation_loggers = twin_diagram(
                handles, library, layout, wiring, log=bool(handles.state_loggers))
        except RuntimeError as error:  # Drake refused the wiring: say so and run the diagram
            first = (str(error).strip().splitlines() or [type(error).__name__])[0]
            raise NotCompilable(f"the twin's diagram could not be built: {first}") from None
    except (NotCompilable, toolchain.CompilerUnavailable, OSError) as error:
        if not quiet:
            print(f"flexform: running the interpreted diagram (no compiled twin: {error})", file=sys.stderr)
        return None
    return CompiledFormation(diagram, system, handles, library, state_loggers, dissipation_loggers,
                             cached=not compiled, timings={"generate": generated - start, "compile": done - generated,
                                                           "total": time.perf_counter() - start})
