"""The notebooks run top to bottom (short horizons, no display) and are committed with outputs cleared.

Each notebook asserts its own results (e.g. notebook 1: the hand-built diagram matches ``simulate``;
3: Case 3 has finitely many reachable shapes, Case 4 none; 4: the scenario reaches its shape), so
running it is a test of those claims. MPLBACKEND=Agg: figures are drawn but not displayed.

The kernel is this interpreter (the venv's python): a ``python3`` kernelspec pointing at
``sys.executable`` is written to a temporary directory put first on JUPYTER_PATH, so a fresh clone
after ``pip install -e .[dev]`` needs no ``ipykernel install``.
"""

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
TIMEOUT = 600  # s per cell


@pytest.fixture
def kernel_env(tmp_path, monkeypatch):
    spec = tmp_path / "jupyter" / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (flexform-drake tests)", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    monkeypatch.setenv("FLEXFORM_NOTEBOOK_TEST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.delenv("DISPLAY", raising=False)
    return tmp_path


def _execute(nb, cwd):
    NotebookClient(nb, kernel_name="python3", timeout=TIMEOUT, resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def test_there_are_four_notebooks():
    assert [p.name[:2] for p in NOTEBOOKS] == ["1_", "2_", "3_", "4_"]


def test_the_kernel_is_this_interpreter(kernel_env):
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "display_name": "Python 3"}})
    nb.cells.append(nbformat.v4.new_code_cell("import os, sys; print(sys.executable); "
                                              "print(os.environ['FLEXFORM_NOTEBOOK_TEST'])"))
    out = _execute(nb, kernel_env).cells[0].outputs[0]["text"].split()
    assert out == [sys.executable, "1"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_clean(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.nbformat == 4
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)
    assert 'RUNNING_AS_TEST = os.environ.get("FLEXFORM_NOTEBOOK_TEST") == "1"' in code[0].source


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, kernel_env):
    nb = _execute(nbformat.read(path, as_version=4), kernel_env)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))  # every cell ran, in order
