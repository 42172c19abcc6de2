"""The disturbance flags shared by ``flexform simulate`` and ``flexform sweep``."""

from __future__ import annotations

from flexform_drake.scenario.disturbances import FIELDS, Disturbances

FLAGS = (  # (flag, field, type, metavar)
    ("--viscous-friction", "viscous_friction", float, "B"),
    ("--coulomb-friction", "coulomb_friction", float, "F"),
    ("--coulomb-smoothing", "coulomb_smoothing", float, "V_EPS"),
    ("--stiffness-mismatch", "stiffness_mismatch", float, "FRACTION"),
    ("--length-mismatch", "length_mismatch", float, "FRACTION"),
    ("--camera-noise", "camera_noise", float, "STD"),
    ("--noise-seed", "noise_seed", int, "S"),
    ("--camera-rate", "camera_rate", float, "HZ"),
    ("--camera-delay", "camera_delay", float, "S"),
    ("--torque-limit", "torque_limit", float, "TAU"),
)


def add_disturbance_arguments(parser) -> None:
    """Adds the disturbance flags (one argument group, all default off) to an argparse parser."""
    group = parser.add_argument_group(
        "disturbances", "non-idealities of the closed loop, all off by default (they override the "
                        "scenario's disturbances field by field)")
    for flag, field, kind, metavar in FLAGS:
        unit, text = FIELDS[field]
        group.add_argument(flag, dest=f"disturbance_{field}", type=kind, default=None, metavar=metavar,
                           help=f"{text}" + (f" ({unit})" if unit else ""))


def disturbances_from_args(args, base: Disturbances | None = None) -> Disturbances | None:
    """The scenario's disturbances ``base`` with the flags given on the command line applied."""
    given = {field: getattr(args, f"disturbance_{field}") for _, field, _, _ in FLAGS
             if getattr(args, f"disturbance_{field}", None) is not None}
    if not given:
        return base
    data = (base or Disturbances()).to_dict(full=True)
    data.update(given)
    flags = {field: flag for flag, field, _, _ in FLAGS}
    try:
        return Disturbances(**data)
    except ValueError as exc:
        field, _, rest = str(exc).partition(": ")
        raise ValueError(f"{flags.get(field, field)}: {rest}") from None
