"""Shared fixtures for the flexform-drake test suite."""

import atexit
import os
import shutil
import tempfile
import time

os.environ.setdefault("MPLBACKEND", "Agg")  # before anything imports matplotlib
# The compiled twins of this session (and of the notebooks' kernels, which inherit the environment)
# go to a fresh cache, not the user's: the suite then also measures the uncached build path.
if "FLEXFORM_CACHE_DIR" not in os.environ:
    os.environ["FLEXFORM_CACHE_DIR"] = tempfile.mkdtemp(prefix="flexform-test-cache-")
    atexit.register(shutil.rmtree, os.environ["FLEXFORM_CACHE_DIR"], ignore_errors=True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from flexform_drake.model.parameters import Kind, LinkParameters, Manipulator  # noqa: E402
from flexform_drake.scenario.paper import paper_case  # noqa: E402

# pytester runs user-style test files in tests/test_testing.py. The project's own plugin (fixtures
# paper_case, formation_run, ...) comes from the pytest11 entry point, as it does for users.
pytest_plugins = ["pytester"]

KINDS = (Kind.FULLY_ACTUATED, Kind.AP, Kind.PA)
_SESSION_START = time.perf_counter()


def pytest_terminal_summary(terminalreporter):
    """The suite's wall time and worker count, as the last line before pytest's own summary."""
    workers = getattr(terminalreporter.config.option, "numprocesses", None) or 1
    terminalreporter.write_line(f"flexform-drake suite: {time.perf_counter() - _SESSION_START:.0f} s wall on "
                                f"{workers} worker(s), {time.strftime('%Y-%m-%d')}, {os.cpu_count()} CPU(s)")


@pytest.fixture
def rng():
    """A seeded generator, so failures reproduce."""
    return np.random.default_rng(20240611)


@pytest.fixture(params=KINDS, ids=lambda k: k.value)
def kind(request):
    return request.param


@pytest.fixture
def random_manipulator(rng):
    """A factory: a manipulator of the given kind with random base, beta and (valid) link parameters."""

    def make(kind, beta=None):
        params = LinkParameters(
            m1=rng.uniform(0.3, 2.0), m2=rng.uniform(0.3, 2.0), I1=rng.uniform(0.005, 0.05),
            I2=rng.uniform(0.005, 0.05), L1=rng.uniform(0.2, 0.6), L2=rng.uniform(0.2, 0.6),
            K1=rng.uniform(1.0, 10.0), K2=rng.uniform(1.0, 10.0), l1=0.1, l2=0.1)
        params = params.replace(l1=rng.uniform(0.05, 1.0) * params.L1, l2=rng.uniform(0.05, 1.0) * params.L2)
        return Manipulator(kind=kind, base=rng.uniform(-3, 3, 2),
                           beta=rng.uniform(-np.pi, np.pi) if beta is None else beta,
                           params=params, q0=rng.uniform(-np.pi, np.pi, 2))

    return make


@pytest.fixture(scope="session")
def case2():
    return paper_case(2)


@pytest.fixture(scope="session")
def case3():
    return paper_case(3)


def henneberg_graph(num_nodes, rng):
    """A generically minimally rigid graph: a triangle, then each node joined to two earlier ones."""
    from flexform_drake.model.graph import FormationGraph

    edges = [(0, 1), (1, 2), (2, 0)]
    for k in range(3, num_nodes):
        a, b = rng.choice(k, size=2, replace=False)
        edges += [(int(a), k), (k, int(b))]
    return FormationGraph(num_nodes, edges)


@pytest.fixture
def random_scenario(rng, random_manipulator):
    """A factory: a random mixed team (random kinds, arms, bases, beta, q0, v0) on a rigid graph."""
    from flexform_drake.scenario.scenario import Scenario

    def make(num_nodes=6, method="distance", kinds=None):
        kinds = kinds or [KINDS[k] for k in rng.integers(0, 3, num_nodes)]
        manipulators = []
        for i, kind in enumerate(kinds):
            m = random_manipulator(kind)
            corner = 2.5 * np.array([np.cos(2 * np.pi * i / num_nodes), np.sin(2 * np.pi * i / num_nodes)])
            manipulators.append(m.replace(base=corner + rng.uniform(-0.2, 0.2, 2), q0=rng.uniform(-1.5, 1.5, 2),
                                          v0=rng.uniform(-0.3, 0.3, 2)))
        graph = henneberg_graph(num_nodes, rng)
        x_star = np.array([m.base for m in manipulators]) * 0.8 + rng.uniform(-0.2, 0.2, (num_nodes, 2))
        return Scenario(manipulators=tuple(manipulators), graph=graph, method=method, x_star=x_star,
                        k_s=rng.uniform(0.2, 0.8, graph.num_edges), k_d=rng.uniform(0.2, 0.8, num_nodes),
                        duration=5.0, name="random")

    return make


@pytest.fixture(scope="session")
def joint_space_case2_displacement():
    """The joint-space certificate of displacement Case 2 (the slowest certificate the suite checks),
    computed once per worker; tests that use it share the xdist group "joint_space_case2"."""
    from flexform_drake.analysis import certify

    return certify.certify(paper_case(2, "displacement"), max_boxes=300_000)

