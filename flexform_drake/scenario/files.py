"""Scenario files: a Scenario as plain, validated YAML (schema in docs/scenarios.md).

A file holds the sections listed in ``SECTIONS`` (one reader and one writer each)::

    name: case2
    method: distance                 # or displacement
    manipulators:                    # the paper's manipulators 1..N, in order
      - kind: fa                     # fa | ap | pa
        base: [0.0, 0.0]             # x_i^base (m)
        beta: 0.0                    # beta_i (rad), optional
        params: {m1: 0.8}            # overrides of the paper's LinkParameters, optional
        q0: [-pi/2, pi/3]            # q_i(0) (rad); numbers may be arithmetic in pi; or auto:
                                     # x_i^end(0) at x*_i (kinematics.start_pose)
        v0: [0.0, 0.0]               # q̇_i(0) (rad/s), optional
    graph:
      edges: [[1, 2], [2, 3]]        # (tail, head), 1-based like the paper; or
      # incidence: [[1, 0], ...]     # the N x |E| incidence matrix B of eq. (9)
    shape:
      x_star: [[0, 0], [2, 0]]       # desired positions (m); or, distance method only,
      # edge_lengths: [2.0, 2.0]     # one length per edge (or one for all)
    gains: {k_s: 0.5, k_d: 0.4}      # one value, or one per edge (k_s) / manipulator (k_d)
    duration: 100.0                  # s
    accuracy: 1.0e-8                 # integrator target accuracy, optional (default: the integrator's)

Loading checks everything: an error is one ValueError line naming the file, the field
path and the bad value, e.g. ``case2.yaml: manipulators[3].params.m1: must be positive,
got -1``. List positions in paths count from 1, like the paper's manipulator numbers.
Unknown keys (typos) and repeated keys are errors, never ignored.

To add a section (e.g. disturbances), add a reader and a writer and list them in ``SECTIONS``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from flexform_drake import checks
from flexform_drake.model import kinematics
from flexform_drake.model.formation import Method
from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
from flexform_drake.scenario.disturbances import FIELDS as DISTURBANCE_FIELDS
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.paper import paper_case, paper_cases
from flexform_drake.scenario.reader import Reader
from flexform_drake.scenario.scenario import Scenario, scenario_differences
from flexform_drake.scenario.yaml_loader import ScenarioFileError, parse_yaml

__all__ = ["PAPER_METHODS", "SECTIONS", "ScenarioFileError", "dumps_scenario", "load_scenario", "loads_scenario",
           "paper_scenarios", "save_scenario", "scenario_differences", "scenario_from_dict", "scenario_to_dict",
           "write_paper_scenarios"]

PARAMETER_NAMES = tuple(f.name for f in dataclasses.fields(LinkParameters))
MANIPULATOR_KEYS = ("kind", "base", "beta", "params", "q0", "v0")
MANIPULATOR_REQUIRED = ("kind", "base", "q0")
AUTO = "auto"  # q0: auto
_AUTO_Q0 = "_auto_q0"  # the manipulators whose q0 is auto, while the sections are read
_DEFAULTS = LinkParameters()


_show = checks.show  # bounded repr for messages


# Section readers: reader(r, value, fields) adds Scenario keyword arguments to ``fields``.
# They run in SECTIONS order, so later sections can use earlier ones (graph needs N).


def _read_name(r: Reader, value, fields: dict) -> None:
    fields["name"] = r.text("name", value).strip()


def _read_method(r: Reader, value, fields: dict) -> None:
    fields["method"] = r.checked("", lambda: Method.parse(r.text("method", value)))


def _read_manipulator(r: Reader, path: str, value) -> Manipulator:
    m = r.mapping(path, value, MANIPULATOR_KEYS, MANIPULATOR_REQUIRED)
    kind = r.checked(path, lambda: Kind.parse(r.text(f"{path}.kind", m["kind"])))
    base = r.numbers(f"{path}.base", m["base"], 2, "numbers [x, y]")
    beta = r.number(f"{path}.beta", m.get("beta", 0.0))
    overrides = r.mapping(f"{path}.params", {} if m.get("params") is None else m["params"], PARAMETER_NAMES)
    overrides = {k: r.number(f"{path}.params.{k}", v) for k, v in overrides.items()}
    params = r.checked(f"{path}.params", lambda: LinkParameters(**overrides))
    q0 = [0.0, 0.0] if m["q0"] == AUTO else r.numbers(f"{path}.q0", m["q0"], 2, "joint angles [q1, q2]")
    v0 = r.numbers(f"{path}.v0", m.get("v0", [0.0, 0.0]), 2, "joint velocities [v1, v2]")
    return r.checked(path, lambda: Manipulator(kind=kind, base=base, beta=beta, params=params, q0=q0, v0=v0))


def _read_manipulators(r: Reader, value, fields: dict) -> None:
    items = r.sequence("manipulators", value, "manipulators")
    if len(items) < 2:
        raise r.error("manipulators", f"a formation needs at least two manipulators, got {len(items) or 'none'}")
    fields["manipulators"] = tuple(_read_manipulator(r, f"manipulators[{k + 1}]", m) for k, m in enumerate(items))
    fields[_AUTO_Q0] = tuple(k for k, m in enumerate(items) if isinstance(m, dict) and m.get("q0") == AUTO)


def _start_poses(r: Reader, scenario: Scenario, auto: tuple[int, ...]) -> Scenario:
    """``scenario`` with the arms of ``auto`` started at x_i^end(0) = x*_i (``kinematics.start_pose``)."""
    if not auto:
        return scenario
    arms = list(scenario.manipulators)
    for k in auto:
        point = scenario.x_star[k]
        try:
            q0 = kinematics.start_pose(arms[k], point)
        except ValueError as exc:
            raise r.error(f"manipulators[{k + 1}].q0", f"auto: manipulator {k + 1} cannot reach its desired position "
                                                       f"x*_{k + 1}: {str(exc).removeprefix('point: ')}") from None
        arms[k] = arms[k].replace(q0=q0)
    return scenario.replace(manipulators=tuple(arms))


def _read_graph(r: Reader, value, fields: dict) -> None:
    n = len(fields["manipulators"])
    g = r.mapping("graph", value, ("edges", "incidence"))
    if ("edges" in g) == ("incidence" in g):
        raise r.error("graph", "give exactly one of 'edges' (1-based pairs) or 'incidence' (N x |E| matrix)")
    if "incidence" in g:
        B = r.matrix("graph.incidence", g["incidence"], None, "rows of the incidence matrix")
        if len(B) != n:
            raise r.error("graph.incidence", f"has {len(B)} rows but there are {n} manipulators")
        if len({len(row) for row in B}) != 1:
            raise r.error("graph.incidence", f"rows have different lengths {[len(row) for row in B]}")
        fields["graph"] = r.checked("graph.incidence", lambda: FormationGraph.from_incidence(B),
                                    {"B": "graph.incidence", "edges": "graph.incidence"})
        return
    edges = []
    for k, edge in enumerate(r.sequence("graph.edges", g["edges"], "[tail, head] pairs")):
        path = f"graph.edges[{k + 1}]"
        pair = r.sequence(path, edge, "two manipulator numbers [tail, head]")
        if len(pair) != 2:
            raise r.error(path, f"expected two manipulator numbers [tail, head], got {_show(edge)}")
        tail, head = (r.integer(path, v) for v in pair)
        for v in (tail, head):
            if not 1 <= v <= n:
                raise r.error(path, f"manipulator {v} does not exist (numbers run from 1 to {n}), got {_show(edge)}")
        edges.append((tail - 1, head - 1))
    fields["graph"] = r.checked("graph.edges", lambda: FormationGraph(n, edges), {"edges": "graph.edges"})


def _read_shape(r: Reader, value, fields: dict) -> None:
    n, num_edges = len(fields["manipulators"]), fields["graph"].num_edges
    s = r.mapping("shape", value, ("x_star", "edge_lengths"))
    if ("x_star" in s) == ("edge_lengths" in s):
        raise r.error("shape", "give exactly one of 'x_star' (positions) or 'edge_lengths'")
    if "x_star" in s:
        rows = r.matrix("shape.x_star", s["x_star"], 2, "positions [x, y]")
        if len(rows) != n:
            raise r.error("shape.x_star", f"expected {n} positions [x, y] (one per manipulator), got {len(rows)}")
        fields["x_star"] = np.array(rows)
    else:
        lengths = r.number_or_numbers("shape.edge_lengths", s["edge_lengths"])
        if isinstance(lengths, list) and len(lengths) != num_edges:
            raise r.error("shape.edge_lengths", f"expected 1 or {num_edges} lengths (one per edge), got {len(lengths)}")
        fields["edge_lengths"] = lengths


def _read_gains(r: Reader, value, fields: dict) -> None:
    g = r.mapping("gains", value, ("k_s", "k_d"))
    for key in ("k_s", "k_d"):
        if key in g:
            fields[key] = r.number_or_numbers(f"gains.{key}", g[key])


def _read_duration(r: Reader, value, fields: dict) -> None:
    fields["duration"] = r.check(lambda p, v: checks.duration(v, p), "duration", r.arithmetic("duration", value))


def _read_accuracy(r: Reader, value, fields: dict) -> None:
    fields["accuracy"] = r.check(lambda p, v: checks.accuracy(v, p), "accuracy", r.arithmetic("accuracy", value))


# Section writers: writer(scenario) -> the section's plain value (None: leave the section out).


def _write_manipulator(m: Manipulator) -> dict:
    overrides = {name: float(getattr(m.params, name)) for name in PARAMETER_NAMES
                 if getattr(m.params, name) != getattr(_DEFAULTS, name)}
    out = {"kind": m.kind.value, "base": _floats(m.base), "beta": float(m.beta)}
    if overrides:
        out["params"] = overrides
    out.update(q0=_floats(m.q0), v0=_floats(m.v0))
    return out


def _write_shape(s: Scenario) -> dict:
    if s.edge_lengths is not None:
        return {"edge_lengths": _one_or_all(s.edge_lengths)}
    return {"x_star": [_floats(row) for row in s.x_star]}


def _floats(a) -> list[float]:
    return [float(v) for v in np.asarray(a).reshape(-1)]


def _one_or_all(a) -> float | list[float]:
    a = np.asarray(a, dtype=float).reshape(-1)
    return float(a[0]) if np.all(a == a[0]) else _floats(a)


@dataclasses.dataclass(frozen=True)
class Section:
    """One top-level key of a scenario file: how to read it and how to write it."""

    read: Callable
    write: Callable
    required: bool = False


def _read_disturbances(r, value, fields) -> None:
    if value is None:
        return
    r.mapping("disturbances", value, tuple(DISTURBANCE_FIELDS))
    fields["disturbances"] = r.checked("disturbances", lambda: Disturbances.from_dict(value, where=""))


SECTIONS: dict[str, Section] = {
    "name": Section(_read_name, lambda s: s.name),
    "method": Section(_read_method, lambda s: s.method.value),
    "manipulators": Section(_read_manipulators, lambda s: [_write_manipulator(m) for m in s.manipulators], True),
    "graph": Section(_read_graph, lambda s: {"edges": [[i + 1, j + 1] for i, j in s.graph.edges]}, True),
    "shape": Section(_read_shape, _write_shape, True),
    "gains": Section(_read_gains, lambda s: {"k_s": _one_or_all(s.k_s), "k_d": _one_or_all(s.k_d)}),
    "duration": Section(_read_duration, lambda s: float(s.duration)),
    "accuracy": Section(_read_accuracy, lambda s: None if s.accuracy is None else float(s.accuracy)),
    "disturbances": Section(_read_disturbances,
                            lambda s: None if s.disturbances is None else s.disturbances.to_dict()),
}
# Scenario's own messages name its fields; in a file they live at these paths.
_SCENARIO_PATHS = {"x_star": "shape.x_star", "edge_lengths": "shape.edge_lengths",
                   "k_s": "gains.k_s", "k_d": "gains.k_d"}


# ---------------------------------------------------------------------------------------------
# Public API.


def scenario_from_dict(data, source: str = "<scenario>", default_name: str = "scenario") -> Scenario:
    """A validated Scenario from the plain data of a scenario file (what ``yaml.safe_load`` gives).

    Raises:
        ScenarioFileError (a ValueError): one line ``<source>: <field path>: <problem>``.
    """
    r = Reader(source)
    required = tuple(k for k, s in SECTIONS.items() if s.required)
    if data is None:
        raise r.error("", f"is empty; expected a mapping with {', '.join(required)}")
    data = r.mapping("", data, tuple(SECTIONS), required)
    fields = {"name": default_name}
    for key, section in SECTIONS.items():
        if key in data:
            section.read(r, data[key], fields)
    auto = fields.pop(_AUTO_Q0, ())
    return _start_poses(r, r.checked("", lambda: Scenario(**fields), _SCENARIO_PATHS), auto)


def loads_scenario(text: str, source: str = "<text>", default_name: str = "scenario") -> Scenario:
    """A Scenario from YAML text (e.g. a notebook cell); errors name ``source``."""
    checks.instance("text", text, str, "YAML text (a str)")
    return scenario_from_dict(parse_yaml(text, source), source, default_name)


def load_scenario(path: str | Path) -> Scenario:
    """Reads and validates a scenario YAML file. The name defaults to the file's stem.

    Raises:
        ScenarioFileError (a ValueError): one line naming the file, the field path and the bad value.
    """
    path = _path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioFileError(f"{path}: no such scenario file") from None
    except IsADirectoryError:
        raise ScenarioFileError(f"{path}: is a directory, expected a scenario YAML file") from None
    except UnicodeDecodeError as exc:
        raise ScenarioFileError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioFileError(f"{path}: cannot read ({exc.strerror})") from None
    return loads_scenario(text, str(path), default_name=path.stem)


def _path(path) -> Path:
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise checks.CheckTypeError(f"path: expected a file path, got {checks.show(path)}")
    return Path(path)


def scenario_to_dict(scenario: Scenario) -> dict:
    """Plain data (str, float, int, lists, dicts) that ``scenario_from_dict`` turns back into ``scenario``."""
    out = {}
    for key, section in SECTIONS.items():
        value = section.write(scenario)
        if value is not None:
            out[key] = value
    return out


def dumps_scenario(scenario: Scenario, header: str | None = None) -> str:
    """The YAML text of ``scenario``; ``header`` lines become leading comments."""
    text = yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False, default_flow_style=None, width=100)
    comment = "".join(f"# {line}\n".replace("# \n", "#\n") for line in (header or "").splitlines())
    return comment + text


def save_scenario(scenario: Scenario, path: str | Path, header: str | None = None) -> Path:
    """Writes ``scenario`` as YAML; ``load_scenario(path)`` gives back an equal Scenario."""
    checks.instance("scenario", scenario, Scenario, "a Scenario")
    path = _path(path)
    path.write_text(dumps_scenario(scenario, header), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------------------
# The paper's cases as files (diagrams/).

PAPER_METHODS = ("distance", "displacement")


def paper_scenarios() -> dict[str, Scenario]:
    """Every built-in paper scenario by file stem: case1..case4 and case1-displacement..case4-displacement."""
    out = {}
    for method in PAPER_METHODS:
        for case in paper_cases():
            scenario = paper_case(case, method)
            out[scenario.name] = scenario
    return out


def write_paper_scenarios(directory: str | Path) -> list[Path]:
    """(Re)writes ``<directory>/<name>.yaml`` for every paper scenario; returns the paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, scenario in paper_scenarios().items():
        header = (f"Paper Section 4, {name} (generated from flexform_drake.scenario.paper.paper_case;\n"
                  "regenerate with `python diagrams/regenerate.py`). Schema: docs/scenarios.md")
        paths.append(save_scenario(scenario, directory / f"{name}.yaml", header))
    return paths
