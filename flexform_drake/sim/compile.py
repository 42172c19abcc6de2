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

Fallback: with no compiler, a failed compilation, or a diagram holding systems the twin cannot
read (cameras with noise/sampling/delay, saturation, the Python implementation, user systems),
``compile_formation`` prints one line saying why and returns None; the caller runs the diagram.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.systems.framework import Diagram, InputPortIndex, OutputPortIndex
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
from flexform_drake.sim.twin import CompiledFormation, CompiledLibrary, Layout, twin_diagram
from flexform_drake.systems.controller import LocalFormation, dissipation_rate
from flexform_drake.systems.lyapunov import lyapunov_value
from flexform_drake.systems.symbolic import leaf_expressions


class NotCompilable(ValueError):
    """The diagram holds something the twin cannot read; the message says what."""


# --- Reading the diagram ---------------------------------------------------------------------------

@dataclasses.dataclass(eq=False)
class _Leaf:
    """A SymbolicVectorSystem of the diagram: its expressions, state slice and input wiring."""

    system: SymbolicVectorSystem
    path: str
    expressions: object  # LeafExpressions
    first_state: int
    inputs: list = dataclasses.field(default_factory=list)  # one atom per input element


class _Reader:
    """Resolves every leaf input element to its source: ("y", leaf, k) an output element, ("c", value) a constant."""

    ROUTING = (Multiplexer, Demultiplexer, PassThrough, ConstantVectorSource)

    def __init__(self, root: Diagram, ignore=()):
        self.root = root
        self.parent = {}
        self.leaves = {}  # id(system) -> _Leaf
        self.order = []
        self._connections = {}  # id(diagram) -> {(id(system), input index): (system, output index)}
        self._exported = {}  # id(diagram) -> {(id(system), input index): diagram input index}
        self._contexts = []
        self._walk(root, [id(s) for s in ignore])

    def _walk(self, diagram: Diagram, ignore) -> None:
        self._connections[id(diagram)] = {(id(s), int(i)): (src, int(o))
                                          for (s, i), (src, o) in diagram.connection_map().items()}
        self._exported[id(diagram)] = {(id(s), int(i)): k for k in range(diagram.num_input_ports())
                                       for s, i in diagram.GetInputPortLocators(InputPortIndex(k))}
        for system in diagram.GetSystems():
            self.parent[id(system)] = diagram
            if id(system) in ignore or isinstance(system, VectorLogSink):
                continue
            if isinstance(system, Diagram):
                self._walk(system, ignore)
            elif isinstance(system, SymbolicVectorSystem):
                expressions = leaf_expressions(diagram, system)
                if expressions is None:
                    raise NotCompilable(f"{system.GetSystemPathname()}: a SymbolicVectorSystem whose expressions "
                                        "were not recorded (see systems/symbolic.py LeafExpressions)")
                leaf = _Leaf(system, system.GetSystemPathname(), expressions, -1)
                self.leaves[id(system)] = leaf
                self.order.append(leaf)
            elif not isinstance(system, self.ROUTING):
                raise NotCompilable(f"{system.GetSystemPathname()} ({type(system).__name__}) is not a symbolic system")

    def output_atoms(self, system, port: int) -> list:
        if isinstance(system, Diagram):
            inner, index = system.get_output_port_locator(OutputPortIndex(port))
            return self.output_atoms(inner, int(index))
        if id(system) in self.leaves:
            return [("y", self.leaves[id(system)], k) for k in range(system.get_output_port(port).size())]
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

    def input_atoms(self, system, port: int) -> list:
        diagram = self.parent[id(system)]
        key = (id(system), port)
        source = self._connections[id(diagram)].get(key)
        if source is not None:
            return self.output_atoms(*source)
        k = self._exported[id(diagram)].get(key)
        if k is None or diagram is self.root:
            raise NotCompilable(f"input port {system.get_input_port(port).get_name()!r} of "
                                f"{system.GetSystemPathname()} is not connected inside the diagram")
        return self.input_atoms(diagram, k)


def _layout(handles, reader: _Reader) -> Layout:
    """Each leaf's first state index and each manipulator's slice, from the diagram's own context."""
    diagram = handles.diagram
    context = diagram.CreateDefaultContext()
    if context.num_discrete_state_groups() or context.num_abstract_states():
        raise NotCompilable("the diagram has discrete or abstract state (camera sampling, delay or noise)")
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
    e = leaf.expressions
    if len(e.input) != leaf.system.get_input_port(0).size() or len(e.output) != leaf.system.get_output_port(0).size():
        raise NotCompilable(f"{leaf.path}: recorded expressions do not match the leaf's port sizes")
    for v, f in zip(e.state, e.dynamics, strict=True):
        if not leaf.system.dynamics_for_variable(v).EqualTo(_expression(f)):
            raise NotCompilable(f"{leaf.path}: recorded dynamics differ from the leaf's")


def _expression(value) -> Expression:
    return value if isinstance(value, Expression) else Expression(value)


# --- C sources --------------------------------------------------------------------------------------

def _energy_source(handles, layout: Layout) -> str:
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
    return ("#include <math.h>\nvoid flexform_rhs(const double *restrict x, double *restrict xdot);\n"
            + sums.source()
            + f"void flexform_energy(const double *restrict x, double *restrict out) {{\n"
            f"  double xdot[{n}];\n  flexform_rhs(x, xdot);\n  {body}\n}}\n")


def generate_sources(handles) -> tuple[dict[str, str], Layout]:
    """The C sources of the twin of ``handles`` (a FormationDiagram) and the state layout.

    Raises:
        NotCompilable: the diagram holds systems the twin cannot read (the message names one).
    """
    if handles.diagram is None:
        raise NotCompilable("the FormationDiagram has no built diagram (it was added into a caller's builder)")
    reader = _Reader(handles.diagram, ignore=[handles.lyapunov])
    layout = _layout(handles, reader)
    for leaf in reader.order:
        _check_expressions(leaf)
        leaf.inputs = reader.input_atoms(leaf.system, 0)
    codegen.raise_recursion_limit()
    try:
        rhs = csources.rhs_source(reader.order, layout.num_states)
        energy = _energy_source(handles, layout)
    except codegen.UnsupportedExpression as error:
        raise NotCompilable(str(error)) from None
    return {"rhs.c": rhs, "energy.c": energy}, layout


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
        sources, layout = generate_sources(handles)
        generated = time.perf_counter()
        path, compiled = toolchain.build_library(sources, cache_dir)
        library = CompiledLibrary(path, layout.num_states)
    except (NotCompilable, toolchain.CompilerUnavailable, OSError) as error:
        if not quiet:
            print(f"flexform: running the interpreted diagram (no compiled twin: {error})", file=sys.stderr)
        return None
    done = time.perf_counter()
    diagram, system, state_loggers, dissipation_loggers = twin_diagram(handles, library, layout,
                                                                        log=bool(handles.state_loggers))
    return CompiledFormation(diagram, system, handles, library, state_loggers, dissipation_loggers,
                             cached=not compiled, timings={"generate": generated - start, "compile": done - generated,
                                                           "total": time.perf_counter() - start})
