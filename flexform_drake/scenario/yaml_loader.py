"""Scenario YAML text -> plain data, in bounded time and memory whatever the text holds.

``parse_yaml(text, source)`` is PyYAML's SafeLoader (no Python objects, no code; libyaml's parser
when PyYAML has it, ``PythonLoader`` otherwise) with four changes:

- repeated keys in a mapping are an error (YAML would keep the last one silently);
- ``1e-8`` reads as a float (YAML 1.1 wants ``1.0e-8``);
- the document is bounded before anything is built from it: at most ``MAX_TEXT_CHARS`` characters,
  ``MAX_NODES`` nodes *after alias expansion* (an "alias bomb", where each level repeats the previous
  one nine times, reaches 10^9 nodes from a few hundred bytes), nesting at most ``MAX_DEPTH`` deep,
  and no recursive aliases. The count is made on the composed node graph, where an alias is the same
  node object as its anchor, so it costs one pass over the distinct nodes;
- every failure, PyYAML's and these, is one ``ScenarioFileError`` line naming ``source``, the line
  and column when known.

``number_from_text`` reads the numbers that files may write as arithmetic in pi (``-pi/2``).
"""

from __future__ import annotations

import ast
import math
import operator
import re

import yaml

from flexform_drake.checks import show

MAX_TEXT_CHARS = 1_000_000  # characters of one scenario file (a 1024-arm team is about 200 000)
MAX_NODES = 200_000  # YAML nodes after alias expansion (scalars, lists and mappings)
MAX_DEPTH = 50  # nesting of lists and mappings (a scenario file needs 4)


class ScenarioFileError(ValueError):
    """A bad scenario file; the message is one line: ``<file>: <field path>: <what is wrong>``."""


class _Checks:
    """What every loader here adds to a SafeLoader: bounded composition, repeated keys refused."""

    _depth = 0

    def compose_node(self, parent, index):
        # Composition recurses once per level: stop at MAX_DEPTH, long before Python's recursion limit.
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _TooLarge(f"nested more than {MAX_DEPTH} levels deep", self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def get_single_node(self):
        node = super().get_single_node()
        if node is not None:
            _check_size(node)
        return node

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                repeated = key in seen
            except TypeError:  # unhashable key: let SafeLoader report it
                break
            if repeated:
                raise yaml.constructor.ConstructorError(
                    "while reading a mapping", node.start_mark, f"repeated key {show(key)}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class PythonLoader(_Checks, yaml.SafeLoader):
    """The checks on PyYAML's pure-Python SafeLoader (the fallback when PyYAML has no libyaml)."""


try:  # libyaml's scanner and parser (about 5x faster), with PyYAML's Python composer so the checks apply
    from yaml._yaml import CParser
except ImportError:  # PyYAML built without libyaml
    CParser = None
    LibyamlLoader = None
else:
    class LibyamlLoader(_Checks, yaml.composer.Composer, CParser, yaml.constructor.SafeConstructor,
                        yaml.resolver.Resolver):
        """The checks on libyaml's parser: events from C, nodes composed (and counted) in Python."""

        def __init__(self, stream):
            CParser.__init__(self, stream)
            yaml.composer.Composer.__init__(self)
            yaml.constructor.SafeConstructor.__init__(self)
            yaml.resolver.Resolver.__init__(self)


for _loader in (PythonLoader, LibyamlLoader):
    if _loader is not None:
        _loader.add_implicit_resolver(  # 1e-8 as a float (YAML 1.1 wants 1.0e-8)
            "tag:yaml.org,2002:float",
            re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
            list("-+0123456789"))
# The loader parse_yaml uses; tests run both.
LOADER = LibyamlLoader or PythonLoader


class _TooLarge(Exception):
    def __init__(self, message: str, mark):
        super().__init__(message)
        self.mark = mark


def _children(node) -> list:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def _check_size(root) -> None:
    """Raises _TooLarge when the expanded tree under ``root`` has more than MAX_NODES nodes, is deeper than
    MAX_DEPTH or is recursive. Iterative post-order walk with the expanded size of each distinct node memoised."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            total = 1 + sum(size[id(c)] for c in _children(node))
            if total > MAX_NODES:
                raise _TooLarge(f"the document expands to more than {MAX_NODES} nodes "
                                "(aliases repeating aliases?)", node.start_mark)
            size[key] = total
            continue
        if key in size:
            continue
        if key in on_path:
            raise _TooLarge("a recursive alias (a value that contains itself)", node.start_mark)
        if len(on_path) >= MAX_DEPTH:
            raise _TooLarge(f"nested more than {MAX_DEPTH} levels deep", node.start_mark)
        on_path.add(key)
        stack.append((node, True))
        for child in _children(node):
            if id(child) in on_path:
                raise _TooLarge("a recursive alias (a value that contains itself)", child.start_mark)
            if id(child) not in size:
                stack.append((child, False))


def _where(mark) -> str:
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""


def parse_yaml(text: str, source: str):
    """Plain data (dicts, lists, str, int, float, bool, None) from YAML ``text``, bounded as described above.

    Raises:
        ScenarioFileError: one line ``<source>: <kind of error>[ at line L, column C]: <what>``.
    """
    if len(text) > MAX_TEXT_CHARS:
        raise ScenarioFileError(f"{source}: too large for a scenario file ({len(text)} characters, "
                                f"at most {MAX_TEXT_CHARS})")
    try:
        return yaml.load(text, Loader=LOADER)  # noqa: S506 - LOADER is a SafeLoader
    except _TooLarge as exc:
        raise ScenarioFileError(f"{source}: YAML refused{_where(exc.mark)}: {exc}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        what = "; ".join(" ".join(str(s).split())[:200] for s in (exc.context, exc.problem) if s)
        kind = "YAML error" if isinstance(exc, yaml.constructor.ConstructorError) else "YAML syntax error"
        raise ScenarioFileError(f"{source}: {kind}{_where(mark)}: {what}") from None
    except yaml.YAMLError as exc:
        raise ScenarioFileError(f"{source}: YAML error: {' '.join(str(exc).split())[:200]}") from None
    except RecursionError:
        raise ScenarioFileError(f"{source}: YAML refused: nested too deeply") from None
    except ValueError as exc:  # an integer literal beyond Python's digit limit for int()
        what = "an integer with too many digits" if "digits" in str(exc) else " ".join(str(exc).split())[:200]
        raise ScenarioFileError(f"{source}: YAML error: {what}") from None


# Numbers may be written as arithmetic on literals and pi ("-pi/2", "2*pi/3").
_OPERATORS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
              ast.Pow: operator.pow, ast.USub: operator.neg, ast.UAdd: operator.pos}
_CONSTANTS = {"pi": math.pi}


def _evaluate(node):
    if isinstance(node, ast.Expression):
        return _evaluate(node.body)
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id in _CONSTANTS:
        return _CONSTANTS[node.id]
    if isinstance(node, ast.BinOp) and type(node.op) in _OPERATORS:
        return _OPERATORS[type(node.op)](_evaluate(node.left), _evaluate(node.right))
    if isinstance(node, ast.UnaryOp) and type(node.op) in _OPERATORS:
        return _OPERATORS[type(node.op)](_evaluate(node.operand))
    raise ValueError


def number_from_text(text: str) -> float | None:
    """The value of ``text`` written as arithmetic (+ - * / **, unary -) on numbers and ``pi``; None if it
    is not such an expression (or longer than 100 characters, or overflows)."""
    if len(text) > 100:
        return None
    try:
        return float(_evaluate(ast.parse(text.strip(), mode="eval")))
    except (SyntaxError, ValueError, ZeroDivisionError, OverflowError, TypeError, RecursionError, MemoryError):
        return None
