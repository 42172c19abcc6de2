"""The notebooks pass "Run All" exactly as a user runs them (full horizons, no shortened test mode) and are
committed with outputs cleared.

Each notebook asserts its own results (e.g. notebook 1: the hand-built diagram gives ``simulate``'s final
state to the last bit; 2: Cases 2 and 3 reach their shapes; 3: Case 1 a 2-D set, Case 2 curves, Case 3
finitely many reachable shapes, Case 4 none; 4: the scenario reaches its shape), so running it is a test
of those claims. MPLBACKEND=Agg: figures are drawn but not displayed. Marked slow (CI runs them): about
75 s for notebooks 1-5 together on this machine (2 shared cores).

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
    monkeypatch.delenv("FLEXFORM_NOTEBOOK_TEST", raising=False)  # no shortened mode: what a user runs
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.delenv("DISPLAY", raising=False)
    return tmp_path


def _execute(nb, cwd):
    NotebookClient(nb, kernel_name="python3", timeout=TIMEOUT, resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def test_the_notebooks_are_numbered_in_order():
    assert [p.name[:2] for p in NOTEBOOKS] == [f"{k}_" for k in range(1, len(NOTEBOOKS) + 1)]
    assert len(NOTEBOOKS) >= 4


def test_the_kernel_is_this_interpreter(kernel_env):
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "display_name": "Python 3"}})
    nb.cells.append(nbformat.v4.new_code_cell("import os, sys; print(sys.executable); "
                                              "print(os.environ.get('FLEXFORM_NOTEBOOK_TEST', 'unset'))"))
    out = _execute(nb, kernel_env).cells[0].outputs[0]["text"].split()
    assert out == [sys.executable, "unset"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_clean(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.nbformat == 4
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_at_full_horizon(path, kernel_env):
    nb = _execute(nbformat.read(path, as_version=4), kernel_env)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))  # every cell ran, in order
