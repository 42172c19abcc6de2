"""The names of the formation's systems, ports and loggers: built here only, with the paper's
1-based manipulator numbers (the functions take the 0-based index i, j).

Systems: ``manipulator_<i>``, ``controller_<i>``, ``camera_<j>``, ``saturation_<i>``, ``lyapunov``;
ports: a controller's ``neighbour_<j>`` input, the Lyapunov function's ``manipulator_<i>_state``
inputs (also the compiled twin's per-arm outputs, with ``controller_<i>_dissipated_energy``);
loggers: ``manipulator_<i>_state_logger``, ``controller_<i>_dissipation_logger``.
"""

from __future__ import annotations

LYAPUNOV = "lyapunov"


def plant_name(i: int) -> str:
    return f"manipulator_{i + 1}"


def controller_name(i: int) -> str:
    return f"controller_{i + 1}"


def camera_name(j: int) -> str:
    return f"camera_{j + 1}"


def saturation_name(i: int) -> str:
    return f"saturation_{i + 1}"


def neighbour_port_name(j: int) -> str:
    """Name of the input port carrying neighbour j's camera measurement."""
    return f"neighbour_{j + 1}"


def state_port_name(i: int) -> str:
    """Arm i's state [q, q̇] as a port of a system that sees the whole team (Lyapunov function, twin)."""
    return f"{plant_name(i)}_state"


def dissipation_port_name(i: int) -> str:
    """Controller i's dissipated energy W_i as a port of a system that sees the whole team (the twin)."""
    return f"{controller_name(i)}_dissipated_energy"


def state_logger_name(i: int) -> str:
    return f"{plant_name(i)}_state_logger"


def dissipation_logger_name(i: int) -> str:
    return f"{controller_name(i)}_dissipation_logger"
