"""The compiled twin's cache key: what its C text is a function of, read from the diagram's structure
and parameters without writing the text.

The C of ``compile.py`` is fixed by the code that writes it (the equations in ``model`` and
``systems``, the generator in ``sim``), Drake's version, and, per compiled leaf in order, its
expressions, the first index of its state and where each input element comes from; and, for U
of eq. (29), by the scenario's parameters, the plants' friction and the state layout. A leaf
built by ``systems/symbolic.py`` names its expressions by their recipe (the parameters they are
built from, ``LeafExpressions.recipe``); the expressions of any other leaf are printed (once per
expression set). Initial states are not part of the key, so a sweep over q(0) reuses one library.
"""

from __future__ import annotations

import functools
import hashlib
import pathlib
from importlib.metadata import PackageNotFoundError, version

import numpy as np
import pydrake

from flexform_drake.sim.signals import ExternalInput, LeafOutput

# The subpackages whose code decides the C text (the equations and the generator).
_CODE = ("model", "sim", "systems")
_PRINTED: dict[int, tuple] = {}  # id(LeafExpressions) -> (expressions kept alive, their printed form)
_PRINTED_SIZE = 4096


def _source_hash(subpackages) -> str:
    """Hash of Drake's version and of the package's source files under ``subpackages`` (None: every file)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    try:
        digest.update(version("drake").encode())
    except PackageNotFoundError:  # a Drake not installed as a distribution: its module path instead
        digest.update(str(pathlib.Path(pydrake.__file__).resolve()).encode())
    if subpackages is None:  # every file of the package (its data too), no bytecode
        paths = sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    else:
        paths = [path for sub in subpackages for path in sorted((root / sub).rglob("*.py"))]
    for path in paths:
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


@functools.cache
def code_fingerprint() -> str:
    """Hash of the package's equations and C generator (their source files) and of Drake's version."""
    return _source_hash(_CODE)


@functools.cache
def package_fingerprint() -> str:
    """Hash of every file of the package and of Drake's version: what a diagram built from a
    scenario (``sim.diagram``, the scenario's checks, the systems' names) is a function of besides
    the scenario itself."""
    return _source_hash(None)


def _printed(expressions) -> str:
    key = id(expressions)
    hit = _PRINTED.get(key)
    if hit is None or hit[0] is not expressions:
        if len(_PRINTED) >= _PRINTED_SIZE:
            _PRINTED.clear()
        parts = [expressions.state, expressions.input, expressions.dynamics, expressions.output]
        hit = _PRINTED[key] = (expressions, "|".join(",".join(str(v) for v in part) for part in parts))
    return hit[1]


def leaf_key(expressions) -> str:
    """A leaf's LeafExpressions as text: its recipe if it has one, else the expressions printed."""
    if expressions.recipe is not None:
        return repr(expressions.recipe)
    return _printed(expressions)


def _signal(signal, position: dict) -> str:
    if isinstance(signal, LeafOutput):
        return f"y{position[id(signal.leaf)]}.{signal.index}"
    if isinstance(signal, ExternalInput):
        return f"e{signal.index}"
    return f"c{float(signal.value)!r}"


def energy_key(scenario, frictions, layout) -> str:
    """What the C of U, U̇ and U̇_ideal reads (``energy_source.energy_source``): the scenario's
    arms (kind, base, β, links), graph, method, targets and gains, the plants' friction and the
    state layout."""
    arms = [(m.kind, tuple(float(v) for v in m.base), float(m.beta), m.params) for m in scenario.manipulators]
    return repr((scenario.method, scenario.graph.edges, np.asarray(scenario.target, dtype=float).tolist(),
                 np.asarray(scenario.k_s, dtype=float).tolist(), np.asarray(scenario.k_d, dtype=float).tolist(),
                 arms, tuple(frictions), layout.num_states, tuple(tuple(slot) for slot in layout.state_slices)))


def twin_key(leaves, num_states: int, num_external: int, energy: str) -> str:
    """The cache key of the twin whose compiled leaves are ``leaves`` (in order, with their
    ``first_state`` and ``inputs`` signals), with ``energy`` from ``energy_key``."""
    position = {id(leaf): k for k, leaf in enumerate(leaves)}
    digest = hashlib.sha256()
    digest.update(f"{code_fingerprint()}\n{num_states}\n{num_external}\n".encode())
    for leaf in leaves:
        atoms = ",".join(_signal(a, position) for a in leaf.inputs)
        digest.update(f"{leaf_key(leaf.expressions)}|{leaf.first_state}|{atoms}\n".encode())
    digest.update(energy.encode())
    return digest.hexdigest()
