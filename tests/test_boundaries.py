"""The boundary policy: bad input and failing output paths give one line and exit 2, before any
work, and leave nothing partial behind; the Python API names the bad argument.

Cases: output paths (parent a regular file, a device as --out, a full disk during the write), validation
before work (--animate to an unwritable place), hostile YAML (alias bomb, recursive alias, deep nesting),
numbers (a 400-digit duration, L1: 1.0e200, --duration 1e308), and the Python API's simulate(max_step=0) /
simulate(integrator="explicit_euler"). "Before any work" is shown by the ``work`` fixture: the simulation
and the S_W search fail the test if they are reached.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from flexform_drake import checks
from flexform_drake.cli import main
from flexform_drake.cli import output as cli_output
from flexform_drake.scenario import yaml_loader
from flexform_drake.scenario.files import ScenarioFileError, loads_scenario
from flexform_drake.scenario.yaml_loader import MAX_NODES

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
GOOD = (DIAGRAMS / "case2.yaml").read_text()


def _listing(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones included) with its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _refused(capsys, argv, fragment: str) -> str:
    """Runs ``flexform argv`` in-process: exit 2, nothing on stdout, one line on stderr naming ``fragment``,
    no traceback. Returns the line."""
    code = main(argv)
    captured = capsys.readouterr()
    assert code == 2, (code, captured.err)
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    assert fragment in captured.err, captured.err
    return lines[0]


def _no_work(*args, **kwargs):
    raise AssertionError("the work started before the bad input was refused")


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A scratch directory as the working directory, holding a regular file 'afile'; the commands' work
    (simulation, S_W search) fails the test if it is reached."""
    from flexform_drake.cli import diagram as cli_diagram
    from flexform_drake.cli import reachable as cli_reachable
    from flexform_drake.cli import simulate as cli_simulate

    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("not a directory\n")
    for module, name in ((cli_simulate, "simulate"), (cli_simulate, "check_reachable"),
                         (cli_simulate, "use_reference_shape"), (cli_diagram, "simulate"), (cli_reachable, "_solve")):
        monkeypatch.setattr(module, name, _no_work)
    return tmp_path


# --- output paths -----------------------------------------------------------------------------


@pytest.mark.parametrize("argv", [
    ["diagram", "case2", "--out", "afile/x.dot"],
    ["draw", "case2", "--out", "afile/x.png"],
    ["simulate", "case2", "--out", "afile/figs"],
    ["simulate", "case2", "--no-figures", "--animate", "afile/movie.html"],
    ["reachable", "case2", "--out", "afile/figs"],
], ids=["diagram", "draw", "simulate-out", "simulate-animate", "reachable"])
def test_an_output_whose_parent_is_a_file_is_refused_before_any_work(work, capsys, argv):
    before = _listing(work)
    line = _refused(capsys, argv, "'afile' is a regular file, not a directory")
    assert line.startswith(f"flexform {argv[0]}: error: --out: ") or line.startswith(
        f"flexform {argv[0]}: error: --animate: ")
    assert _listing(work) == before


def test_a_device_as_out_is_refused(work, capsys):
    (work / "full.png").symlink_to("/dev/full")
    _refused(capsys, ["draw", "case2", "--out", "full.png"], "--out: expected a regular file, not a device")
    _refused(capsys, ["diagram", "case2", "--out", "full.png", "--format", "dot"],
             "--out: expected a regular file, not a device")


def test_the_installed_command_refuses_a_device_in_one_line(work):
    """The real process (not main() in-process): exit 2, one line on stderr, no traceback."""
    (work / "full.png").symlink_to("/dev/full")
    flexform = Path(sys.executable).with_name("flexform")
    proc = subprocess.run([str(flexform), "draw", "case2", "--out", "full.png"], capture_output=True, text=True,
                          timeout=120, cwd=work)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        "flexform draw: error: --out: expected a regular file, not a device, pipe or socket (a link to '/dev/full'), "
        "got 'full.png'"]


def test_a_full_disk_during_the_write_leaves_the_old_file_intact(work, capsys, monkeypatch):
    """ENOSPC in the middle of writing: one line naming the path and the reason, the old diagram is
    byte-identical and no temporary file is left beside it."""
    old = work / "case2.dot"
    old.write_text("digraph old {}\n")
    from flexform_drake.cli import diagram

    def full_disk(text, path, fmt=None):
        Path(path).write_text(text[: len(text) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(diagram, "write_graphviz", full_disk)
    before = _listing(work)
    _refused(capsys, ["diagram", "case2", "--out", "case2.dot"], "No space left on device")
    assert _listing(work) == before


def test_atomic_path_removes_the_temporary_file_on_failure(tmp_path):
    target = tmp_path / "table.csv"
    target.write_text("old\n")
    with pytest.raises(OSError):
        with cli_output.atomic_path(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".csv" and tmp != target
            tmp.write_text("half")
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    assert _listing(tmp_path) == {"table.csv": b"old\n"}
    cli_output.atomic_write_text(target, "new\n")
    assert _listing(tmp_path) == {"table.csv": b"new\n"}


def test_staged_directory_adds_all_files_or_none(tmp_path):
    out = tmp_path / "figs"
    with pytest.raises(RuntimeError):
        with cli_output.staged_directory(out) as stage:
            (stage / "a.png").write_bytes(b"a")
            raise RuntimeError("the second figure failed")
    assert _listing(tmp_path) == {} and not out.exists()
    with cli_output.staged_directory(out) as stage:
        (stage / "a.png").write_bytes(b"a")
        (stage / "b.png").write_bytes(b"b")
    assert _listing(tmp_path) == {"figs/a.png": b"a", "figs/b.png": b"b"}


# --- everything that can be checked is checked before the work ---------------------------------


def test_animate_to_an_unwritable_place_is_refused_before_the_simulation(work, capsys):
    unwritable = work / "locked"
    unwritable.mkdir()
    unwritable.chmod(0o500)
    try:
        probe_fails = True
        try:
            (unwritable / "probe").write_text("")
            probe_fails = False  # root ignores directory permissions: use a read-only file system instead
        except OSError:
            pass
        target = unwritable / "movie.html" if probe_fails else Path("/sys/flexform-test/movie.html")
        if not probe_fails and not Path("/sys").is_dir():
            pytest.skip("no unwritable place on this machine")
        before = _listing(work)
        _refused(capsys, ["simulate", "case2", "--animate", str(target)], "--animate: cannot write in")
        assert _listing(work) == before and not (work / "out").exists()  # no figures left behind
    finally:
        unwritable.chmod(0o700)


def test_bad_disturbance_flag_is_refused_before_the_simulation(work, capsys):
    _refused(capsys, ["simulate", "case2", "--camera-noise", "1e400"], "--camera-noise: must be finite")
    _refused(capsys, ["simulate", "case2", "--noise-seed", "2.5"], "--noise-seed: expected an integer")


# --- hostile YAML -------------------------------------------------------------------------------


@pytest.fixture(params=["libyaml", "python"])
def loader(request, monkeypatch):
    """Each YAML test runs on libyaml's parser (when PyYAML has it) and on the pure-Python fallback."""
    chosen = yaml_loader.LibyamlLoader if request.param == "libyaml" else yaml_loader.PythonLoader
    if chosen is None:
        pytest.skip("PyYAML without libyaml")
    monkeypatch.setattr(yaml_loader, "LOADER", chosen)
    return chosen


def _alias_bomb(levels: int = 9) -> str:
    lines = ["l0: &l0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k} [" + ", ".join([f"*l{k - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_before_it_is_expanded(loader):
    text = _alias_bomb()  # 9^9 ~ 3.9e8 nodes once expanded, from under 500 bytes
    assert len(text) < 500
    with pytest.raises(ScenarioFileError) as info:
        loads_scenario(text, "bomb.yaml")
    message = str(info.value)
    assert message.startswith("bomb.yaml: YAML refused") and f"more than {MAX_NODES} nodes" in message
    assert "\n" not in message and len(message) < 200


def test_an_alias_bomb_inside_a_field_is_shown_bounded(loader):
    """Below the node limit an expanded value still reaches the error message: it is shown cut short."""
    levels = ["&l0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    levels += [f"&l{k} [{', '.join([f'*l{k - 1}'] * 9)}]" for k in (1, 2, 3, 4)]
    text = GOOD.replace("duration: 100.0", f"duration: [{', '.join(levels)}]")  # 9^5 + ... numbers
    with pytest.raises(ScenarioFileError, match=r"^x.yaml: duration: expected a number, got \[\[1, 1") as info:
        loads_scenario(text, "x.yaml")
    assert len(str(info.value)) < 200


@pytest.mark.parametrize("text, fragment", [
    ("a: &a [*a]\n", "recursive alias"),
    ("a: " + "[" * 100_000 + "]" * 100_000 + "\n", "nest"),
    (GOOD.replace("duration: 100.0", "duration: " + "9" * 5000), "an integer with too many digits"),
    ("a: 1\n" * 10 + "b: [" + "1, " * 400_000 + "]\n", "too large for a scenario file"),
], ids=["recursive", "deep", "5000-digit-integer", "1.2-MB"])
def test_other_hostile_yaml_gives_one_line(loader, text, fragment):
    with pytest.raises(ScenarioFileError, match=fragment) as info:
        loads_scenario(text, "x.yaml")
    assert "\n" not in str(info.value)


def test_the_cli_refuses_an_alias_bomb_file(work, capsys):
    (work / "bomb.yaml").write_text(_alias_bomb())
    _refused(capsys, ["simulate", "bomb.yaml"], "bomb.yaml: YAML refused")


# --- numbers ------------------------------------------------------------------------------------


@pytest.mark.parametrize("old, new, fragment", [
    ("duration: 100.0", "duration: " + "9" * 400, "duration: must be at most MAX_DURATION"),
    ("  beta: 0.0", "  beta: 0.0\n  params: {L1: 1.0e200}", "manipulators[1].params.L1: must be at most 100 m"),
    ("duration: 100.0", "duration: 1.0e308", "duration: must be at most MAX_DURATION"),
], ids=["400-digit-duration", "L1-1e200", "duration-1e308"])
def test_huge_numbers_in_a_file_give_one_line(work, capsys, old, new, fragment):
    assert old in GOOD
    (work / "big.yaml").write_text(GOOD.replace(old, new, 1))
    _refused(capsys, ["simulate", "big.yaml"], fragment)


def test_duration_1e308_on_the_command_line_is_refused_with_the_documented_bound(work, capsys):
    line = _refused(capsys, ["simulate", "case2", "--duration", "1e308"], "--duration: must be at most")
    assert f"{checks.MAX_DURATION:g} s" in line


def test_checks_name_the_argument_and_bound_the_message():
    with pytest.raises(ValueError, match=r"^duration: must be at most MAX_DURATION = 10000 s, got <integer of"):
        checks.duration(10**400)
    with pytest.raises(TypeError, match=r"^k: expected a number, got True$"):
        checks.positive("k", True)
    with pytest.raises(ValueError, match=r"^integrator: unknown choice 'radau' \(did you mean 'radau3'\?\)"):
        checks.choice("integrator", "radau", ("radau3", "runge_kutta3"))
    with pytest.raises(TypeError, match=r"^monitor: expected True or False, got 1$"):
        checks.flag("monitor", 1)
    assert checks.flag("monitor", np.bool_(False)) is False
    with pytest.raises(ValueError, match=r"^--integrator: 'explicit_euler' is fixed-step .*; use one of "):
        checks.integrator("--integrator", "explicit_euler")
    with pytest.raises(ValueError, match=r"^integrator: unknown choice 'rk5'"):
        checks.integrator("integrator", "rk5")
    assert checks.integrator("integrator", None) is None
    assert checks.integrator("integrator", "radau3") == "radau3"
    bomb = [0.0]
    for _ in range(30):
        bomb = [bomb] * 10
    assert len(checks.show(bomb)) <= 60


# --- the Python API (sim.simulation.simulate): same clarity as the CLI ---------------------------------


def test_simulate_names_a_bad_max_step_and_a_fixed_step_integrator():
    """In a subprocess with a timeout, because an unchecked max_step=0 never finishes."""
    script = textwrap.dedent("""
        import flexform_drake as ff
        s = ff.paper_case(2)
        for kwargs in ({"max_step": 0}, {"integrator": "explicit_euler"}, {"duration": 1e308}):
            try:
                ff.simulate(s, **kwargs)
                print("accepted", kwargs)
            except (ValueError, TypeError) as exc:
                print(f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 3, proc.stdout
    assert lines[0].startswith("ValueError: max_step: "), lines[0]
    assert lines[1].startswith("ValueError: integrator: ") and "explicit_euler" in lines[1], lines[1]
    assert lines[2].startswith("ValueError: duration: must be at most"), lines[2]


# --- one declaration per field: YAML keys, flags and bounds from disturbances.SPECS -----


def test_each_disturbance_field_is_declared_once_and_every_entry_point_applies_it():
    import argparse

    from flexform_drake.cli import disturbance_flags
    from flexform_drake.scenario.disturbances import SPECS, Disturbances

    parser = argparse.ArgumentParser()
    disturbance_flags.add_disturbance_arguments(parser)
    helps = {a.option_strings[0]: a.help for a in parser._actions if a.option_strings}
    for name, spec in SPECS.items():
        assert spec.flag in helps and spec.help in helps[spec.flag]
        too_big = str(spec.maximum * 10 if not spec.integer else spec.maximum + 1)
        with pytest.raises(ValueError) as from_yaml:
            Disturbances.from_dict({name: float(too_big) if not spec.integer else int(too_big)})
        with pytest.raises(ValueError) as from_flag:
            disturbance_flags.disturbances_from_args(parser.parse_args([spec.flag, too_big]))
        yaml_reason = str(from_yaml.value).split(": ", 1)[1]
        flag_reason = str(from_flag.value).split(": ", 1)[1]
        assert str(from_flag.value).startswith(f"{spec.flag}: must be at most")
        assert yaml_reason == flag_reason, (yaml_reason, flag_reason)
