"""The compiled twin recalled from the scenario alone, without building the interpreted diagram.

A twin whose library is cached needs nothing from the interpreted diagram but what its cache key
already fixes: the library, the state layout and the size of the signal buffer. When the twin is
first made, ``remember`` stores these in a small JSON file beside the library, under a key of
what the diagram built by ``build_formation_diagram`` is a function of (``scenario_key``): every
field of the scenario except its initial state (q(0), q̇(0)), duration, accuracy and name, the
build arguments, the disturbances wired, and every source file of the package with Drake's
version. ``recall`` then makes the same twin from that file: same library, layout and wiring.

It applies only where the key is exact: the default factory with no build arguments other than
``RECALLABLE_ARGUMENTS``, disturbances without cameras, and a twin that keeps no system outside
it (``remember`` stores nothing otherwise). A file that is missing, unreadable, stored under
another key or altered, or a library that is not in the cache or does not load, is a miss: the
caller builds the diagram as usual and ``remember`` writes the file again.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
import pathlib
import tempfile
import time

import numpy as np

from flexform_drake.model.graph import FormationGraph
from flexform_drake.model.parameters import Manipulator
from flexform_drake.model.state import StateLayout
from flexform_drake.scenario.disturbances import Disturbances
from flexform_drake.scenario.scenario import Scenario
from flexform_drake.sim import fingerprint, toolchain
from flexform_drake.sim.diagram import arm_initial_state, wired_disturbances
from flexform_drake.sim.twin import CompiledFormation, CompiledLibrary, Layout, TwinParts, Wiring

__all__ = ["RECALLABLE_ARGUMENTS", "ScenarioSource", "recall", "remember", "scenario_key"]

# Build arguments of ``build_formation_diagram`` that the scenario key covers.
RECALLABLE_ARGUMENTS = ("implementation", "disturbances")
# Fields that do not enter the diagram's equations, layout or wiring (the initial state only sets
# the plants' default state, which the twin overwrites).
_NOT_KEYED = {Scenario: ("duration", "accuracy", "name"), Manipulator: ("q0", "v0")}
_FORMAT = 1


class _NotKeyable(Exception):
    """A value the scenario key cannot describe exactly."""


_SCALARS = (type(None), bool, int, str, float, np.floating, enum.Enum)
# Texts of frozen dataclasses whose fields are all scalars (e.g. LinkParameters, shared by many arms):
# id -> (the instance, kept alive so that no id is reused; its text). Such an instance cannot change.
_FROZEN_TEXTS: dict[int, tuple] = {}
_FROZEN_TEXTS_SIZE = 4096
_FIELDS: dict[type, tuple[str, ...]] = {}


def _fields(cls) -> tuple[str, ...]:
    """The names of ``cls``'s dataclass fields that the key covers (all but ``_NOT_KEYED``)."""
    names = _FIELDS.get(cls)
    if names is None:
        skip = _NOT_KEYED.get(cls, ())
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls) if f.name not in skip)
    return names


def _describe(value) -> str:
    """An exact text of ``value``: equal texts for equal values, field by field."""
    if value is None or isinstance(value, (bool, int, str)):
        return f"{type(value).__name__}:{value!r}"
    if isinstance(value, (float, np.floating)):
        return f"{type(value).__name__}:{float(value).hex()}"
    if isinstance(value, enum.Enum):
        return f"{type(value).__name__}.{value.name}"
    if isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        if array.dtype == object:
            raise _NotKeyable(f"an object array {array.shape}")
        return f"array:{array.dtype.str}:{array.shape}:{array.tobytes().hex()}"
    if isinstance(value, (tuple, list)):
        return f"{type(value).__name__}(" + ",".join(_describe(v) for v in value) + ")"
    if isinstance(value, FormationGraph):  # the edges as one integer array (exact, and quick for many)
        return f"graph:{value.num_nodes}:{_describe(np.array(value.edges, dtype=np.int64).reshape(-1, 2))}"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        hit = _FROZEN_TEXTS.get(id(value))
        if hit is not None and hit[0] is value:
            return hit[1]
        names = _fields(type(value))
        values = [getattr(value, name) for name in names]
        text = f"{type(value).__name__}(" + ",".join(f"{n}={_describe(v)}" for n, v in zip(names, values)) + ")"
        if type(value).__dataclass_params__.frozen and all(isinstance(v, _SCALARS) for v in values):
            if len(_FROZEN_TEXTS) >= _FROZEN_TEXTS_SIZE:
                _FROZEN_TEXTS.clear()
            _FROZEN_TEXTS[id(value)] = (value, text)
        return text
    raise _NotKeyable(type(value).__name__)


def scenario_key(scenario: Scenario, build_kwargs: dict) -> str | None:
    """The key of the twin of ``build_formation_diagram(scenario, **build_kwargs)``, or None when it
    cannot be told from these alone (another build argument; cameras, which the twin keeps outside)."""
    if any(name not in RECALLABLE_ARGUMENTS for name in build_kwargs):
        return None
    try:
        wired = wired_disturbances(scenario, build_kwargs.get("disturbances"))
    except ValueError:
        return None  # the build reports it
    if wired is not None and wired.has_camera:
        return None
    arguments = sorted((name, build_kwargs[name]) for name in build_kwargs if name != "disturbances")
    try:
        text = "\n".join([fingerprint.package_fingerprint(), _describe(scenario), _describe(wired),
                          _describe(tuple(tuple(item) for item in arguments))])
    except _NotKeyable:
        return None
    return hashlib.sha256(text.encode()).hexdigest()


@dataclasses.dataclass
class ScenarioSource:
    """What a recalled twin reads in place of the interpreted FormationDiagram (``CompiledFormation.source``):
    the scenario, the disturbances wired and the diagram's name. It has no diagram, plants or controllers."""

    scenario: Scenario
    disturbances: Disturbances | None
    diagram = None
    plants = ()

    @property
    def diagram_name(self) -> str:
        return self.scenario.name  # as ``FormationDiagram.build`` names the diagram

    @property
    def frictions(self) -> tuple:
        """Per manipulator, the wired disturbances' joint friction (as the factory gives the plants)."""
        friction = self.disturbances.friction if self.disturbances is not None else None
        return (friction,) * self.scenario.num_manipulators

    def initial_state(self, x: np.ndarray, layout: StateLayout) -> np.ndarray:
        """``x`` with every arm's q(0), q̇(0) written in (as ``FormationDiagram.initial_state``)."""
        return arm_initial_state(self.scenario, x, layout)


def _path(key: str, cache_dir=None) -> pathlib.Path:
    return toolchain.cache_directory(cache_dir) / f"flexform-scenario-{key[:32]}.json"


def _checksum(record: dict) -> str:
    body = {name: value for name, value in record.items() if name != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _read(key: str, cache_dir=None) -> dict | None:
    try:
        record = json.loads(_path(key, cache_dir).read_text())
    except (OSError, ValueError):
        return None
    if (not isinstance(record, dict) or record.get("format") != _FORMAT or record.get("scenario_key") != key
            or record.get("checksum") != _checksum(record)):
        return None
    return record


def remember(key: str, twin, cache_dir=None) -> bool:
    """Stores beside ``twin``'s library what ``recall`` needs to make it again under ``key``; True if
    stored. Nothing is stored for a twin that keeps systems outside it, or without a library key."""
    wiring = getattr(getattr(twin, "system", None), "wiring", None)
    if not isinstance(twin, CompiledFormation) or not twin.key or wiring is None:
        return False
    if wiring.kept or wiring.inputs or wiring.outputs:
        return False
    layout = twin.system.layout
    default = np.array(layout.default_state) if layout.default_state else np.zeros(layout.num_states)
    default[layout.state_slices.state_indices] = 0.0  # the arms' part is the scenario's q(0), q̇(0)
    record = {"format": _FORMAT, "scenario_key": key, "twin_key": twin.key, "num_states": layout.num_states,
              "signal_size": wiring.signal_size, "slots": [list(slot) for slot in layout.state_slices],
              "default_state": default.tolist()}
    record["checksum"] = _checksum(record)
    target = _path(key, cache_dir)
    try:
        handle, temporary = tempfile.mkstemp(prefix="scenario-", suffix=".json", dir=target.parent)
        with os.fdopen(handle, "w") as file:
            json.dump(record, file)
        os.replace(temporary, target)
    except OSError:
        return False  # an unwritable cache: the next run builds the diagram again
    return True


def recall(scenario: Scenario, key: str, build_kwargs: dict, cache_dir=None) -> TwinParts | None:
    """The twin of ``scenario`` stored under ``key`` (``scenario_key``), as ``TwinParts``, or None on a miss."""
    start = time.perf_counter()
    record = _read(key, cache_dir)
    if record is None:
        return None
    n, signal_size = int(record["num_states"]), int(record["signal_size"])

    def load(path):
        return CompiledLibrary(path, n, 0, signal_size)

    try:
        found = toolchain.load_cached(record["twin_key"], load, cache_dir)
    except toolchain.CompilerUnavailable:
        return None
    if found is None:
        return None
    library = found[0]
    layout = Layout(n, StateLayout(tuple(tuple(slot) for slot in record["slots"])), tuple(record["default_state"]))
    wiring = Wiring(signal_size=signal_size)
    source = ScenarioSource(scenario, wired_disturbances(scenario, build_kwargs.get("disturbances")))
    timings = {"read": 0.0, "compile": 0.0, "total": time.perf_counter() - start}
    return TwinParts(source, library, layout, wiring, log=True, cached=True, timings=timings, key=record["twin_key"])
