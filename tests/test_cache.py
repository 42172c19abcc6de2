"""The compiled twin's library cache: keyed by structure and parameters, and healing itself."""

import ctypes
import dataclasses
import shutil
import subprocess

import numpy as np
import pytest

from flexform_drake.sim import csources, toolchain
from flexform_drake.sim.compile import compile_formation
from flexform_drake.sim.diagram import build_formation_diagram
from flexform_drake.warning_categories import FlexformWarning, TwinCacheWarning, TwinFallbackWarning


def _compiled(scenario, cache):
    twin = compile_formation(build_formation_diagram(scenario), cache_dir=cache)
    assert twin is not None
    return twin


@pytest.fixture
def cached_name(case2, tmp_path):
    """The file name of Case 2's library (compiled once into a cache of its own)."""
    return _compiled(case2, tmp_path / "first").library.path.name


def _same_rhs(twin, reference, rng):
    x = rng.uniform(-1.0, 1.0, reference.library.num_states)
    np.testing.assert_array_equal(twin.library.rhs(x).copy(), reference.library.rhs(x).copy())


def test_a_cache_hit_writes_no_c_source(case2, tmp_path, monkeypatch):
    first = _compiled(case2, tmp_path)
    for writer in ("rhs_source", "rhs_units"):
        monkeypatch.setattr(csources, writer, lambda *a, **k: pytest.fail("C source written on a cache hit"))
    second = _compiled(case2, tmp_path)
    assert second.cached and second.library.path == first.library.path


def test_the_key_holds_parameters_not_initial_states(case2, tmp_path):
    first = _compiled(case2, tmp_path)
    moved = dataclasses.replace(case2, manipulators=tuple(dataclasses.replace(m, q0=m.q0 + 0.1)
                                                          for m in case2.manipulators))
    assert _compiled(moved, tmp_path).library.path == first.library.path  # a sweep over q(0) reuses it
    stiffer = dataclasses.replace(case2, k_s=np.asarray(case2.k_s) * 1.5)
    other = _compiled(stiffer, tmp_path)
    assert not other.cached and other.library.path != first.library.path


@pytest.mark.parametrize("damage", ["random bytes", "empty", "no symbols"])
def test_a_cached_library_that_does_not_load_is_rebuilt(case2, tmp_path, cached_name, damage, rng):
    cache = tmp_path / "damaged"
    cache.mkdir()
    target = cache / cached_name
    if damage == "random bytes":
        target.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    elif damage == "empty":
        target.write_bytes(b"")
    else:  # a real shared library, without the twin's functions
        (tmp_path / "empty.c").write_text("int flexform_nothing(void) { return 0; }\n")
        subprocess.run([toolchain.find_compiler(), "-shared", "-fPIC", "-o", str(target), str(tmp_path / "empty.c")],
                       check=True)
    with pytest.warns(TwinCacheWarning, match="does not load"):
        twin = _compiled(case2, cache)
    assert not twin.cached
    _same_rhs(twin, _compiled(case2, tmp_path / "first"), rng)
    again = _compiled(case2, cache)  # healed: an ordinary hit from now on
    assert again.cached


def test_the_run_falls_back_only_when_the_rebuild_fails(case2, tmp_path, cached_name, monkeypatch):
    cache = tmp_path / "damaged"
    cache.mkdir()
    (cache / cached_name).write_bytes(b"\x7fELF truncated")

    def failing(*args, **kwargs):
        raise toolchain.CompilerUnavailable("cc failed: out of disk space")

    monkeypatch.setattr(toolchain, "_compile", failing)
    with pytest.warns(FlexformWarning) as notices:
        assert compile_formation(build_formation_diagram(case2), cache_dir=cache) is None
    kinds = [type(n.message) for n in notices]
    assert kinds == [TwinCacheWarning, TwinFallbackWarning]
    assert "out of disk space" in str(notices[1].message)
    assert not (cache / cached_name).exists()  # the damaged file is gone either way


def test_an_unusable_cache_directory_compiles_into_a_temporary_one(case2, tmp_path, monkeypatch, rng):
    taken = tmp_path / "a-file"
    taken.write_text("not a directory")
    fallback = tmp_path / "temporary" / "twin"
    monkeypatch.setattr(toolchain, "temporary_cache_directory", lambda: fallback)
    with pytest.warns(TwinCacheWarning, match=str(taken)):
        twin = compile_formation(build_formation_diagram(case2), cache_dir=taken)
    assert twin is not None and twin.library.path.parent == fallback
    _same_rhs(twin, _compiled(case2, tmp_path / "first"), rng)
    with pytest.warns(TwinCacheWarning):
        assert compile_formation(build_formation_diagram(case2), cache_dir=taken).cached  # found there again


def test_a_read_only_cache_with_the_library_is_used_as_it_is(case2, tmp_path, cached_name):
    cache = tmp_path / "read-only"
    cache.mkdir()
    shutil.copy(tmp_path / "first" / cached_name, cache / cached_name)
    cache.chmod(0o555)
    try:
        assert _compiled(case2, cache).cached
    finally:
        cache.chmod(0o755)


def test_the_fallback_warning_can_be_filtered(case2, tmp_path, monkeypatch, recwarn):
    import warnings

    monkeypatch.setenv("CC", "/nonexistent/cc")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TwinFallbackWarning)
        assert compile_formation(build_formation_diagram(case2), cache_dir=tmp_path) is None
    assert not recwarn.list


def test_a_source_that_cannot_be_made_stops_the_compilers_already_started(tmp_path):
    started = []

    def sources():
        yield "first.c", "int first(void) { return 1; }\n"
        started.append(True)
        raise toolchain.CompilerUnavailable("the second source could not be made")

    with pytest.raises(toolchain.CompilerUnavailable, match="^the second source could not be made$"):
        toolchain._compile(sources(), toolchain.find_compiler(), tmp_path / "twin.so")
    assert started and list(tmp_path.iterdir()) == []  # no library, no build directory left


def test_sources_made_one_by_one_compile_into_one_library(tmp_path):
    def sources():
        yield "one.c", "int one(void) { return 1; }\n"
        yield "two.c", "int one(void);\nint two(void) { return one() + 1; }\n"

    target = toolchain._compile(sources(), toolchain.find_compiler(), tmp_path / "twin.so")
    assert ctypes.CDLL(str(target)).two() == 2


def test_a_sources_own_flags_reach_its_compiler_only(tmp_path):
    needs_flag = "#ifndef GIVEN\n#error GIVEN is not defined\n#endif\nint one(void) { return 1; }\n"
    target = toolchain._compile([("one.c", needs_flag, ("-DGIVEN",)), ("two.c", "int two(void) { return 2; }\n")],
                                toolchain.find_compiler(), tmp_path / "twin.so")
    assert ctypes.CDLL(str(target)).one() == 1
    with pytest.raises(toolchain.CompilerUnavailable, match="GIVEN is not defined"):
        toolchain._compile([("one.c", "int one(void) { return 1; }\n", ()), ("two.c", needs_flag)],
                           toolchain.find_compiler(), tmp_path / "other.so")
