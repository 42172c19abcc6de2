"""No test budgets a certifier in seconds: budgets count boxes or steps, so no verdict depends on the machine."""

import ast
from pathlib import Path

CERTIFIERS = {"certify", "certify_pose", "certified_empty", "certify_family"}


def _called_name(node: ast.Call) -> str:
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""


def _seconds_budgets(source: str) -> list[int]:
    """Line numbers of certifier calls given a seconds budget (keyword, or certified_empty's 2nd argument)."""
    lines = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Call) or _called_name(node) not in CERTIFIERS:
            continue
        if any(k.arg == "budget_seconds" for k in node.keywords):
            lines.append(node.lineno)
        elif (_called_name(node) == "certified_empty" and len(node.args) > 1
              and not (isinstance(node.args[1], ast.Constant) and node.args[1].value is None)):
            lines.append(node.lineno)
    return lines


def test_the_scan_sees_a_seconds_budget():
    assert _seconds_budgets("certify.certify(sc, budget_seconds=12)\ncertify.certified_empty(sc, 30)\n") == [1, 2]
    assert _seconds_budgets("certify.certify(sc, max_boxes=10)\ncertify.certified_empty(sc, None)\n") == []


def test_no_test_passes_a_seconds_budget_to_a_certifier():
    offenders = {p.name: _seconds_budgets(p.read_text()) for p in sorted(Path(__file__).parent.glob("*.py"))
                 if p.name != Path(__file__).name}
    assert {name: lines for name, lines in offenders.items() if lines} == {}
