"""The public API at the top of the package: what users may rely on (``flexform_drake.__all__``)."""

import subprocess
import sys
from importlib.metadata import version

import pytest

import flexform_drake as ff


@pytest.mark.parametrize("name", [n for n in ff.__all__ if n != "__version__"])
def test_every_public_name_resolves(name):
    assert getattr(ff, name) is not None


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        ff.simulat  # noqa: B018


def test_version_is_the_installed_distributions():
    assert ff.__version__ == version("flexform-drake")


def test_import_loads_no_drake():
    """``import flexform_drake`` (and so ``flexform --version``) stays fast: Drake loads on first use."""
    code = "import sys, flexform_drake; print('pydrake' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_readme_snippet_runs_on_the_public_api():
    scenario = ff.paper_case(2, duration=1.0)
    handles = ff.build_formation_diagram(scenario)
    assert handles.controllers[2].GetInputPort("neighbour_4").size() == 4
    result = ff.simulate(scenario)
    assert isinstance(result, ff.SimulationResult) and isinstance(result.monitor, ff.MonitorVerdict)
    assert result.monitor.status == "ok"


def test_flexform_version_names_the_package_and_drake(capsys):
    from flexform_drake.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"flexform-drake {ff.__version__} (drake {version('drake')}")
