"""flexform-drake: distributed end-effector formation control of mixed fully- and under-actuated
flexible-joint manipulators (Peng, Jayawardhana and Xin), on Drake's systems framework.

The public API, for notebooks and scripts::

    import flexform_drake as ff

    scenario = ff.paper_case(2)                  # or ff.load_scenario("my_team.yaml")
    handles = ff.build_formation_diagram(scenario)   # or ff.add_formation(builder, scenario)
    result = ff.simulate(scenario)
    shapes = ff.solve_reachable(scenario)       # sampled; ff.certify(scenario) proves it

The package is layered; arrows point down only:

- ``model``     pure equations for float, AutoDiff and symbolic scalars (parameters, kinematics,
                dynamics, formation potential, graph);
- ``systems``   Drake LeafSystems and small Diagrams (plant, controller, symbolic fast path,
                Lyapunov function and monitor, camera);
- ``scenario``  plain data with validation (Scenario, the paper's cases, generated teams,
                disturbances, YAML files);
- ``sim``       the diagram factory and the simulation;
- ``analysis``  the set S_W of desired and reachable shapes, local stability;
- ``sweep``     Monte Carlo sweeps on Dask;
- ``viz``       figures, formation drawings, Meshcat animation, Graphviz views;
- ``cli``       the ``flexform`` command;
- ``testing``   assertions on runs and the pytest plugin (fixtures paper_case, formation_run, ...).

Names are imported on first use, so ``import flexform_drake`` itself does not load Drake.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("flexform-drake")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

# public name -> module that defines it
_EXPORTS = {
    "Scenario": "flexform_drake.scenario.scenario",
    "paper_case": "flexform_drake.scenario.paper",
    "paper_cases": "flexform_drake.scenario.paper",
    "load_scenario": "flexform_drake.scenario.files",
    "save_scenario": "flexform_drake.scenario.files",
    "triangulated_strip": "flexform_drake.scenario.teams",
    "Disturbances": "flexform_drake.scenario.disturbances",
    "Kind": "flexform_drake.model.parameters",
    "LinkParameters": "flexform_drake.model.parameters",
    "Manipulator": "flexform_drake.model.parameters",
    "Method": "flexform_drake.model.formation",
    "inverse_kinematics": "flexform_drake.model.kinematics",
    "FormationGraph": "flexform_drake.model.graph",
    "add_formation": "flexform_drake.sim.diagram",
    "build_formation_diagram": "flexform_drake.sim.diagram",
    "simulate": "flexform_drake.sim.simulation",
    "attach_monitor": "flexform_drake.sim.monitoring",
    "collect_result": "flexform_drake.sim.simulation",
    "MonitorOptions": "flexform_drake.sim.monitoring",
    "SimulationResult": "flexform_drake.sim.result",
    "MonitorVerdict": "flexform_drake.systems.lyapunov",
    "compile_formation": "flexform_drake.sim.compile",
    "solve_reachable": "flexform_drake.analysis.reachable",
    "Tolerances": "flexform_drake.analysis.results",
    "certify": "flexform_drake.analysis.pose",
    "FormationVisualizer": "flexform_drake.viz.visualizer",
    "make_figures": "flexform_drake.viz.figures",
    "save_animation": "flexform_drake.viz.animation",
    "formation_graphviz": "flexform_drake.viz.graphviz",
    "add_formation_geometry": "flexform_drake.viz.scene_geometry",
    "FlexformWarning": "flexform_drake.warning_categories",
    "TwinFallbackWarning": "flexform_drake.warning_categories",
    "TwinCacheWarning": "flexform_drake.warning_categories",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'flexform_drake' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
