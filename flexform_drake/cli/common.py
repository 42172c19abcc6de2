"""Helpers shared by the sub-commands."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from flexform_drake import checks
from flexform_drake.checks import did_you_mean, show
from flexform_drake.model.formation import Method
from flexform_drake.scenario.files import load_scenario
from flexform_drake.scenario.paper import paper_case, paper_cases
from flexform_drake.scenario.scenario import Scenario

METHODS = tuple(m.value for m in Method)


def one_of(choices) -> str:
    """The metavar of a flag taking one of ``choices``: ``{a,b,c}``. The command checks the value with
    ``checks.choice(flag, ...)``, so a wrong one reads like every other bad flag (``--solver: unknown choice
    'snpot' (did you mean 'snopt'?); ...``), not argparse's "invalid choice"."""
    return "{" + ",".join(choices) + "}"


def add_method_argument(parser) -> None:
    parser.add_argument("--method", metavar=one_of(METHODS), default=None,
                        help="formation method (default: the scenario's; paper cases: distance)")


def add_scenario_argument(parser, help_extra: str = "") -> None:
    parser.add_argument("scenario", help="a paper case (case1..case4) or a scenario YAML file" + help_extra)
    add_method_argument(parser)


def resolve_scenario(spec: str, method: str | None = None) -> Scenario:
    """A paper case name or a scenario file, with an optional method override (``--method``, checked here)."""
    if method is not None:
        checks.choice("--method", method, METHODS)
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
