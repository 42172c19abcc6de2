"""Named entries of the state vectors: one arm's (q1, q2, v1, v2), and where each arm sits in a diagram's state.

``ArmState`` is the one description of a manipulator's state (paper eq. (1): q_i = [q_i1, q_i2] in rad,
q̇_i in rad/s). Everything else that needs an arm's angles or speeds reads them through it, through
``positions``/``velocities`` for stacked arrays, or through a diagram's ``StateLayout``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
from pydrake.common.containers import namedview

__all__ = ["ARM_STATE_SIZE", "ArmSlot", "ArmState", "CameraMeasurement", "MEASUREMENT_SIZE", "POSITIONS",
           "StateLayout", "VELOCITIES", "measured_end", "measured_mid", "positions", "velocities"]

ArmState = namedview("ArmState", ["q1", "q2", "v1", "v2"])
_FIELDS = ArmState.get_fields()
ARM_STATE_SIZE = len(_FIELDS)
POSITIONS = slice(_FIELDS.index("q1"), _FIELDS.index("q2") + 1)  # q_i (rad)
VELOCITIES = slice(_FIELDS.index("v1"), _FIELDS.index("v2") + 1)  # q̇_i (rad/s)


# What a motion-tracking camera sees of an arm (m): its end-effector and its mid-joint.
CameraMeasurement = namedview("CameraMeasurement", ["end_x", "end_y", "mid_x", "mid_y"])
_MEASURED = CameraMeasurement.get_fields()
MEASUREMENT_SIZE = len(_MEASURED)
_END = slice(_MEASURED.index("end_x"), _MEASURED.index("end_y") + 1)
_MID = slice(_MEASURED.index("mid_x"), _MEASURED.index("mid_y") + 1)


def measured_end(measurement) -> np.ndarray:
    """x_end (m) of camera measurements stacked along the last axis: (..., 4) -> (..., 2)."""
    return np.asarray(measurement)[..., _END]


def measured_mid(measurement) -> np.ndarray:
    """x_mid (m) of camera measurements stacked along the last axis: (..., 4) -> (..., 2)."""
    return np.asarray(measurement)[..., _MID]


def positions(states) -> np.ndarray:
    """q (rad) of arm states stacked along the last axis: (..., 4) -> (..., 2)."""
    return np.asarray(states)[..., POSITIONS]


def velocities(states) -> np.ndarray:
    """q̇ (rad/s) of arm states stacked along the last axis: (..., 4) -> (..., 2)."""
    return np.asarray(states)[..., VELOCITIES]


class ArmSlot(NamedTuple):
    """Where one manipulator's entries sit in a diagram's continuous state vector.

    ``state``: index of its plant's q_1 (the four entries of ``ArmState`` follow in order);
    ``dissipated``: index of its controller's dissipated energy W_i (J).
    """

    state: int
    dissipated: int

    @property
    def indices(self) -> np.ndarray:
        """The four indices of the arm's (q1, q2, v1, v2)."""
        return np.arange(self.state, self.state + ARM_STATE_SIZE)


@dataclasses.dataclass(frozen=True)
class StateLayout:
    """Per manipulator (paper order) its ``ArmSlot`` in a diagram's continuous state.

    Iterates over its slots, so ``for first, w in layout`` reads as before; ``states(x)`` and
    ``dissipated(x)`` read a state vector (n,) or a stack of them (T, n).
    """

    slots: tuple[ArmSlot, ...]

    def __post_init__(self):
        object.__setattr__(self, "slots", tuple(ArmSlot(int(s), int(w)) for s, w in self.slots))

    def __iter__(self):
        return iter(self.slots)

    def __len__(self) -> int:
        return len(self.slots)

    def __getitem__(self, i) -> ArmSlot:
        return self.slots[i]

    @property
    def state_indices(self) -> np.ndarray:
        """(N, 4) indices of every arm's (q1, q2, v1, v2)."""
        return np.array([slot.indices for slot in self.slots], dtype=int).reshape(-1, ARM_STATE_SIZE)

    @property
    def velocity_indices(self) -> np.ndarray:
        """(2N,) indices of every joint velocity, arm by arm."""
        return self.state_indices[:, VELOCITIES].reshape(-1)

    @property
    def dissipation_indices(self) -> np.ndarray:
        """(N,) indices of every controller's W_i."""
        return np.array([slot.dissipated for slot in self.slots], dtype=int)

    def states(self, x) -> np.ndarray:
        """Arm states (..., N, 4) from a continuous state (..., n)."""
        return np.asarray(x)[..., self.state_indices]

    def dissipated(self, x) -> np.ndarray:
        """W_i (..., N) from a continuous state (..., n)."""
        return np.asarray(x)[..., self.dissipation_indices]

    def arm(self, x, i: int) -> ArmState:
        """A named view of arm ``i``'s entries of the state vector ``x`` (writes go through to ``x``)."""
        first = self.slots[i].state
        return ArmState(x[first:first + ARM_STATE_SIZE])
