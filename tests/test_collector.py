"""simulate builds its diagram and twin with Python's cyclic garbage collector paused, and leaves the
collector as it found it (on or off), also after an error."""

import gc

import pytest

import flexform_drake as ff
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim import diagram as diagram_module
from flexform_drake.sim import toolchain
from flexform_drake.sim.simulation import collector_paused


@pytest.fixture
def seen(monkeypatch, tmp_path):
    """Whether the collector was on each time a formation was added to a builder (an empty twin cache)."""
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))
    states = []
    add = diagram_module.add_formation

    def recorded(*args, **kwargs):
        states.append(gc.isenabled())
        return add(*args, **kwargs)

    monkeypatch.setattr(diagram_module, "add_formation", recorded)
    return states


@pytest.fixture
def collector():
    """The collector's state restored after the test, whatever it did."""
    enabled = gc.isenabled()
    yield
    (gc.enable if enabled else gc.disable)()


def test_the_build_runs_with_the_collector_paused_and_it_is_on_after(seen, collector):
    gc.enable()
    ff.simulate(paper_case(2), duration=0.2)
    ff.simulate(paper_case(2), duration=0.2, compiled=False)
    assert seen == [False, False]
    assert gc.isenabled()


def test_a_collector_that_was_off_stays_off(seen, collector):
    gc.disable()
    ff.simulate(paper_case(2), duration=0.2)
    assert seen == [False] and not gc.isenabled()


def test_the_collector_is_restored_after_an_error(collector):
    gc.enable()
    with pytest.raises(RuntimeError, match="inside"):
        with collector_paused():
            assert not gc.isenabled()
            with collector_paused():  # nested: still paused, then the outer one restores
                pass
            assert not gc.isenabled()
            raise RuntimeError("inside")
    assert gc.isenabled()
