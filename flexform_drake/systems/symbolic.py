"""The fast evaluation path: the same equations as Drake symbolic systems evaluated in C++.

``plant.py`` and ``controller.py`` are the reference Python LeafSystems. Each callback of a
Python system crosses into the interpreter; a formation diagram spends nearly all its time there.
Here the very same functions (``dynamics.acceleration``, ``controller.control_torque``) are called
once with ``pydrake.symbolic`` variables, and the resulting expressions become
``SymbolicVectorSystem``s, which Drake evaluates without Python. Each is wrapped in a small Diagram
that exports the same named ports as its reference twin, so the formation diagram keeps its shape:
one ``manipulator_i`` and one ``controller_i`` per arm, wired along the graph edges. (The Lyapunov
function stays a Python system in both paths: it is evaluated only when the monitor asks.)

Shared expressions: every arm stands somewhere else, but in a large team most arms have the
same kind, links and β, and most controllers the same neighbour kinds, edge signs, targets and
gains. So the bases are variables, not constants: the plant adds its base to an arm-relative
camera measurement, and each controller reads the bases it needs from a ConstantVectorSource
``constants``. Arms and controllers of the same shape then share one set of expression trees
(Drake's expressions are immutable and reference counted; ``plant_expressions`` and
``controller_expressions`` are cached per shape), so a team of 256 evaluates a few shapes' trees
instead of 512 private copies that no longer fit in the processor's cache.

Why the wrappers: Drake 1.51 aborts when a *stateless* SymbolicVectorSystem sits in a continuous
diagram (``DoCalcTimeDerivatives``: 'dynamics_.size() > 0'), and a SymbolicVectorSystem has one
unnamed port each way. So each controller carries one meaningful state, the energy W_i its damping
removed, and a Multiplexer / Demultiplexer give the named ports.
"""

from __future__ import annotations

import collections
import dataclasses
import functools

import numpy as np
from pydrake.symbolic import MakeVectorVariable, Variables
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, Multiplexer, SymbolicVectorSystem

from flexform_drake.model import kinematics
from flexform_drake.model.dynamics import JointFriction, acceleration
from flexform_drake.model.formation import Method
from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator
from flexform_drake.model.state import positions, velocities
from flexform_drake.names import neighbour_port_name
from flexform_drake.systems.controller import LocalFormation, control_torque, dissipation_rate
from flexform_drake.systems.optional_input import ZeroWhenUnconnected
from flexform_drake.systems.plant import EXTERNAL_TORQUE, applied_torque, default_state

# Distinct expression sets kept alive for reuse (a team has a handful of arm and controller shapes).
CACHE_SIZE = 256


@dataclasses.dataclass(frozen=True, eq=False)
class LeafExpressions:
    """The expressions a SymbolicVectorSystem leaf was built from: pydrake exposes only
    ``dynamics_for_variable``, not the outputs, so each wrapper keeps them beside its leaf
    (``leaf_expressions``; the compiled twin in ``sim/compile.py`` reads them).

    ``state``, ``input``: Variables; ``dynamics`` (one per state), ``output``: Expressions.
    ``recipe``: the parameters the expressions are built from (plain, exactly printable values), so
    that equal recipes mean equal expressions (the compiled twin's cache key); None if unknown.
    """

    state: np.ndarray
    input: np.ndarray
    dynamics: np.ndarray
    output: np.ndarray
    recipe: tuple | None = None


def leaf_expressions(wrapper, leaf) -> LeafExpressions | None:
    """The LeafExpressions of ``leaf``, a SymbolicVectorSystem inside ``wrapper``, or None if unknown."""
    return getattr(wrapper, "leaf_expressions", {}).get(leaf.get_name())


@dataclasses.dataclass(frozen=True)
class ArmShape:
    """What fixes the form of an arm's expressions: everything of a Manipulator but its base and q(0)."""

    kind: Kind
    beta: float
    params: LinkParameters

    @classmethod
    def of(cls, manipulator: Manipulator) -> "ArmShape":
        return cls(manipulator.kind, manipulator.beta, manipulator.params)


@dataclasses.dataclass(frozen=True, eq=False)
class _PlacedArm:
    """An ArmShape at a (symbolic) base: the attributes the kinematics functions read of a Manipulator."""

    kind: Kind
    base: np.ndarray
    beta: float
    params: LinkParameters

    @classmethod
    def at(cls, shape: ArmShape, base) -> "_PlacedArm":
        return cls(shape.kind, base, shape.beta, shape.params)

    @property
    def active_joints(self) -> tuple[int, ...]:
        return self.kind.active_joints


def _quiet_numpy(build):
    """numpy warns "invalid value" when it multiplies object arrays of Expressions (it probes the
    result with isnan); the expressions are fine, so the warning is silenced while building."""

    @functools.wraps(build)
    def wrapped(*args, **kwargs):
        with np.errstate(invalid="ignore"):
            return build(*args, **kwargs)

    return wrapped


@functools.lru_cache(maxsize=CACHE_SIZE)
@_quiet_numpy
def plant_expressions(shape: ArmShape, friction: JointFriction | None):
    """(x, [u, τ_ext], [q̇, q̈] of eq. (5), [x, camera measurement relative to the base]) for one arm
    shape; u: the active joints' torques, τ_ext: the external torque on both joints."""
    x = MakeVectorVariable(4, "x")
    na = len(shape.kind.active_joints)
    u = MakeVectorVariable(na + 2, "u")
    q, v = positions(x), velocities(x)
    arm = _PlacedArm.at(shape, np.zeros(2))
    vdot = acceleration(shape.params, q, v, applied_torque(arm, u[:na], u[na:]), friction)
    return x, u, np.concatenate([v, vdot]), np.concatenate([x, kinematics.camera_measurement(arm, q)])


@functools.lru_cache(maxsize=CACHE_SIZE)
@_quiet_numpy
def controller_expressions(method: Method, own: ArmShape, neighbours: tuple[ArmShape, ...],
                           edges: tuple[tuple[int, int], ...], targets: tuple[tuple[float, ...], ...],
                           k_s: tuple[float, ...], k_d: float, bases: tuple[tuple[float, float], ...] | None = None):
    """(y, c, W, torque of eq. (27), k_D |q̇^a|², which) for one controller shape.

    ``neighbours``: the shape of each neighbour, in port order; ``edges``: (neighbour slot, sign
    b_ik) per incident edge, with its ``targets`` f_k(z*_k) and ``k_s``. Inputs y = [own state,
    measurement of each neighbour]. ``bases`` (own, then each neighbour's) are constants if given;
    if None they are the variables c, and ``which`` lists whose base (0 own, 1 + s neighbour slot
    s) each pair of c is: only those the law reads (a fully actuated neighbour's x̂ is its
    measured x_end, which needs no base).
    """
    n = len(neighbours)
    y = MakeVectorVariable(4 + 4 * n, "y")
    base = MakeVectorVariable(2 + 2 * n, "base").reshape(n + 1, 2) if bases is None else np.array(bases)
    placed = tuple((s, _PlacedArm.at(shape, base[1 + s])) for s, shape in enumerate(neighbours))
    local = LocalFormation(index=0, manipulator=_PlacedArm.at(own, base[0]), neighbours=placed,
                           edges=tuple((k, s, sign) for k, (s, sign) in enumerate(edges)), method=method,
                           targets=np.array(targets), k_s=np.array(k_s), k_d=k_d)
    torque = control_torque(local, y[:4], {s: y[4 + 4 * s:8 + 4 * s] for s in range(n)})
    which = ()
    if bases is None:
        used = Variables()
        for expression in torque:
            used.insert(expression.GetVariables())
        which = tuple(a for a in range(n + 1) if used.include(base[a, 0]) or used.include(base[a, 1]))
    c = np.concatenate([base[a] for a in which]) if which else np.zeros(0, dtype=object)
    w = MakeVectorVariable(1, "W")
    return y, c, w, torque, dissipation_rate(local, y[:4]), which


def controller_shape(local: LocalFormation) -> tuple:
    """The arguments of ``controller_expressions`` for ``local``, all but the bases."""
    slot = {j: s for s, (j, _) in enumerate(local.neighbours)}
    return (local.method, ArmShape.of(local.manipulator), tuple(ArmShape.of(m) for _, m in local.neighbours),
            tuple((slot[j], sign) for _, j, sign in local.edges),
            tuple(tuple(float(v) for v in np.atleast_1d(t)) for t in local.targets),
            tuple(float(v) for v in local.k_s), float(local.k_d))


class SymbolicManipulator(Diagram):
    """The flexible-joint arm of ``plant.FlexibleJointManipulator``, evaluated in C++.

    Same ports as the reference plant: inputs ``actuation`` (active joints, N m) and
    ``external_torque`` (2, N m, both joints; optional: zero while unconnected); outputs
    ``state`` (4), ``end_effector_position`` (2, m), ``mid_joint_position`` (2, m),
    ``camera_measurement`` (4, m). Inside: a Multiplexer ``inputs`` of [actuation, external
    torque] (the latter through ``ZeroWhenUnconnected`` ``external``), a SymbolicVectorSystem
    ``dynamics`` whose output is [state, x_end, x_mid], and demultiplexers that split it.
    ``friction``: optional JointFriction, as in the reference plant.
    """

    @_quiet_numpy
    def __init__(self, manipulator: Manipulator, friction: JointFriction | None = None):
        Diagram.__init__(self)
        self.manipulator = manipulator
        self.friction = friction
        x, u, dynamics, relative = plant_expressions(ArmShape.of(manipulator), friction)
        output = np.concatenate([relative[:4], relative[4:] + np.tile(manipulator.base, 2)])
        builder = DiagramBuilder()
        recipe = ("plant", ArmShape.of(manipulator), friction, tuple(float(v) for v in manipulator.base))
        self.leaf_expressions = {"dynamics": LeafExpressions(x, u, dynamics, output, recipe)}
        dynamics = builder.AddNamedSystem("dynamics", SymbolicVectorSystem(
            state=x, input=u, dynamics=dynamics, output=output))
        inputs = builder.AddNamedSystem("inputs", Multiplexer([manipulator.num_active, 2]))
        external = builder.AddNamedSystem("external", ZeroWhenUnconnected(2))
        split = builder.AddNamedSystem("split", Demultiplexer([4, 4]))
        camera = builder.AddNamedSystem("camera", Demultiplexer([2, 2]))
        builder.Connect(external.get_output_port(), inputs.get_input_port(1))
        builder.Connect(inputs.get_output_port(0), dynamics.get_input_port())
        builder.Connect(dynamics.get_output_port(), split.get_input_port())
        builder.Connect(split.get_output_port(1), camera.get_input_port())
        builder.ExportInput(inputs.get_input_port(0), "actuation")
        builder.ExportInput(external.get_input_port(), EXTERNAL_TORQUE)
        builder.ExportOutput(split.get_output_port(0), "state")
        builder.ExportOutput(camera.get_output_port(0), "end_effector_position")
        builder.ExportOutput(camera.get_output_port(1), "mid_joint_position")
        builder.ExportOutput(split.get_output_port(1), "camera_measurement")
        # Drake keeps one continuous state per leaf; declaring it again with a model vector
        # replaces the zero default by [q(0), q̇(0)] (as FlexibleJointManipulator declares it),
        # so a fresh context is ready to simulate. Scalar conversion of ``dynamics`` drops it.
        dynamics.DeclareContinuousState(BasicVector(default_state(manipulator)))
        builder.BuildInto(self)
        self._dynamics = dynamics
        self.optional_inputs = (EXTERNAL_TORQUE,)

    def set_initial_state(self, context, q=None, v=None):
        """Writes (q, q̇) into this system's ``context``; defaults to q(0), q̇(0)."""
        m = self.manipulator
        x = np.concatenate([m.q0 if q is None else q, m.v0 if v is None else v])
        self.GetMutableSubsystemContext(self._dynamics, context).SetContinuousState(x)


class SymbolicController(Diagram):
    """The distributed controller of ``controller.FormationController``, evaluated in C++.

    Same ports: inputs ``state`` (4) and ``neighbour_<j>`` (4, m) per neighbour; outputs
    ``actuation`` (active joints, N m) and ``dissipated_energy`` (1, J). Inside: a Multiplexer
    ``inputs`` gathering the inputs and the ConstantVectorSource ``constants`` (the bases the law
    reads, see ``controller_expressions``), and a SymbolicVectorSystem ``law`` computing eq. (27)
    with the targets and gains as constants; its state is the dissipated energy W_i, as in the
    reference controller. ``shared``: take the law's expressions from the cache, with the bases as
    variables fed by ``constants``; otherwise the bases are constants too (cheaper to evaluate by
    one leaf and a few variables, so it is the choice for a controller of a shape seen once).
    ``shape``: ``controller_shape(local)``, if the caller has it already.
    """

    def __init__(self, local: LocalFormation, shared: bool = False, shape: tuple | None = None):
        Diagram.__init__(self)
        self.local = local
        arms = [local.manipulator] + [m for _, m in local.neighbours]
        constant_bases = None if shared else tuple(tuple(float(v) for v in m.base) for m in arms)
        shape = controller_shape(local) if shape is None else shape
        y, c, w, torque, rate, which = controller_expressions(*shape, constant_bases)
        neighbours = [j for j, _ in local.neighbours]
        builder = DiagramBuilder()
        sizes = [4] * (1 + len(neighbours)) + ([len(c)] if which else [])
        mux = builder.AddNamedSystem("inputs", Multiplexer(sizes))
        e = LeafExpressions(w, np.concatenate([y, c]), np.array([rate]), np.concatenate([torque, w]),
                            ("controller", shape, constant_bases))
        self.leaf_expressions = {"law": e}
        law = builder.AddNamedSystem("law", SymbolicVectorSystem(
            state=e.state, input=e.input, dynamics=e.dynamics, output=e.output))
        split = builder.AddNamedSystem("split", Demultiplexer([len(torque), 1]))
        if which:
            constants = builder.AddNamedSystem("constants", ConstantVectorSource(
                np.concatenate([arms[a].base for a in which])))
            builder.Connect(constants.get_output_port(), mux.get_input_port(1 + len(neighbours)))
        builder.Connect(mux.get_output_port(0), law.get_input_port())
        builder.Connect(law.get_output_port(), split.get_input_port())
        builder.ExportInput(mux.get_input_port(0), "state")
        for slot, j in enumerate(neighbours):
            builder.ExportInput(mux.get_input_port(1 + slot), neighbour_port_name(j))
        builder.ExportOutput(split.get_output_port(0), "actuation")
        builder.ExportOutput(split.get_output_port(1), "dissipated_energy")
        builder.BuildInto(self)


def controller_factory(locals_: list[LocalFormation]):
    """A SymbolicController factory for a team: shared expressions for the shapes seen more than once.
    Each controller's shape is worked out once (here), for the controllers of ``locals_`` themselves."""
    shapes = {id(local): (local, controller_shape(local)) for local in locals_}
    counts = collections.Counter(shape for _, shape in shapes.values())

    def make(local: LocalFormation) -> SymbolicController:
        known, shape = shapes.get(id(local), (None, None))
        shape = shape if known is local else controller_shape(local)
        return SymbolicController(local, shared=counts[shape] > 1, shape=shape)

    return make
