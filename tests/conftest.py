"""Shared fixtures for the flexform-drake test suite."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # before anything imports matplotlib

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from flexform_drake.parameters import Kind, LinkParameters, Manipulator  # noqa: E402
from flexform_drake.scenario import paper_case  # noqa: E402

KINDS = (Kind.FULLY_ACTUATED, Kind.AP, Kind.PA)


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
