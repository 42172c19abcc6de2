"""What a user of the package gets besides the code: licence, citation, changelog, API reference, install targets."""

import re
import tomllib
from pathlib import Path

import yaml

import flexform_drake as ff

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_license_file_is_the_bsd_3_clause_licence_pyproject_declares():
    assert _pyproject()["project"]["license"] == "BSD-3-Clause"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License")
    assert "Neither the name of the copyright holder nor the names of its" in text


def test_citation_cites_the_software_and_the_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["type"] == "software" and cff["version"] == _pyproject()["project"]["version"]
    paper = cff["preferred-citation"]
    assert [a["family-names"] for a in paper["authors"]] == ["Peng", "Jayawardhana", "Xin"]
    assert paper["title"].startswith("Distributed end-effector formation control for mixed fully- and under-actuated")


def test_the_changelog_has_an_unreleased_section():
    assert "## [Unreleased]" in (ROOT / "CHANGELOG.md").read_text()


def test_the_api_reference_documents_every_public_name():
    index = (ROOT / "docs" / "api" / "index.rst").read_text()
    documented = set(re.findall(r"^\.\. auto(?:class|function):: [\w.]+\.(\w+)$", index, flags=re.M))
    assert documented == set(ff.__all__) - {"__version__"}


def test_make_test_builds_the_api_reference_with_warnings_as_errors():
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^test: .*\bdocs\b", makefile, flags=re.M)
    (docs,) = re.findall(r"^docs: .*\n\t(.*)$", makefile, flags=re.M)
    assert "sphinx" in docs and " -W " in docs and "docs/api" in docs
    assert "sphinx.ext.autodoc" in (ROOT / "docs" / "api" / "conf.py").read_text()


def test_make_demo_installs_the_package_without_extras_and_make_test_with_dev():
    makefile = (ROOT / "Makefile").read_text()
    (demo_stamp,) = re.findall(r"^demo: (\S+)", makefile, flags=re.M)
    (demo_install,) = re.findall(rf"^{re.escape(demo_stamp)}: .*\n\t(.*)$", makefile, flags=re.M)
    assert demo_install.endswith("pip install --quiet -e .")
    (test_stamp,) = re.findall(r"^test: (\S+)", makefile, flags=re.M)
    (test_install,) = re.findall(rf"^{re.escape(test_stamp)}: .*\n\t(.*)$", makefile, flags=re.M)
    assert test_install.endswith('pip install --quiet -e ".[dev]"')


def test_ci_runs_the_packaging_check_on_the_built_wheel():
    assert "make package-check" in (ROOT / ".ci" / "run").read_text()
    script = (ROOT / ".ci" / "package_check").read_text()
    for step in ("pip wheel", "-m venv", "--no-deps --no-index", "flexform\" simulate case2 --json --no-figures",
                 "-m pytest"):
        assert step in script, step


def test_scenarios_doc_lists_every_notebook():
    text = (ROOT / "docs" / "scenarios.md").read_text()
    notebooks = sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb"))
    assert len(notebooks) >= 5
    for name in notebooks:
        assert f"`{name}`" in text, name


def test_readme_links_the_api_reference_licence_and_citation():
    readme = (ROOT / "README.md").read_text()
    for target in ("docs/api/index.rst", "LICENSE", "CITATION.cff", "CHANGELOG.md"):
        assert f"]({target})" in readme, target
