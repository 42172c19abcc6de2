"""One dialect for bad input: ``--flag: what is wrong, got X`` on the command line, ``name: ...`` in Python.

- Every flag that takes a value, of every sub-command, given a bad value: exit 2 and one line on stderr,
  ``flexform <command>: error: --flag: ...``, naming the value, before any work. ``BAD_FLAGS`` holds
  the bad value of each flag whose bad value is not the text "abc", and a test checks that the flags
  tried are every flag the parser declares.
- Every public callable of ``flexform_drake.__all__`` that takes arguments refuses a bad one (all its
  other arguments valid) with one line that starts with the argument's name, or with a field path that
  ends in it (``monitor.period``), as a ValueError or TypeError.
- No argument validator lives outside ``flexform_drake.checks`` (the rule: ``test_no_validators_outside_checks``).
"""

from __future__ import annotations

import ast
import inspect
import re
import sys
from pathlib import Path

import numpy as np
import pytest

import flexform_drake as ff
from flexform_drake import checks, executors
from flexform_drake.cli import build_parser, main
from flexform_drake.cli import diagram as cli_diagram
from flexform_drake.cli import reachable as cli_reachable
from flexform_drake.cli import simulate as cli_simulate

PACKAGE = Path(ff.__file__).resolve().parent

# The required arguments of each sub-command (valid), before the flag under test.
BASE = {
    "simulate": ["simulate", "case2"],
    "reachable": ["reachable", "case2"],
    "diagram": ["diagram", "case2", "--out", "x.dot"],
    "draw": ["draw", "case2", "--out", "x.png"],
    "sweep": ["sweep", "case2", "--vary", "k_s=0.2:0.8"],
}
# (command, flag) -> the arguments that give the flag a bad value; every other flag gets "abc".
# "afile" is a regular file in the working directory, so "afile/..." can never be written.
BAD_FLAGS = {
    ("simulate", "--out"): ["--out", "afile/figs"],
    ("simulate", "--animate"): ["--animate", "afile/movie.html"],
    ("simulate", "--trajectory"): ["--trajectory", "afile/run.csv"],
    ("reachable", "--out"): ["--out", "afile/figs"],
    ("diagram", "--out"): ["--out", "afile/x.dot"],
    ("diagram", "--max-depth"): ["--full", "--max-depth", "abc"],
    ("draw", "--out"): ["--out", "afile/x.png"],
    ("draw", "--duration"): ["--simulate", "--duration", "abc"],
    ("sweep", "--out"): ["--out", "afile/s.csv"],
    ("sweep", "--vary"): ["--vary", "abc"],
}


def _value_flags() -> list[tuple[str, str]]:
    """(command, flag) of every flag that takes a value, as the parser declares them."""
    commands = build_parser().parse_args(BASE["diagram"]).commands
    return [(name, action.option_strings[-1]) for name, parser in commands.items() for action in parser._actions
            if action.option_strings and action.nargs != 0 and action.dest != "help"]


def _no_work(*args, **kwargs):
    raise AssertionError("the work started before the bad input was refused")


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A scratch working directory holding a regular file 'afile'; simulating, solving for S_W or starting
    a cluster fails the test."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("not a directory\n")
    for module, name in ((cli_simulate, "simulate"), (cli_simulate, "check_reachable"),
                         (cli_simulate, "use_reference_shape"), (cli_diagram, "simulate"),
                         (cli_reachable, "_solve"), (executors, "open_executor")):
        monkeypatch.setattr(module, name, _no_work)
    return tmp_path


def _refusal(argv, capsys) -> tuple[int, list[str]]:
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse's own errors (cli._Parser.error) exit from parse_args
        code = stop.code
    captured = capsys.readouterr()
    assert captured.out == ""
    return code, captured.err.splitlines()


@pytest.mark.parametrize("command, flag", _value_flags(), ids=lambda x: x)
def test_every_flag_refuses_a_bad_value_in_one_line_naming_it(command, flag, work, capsys):
    bad = BAD_FLAGS.get((command, flag), [flag, "abc"])
    code, lines = _refusal(BASE[command] + bad, capsys)
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"flexform {command}: error: {flag}: "), lines[0]
    assert repr(bad[-1]) in lines[0] or bad[-1] in lines[0], lines[0]  # "..., got 'abc'"


def test_the_table_of_bad_values_names_only_real_flags():
    assert set(BAD_FLAGS) <= set(_value_flags())


@pytest.mark.parametrize("argv, line", [
    (["simulat", "case2"], "flexform: error: command: unknown choice 'simulat' (did you mean 'simulate'?); "),
    (["simulate", "case2", "--durationn", "3"], "flexform simulate: error: --durationn: unknown flag "
                                                "(did you mean '--duration'?)"),
    (["simulate", "case2", "--starts"], "flexform simulate: error: --starts: expected one argument"),
    (["diagram", "case2"], "flexform diagram: error: --out: required"),
    (["simulate", "case2", "--method", "distanse"], "flexform simulate: error: --method: unknown choice "
                                                   "'distanse' (did you mean 'distance'?)"),
    (["simulate", "case2", "--reference-shape", "--starts", "0"], "flexform simulate: error: --starts: "
                                                                  "--reference-shape needs at least 1 start"),
    (["diagram", "case2", "--out", "x.jpg"], "flexform diagram: error: --out: cannot write 'jpg' files"),
    (["draw", "case2", "--out", "x.png", "--duration", "3"], "flexform draw: error: --duration: needs --simulate"),
], ids=["command", "unknown-flag", "missing-value", "required", "choice", "reference-starts", "suffix",
        "needs-simulate"])
def test_parser_errors_and_combinations_read_the_same(argv, line, work, capsys):
    code, lines = _refusal(argv, capsys)
    assert code == 2 and len(lines) == 1 and lines[0].startswith(line), lines


def test_flag_names_renames_only_a_leading_argument_name():
    with pytest.raises(ValueError, match=r"^--samples: must be at least 1, got 0$"):
        with checks.flag_names({"samples": "--samples"}):
            checks.positive_int("samples", 0)
    with pytest.raises(checks.CheckTypeError, match=r"^--samples: expected an integer"):  # the type is kept
        with checks.flag_names({"samples": "--samples"}):
            checks.positive_int("samples", "3")
    with pytest.raises(ValueError, match=r"^samples.yaml: duration: bad$"):  # a file name is not the argument
        with checks.flag_names({"samples": "--samples", "duration": "--duration"}):
            raise ValueError("samples.yaml: duration: bad")
    with pytest.raises(ConnectionError, match=r"^--scheduler: cannot reach"):
        with checks.flag_names({"scheduler": "--scheduler"}):
            raise ConnectionError("scheduler: cannot reach tcp://h:1")


# --- Python: every public entry point ----------------------------------------------------------------


@pytest.fixture(scope="module")
def scenario():
    return ff.paper_case(2, duration=1.0)


def _built(scenario):
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    return builder, ff.add_formation(builder, scenario)


def _simulator(scenario):
    from pydrake.systems.analysis import Simulator

    handles = ff.build_formation_diagram(scenario)
    return Simulator(handles.diagram), handles


def _scene_graph(builder):
    from pydrake.geometry import SceneGraph

    return builder.AddSystem(SceneGraph())


def _meshcat():
    from pydrake.geometry import Meshcat, MeshcatParams

    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


# name in ff.__all__ -> (the argument named in the message, a call with that one argument bad). Warning
# categories take a message, not user input, and are left out; SimulationResult is a record made by
# collect_result or read by SimulationResult.load, its user-facing entry point.
PYTHON_CASES = {
    "Scenario": ("k_s", lambda sc: ff.Scenario(manipulators=sc.manipulators, graph=sc.graph, x_star=sc.x_star,
                                               k_s=-1.0)),
    "paper_case": ("case", lambda sc: ff.paper_case(7)),
    "load_scenario": ("path", lambda sc: ff.load_scenario(123)),
    "save_scenario": ("scenario", lambda sc: ff.save_scenario("case2", "x.yaml")),
    "triangulated_strip": ("n", lambda sc: ff.triangulated_strip(2)),
    "Disturbances": ("viscous_friction", lambda sc: ff.Disturbances(viscous_friction=-1.0)),
    "Kind": ("kind", lambda sc: ff.Kind("fully")),
    "LinkParameters": ("m1", lambda sc: ff.LinkParameters(m1=-1.0)),
    "Manipulator": ("base", lambda sc: ff.Manipulator(kind=ff.Kind.AP, base=[0.0])),
    "Method": ("method", lambda sc: ff.Method("distanse")),
    "inverse_kinematics": ("elbow", lambda sc: ff.inverse_kinematics(sc.manipulators[0], [0.3, 0.5], elbow="up")),
    "FormationGraph": ("num_nodes", lambda sc: ff.FormationGraph(1, [(0, 1)])),
    "add_formation": ("builder", lambda sc: ff.add_formation("builder", sc)),
    "build_formation_diagram": ("scenario", lambda sc: ff.build_formation_diagram("case2")),
    "simulate": ("duration", lambda sc: ff.simulate(sc, duration=-1.0)),
    "attach_monitor": ("options", lambda sc: ff.attach_monitor(*_simulator(sc), options="on")),
    "collect_result": ("simulator", lambda sc: ff.collect_result("simulator", _simulator(sc)[1])),
    "MonitorOptions": ("period", lambda sc: ff.MonitorOptions(period=-1.0)),
    "SimulationResult": ("path", lambda sc: ff.SimulationResult.load(123)),
    "MonitorVerdict": ("status", lambda sc: ff.MonitorVerdict(status="fine")),
    "compile_formation": ("quiet", lambda sc: ff.compile_formation(ff.build_formation_diagram(sc), quiet="yes")),
    "solve_reachable": ("starts", lambda sc: ff.solve_reachable(sc, starts=0)),
    "Tolerances": ("residual", lambda sc: ff.Tolerances(residual=-1.0)),
    "certify": ("max_boxes", lambda sc: ff.certify(sc, max_boxes=0)),
    "FormationVisualizer": ("meshcat", lambda sc: ff.FormationVisualizer("meshcat", sc)),
    "make_figures": ("result", lambda sc: ff.make_figures("result")),
    "save_animation": ("result", lambda sc: ff.save_animation("result", "movie.html", meshcat=_meshcat())),
    "formation_graphviz": ("implementation", lambda sc: ff.formation_graphviz(sc, implementation="fast")),
    "add_formation_geometry": ("handles", lambda sc: ff.add_formation_geometry(
        (b := _built(sc)[0]), "handles", _scene_graph(b))),
}


def _takes_arguments(obj) -> bool:
    if isinstance(obj, type) and issubclass(obj, Warning):
        return False
    try:
        return bool(inspect.signature(obj).parameters)
    except (TypeError, ValueError):
        return False


def test_every_public_callable_with_arguments_has_a_case():
    public = {name for name in ff.__all__ if name != "__version__" and _takes_arguments(getattr(ff, name))}
    missing = sorted(public - set(PYTHON_CASES))
    assert not missing, f"add a bad-argument case to PYTHON_CASES for: {', '.join(missing)}"
    assert set(PYTHON_CASES) <= public


@pytest.mark.parametrize("name", sorted(PYTHON_CASES))
def test_every_public_entry_point_refuses_a_bad_argument_in_one_line_naming_it(name, scenario, tmp_path,
                                                                               monkeypatch):
    monkeypatch.chdir(tmp_path)
    argument, call = PYTHON_CASES[name]
    with pytest.raises((ValueError, TypeError)) as info:
        call(scenario)
    message = str(info.value)
    assert "\n" not in message, message
    assert re.match(rf"(\w+\.)*{re.escape(argument)}[:\[ ]", message), message


# --- no validators outside checks ---------------------------------------------------------------------

# A validator is a function outside flexform_drake/checks/ whose name says it checks (check..., _check...,
# validate..., ensure..., require...), that takes one value (one required parameter besides self/cls) and
# raises ValueError or TypeError itself: a rule for one value, with a home of its own. It belongs in
# flexform_drake/checks/. Not validators: a function's checks of its own arguments, written where it takes
# them (simulate's, simulator_config's), a helper of several arguments that checks how they combine
# (simulate's _check_build(build, build_kwargs)), an object's check of its own fields (SweepSpec.validate),
# checks of physics or results that return a verdict (analysis.equations.check_assumptions, the monitor's
# checks) and checks that raise an error of their own kind (sim.reading.check_expressions: NotCompilable).
VALIDATOR_NAME = re.compile(r"_?(check|validate|ensure|require)(_|$)")
ARGUMENT_ERRORS = {"ValueError", "TypeError", "CheckTypeError", "OutputError"}


def _required_values(function: ast.FunctionDef) -> int:
    """The parameters without a default, self and cls not counted."""
    args = function.args
    positional = args.posonlyargs + args.args
    required = [a.arg for a in positional[:len(positional) - len(args.defaults)] if a.arg not in ("self", "cls")]
    return len(required) + sum(default is None for default in args.kw_defaults)


def _raised_names(function: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(function):
        if isinstance(node, ast.Raise) and node.exc is not None:
            target = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(target, ast.Attribute):
                names.add(target.attr)
            elif isinstance(target, ast.Name):
                names.add(target.id)
    return names


def _validators_outside_checks() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.is_relative_to(PACKAGE / "checks"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and VALIDATOR_NAME.match(node.name)
                    and _required_values(node) == 1 and _raised_names(node) & ARGUMENT_ERRORS):
                found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name}")
    return found


def test_no_validators_outside_checks():
    assert _validators_outside_checks() == []


# The two checks written most often by hand, a type and a choice, are checks.instance and checks.choice:
# outside checks/, no ``if not isinstance(x, T): raise ...`` and no ``if x not in C: raise ...("... expected
# one of ...")``. (Other membership tests stay where they are: a table's columns, a scenario's keys.)


def _hand_written_type_and_choice_checks() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.is_relative_to(PACKAGE / "checks"):
            continue
        source = path.read_text(encoding="utf-8")
        for node in ast.walk(ast.parse(source)):
            if not (isinstance(node, ast.If) and len(node.body) == 1 and _raised_names(node) & ARGUMENT_ERRORS):
                continue
            test = node.test
            by_type = (isinstance(test, ast.UnaryOp) and isinstance(test.op, ast.Not)
                       and isinstance(test.operand, ast.Call) and getattr(test.operand.func, "id", "") == "isinstance")
            by_choice = (isinstance(test, ast.Compare) and isinstance(test.ops[-1], ast.NotIn)
                         and "expected one of" in ast.get_source_segment(source, node.body[0]))
            if by_type or by_choice:
                found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    return found


def test_type_and_choice_checks_are_the_checks_ones():
    assert _hand_written_type_and_choice_checks() == []


def test_the_validator_rule_finds_a_validator(tmp_path, monkeypatch):
    """The rule can fail: a package holding a check_... that raises ValueError is reported."""
    package = tmp_path / "pkg"
    (package / "checks").mkdir(parents=True)
    (package / "checks" / "__init__.py").write_text("def check_x(x):\n    raise ValueError('x: bad')\n")
    (package / "model.py").write_text("def check_mass(m):\n    if m < 0:\n        raise ValueError('m: bad')\n"
                                      "def check_fine(m):\n    return m > 0\n"
                                      "def _check_pair(a, b):\n    raise ValueError('a: conflicts with b')\n"
                                      "class Arm:\n    def check(self, x, text=False):\n"
                                      "        raise TypeError('x: bad')\n")
    (package / "view.py").write_text("def draw(fig, fmt):\n    if not isinstance(fig, str):\n"
                                     "        raise TypeError('fig: expected a str')\n"
                                     "    if fmt not in ('png', 'pdf'):\n"
                                     "        raise ValueError(f'fmt: expected one of png, pdf, got {fmt}')\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", package)
    assert _validators_outside_checks() == ["pkg/model.py:1 check_mass", "pkg/model.py:9 check"]
    assert _hand_written_type_and_choice_checks() == ["pkg/view.py:2", "pkg/view.py:4"]


def test_numbers_from_the_command_line_and_from_python_read_alike():
    """The same check, the same reason; only the name differs (the flag, the argument)."""
    for value in ("1e308", "-1", "nan", "abc"):
        with pytest.raises(ValueError) as cli:
            checks.duration(value, "--duration", text=True)
        python_value = np.float64(value) if value != "abc" else value
        with pytest.raises(ValueError) as python:
            checks.duration(python_value)
        assert str(cli.value).startswith("--duration: ") and str(python.value).startswith("duration: ")
        if value != "abc":  # a string is a type error in Python, a text to parse on the command line
            assert str(cli.value).split(": ", 1)[1].split(", got")[0] == str(python.value).split(": ", 1)[1].split(
                ", got")[0]


def test_a_solver_missing_from_this_drake_build_is_refused_naming_the_flag(work, capsys, monkeypatch):
    from flexform_drake.analysis import program

    monkeypatch.setattr(program, "available_solvers", lambda: ("ipopt",))
    code, lines = _refusal(["reachable", "case2", "--solver", "snopt"], capsys)
    assert code == 2 and lines == ["flexform reachable: error: --solver: 'snopt' is not available in this Drake "
                                   "build (available: ipopt)"]


def test_the_flag_tables_name_real_flags_and_real_arguments():
    """cli.sweep.FLAGS and cli.reachable.FLAGS map the library's argument names to the command's flags."""
    from flexform_drake import sweep
    from flexform_drake.analysis import certify, reachable
    from flexform_drake.cli import reachable as cli_reachable_module
    from flexform_drake.cli import sweep as cli_sweep

    declared = {}
    for command, flag in _value_flags():
        declared.setdefault(command, set()).add(flag)
    for command, table, functions in (
            ("sweep", cli_sweep.FLAGS, (sweep.SweepSpec, sweep.run_sweep)),
            ("reachable", cli_reachable_module.FLAGS, (reachable.solve_reachable, certify.certify))):
        assert set(table.values()) <= declared[command], command
        arguments = {name for f in functions for name in inspect.signature(f).parameters}
        assert set(table) <= arguments, (command, set(table) - arguments)
