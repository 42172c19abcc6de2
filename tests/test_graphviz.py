"""Graphviz export: committed diagrams match the code, the text is reproducible, rendering is optional."""

import re
from pathlib import Path

import pydot
import pytest

from flexform_drake.cli import main
from flexform_drake.scenario.files import load_scenario, paper_scenarios
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.viz import graphviz

DIAGRAMS = Path(__file__).resolve().parent.parent / "diagrams"
HAVE_DOT = graphviz.dot_program() is not None
needs_dot = pytest.mark.skipif(not HAVE_DOT, reason="Graphviz 'dot' is not installed")


@pytest.mark.parametrize("name", sorted(paper_scenarios()))
def test_committed_dot_matches_what_the_code_builds(name):
    committed = (DIAGRAMS / f"{name}.dot").read_text()
    built = graphviz.diagram_graphviz(load_scenario(DIAGRAMS / f"{name}.yaml"))
    assert committed == built, f"diagrams/{name}.dot is stale: run `python diagrams/regenerate.py` and commit"


def test_raw_drake_text_depends_on_the_process_but_canonical_text_does_not():
    first = build_formation_diagram(paper_case(2)).diagram.GetGraphvizString(max_depth=1)
    second = build_formation_diagram(paper_case(2)).diagram.GetGraphvizString(max_depth=1)
    assert first != second  # Drake's system ids are a global counter
    assert graphviz.canonical_graphviz(first) == graphviz.canonical_graphviz(second)


def test_canonical_text_keeps_everything_but_the_ids():
    raw = build_formation_diagram(paper_case(3)).diagram.GetGraphvizString(max_depth=1)
    canonical = graphviz.canonical_graphviz(raw)

    def shape(text):  # the text with every number in structural lines blanked, edge lines sorted
        lines = [re.sub(r"\d+", "#", line) if graphviz._STRUCTURAL.match(line) else line for line in text.splitlines()]
        return sorted(lines)

    assert shape(raw) == shape(canonical)
    systems = build_formation_diagram(paper_case(3)).diagram.GetSystems()
    assert sorted(re.findall(r"^s(\d+) \[", canonical, re.M), key=int) == [str(k + 1) for k in range(len(systems))]


def _edges_by_name(dot_text):
    """(source system, output port, destination system, input port) of every connection, by name."""
    names, ports, edges = {}, {}, set()
    for node, body in re.findall(r"^(s\d+) \[shape=none.*?label=<(.*?)>\];", dot_text, re.M | re.S):
        names[node] = re.search(r"name=(\S+)", body).group(1)
        for port, label in re.findall(r'PORT="([uy]\d+)"[^>]*>([^<]*)<', body):
            ports[node, port] = label
    for a, pa, b, pb in re.findall(r"^(s\d+):([uy]\d+):e -> (s\d+):([uy]\d+):w", dot_text, re.M):
        edges.add((names[a], ports[a, pa], names[b], ports[b, pb]))
    return edges


def _connections(diagram):
    """The same 4-tuples from Drake's own connection map."""
    return {(src.get_name(), src.get_output_port(int(out)).get_name(), dst.get_name(),
             dst.get_input_port(int(inp)).get_name()) for (dst, inp), (src, out) in diagram.connection_map().items()}


@pytest.mark.parametrize("name", ["case2", "case3-displacement"])
def test_committed_dot_has_exactly_the_diagrams_connections(name):
    diagram = build_formation_diagram(load_scenario(DIAGRAMS / f"{name}.yaml")).diagram
    assert _edges_by_name((DIAGRAMS / f"{name}.dot").read_text()) == _connections(diagram)


def test_committed_case2_shows_the_papers_graph():
    edges = _edges_by_name((DIAGRAMS / "case2.dot").read_text())
    assert ("manipulator_3", "camera_measurement", "controller_1", "neighbour_3") in edges  # diagonal edge 1-3
    assert ("manipulator_1", "camera_measurement", "controller_3", "neighbour_1") in edges
    assert ("controller_4", "actuation", "manipulator_4", "actuation") in edges
    assert ("manipulator_2", "state", "lyapunov", "manipulator_2_state") in edges
    assert not any(a == "manipulator_2" and b == "controller_4" for a, _, b, _ in edges)  # 2 and 4 are not neighbours


def test_canonical_dot_parses_as_graphviz():
    (graph,) = pydot.graph_from_dot_data(graphviz.diagram_graphviz(paper_case(2)))
    assert graph.get_name() == "_0"


def test_max_depth_zero_is_one_block():
    text = graphviz.diagram_graphviz(paper_case(2), max_depth=0)
    assert len(re.findall(r"^s\d+ \[", text, re.M)) == 1 and " -> " not in text


def test_python_and_symbolic_implementations_have_the_same_ports_and_wiring():
    symbolic = _edges_by_name(graphviz.diagram_graphviz(paper_case(2), implementation="symbolic"))
    python = _edges_by_name(graphviz.diagram_graphviz(paper_case(2), implementation="python"))
    assert symbolic == python


def test_labels_that_look_like_ids_are_left_alone():
    text = ("digraph _17 {\nsubgraph cluster17diagram {\nname=s17 cluster17\n}\n"
            "s4 [shape=none, label=<\nname=s4\n>];\n}\n")
    out = graphviz.canonical_graphviz(text)
    assert "digraph _0 {" in out and "subgraph cluster0diagram {" in out and "s1 [shape" in out
    assert "name=s17 cluster17" in out and "name=s4" in out


def test_missing_dot_gives_a_one_line_install_hint(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(graphviz, "dot_program", lambda: None)
    out = tmp_path / "c2.svg"
    assert main(["diagram", "case2", "--format", "svg", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "apt-get install graphviz" in err and "--format dot" in err
    assert not out.exists()


def test_dot_text_needs_no_dot_program(monkeypatch, tmp_path):
    monkeypatch.setattr(graphviz, "dot_program", lambda: None)
    out = tmp_path / "c2.dot"
    assert main(["diagram", "case2", "--out", str(out)]) == 0
    assert out.read_text() == graphviz.diagram_graphviz(paper_case(2))


def test_cli_writes_dot_to_stdout(capsys):
    assert main(["diagram", "case3", "--out", "-", "--max-depth", "all"]) == 0
    assert capsys.readouterr().out == graphviz.diagram_graphviz(paper_case(3), max_depth=None)


def test_cli_rejects_a_negative_depth(capsys):
    with pytest.raises(SystemExit) as info:
        main(["diagram", "case2", "--max-depth", "-3", "--out", "x.dot"])
    assert info.value.code == 2 and "--max-depth" in capsys.readouterr().err


@needs_dot
@pytest.mark.parametrize("fmt, magic", [("svg", b"<svg"), ("png", b"\x89PNG\r\n\x1a\n")])
def test_cli_renders_with_dot(tmp_path, fmt, magic):
    out = tmp_path / f"c2.{fmt}"
    assert main(["diagram", str(DIAGRAMS / "case2.yaml"), "--out", str(out)]) == 0
    data = out.read_bytes()
    assert magic in data[:400]
    if fmt == "svg":
        assert b"controller_4" in data and b"neighbour_3" in data


@needs_dot
def test_committed_svg_shows_every_system(tmp_path):
    svg = (DIAGRAMS / "case2.svg").read_text()
    for system in build_formation_diagram(paper_case(2)).diagram.GetSystems():
        assert f"name={system.get_name()}<" in svg
