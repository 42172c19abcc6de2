"""The pytest plugin of flexform-drake (registered as ``flexform`` by the ``pytest11`` entry point).

Installed with the package, so any test file in an environment that has flexform-drake can use:

Fixtures:

- ``paper_case``: the factory ``paper_case(case, method="distance", **overrides) -> Scenario``
  (cases 1-4 of the paper's Section 4).
- ``scenario_file``: ``scenario_file(path) -> Scenario``, a scenario YAML file; a relative path is
  taken from the directory of the test file first, then from the working directory.
- ``formation_run``: ``formation_run(scenario, **simulate_kwargs) -> SimulationResult``, where
  ``scenario`` is a Scenario, a paper case name ("case2") or a scenario file path (as above). Runs
  are cached for the whole session: two tests asking for the same run (equal scenarios, same
  arguments) simulate it once. ``simulate_kwargs`` go to ``flexform_drake.simulate`` (duration,
  integrator, controller_factory, build, ...).
- ``formation_result``: the run named by the test's ``formation_scenario`` marker.

Marker: ``@pytest.mark.formation_scenario(scenario, **simulate_kwargs)``, the run that the
``formation_result`` fixture gives the test.

Nothing heavy is imported until a fixture is used, so the plugin costs no start-up time in
sessions that do not use it.
"""

from __future__ import annotations

from pathlib import Path

import pytest

MARKER = "formation_scenario"


def pytest_configure(config):
    config.addinivalue_line(
        "markers", f"{MARKER}(scenario, **simulate_kwargs): the flexform run the formation_result fixture gives "
        "(a Scenario, a paper case name such as 'case2', or a scenario YAML file next to the test)")


def _resolve_path(spec: str | Path, test_dir: Path | None) -> Path:
    path = Path(spec).expanduser()
    if not path.is_absolute() and test_dir is not None and (test_dir / path).exists():
        return (test_dir / path).resolve()
    if path.exists():
        return path.resolve()
    where = f" (looked next to the test in {test_dir} and in {Path.cwd()})" if test_dir is not None else ""
    raise FileNotFoundError(f"scenario: no scenario file {str(spec)!r}{where}")


def resolve(scenario, test_dir: Path | None = None):
    """(Scenario, cache key) for a Scenario, a paper case name or a scenario file path."""
    from flexform_drake import checks
    from flexform_drake.scenario.paper import paper_case, paper_cases
    from flexform_drake.scenario.scenario import Scenario

    if isinstance(scenario, Scenario):
        from flexform_drake.scenario.files import dumps_scenario

        try:  # equal scenarios share a run; the file text holds every field
            return scenario, ("text", dumps_scenario(scenario))
        except (TypeError, ValueError):
            return scenario, ("object", id(scenario))
    checks.instance("scenario", scenario, (str, Path), "a Scenario, a paper case name or a file path")
    if isinstance(scenario, str) and scenario.lower() in paper_cases():
        return paper_case(scenario), ("case", scenario.lower())
    from flexform_drake.scenario.files import load_scenario

    path = _resolve_path(scenario, test_dir)
    return load_scenario(path), ("file", str(path), path.stat().st_mtime_ns)


def _kwargs_key(kwargs: dict) -> tuple:
    return tuple(sorted((k, v if isinstance(v, (int, float, str, bool, type(None))) else ("id", id(v)))
                        for k, v in kwargs.items()))


class FormationRuns:
    """Session cache of simulations, keyed by scenario and simulate() arguments."""

    def __init__(self):
        self._runs: dict = {}

    def run(self, scenario, test_dir: Path | None = None, **simulate_kwargs):
        from flexform_drake.sim.simulation import simulate

        sc, key = resolve(scenario, test_dir)
        key = (key, _kwargs_key(simulate_kwargs))
        if key not in self._runs:
            # Keep the scenario and the arguments alive: object keys are their ids.
            self._runs[key] = (simulate(sc, **simulate_kwargs), sc, simulate_kwargs)
        return self._runs[key][0]


@pytest.fixture(scope="session")
def _flexform_runs():
    return FormationRuns()


def _test_dir(request) -> Path | None:
    path = getattr(request, "path", None)
    return Path(path).parent if path is not None else None


@pytest.fixture(scope="session")
def paper_case():
    """The factory ``paper_case(case, method="distance", **overrides) -> Scenario``."""
    from flexform_drake.scenario.paper import paper_case as make

    return make


@pytest.fixture
def scenario_file(request):
    """``scenario_file(path) -> Scenario``: loads a scenario YAML file (relative to the test file)."""
    from flexform_drake.scenario.files import load_scenario

    test_dir = _test_dir(request)
    return lambda path: load_scenario(_resolve_path(path, test_dir))


@pytest.fixture
def formation_run(request, _flexform_runs):
    """``formation_run(scenario, **simulate_kwargs) -> SimulationResult``, cached for the session."""
    test_dir = _test_dir(request)

    def run(scenario, **simulate_kwargs):
        return _flexform_runs.run(scenario, test_dir, **simulate_kwargs)

    return run


@pytest.fixture
def formation_result(request, formation_run):
    """The run named by ``@pytest.mark.formation_scenario(scenario, **simulate_kwargs)``."""
    marker = request.node.get_closest_marker(MARKER)
    if marker is None or len(marker.args) != 1:
        raise pytest.UsageError(f"formation_result: mark the test with @pytest.mark.{MARKER}(scenario, ...) "
                                "naming one scenario")
    return formation_run(marker.args[0], **marker.kwargs)
