"""The compiled twin of a formation diagram: one C function ẋ = f(x), run as one Drake LeafSystem.

The block diagram stays the model (one plant and one controller per arm, wired along the graph);
the twin is how it is simulated fast. ``compile_formation`` reads a built FormationDiagram:

- the **wiring** from the Diagram itself: ``connection_map``, exported-port locators, through
  Multiplexer / Demultiplexer / PassThrough / ConstantVectorSource, down to the leaves;
- the **equations** from the SymbolicVectorSystem leaves' own expressions (``LeafExpressions``
  kept beside each leaf in ``systems/symbolic.py``), never re-derived;
- the **state layout** from the Diagram's structure (each leaf's slice of the continuous state).

``reading.py`` reads the Diagram, ``kept.py`` copies the systems kept as they are. The C is
written by ``codegen.py`` (expressions to kernels: each distinct subexpression once, leaves with
the same expressions share one kernel) and
``csources.py`` (one function ``flexform_rhs(x, xdot)`` over that layout from a table of kernel
calls); ``energy_source.py`` adds ``flexform_energy``: U of eq. (29), its exact rate
U̇ = ∂U/∂x · f(x) and the ideal rate of eq. (31), one kernel per kind of arm and of edge.
``toolchain.py`` compiles it with the system C compiler and caches the library under a key of
what the source is a function of (``fingerprint.py``), so a cached twin is found without writing
its source; ``twin.py`` wraps it in a Diagram with the same state layout, loggers and ``U`` output
that ``simulate()`` reads.

Other leaves whose equations Drake's symbolic scalar conversion gives (torque saturations, the
reference Python plants and controllers) are compiled from those expressions. Systems directly
in the root diagram that are neither (cameras with noise, sampling or delay) are *kept*: copied
(Drake's ``Clone``) into the twin's Diagram and wired to it as they were, starting from the
state the interpreted diagram gives them (``FormationDiagram.set_subsystem_initial_state``).

Fallback: with no compiler, a failed compilation, or a diagram holding a system the twin can
neither read nor keep (continuous state without symbolic support, e.g. a user's own plain
LeafSystem controller; no scalar conversion to clone it while it feeds the loop: a sink that only
reads the loop runs beside the twin, ``relay.py``), ``compile_formation`` warns
(``TwinFallbackWarning``, one line saying why) and returns None; the caller runs the diagram.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

from pydrake.systems.framework import DiagramBuilder

from flexform_drake import checks
from flexform_drake.sim import codegen, csources, fingerprint, integrator_c, toolchain
from flexform_drake.sim.diagram import FormationDiagram
from flexform_drake.sim.energy_source import energy_source
from flexform_drake.sim.kept import Kept, kept_systems
from flexform_drake.sim.reading import NotCompilable, Reader, check_expressions, layout_of
from flexform_drake.sim.signals import Constant, ExternalInput, FromTwin, LeafOutput
from flexform_drake.sim.twin import CompiledFormation, CompiledLibrary, Layout, TwinParts, Wiring
from flexform_drake.warning_categories import TwinFallbackWarning

__all__ = ["NotCompilable", "compile_formation", "compile_parts", "generate_sources", "start_shared"]

# --- C sources --------------------------------------------------------------------------------------


def _wiring(reader: Reader, kept: list[Kept], index: dict) -> Wiring:
    """The twin's ports towards the kept systems, with the inputs each output depends on."""
    block = {}
    for p, e in enumerate(reader.external):
        block.update({k: p for k in range(e.first, e.first + e.size)})
    depends = {}

    def leaf_depends(leaf) -> set:
        if id(leaf) not in depends:
            depends[id(leaf)] = set()
            if csources.leaf_feedthrough(leaf.expressions):
                depends[id(leaf)] = set().union(*(atom_depends(a) for a in leaf.inputs))
        return depends[id(leaf)]

    def atom_depends(signal) -> set:
        if isinstance(signal, LeafOutput):
            return leaf_depends(signal.leaf)
        return {block[signal.index]} if isinstance(signal, ExternalInput) else set()

    def row(signal):
        if isinstance(signal, LeafOutput):
            return index[id(signal.leaf)] + signal.index
        return index["e"] + signal.index if isinstance(signal, ExternalInput) else None

    wiring = Wiring(kept=kept, signal_size=index["size"])
    for e in reader.external:
        wiring.inputs.append((f"from_{e.system.get_name()}_{e.system.get_output_port(e.port).get_name()}", e.size))
        wiring.input_sources.append((next(i for i, k in enumerate(kept) if k.original is e.system), e.port))
    for k in kept:
        for port, source in enumerate(k.inputs):
            if isinstance(source, FromTwin):
                atoms = source.signals
                wiring.outputs.append((f"to_{k.original.get_name()}_{k.original.get_input_port(port).get_name()}",
                                       [row(a) for a in atoms],
                                       [a.value if isinstance(a, Constant) else 0.0 for a in atoms],
                                       sorted(set().union(*(atom_depends(a) for a in atoms)))))
    return wiring


@dataclasses.dataclass
class _Reading:
    """What the twin takes from a FormationDiagram before any C is written."""

    handles: FormationDiagram
    reader: Reader
    layout: Layout
    wiring: Wiring
    key: str

    def sources(self) -> dict[str, str]:
        """The C sources (file name -> text)."""
        return {name: text for name, text, *_ in self.each_source()}

    def each_source(self):
        """The C sources as (file name, text) pairs (and the integrator's flags), each made when asked
        for (the compiler can start on one while the next is written), the quickest to write first."""
        codegen.raise_recursion_limit()
        try:
            yield _integrator_unit()
            yield "energy.c", energy_source(self.handles.scenario, self.handles.frictions, self.layout)
            yield from csources.rhs_units(self.reader.order, self.layout.num_states, self.wiring.external_size)
        except codegen.UnsupportedExpression as error:
            raise NotCompilable(str(error)) from None


def _integrator_unit() -> tuple[str, str, tuple]:
    """The integrator's translation unit (file name, C text, its flags): the same in every twin's library."""
    return "advance.c", integrator_c.advance_source(), integrator_c.CFLAGS


def start_shared(cache_dir=None) -> None:
    """Starts compiling what every twin's library shares (the integrator's unit) into the cache, in the
    background, unless it is cached (``toolchain.start_object``): it compiles while the caller builds
    a diagram, and the twin's library links it."""
    toolchain.start_object(*_integrator_unit(), cache_dir=cache_dir)


def _read(handles, builder=None) -> _Reading:
    if not isinstance(handles, FormationDiagram):
        raise NotCompilable(f"expected a FormationDiagram (from build_formation_diagram), got {type(handles).__name__}")
    root = handles.diagram if handles.diagram is not None else builder
    if root is None:
        raise NotCompilable("the FormationDiagram has no built diagram (it was added into a caller's builder)")
    reader = Reader(root, ignore=[handles.lyapunov])
    kept = kept_systems(reader)
    layout = layout_of(handles, reader)
    for leaf in reader.order:
        check_expressions(leaf)
        leaf.inputs = [a for k in range(leaf.system.num_input_ports()) for a in reader.input_atoms(leaf.system, k)]
    if not reader.order:
        raise NotCompilable("the diagram holds no symbolic systems")
    external = sum(e.size for e in reader.external)
    wiring = _wiring(reader, kept, csources.signal_index(reader.order, external))
    key = fingerprint.twin_key(reader.order, layout.num_states, external,
                               fingerprint.energy_key(handles.scenario, handles.frictions, layout))
    return _Reading(handles, reader, layout, wiring, key)


def generate_sources(handles) -> tuple[dict[str, str], Layout, Wiring]:
    """The C sources of the twin of ``handles`` (a FormationDiagram), its state layout and its wiring
    to the systems it keeps as they are.

    Raises:
        NotCompilable: the diagram holds systems the twin cannot read or keep (the message names one).
    """
    reading = _read(handles)
    return reading.sources(), reading.layout, reading.wiring


def compile_parts(handles: FormationDiagram, *, cache_dir=None, quiet: bool = False,
                  builder: DiagramBuilder | None = None, log: bool | None = None) -> TwinParts | None:
    """What ``compile_formation`` compiles, before any Diagram of the twin is built (``TwinParts``),
    or None after a ``TwinFallbackWarning`` saying why; same arguments.

    ``builder``: for ``handles`` whose diagram is not built yet, the DiagramBuilder they were added
    into (``add_formation``): the twin is read from it (the same systems and connections), so the
    root diagram need not be built for the twin. Messages then name systems without the root
    diagram's name. ``log``: whether the twin logs (default: whether ``handles`` have loggers).
    """
    quiet = checks.flag("quiet", quiet)
    start = time.perf_counter()
    try:
        reading = _read(handles, builder)
        layout, wiring = reading.layout, reading.wiring
        read = time.perf_counter()

        def load(path):
            return CompiledLibrary(path, layout.num_states, wiring.external_size, wiring.signal_size)

        library, _, compiled = toolchain.cached_library(reading.key, reading.each_source, load, cache_dir)
    except (NotCompilable, toolchain.CompilerUnavailable, OSError) as error:
        fall_back(error, quiet)
        return None
    done = time.perf_counter()
    log = bool(handles.state_loggers) if log is None else checks.flag("log", log)
    return TwinParts(handles, library, layout, wiring, log=log, cached=not compiled,
                     timings={"read": read - start, "compile": done - read, "total": done - start}, key=reading.key)


def fall_back(error, quiet: bool = False) -> None:
    """The ``TwinFallbackWarning`` that the interpreted diagram runs instead, saying why (``error``)."""
    if not quiet:
        warnings.warn(f"running the interpreted diagram (no compiled twin: {error})", TwinFallbackWarning,
                      stacklevel=3)


def built_twin(make, quiet: bool = False):
    """``make()``, a twin's Diagram built from ``TwinParts``; None after a ``TwinFallbackWarning``
    when Drake refuses its wiring (the interpreted diagram runs instead)."""
    try:
        return make()
    except RuntimeError as error:
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        fall_back(f"the twin's diagram could not be built: {first}", quiet)
        return None


def compile_formation(handles: FormationDiagram, *, cache_dir=None, quiet: bool = False) -> CompiledFormation | None:
    """The compiled twin of ``handles`` (a built FormationDiagram), or None if it cannot be made.

    Args:
        handles: what ``build_formation_diagram`` returned (with a built diagram).
        cache_dir: where compiled libraries are cached (default: $FLEXFORM_CACHE_DIR, else the
            user cache directory). A twin compiled before (same structure and parameters) is
            loaded without writing its C sources; one that does not load is rebuilt.
        quiet: no warning when falling back.

    Returns:
        CompiledFormation, or None (after a ``TwinFallbackWarning`` saying why) when the diagram
        holds systems the twin cannot read or no C compiler works: run ``handles.diagram`` instead.
    """
    start = time.perf_counter()
    parts = compile_parts(handles, cache_dir=cache_dir, quiet=quiet)
    twin = None if parts is None else built_twin(parts.continuous, quiet)
    if twin is not None:
        twin.timings["total"] = time.perf_counter() - start  # its Diagram included
    return twin
