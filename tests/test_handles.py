"""The handles' interface (FormationHandles), the twin's wiring records and the one module of names."""

import numpy as np
import pytest

from flexform_drake import names
from flexform_drake.sim import compile as twin_module
from flexform_drake.sim.diagram import FormationDiagram, build_formation_diagram
from flexform_drake.sim.handles import FormationHandles, LogSource
from flexform_drake.sim.kept import kept_systems
from flexform_drake.sim.reading import Reader
from flexform_drake.sim.signals import Constant, ExternalInput, FromKept, FromTwin, FromTwinU, LeafOutput
from flexform_drake.sim.twin import CompiledFormation


def test_the_diagram_and_its_twin_both_provide_formation_handles(case2):
    handles = build_formation_diagram(case2)
    twin = twin_module.compile_formation(handles)
    assert isinstance(handles, FormationDiagram) and isinstance(twin, CompiledFormation)
    for h in (handles, twin):
        assert isinstance(h, FormationHandles)
        assert all(isinstance(logger, LogSource) for logger in (*h.state_loggers, *h.dissipation_loggers))
    assert twin.state_layout == handles.state_layout


def test_something_without_the_members_is_not_formation_handles(case2):
    assert not isinstance(case2, FormationHandles)
    with pytest.raises(twin_module.NotCompilable, match="expected a FormationDiagram"):
        twin_module.generate_sources(case2)


def test_every_leaf_input_is_a_signal_record(case2):
    handles = build_formation_diagram(case2, disturbances={"camera_rate": 50.0})
    reader = Reader(handles.diagram, ignore=[handles.lyapunov])
    kept = kept_systems(reader)
    for leaf in reader.order:
        for k in range(leaf.system.num_input_ports()):
            signals = reader.input_atoms(leaf.system, k)
            assert signals and all(isinstance(s, (LeafOutput, Constant, ExternalInput)) for s in signals)
    assert any(isinstance(s, ExternalInput) for leaf in reader.order for k in range(leaf.system.num_input_ports())
               for s in reader.input_atoms(leaf.system, k))  # the neighbours read the cameras
    assert kept and all(isinstance(i, (FromTwin, FromKept, FromTwinU)) for k in kept for i in k.inputs if i is not None)


def test_names_are_the_papers_one_based_ones_everywhere(case2):
    handles = build_formation_diagram(case2, disturbances={"camera_rate": 50.0, "torque_limit": 2.0})
    twin = twin_module.compile_formation(handles)
    n = case2.num_manipulators
    assert [p.get_name() for p in handles.plants] == [names.plant_name(i) for i in range(n)] == \
        [f"manipulator_{i}" for i in range(1, n + 1)]
    assert [c.get_name() for c in handles.controllers] == [names.controller_name(i) for i in range(n)]
    assert [c.get_name() for c in handles.cameras] == [names.camera_name(j) for j in range(n)]
    assert [s.get_name() for s in handles.saturations] == [names.saturation_name(i) for i in range(n)]
    assert handles.lyapunov.get_name() == names.LYAPUNOV
    for logs in ((handles.state_loggers, twin.state_loggers), (handles.dissipation_loggers, twin.dissipation_loggers)):
        assert [lg.get_name() for lg in logs[0]] == [lg.get_name() for lg in logs[1]]
    assert [lg.get_name() for lg in twin.state_loggers] == [names.state_logger_name(i) for i in range(n)]
    for i in range(n):
        assert handles.lyapunov.GetInputPort(names.state_port_name(i)).size() == 4
        assert twin.system.GetOutputPort(names.state_port_name(i)).size() == 4
        assert twin.system.GetOutputPort(names.dissipation_port_name(i)).size() == 1
        for j in case2.graph.neighbours(i):
            assert handles.controllers[i].GetInputPort(names.neighbour_port_name(j)).size() == 4
    np.testing.assert_array_equal(twin.initial_state(), handles.initial_state(
        np.zeros(handles.diagram.CreateDefaultContext().num_continuous_states()), handles.state_layout))
