"""The ``flexform`` command line: ``flexform simulate|reachable|diagram|draw|sweep ...``.

Exit codes: 0 ok, 1 the job ran but its check failed (e.g. the formation was not reached),
2 bad input (one line on stderr naming what is wrong).

Boundary policy (every sub-command): all arguments are validated before any simulation or cluster work,
output locations included (``checks.output_file`` / ``checks.output_dir``: the parent is a
writable directory, the target is not a directory or a device); results are written to a temporary name
beside the target and renamed on success (``cli.output.atomic_path``, ``staged_directory``), so a failed
command leaves nothing partial. At the top level (``main``) a ValueError (every check in
``flexform_drake.checks``), an OSError (named with its path and reason: a full disk, a read-only file
system, ...) and a connection error become one line on stderr and exit 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import re
import sys
import warnings
from importlib.metadata import PackageNotFoundError, version

from flexform_drake import __version__
from flexform_drake.checks import did_you_mean
from flexform_drake.cli.output import os_error_message

# Sub-command modules of this package; each defines ``register(subparsers)``.
SUBCOMMANDS = ("simulate", "reachable", "diagram", "sweep")


class CommandError(Exception):
    """A user-facing failure: printed as one line, exit code ``code``."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error in the commands' dialect (no usage block), exit 2:
    ``flexform simulate: error: --starts: expected one argument (see --help)``."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {_in_dialect(message, self._option_string_actions)} (see --help)\n")


def _name(argument: str) -> str:
    """A flag as it is (``--starts``), a positional argument in lower case (``COMMAND`` -> ``command``)."""
    return argument if argument.startswith("-") else argument.lower()


def _in_dialect(message: str, options) -> str:
    """argparse's own messages as ``<flag>: <what is wrong>``, like the checks' (``flexform_drake.checks``)."""
    if m := re.fullmatch(r"argument (\S+): invalid choice: '(.*)' \(choose from (.*)\)", message):
        choices = [c.strip("'") for c in m[3].split(", ")]
        return (f"{_name(m[1])}: unknown choice {m[2]!r}{did_you_mean(m[2], choices)}; "
                f"expected one of {', '.join(choices)}")
    if m := re.fullmatch(r"argument (\S+): (.*)", message):
        return f"{_name(m[1])}: {m[2]}"
    if m := re.fullmatch(r"the following arguments are required: (.*)", message):
        return f"{_name(m[1].split(', ')[0])}: required"
    if m := re.fullmatch(r"unrecognized arguments: (\S+).*", message):
        if not m[1].startswith("-"):
            return f"{m[1]}: unexpected argument"
        return f"{m[1]}: unknown flag{did_you_mean(m[1], options)}"
    return message


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="flexform",
        description="Distributed end-effector formation control of flexible-joint manipulators (Drake).")
    parser.add_argument("--version", action="version", version=_version_text())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"flexform_drake.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"flexform_drake.cli.{name}":
                continue
            raise
        module.register(sub)
    parser.set_defaults(commands=sub.choices)  # name -> sub-command parser (see main)
    return parser


def _version_text() -> str:
    """'flexform-drake 0.1.0 (drake 1.51.1, Python 3.11.7)', read from the installed metadata (no Drake import)."""
    try:
        drake = version("drake")
    except PackageNotFoundError:
        drake = "not installed"
    return f"flexform-drake {__version__} (drake {drake}, Python {sys.version.split()[0]})"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # named by the sub-command's parser, which knows the flags to suggest
        args.commands[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    try:
        with warnings.catch_warnings():
            warnings.showwarning = functools.partial(_show_warning, args.command)
            return int(args.func(args) or 0)
    except CommandError as exc:
        print(f"flexform {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return exc.code
    except ValueError as exc:
        print(f"flexform {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"flexform {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `flexform simulate case2 | head`
        sys.stderr.close()
        return 0
    except (OSError, TimeoutError) as exc:  # a full disk, a read-only file system, a refused connection, ...
        text = os_error_message(exc) if isinstance(exc, OSError) else _one_line(exc)
        print(f"flexform {args.command}: error: {text}", file=sys.stderr)
        return 2


def _show_warning(command, message, category, filename, lineno, file=None, line=None) -> None:
    """A library warning as one line on stderr (``flexform simulate: warning: ...``), not Python's two."""
    print(f"flexform {command}: warning: {_one_line(message)}", file=sys.stderr if file is None else file)


def _one_line(exc: BaseException, limit: int = 400) -> str:
    """The first line of ``exc``'s message, at most ``limit`` characters (the type name if it is empty)."""
    text = str(exc).strip()
    first = text.splitlines()[0] if text else type(exc).__name__
    return first if len(first) <= limit else first[:limit - 3] + "..."
