"""What a built formation diagram feeds into its plants from outside the paper's closed loop.

The paper's loop (Theorem 3.1) drives each plant by its own controller (through a torque limit,
if one is wired) and by nothing else. A user's diagram may add to it: a torque on a plant's
``external_torque`` input, or a system inserted between controller_i and manipulator_i (a push
added by an Adder, a filter). Then eq. (31) need not hold. A wired external torque is a
disturbance: the monitor only reports by default. An inserted system may be part of the
controller under test, so the monitor still stops by default; its stop message names both.
"""

from __future__ import annotations

from flexform_drake.systems.plant import EXTERNAL_TORQUE


def outside_loop_inputs(handles) -> tuple[str, ...]:
    """'<plant>.<port>' for each plant input fed from outside the paper's loop (empty: the loop as
    the paper has it). ``handles``: a FormationDiagram with a built diagram (else empty), or its
    compiled twin (read through the diagram it was compiled from)."""
    handles = getattr(handles, "source", handles)
    diagram = getattr(handles, "diagram", None)
    plants = getattr(handles, "plants", None)
    if diagram is None or not plants:
        return ()
    feeds = {(id(system), int(port)): source for (system, port), source in diagram.connection_map().items()}
    loop = {id(c) for c in getattr(handles, "controllers", ())} | {id(s) for s in getattr(handles, "saturations", ())}
    found = []
    for plant in plants:
        external = plant.GetInputPort(EXTERNAL_TORQUE) if plant.HasInputPort(EXTERNAL_TORQUE) else None
        if external is not None and (id(plant), int(external.get_index())) in feeds:
            found.append(f"{plant.get_name()}.{EXTERNAL_TORQUE}")
        actuation = plant.GetInputPort("actuation")
        source = feeds.get((id(plant), int(actuation.get_index())))
        if source is not None and id(source[0]) not in loop:
            found.append(f"{plant.get_name()}.actuation (from {source[0].get_name()})")
    return tuple(found)


def external_torques_wired(handles) -> tuple[str, ...]:
    """The entries of ``outside_loop_inputs`` that are a plant's connected ``external_torque``."""
    return tuple(name for name in outside_loop_inputs(handles) if name.endswith(f".{EXTERNAL_TORQUE}"))
