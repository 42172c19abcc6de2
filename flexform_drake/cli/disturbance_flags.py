"""The disturbance flags shared by ``flexform simulate`` and ``flexform sweep``.

Derived from ``scenario.disturbances.SPECS`` (the one declaration of each field): the flag is the
field's name with dashes (``camera_noise`` -> ``--camera-noise``), with its metavar, unit and help.
"""

from __future__ import annotations

from flexform_drake import checks
from flexform_drake.scenario.disturbances import SPECS, Disturbances

FLAGS = tuple((spec.flag, name, int if spec.integer else float, spec.metavar)  # (flag, field, type, metavar)
              for name, spec in SPECS.items())


def add_disturbance_arguments(parser) -> None:
    """Adds the disturbance flags (one argument group, all default off) to an argparse parser.

    Values are kept as text here and checked by ``disturbances_from_args`` (one-line errors naming the flag).
    """
    group = parser.add_argument_group(
        "disturbances", "non-idealities of the closed loop, all off by default (they override the "
                        "scenario's disturbances field by field)")
    for flag, field, _, metavar in FLAGS:
        spec = SPECS[field]
        group.add_argument(flag, dest=f"disturbance_{field}", default=None, metavar=metavar,
                           help=spec.help + (f" ({spec.unit})" if spec.unit else ""))


def disturbances_from_args(args, base: Disturbances | None = None) -> Disturbances | None:
    """The scenario's disturbances ``base`` with the flags given on the command line applied.

    Raises:
        ValueError: one line naming the flag, e.g. ``--torque-limit: must be positive, got -1``.
    """
    given = {}
    for flag, field, kind, _ in FLAGS:
        text = getattr(args, f"disturbance_{field}", None)
        if text is None:
            continue
        if isinstance(text, str):  # the text as a number; Disturbances checks its bounds
            text = checks.integer(flag, text, text=True) if kind is int else checks.number(flag, text, text=True)
        given[field] = text
    if not given:
        return base
    data = (base or Disturbances()).to_dict(full=True)
    data.update(given)
    with checks.flag_names({field: flag for flag, field, _, _ in FLAGS}):
        return Disturbances(**data)
