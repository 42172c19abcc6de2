"""Helpers shared by the sub-commands."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from flexform_drake.checks import did_you_mean, show
from flexform_drake.scenario.files import load_scenario
from flexform_drake.scenario.paper import paper_case, paper_cases
from flexform_drake.scenario.scenario import Scenario


def add_scenario_argument(parser, help_extra: str = "") -> None:
    parser.add_argument("scenario", help="a paper case (case1..case4) or a scenario YAML file" + help_extra)
    parser.add_argument("--method", choices=("distance", "displacement"), default=None,
                        help="formation method (default: the scenario's; paper cases: distance)")


def resolve_scenario(spec: str, method: str | None = None) -> Scenario:
    """A paper case name or a scenario file, with an optional method override."""
    if spec.lower() in paper_cases():
        return paper_case(spec, method or "distance")
    path = Path(spec)
    if path.suffix.lower() in (".yaml", ".yml") or path.exists():
        scenario = load_scenario(path)
        if method is not None and method != scenario.method.value:
            scenario = scenario.replace(method=method, name=f"{scenario.name}-{method}")
        return scenario
    raise ValueError(f"scenario: {show(spec)} is neither a paper case ({', '.join(paper_cases())}) nor a file"
                     f"{did_you_mean(spec.lower(), paper_cases(), cutoff=0.85)}")


def print_json(obj) -> None:
    json.dump(obj, sys.stdout, indent=None, allow_nan=True)
    sys.stdout.write("\n")
