"""The output flags of ``flexform simulate``: the trajectory file and how the figures are written.

``--trajectory FILE`` (.csv, .npz or .parquet: ``SimulationResult.save``), ``--figure-format png|pdf|svg``,
``--t-max S`` (the time window of the time-series figures; default ``viz.figures.settling_window``) and
``--no-titles``. Checked by ``output_options`` before any work starts (one line naming the flag).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from flexform_drake import checks
from flexform_drake.cli.output import atomic_path
from flexform_drake.sim import trajectory
from flexform_drake.viz.style import FIGURE_FORMATS


@dataclasses.dataclass(frozen=True)
class OutputOptions:
    """What ``flexform simulate`` writes besides its report: the trajectory file and the figures' form."""

    trajectory: Path | None = None
    figure_format: str = "png"
    t_max: float | None = None  # None: the settling window
    titles: bool = True

    @property
    def figure_kwargs(self) -> dict:
        """Keyword arguments of ``viz.figures.save_figures``."""
        return {"format": self.figure_format, "t_max": "auto" if self.t_max is None else self.t_max,
                "titles": self.titles}


def add_output_arguments(parser) -> None:
    """Adds --trajectory, --figure-format, --t-max and --no-titles (values kept as text, see ``output_options``)."""
    group = parser.add_argument_group("data and figures")
    group.add_argument("--trajectory", metavar="FILE", default=None,
                       help="also write the time series (t, q, q̇, x_end and W per arm, U, e per edge) to FILE: "
                            ".csv, .npz or .parquet by suffix (parquet needs pyarrow); .npz and .parquet load back "
                            "with SimulationResult.load")
    group.add_argument("--figure-format", metavar="FMT", default="png",
                       help=f"figure file format: {', '.join(FIGURE_FORMATS)} (default png)")
    group.add_argument("--t-max", metavar="S", default=None,
                       help="end of the time axis of the time-series figures in s (default: until the run has "
                            "settled, docs/simulate.md; at most the duration)")
    group.add_argument("--no-titles", action="store_true", help="figures without titles (for papers)")


def output_options(args) -> OutputOptions:
    """The checked output flags of ``args`` (ValueError or OutputError: one line naming the flag)."""
    path = None
    if args.trajectory is not None:
        path = checks.output_file("--trajectory", args.trajectory, suffixes=trajectory.SUFFIXES)
        try:
            trajectory.check_writable_format(path)
        except ModuleNotFoundError as exc:
            raise ValueError(f"--trajectory: {exc}") from None
    fmt = checks.choice("--figure-format", args.figure_format, FIGURE_FORMATS)
    t_max = None if args.t_max is None else checks.positive("--t-max", args.t_max, unit="s", text=True)
    return OutputOptions(trajectory=path, figure_format=fmt, t_max=t_max, titles=not args.no_titles)


def write_trajectory(result, options: OutputOptions) -> str | None:
    """Writes the trajectory file atomically (``cli.output.atomic_path``); returns its path, or None."""
    if options.trajectory is None:
        return None
    with atomic_path(options.trajectory) as tmp:
        result.save(tmp)
    return str(options.trajectory)
