"""The systems the compiled twin keeps as they are (cameras with noise, sampling or delay; sinks).

Systems directly in the root diagram that are neither symbolic leaves nor convertible by Drake's
symbolic scalar conversion are *kept*: copied into the twin's Diagram (Drake's ``Clone``) and wired
to it as they were, or, a sink that cannot be copied, run beside it through a ``SinkRelay``.
``kept_systems`` makes the copies and says where each of their inputs comes from.
"""

from __future__ import annotations

import dataclasses

from flexform_drake.sim.reading import NotCompilable, Reader, describe
from flexform_drake.sim.relay import SinkRelay
from flexform_drake.sim.signals import FromKept, FromTwin, FromTwinU


@dataclasses.dataclass
class Kept:
    """A system of the root diagram the twin keeps as it is: a copy of it (``clone``) and its wiring.

    ``inputs``: per input port, a ``signals.KeptInput`` (``FromTwin``, ``FromKept``, ``FromTwinU``),
    or None if unconnected.
    """

    original: object
    clone: object
    inputs: list


def kept_systems(reader: Reader) -> list[Kept]:
    """Copies of the kept systems (Drake's ``Clone``: scalar conversion) and where their inputs come from."""
    _keep_what_kept_systems_read(reader)
    kept = []
    for system in reader.kept:
        name = describe(system)
        if system.CreateDefaultContext().num_continuous_states():
            raise NotCompilable(f"{name} is not a symbolic system and has continuous state")
        try:
            clone = system.Clone()
        except (RuntimeError, TypeError, ValueError):
            clone = None
        if clone is None:
            clone = _relay(reader, system, name)
        clone.set_name(system.get_name())
        kept.append(Kept(system, clone, []))
    for k in kept:
        for port in range(k.original.num_input_ports()):
            source = reader.source_of(k.original, port)
            if source is None:
                k.inputs.append(None)
            elif _reads_twin_U(reader, source):
                k.inputs.append(FromTwinU())
            elif reader.is_kept(source[0]):
                k.inputs.append(FromKept(next(i for i, o in enumerate(kept) if o.original is source[0]), source[1]))
            else:
                k.inputs.append(FromTwin(tuple(reader.output_atoms(*source))))
    return kept


def _reads_twin_U(reader: Reader, source) -> bool:
    """Whether ``source`` (system, output port) is the left-out Lyapunov function's U, which the
    twin computes itself (its ``U`` output, eq. (29) in C)."""
    system, port = source
    return reader.is_ignored(system) and system.get_output_port(port).get_name() == "U"


def _keep_what_kept_systems_read(reader: Reader) -> None:
    """A system the twin leaves out (the Lyapunov function) is kept (copied) when a kept system
    reads an output of it that the twin does not provide (U it does: ``_reads_twin_U``)."""
    k = 0
    while k < len(reader.kept):
        system = reader.kept[k]
        for port in range(system.num_input_ports()):
            source = reader.source_of(system, port)
            if (source is not None and reader.is_ignored(source[0]) and not _reads_twin_U(reader, source)
                    and not reader.is_kept(source[0])):
                reader.kept.append(source[0])
        k += 1


def _relay(reader: Reader, system, name: str) -> SinkRelay:
    """A SinkRelay for ``system``, which cannot be copied: it must only read the loop."""
    if reader.feeds_anything(system):
        raise NotCompilable(f"{name} cannot be copied into the twin (it does not support scalar conversion) and "
                            "its outputs feed other systems: only a sink (nothing connected to its outputs) runs "
                            "beside the twin uncopied")
    try:
        return SinkRelay(system)
    except ValueError as error:
        raise NotCompilable(f"{name} cannot be copied into the twin (no scalar conversion) nor run beside it: "
                            f"{error}") from None
