"""Regenerates the paper scenarios in this folder and their Graphviz diagrams.

    python diagrams/regenerate.py

writes case1..case4.yaml and case1-displacement..case4-displacement.yaml from
``flexform_drake.scenario.paper.paper_case`` (via ``save_scenario``), then, from each YAML as loaded,
<name>.dot and <name>.svg (the formation view, i.e. what ``flexform diagram diagrams/<name>.yaml
--out diagrams/<name>.svg`` writes; the .svg only when Graphviz's ``dot`` is installed) and
<name>-full.dot (Drake's full view at ``--full --max-depth 1``).
tests/test_graphviz.py fails when a committed .dot differs from what the code builds now.
"""

from pathlib import Path

from flexform_drake.scenario.files import write_paper_scenarios
from flexform_drake.viz.graphviz import write_paper_diagrams

HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    for path in write_paper_scenarios(HERE) + write_paper_diagrams(HERE):
        print(path.relative_to(HERE.parent))
