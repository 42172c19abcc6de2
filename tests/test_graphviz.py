"""Graphviz export: the formation view (default) and Drake's full view; committed diagrams match the code,
the text is reproducible, rendering (svg, png, pdf) is optional and measured."""

import re
from pathlib import Path

import numpy as np
import pydot
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput
from rewired import push_through_adder

from flexform_drake.cli import main
from flexform_drake.scenario.files import load_scenario, paper_scenarios
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim.compile import compile_formation
from flexform_drake.sim.diagram import add_formation, build_formation_diagram
from flexform_drake.viz import graphviz

DIAGRAMS = Path(__file__).resolve().parent.parent / "diagrams"
HAVE_DOT = graphviz.dot_program() is not None
needs_dot = pytest.mark.skipif(not HAVE_DOT, reason="Graphviz 'dot' is not installed")


@pytest.mark.parametrize("name", sorted(paper_scenarios()))
def test_committed_dot_matches_what_the_code_builds(name):
    scenario = load_scenario(DIAGRAMS / f"{name}.yaml")
    stale = "is stale: run `python diagrams/regenerate.py` and commit"
    formation = (DIAGRAMS / f"{name}.dot").read_text()
    assert formation == graphviz.formation_graphviz(scenario), f"diagrams/{name}.dot {stale}"
    full = (DIAGRAMS / f"{name}-full.dot").read_text()
    assert full == graphviz.diagram_graphviz(scenario), f"diagrams/{name}-full.dot {stale}"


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
def test_committed_full_dot_has_exactly_the_diagrams_connections(name):
    diagram = build_formation_diagram(load_scenario(DIAGRAMS / f"{name}.yaml")).diagram
    assert _edges_by_name((DIAGRAMS / f"{name}-full.dot").read_text()) == _connections(diagram)


def test_committed_full_case2_shows_the_papers_graph():
    edges = _edges_by_name((DIAGRAMS / "case2-full.dot").read_text())
    assert ("manipulator_3", "camera_measurement", "controller_1", "neighbour_3") in edges  # diagonal edge 1-3
    assert ("manipulator_1", "camera_measurement", "controller_3", "neighbour_1") in edges
    assert ("controller_4", "actuation", "manipulator_4", "actuation") in edges
    assert ("manipulator_2", "state", "lyapunov", "manipulator_2_state") in edges
    assert not any(a == "manipulator_2" and b == "controller_4" for a, _, b, _ in edges)  # 2 and 4 are not neighbours


def _formation_edges(dot_text):
    """(source, output port, destination, input port) of every edge of a formation view (from its tooltips)."""
    return set(re.findall(r'^  "\w+" -> "\w+" \[.*tooltip="(\w+)\.(\w+) -&gt; (\w+)\.(\w+)"\];$', dot_text, re.M))


def _formation_nodes(dot_text):
    return re.findall(r'^  "(\w+)" \[label=', dot_text, re.M)


def test_formation_view_draws_exactly_the_plant_and_controller_connections():
    handles = build_formation_diagram(paper_case(2))
    text = graphviz.formation_view(handles)
    shown = {f"manipulator_{i}" for i in range(1, 5)} | {f"controller_{i}" for i in range(1, 5)}
    assert sorted(_formation_nodes(text)) == sorted(shown)
    expected = {c for c in _connections(handles.diagram) if c[0] in shown and c[2] in shown}
    assert _formation_edges(text) == expected
    assert len(expected) == 4 * 2 + 2 * 5  # each arm's loop, and both directions of the 5 graph edges
    assert ("manipulator_3", "camera_measurement", "controller_1", "neighbour_3") in expected
    assert "not drawn: lyapunov, 8 loggers" in text


def test_formation_view_places_plants_by_their_bases():
    scenario = paper_case(2)
    text = graphviz.formation_graphviz(scenario)
    pos = {name: np.array([float(v) for v in xy.split(",")])
           for name, xy in re.findall(r'^  "(\w+)" \[.*pos="([-\d.]+,[-\d.]+)!"', text, re.M)}
    plants = np.array([pos[f"manipulator_{i + 1}"] for i in range(4)])
    bases = np.array([m.base for m in scenario.manipulators])
    scale = (plants[1] - plants[0]) / (bases[1] - bases[0])[0]
    np.testing.assert_allclose(plants - plants.mean(0), scale[0] * (bases - bases.mean(0)), atol=1e-3)


def test_formation_view_shows_cameras_and_saturations_that_disturbances_add():
    handles = build_formation_diagram(paper_case(2), disturbances={"camera_noise": 0.01, "torque_limit": 5.0})
    text = graphviz.formation_view(handles)
    nodes = set(_formation_nodes(text))
    assert {f"camera_{j}" for j in range(1, 5)} | {f"saturation_{i}" for i in range(1, 5)} <= nodes
    edges = _formation_edges(text)
    assert ("camera_3", "measurement", "controller_1", "neighbour_3") in edges
    assert ("manipulator_3", "camera_measurement", "camera_3", "camera_measurement") in edges
    assert ("controller_2", "actuation", "saturation_2", "u0") in edges
    assert ("saturation_2", "y0", "manipulator_2", "actuation") in edges
    assert not any(e[0].startswith("manipulator") and e[2].startswith("controller") and e[3].startswith("neighbour")
                   for e in edges)  # every camera link now goes through a camera


def _svg_size_px(svg: str) -> tuple[float, float]:
    """Width and height of an SVG written by Graphviz (in pt), as pixels at 96 dpi."""
    w, h = re.search(r'<svg width="([\d.]+)pt" height="([\d.]+)pt"', svg).groups()
    return float(w) * 96 / 72, float(h) * 96 / 72


@needs_dot
def test_case2_formation_view_fits_a_page_with_every_plant_and_controller_labelled():
    svg = graphviz.render(graphviz.formation_graphviz(paper_case(2)), "svg").decode()
    width, height = _svg_size_px(svg)
    assert width <= 1600 and height <= 1200, (width, height)
    assert 'transform="scale(1 1)' in svg  # natural size, not shrunk to fit
    texts = re.findall(r"<text[^>]*>([^<]*)</text>", svg)
    for i in range(1, 5):
        assert f"manipulator_{i}" in texts and f"controller_{i}" in texts


@needs_dot
def test_a_sixteen_arm_team_fits_the_same_page(random_scenario):
    # The Python systems have the symbolic ones' ports and wiring (tested above) and build 40x faster.
    text = graphviz.formation_graphviz(random_scenario(num_nodes=16), implementation="python")
    svg = graphviz.render(text, "svg").decode()
    width, height = _svg_size_px(svg)
    assert width <= 1600 and height <= 1200, (width, height)
    scale = float(re.search(r'transform="scale\(([\d.]+)', svg).group(1))
    assert scale >= 0.6  # labels stay readable (11 pt nodes at >= 6.6 pt)
    texts = re.findall(r"<text[^>]*>([^<]*)</text>", svg)
    assert all(f"manipulator_{i}" in texts and f"controller_{i}" in texts for i in range(1, 17))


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
    assert out.read_text() == graphviz.formation_graphviz(paper_case(2))
    assert main(["diagram", "case2", "--full", "--out", str(out)]) == 0
    assert out.read_text() == graphviz.diagram_graphviz(paper_case(2))


def test_cli_writes_dot_to_stdout(capsys):
    assert main(["diagram", "case3", "--out", "-", "--full", "--max-depth", "all"]) == 0
    assert capsys.readouterr().out == graphviz.diagram_graphviz(paper_case(3), max_depth=None)


def test_cli_rejects_a_negative_depth(capsys, tmp_path):
    assert main(["diagram", "case2", "--full", "--max-depth", "-3", "--out", str(tmp_path / "x.dot")]) == 2
    assert capsys.readouterr().err.strip() == "flexform diagram: error: --max-depth: must be at least 0, got -3"


def test_cli_max_depth_needs_full(capsys, tmp_path):
    assert main(["diagram", "case2", "--max-depth", "2", "--out", str(tmp_path / "x.dot")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--max-depth" in err and "--full" in err


@pytest.mark.parametrize("name", ["x.jpg", "x.txt"])
def test_cli_refuses_an_unknown_suffix_in_one_line(capsys, tmp_path, name):
    out = tmp_path / name
    assert main(["diagram", "case2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err and ".pdf" in err
    assert not out.exists()


def test_pdf_without_dot_is_refused_in_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(graphviz, "dot_program", lambda: None)
    out = tmp_path / "x.pdf"
    assert main(["diagram", "case2", "--out", str(out)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not out.exists()


@needs_dot
def test_cli_writes_a_real_pdf(tmp_path):
    out = tmp_path / "x.pdf"
    assert main(["diagram", "case2", "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")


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
def test_cli_full_view_names_every_system(tmp_path):
    out = tmp_path / "full.svg"
    assert main(["diagram", "case2", "--full", "--out", str(out)]) == 0
    svg = out.read_text()
    for system in build_formation_diagram(paper_case(2)).diagram.GetSystems():
        assert f"name={system.get_name()}<" in svg


def test_committed_svg_is_the_formation_view():
    svg = (DIAGRAMS / "case2.svg").read_text()
    texts = re.findall(r"<text[^>]*>([^<]*)</text>", svg)
    assert all(f"manipulator_{i}" in texts and f"controller_{i}" in texts for i in range(1, 5))
    assert not any(t.endswith("_logger") for t in texts)


def _pushed_through_adder(scenario):
    """Arm 1 pushed through an Adder, and a U logger on the side (a sink)."""
    return push_through_adder(scenario, 0, extra=lambda builder, handles: LogVectorOutput(
        handles.lyapunov.GetOutputPort("U"), builder).set_name("U_logger"))


def test_a_push_inserted_into_the_loop_is_drawn_in_the_loop():
    handles = _pushed_through_adder(paper_case(2))
    text = graphviz.formation_graphviz(handles)  # the handles of the user's own diagram
    assert {"push", "sum_1"} <= set(_formation_nodes(text))
    edges = _formation_edges(text)
    assert ("controller_1", "actuation", "sum_1", "u0") in edges
    assert ("push", "y0", "sum_1", "u1") in edges
    assert ("sum_1", "sum", "manipulator_1", "actuation") in edges
    assert not any(e[0] == "controller_1" and e[2] == "manipulator_1" for e in edges)  # no wire that is not there
    assert "added to the loop: sum_1, push" in text
    assert "not drawn: lyapunov, 9 loggers" in text  # the U logger is a sink: named, not drawn


def test_an_external_torque_is_drawn_into_its_plant():
    builder = DiagramBuilder()
    handles = add_formation(builder, paper_case(2))
    push = builder.AddNamedSystem("push", ConstantVectorSource(np.array([0.0, 0.2])))
    builder.Connect(push.get_output_port(), handles.plants[2].GetInputPort("external_torque"))
    text = graphviz.formation_graphviz(handles.build(builder))
    assert ("push", "y0", "manipulator_3", "external_torque") in _formation_edges(text)
    assert re.search(r'"push" -> "manipulator_3" \[label="τ_ext"', text)


def test_formation_graphviz_of_a_twin_draws_its_source_diagram(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXFORM_CACHE_DIR", str(tmp_path))
    handles = _pushed_through_adder(paper_case(2))
    twin = compile_formation(handles)
    assert twin is not None
    assert graphviz.formation_graphviz(twin) == graphviz.formation_graphviz(handles)


def test_formation_graphviz_refuses_other_things_in_one_line():
    with pytest.raises(TypeError, match=r"source: expected a Scenario or a formation's handles \(FormationDiagram\), "
                                        r"got 'case2'"):
        graphviz.formation_graphviz("case2")
