"""Shared translation units compiled once into the cache (``toolchain.start_object``): in the
background, linked by every library after, compiled again when the background compiler failed or
the cached object does not link, and never an error of their own."""

import ctypes

import pytest

import flexform_drake as ff
from flexform_drake.scenario.paper import paper_case
from flexform_drake.sim import compile as compile_module
from flexform_drake.sim import toolchain
from flexform_drake.warning_categories import TwinCacheWarning

SHARED = ("shared.c", "int shared(void) { return 40; }\n", ("-DUNUSED",))


def _library(n: int, cache):
    """A library of the shared unit and one of its own, compiled into ``cache``."""
    own = (f"own{n}.c", f"int shared(void);\nint own{n}(void) {{ return shared() + {n}; }}\n")
    target = toolchain._compile([SHARED, own], toolchain.find_compiler(), cache / f"twin{n}.so")
    return getattr(ctypes.CDLL(str(target)), f"own{n}")()


@pytest.fixture
def compiled(monkeypatch):
    """The file names the compiler was started on, in order."""
    names = []
    start = toolchain._start

    def counted(compiler, work, name, text, flags):
        names.append(name)
        return start(compiler, work, name, text, flags)

    monkeypatch.setattr(toolchain, "_start", counted)
    return names


def _objects(cache):
    return sorted(p.name for p in cache.glob("flexform-object-*.o"))


def test_a_started_unit_compiles_once_for_every_library(tmp_path, compiled):
    toolchain.start_object(*SHARED, cache_dir=tmp_path)
    toolchain.start_object(*SHARED, cache_dir=tmp_path)  # under way: not started again
    assert compiled == ["shared.c"]
    assert _library(1, tmp_path) == 41
    assert _library(2, tmp_path) == 42
    assert compiled == ["shared.c", "own1.c", "own2.c"]
    assert len(_objects(tmp_path)) == 1
    assert [p.name for p in tmp_path.iterdir() if p.is_dir()] == []  # no work directory left
    toolchain.start_object(*SHARED, cache_dir=tmp_path)  # cached: nothing to do
    assert compiled == ["shared.c", "own1.c", "own2.c"]


def test_a_unit_never_started_is_compiled_with_the_library_and_not_cached(tmp_path, compiled):
    assert _library(1, tmp_path) == 41
    assert compiled == ["shared.c", "own1.c"] and _objects(tmp_path) == []


def test_a_failed_background_compiler_leaves_the_library_to_compile_the_unit(tmp_path, compiled, monkeypatch):
    monkeypatch.setattr(toolchain, "CFLAGS", (*toolchain.CFLAGS, "-fno-such-flag-anywhere"))
    toolchain.start_object(*SHARED, cache_dir=tmp_path)
    with pytest.raises(toolchain.CompilerUnavailable, match="failed"):  # the same error as without it
        _library(1, tmp_path)
    assert compiled == ["shared.c", "own1.c", "shared.c"] and _objects(tmp_path) == []
    monkeypatch.undo()
    assert _library(1, tmp_path) == 41


def test_a_cached_object_that_does_not_link_is_removed_and_compiled_again(tmp_path, compiled):
    toolchain.start_object(*SHARED, cache_dir=tmp_path)
    toolchain._finish_all()
    (path,) = tmp_path.glob("flexform-object-*.o")
    path.write_bytes(b"not an object file")
    with pytest.warns(TwinCacheWarning, match="do not link"):
        assert _library(1, tmp_path) == 41
    assert compiled == ["shared.c", "own1.c", "shared.c", "own1.c"]
    assert not path.exists()


def test_without_a_compiler_or_a_writable_cache_nothing_starts(tmp_path, compiled, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    toolchain.start_object(*SHARED, cache_dir=tmp_path / "cache")
    monkeypatch.delenv("CC")
    blocked = tmp_path / "file"
    blocked.write_text("")
    toolchain.start_object(*SHARED, cache_dir=blocked / "cache")  # its parent is a file
    assert compiled == [] and not (tmp_path / "cache").exists()


def test_finishing_at_exit_puts_the_object_in_the_cache(tmp_path):
    toolchain.start_object(*SHARED, cache_dir=tmp_path)
    toolchain._finish_all()
    assert len(_objects(tmp_path)) == 1 and not toolchain._COMPILING
    assert [p for p in tmp_path.iterdir() if p.is_dir()] == []


def test_simulate_compiles_the_integrator_once_per_cache(tmp_path, compiled, monkeypatch):
    monkeypatch.setenv(toolchain.CACHE_ENV, str(tmp_path))
    ff.simulate(paper_case(2), duration=0.2)
    assert compiled == ["advance.c", "energy.c", "rhs.c"]
    assert len(_objects(tmp_path)) == 1
    ff.simulate(paper_case(3), duration=0.2)  # another library: its own units only
    assert compiled == ["advance.c", "energy.c", "rhs.c", "energy.c", "rhs.c"]
    assert compile_module._integrator_unit()[0] == "advance.c"
