"""The C toolchain of the compiled twin: compile C sources once, cache the library by a key.

The cache directory is ``$FLEXFORM_CACHE_DIR`` if set, else the user cache directory
(platformdirs, e.g. ~/.cache/flexform-drake/twin); a library whose key (what its sources are a
function of, ``sim/fingerprint.py``; or the sources' own hash) and flags and compiler were
compiled before is reused without writing the sources or running the compiler.

A translation unit that every library shares (the integrator's) can be compiled once into an
object file of the cache (``start_object``, in the background: it compiles while the caller does
other work, such as building a diagram); a library compiled after links that object.

The cache heals itself: a cached library that does not load (not a shared library, truncated,
a symbol missing) is removed and rebuilt once, and so is a cached object that does not link; a
cache directory that cannot be written means compiling into a directory under the system's
temporary directory (``TwinCacheWarning`` for these). Only a library that does not load right
after it was compiled raises.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import pathlib
import platform
import shutil
import subprocess
import tempfile
import warnings

import platformdirs

from flexform_drake.warning_categories import TwinCacheWarning

# -O1 compiles large sources about twice as fast as -O2 and runs them within a few percent
# (benchmarks/bench_twin.py); -ffp-contract=off keeps a*b+c two roundings, as Drake evaluates it.
CFLAGS = ("-O1", "-fPIC", "-fno-math-errno", "-ffp-contract=off", "-std=c99")
CACHE_ENV = "FLEXFORM_CACHE_DIR"
# What loading a library raises when the file is not a loadable library (OSError: bad ELF,
# truncated, empty) or lacks a function the twin calls (AttributeError).
LOAD_ERRORS = (OSError, AttributeError)
# The dynamic loader remembers a library that loaded but lacked a symbol by the path it was opened
# with, for the life of the process: once rebuilt, that library is opened under another spelling of
# its path ("dir/./name"), so that it is read afresh.
_OPEN_AS: dict[pathlib.Path, str] = {}
# Shared objects being compiled in the background (``start_object``): object path -> (compiler
# process, its work directory, the unit's file name).
_COMPILING: dict[pathlib.Path, tuple] = {}


class CompilerUnavailable(RuntimeError):
    """No C compiler, or it failed: the caller falls back to the interpreted diagram."""


def find_compiler() -> str:
    """The C compiler: ``$CC`` if set, else the first of cc, gcc, clang on PATH."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path:
            return path
    raise CompilerUnavailable(f"no C compiler found (tried {', '.join(candidates)})")


def cache_directory(cache_dir=None) -> pathlib.Path:
    """Where compiled libraries are kept: ``cache_dir``, else $FLEXFORM_CACHE_DIR, else the user cache dir."""
    if cache_dir is None:
        cache_dir = os.environ.get(CACHE_ENV) or pathlib.Path(platformdirs.user_cache_dir("flexform-drake")) / "twin"
    return pathlib.Path(cache_dir)


def _compiler_identity(compiler: str) -> str:
    stat = os.stat(compiler)
    return f"{compiler}\0{stat.st_mtime_ns}\0{' '.join(CFLAGS)}\0{platform.machine()}\0"


def library_key(sources: dict[str, str], compiler: str) -> str:
    """Hash of the sources, the flags and the compiler (path and modification time)."""
    digest = hashlib.sha256(_compiler_identity(compiler).encode())
    for name in sorted(sources):
        digest.update(name.encode() + b"\0" + sources[name].encode() + b"\0")
    return digest.hexdigest()[:32]


def _library_name(key: str, compiler: str) -> str:
    digest = hashlib.sha256(_compiler_identity(compiler).encode() + key.encode())
    return f"flexform-twin-{digest.hexdigest()[:32]}.so"


def temporary_cache_directory() -> pathlib.Path:
    """Where libraries go when the cache directory cannot be written: one directory per user under
    the system's temporary directory."""
    user = os.getuid() if hasattr(os, "getuid") else os.getlogin()
    return pathlib.Path(tempfile.gettempdir()) / f"flexform-drake-{user}" / "twin"


def _first_line(error: BaseException) -> str:
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def _first_line_of(output: str) -> str:
    """The compiler's first error line in ``output`` (else its start)."""
    return next((line for line in output.splitlines() if "error" in line), output.strip()[:200]).strip()


def _writable(directory: pathlib.Path) -> pathlib.Path:
    """``directory`` if a library can be written there, else the temporary one (with a warning)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        os.rmdir(tempfile.mkdtemp(prefix="probe-", dir=directory))
        return directory
    except OSError as error:
        fallback = temporary_cache_directory()
        warnings.warn(f"twin cache directory {directory} is not usable ({error.strerror or _first_line(error)}); "
                      f"compiling into {fallback}", TwinCacheWarning, stacklevel=4)
        try:
            fallback.mkdir(parents=True, exist_ok=True)
        except OSError as second:
            raise CompilerUnavailable(f"neither the cache directory {directory} nor {fallback} is writable "
                                      f"({second.strerror})") from None
        return fallback


def _load_cached(target: pathlib.Path, load):
    """``load(target)``, or None after removing a library that does not load (with a warning)."""
    try:
        return load(_OPEN_AS.get(target, target))
    except LOAD_ERRORS as error:
        _OPEN_AS[target] = os.path.join(str(target.parent), ".", target.name)
        warnings.warn(f"the cached twin library {target} does not load ({_first_line(error)}); "
                      "removing and rebuilding it", TwinCacheWarning, stacklevel=4)
        try:
            target.unlink()
        except OSError:
            pass  # a read-only cache: the rebuild goes to a writable directory
        return None


def load_cached(key: str, load, cache_dir=None):
    """(loaded, path) of the library of ``key`` in the cache directory, or None when it is not there
    or does not load (then it is removed, with a warning). Never compiles.

    Raises:
        CompilerUnavailable: no compiler (the library's name depends on it).
    """
    compiler = find_compiler()
    target = cache_directory(cache_dir) / _library_name(key, compiler)
    if target.exists():
        loaded = _load_cached(target, load)
        if loaded is not None:
            return loaded, target
    return None


def cached_library(key: str, make_sources, load, cache_dir=None):
    """The library of ``key``, loaded: from the cache, or compiled from ``make_sources()`` (file name
    -> C text, or pairs or triples as ``_compile`` takes them, called only when the library must be
    compiled).

    ``load(path)`` loads a library file (a path-like; raising one of LOAD_ERRORS if it cannot). A cached library
    that does not load is removed and rebuilt once. Returns (loaded, path, compiled): ``compiled``
    False on a cache hit.

    Raises:
        CompilerUnavailable: no compiler, compiling failed, no writable directory, or the library
            just compiled does not load.
    """
    found = load_cached(key, load, cache_dir)
    if found is not None:
        return (*found, False)
    compiler = find_compiler()
    name = _library_name(key, compiler)
    directory = cache_directory(cache_dir)
    writable = _writable(directory)
    if writable != directory and (writable / name).exists():  # compiled there before
        loaded = _load_cached(writable / name, load)
        if loaded is not None:
            return loaded, writable / name, False
    target = _compile(make_sources(), compiler, writable / name)
    try:
        return load(_OPEN_AS.get(target, target)), target, True
    except LOAD_ERRORS as error:
        raise CompilerUnavailable(f"the library just compiled, {target}, does not load: {_first_line(error)}") from None


def build_library(sources: dict[str, str], cache_dir=None) -> tuple[pathlib.Path, bool]:
    """Compiles the C ``sources`` (file name -> text) into one shared library, or finds it cached
    (by the sources' hash). Returns (path, compiled): ``compiled`` False on a cache hit.

    Raises:
        CompilerUnavailable: no compiler, or compiling failed (with the compiler's first error line).
    """
    compiler = find_compiler()
    directory = cache_directory(cache_dir)
    target = directory / f"flexform-twin-{library_key(sources, compiler)}.so"
    if target.exists():
        return target, False
    return _compile(sources, compiler, _writable(directory) / target.name), True


def _object_path(directory: pathlib.Path, compiler: str, name: str, text: str, flags) -> pathlib.Path:
    """Where the shared object of one translation unit is cached: named by a hash of the compiler, the
    flags, the unit's file name and its text."""
    digest = hashlib.sha256(_compiler_identity(compiler).encode() + " ".join(flags).encode() + b"\0"
                            + name.encode() + b"\0" + text.encode())
    return directory / f"flexform-object-{digest.hexdigest()[:32]}.o"


def _start(compiler: str, work: pathlib.Path, name: str, text: str, flags) -> subprocess.Popen:
    """The compiler started on one translation unit, written as ``work/name``, into ``work/name.o``."""
    (work / name).write_text(text)
    return subprocess.Popen([compiler, *CFLAGS, *flags, "-c", name, "-o", f"{name}.o"], cwd=work,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def start_object(name: str, text: str, flags=(), cache_dir=None) -> None:
    """Starts compiling one translation unit that libraries share (file ``name``, C ``text``, ``flags``
    after CFLAGS) into an object file of the cache directory, in the background, unless that object
    is cached or on its way; returns at once. A library compiled after (``cached_library``) with the
    same unit links the object instead of compiling it. Does nothing without a compiler or a
    writable cache directory (the library's own compilation then reports it)."""
    try:
        compiler = find_compiler()
        directory = cache_directory(cache_dir)
        path = _object_path(directory, compiler, name, text, tuple(flags))
        if path in _COMPILING or path.exists():
            return
        directory.mkdir(parents=True, exist_ok=True)
        work = pathlib.Path(tempfile.mkdtemp(prefix="object-", dir=directory))
    except (CompilerUnavailable, OSError):
        return
    try:
        _COMPILING[path] = (_start(compiler, work, name, text, tuple(flags)), work, name)
    except OSError:
        shutil.rmtree(work, ignore_errors=True)


def _finish(path: pathlib.Path) -> bool:
    """Waits for the shared object ``path`` if it is being compiled; whether it is in the cache now."""
    entry = _COMPILING.pop(path, None)
    if entry is None:
        return path.exists()
    job, work, name = entry
    try:
        job.communicate()
        if job.returncode != 0:
            return False
        os.replace(work / f"{name}.o", path)
        return True
    except OSError:
        return False
    finally:
        shutil.rmtree(work, ignore_errors=True)


@atexit.register
def _finish_all() -> None:
    """Lets the shared objects still compiling reach the cache (at exit)."""
    for path in list(_COMPILING):
        _finish(path)


def _compile(sources, compiler: str, target: pathlib.Path) -> pathlib.Path:
    """Compiles ``sources`` (file name -> C text, or an iterable of (file name, text) pairs, or of
    (file name, text, flags) with flags added after CFLAGS for that file) into ``target`` (in a
    writable directory) and returns it.

    The translation units compile in parallel (one compiler process each, started as soon as its
    text is there, so pairs made one by one overlap with the compiler), then link; a unit whose
    shared object is cached or being compiled (``start_object``) is linked from there. The library
    is written under a temporary name and renamed, so concurrent builds never see a partial file.
    """
    work = pathlib.Path(tempfile.mkdtemp(prefix="build-", dir=target.parent))
    jobs, units, shared = [], [], {}  # shared: unit name -> its cached object
    try:
        for name, text, *flags in (sources.items() if isinstance(sources, dict) else sources):
            flags = tuple(flags[0]) if flags else ()
            units.append((name, text, flags))
            path = _object_path(target.parent, compiler, name, text, flags)
            if path in _COMPILING or path.exists():
                shared[name] = path
            else:
                jobs.append(_start(compiler, work, name, text, flags))
        for name, text, flags in units:
            if name in shared and not _finish(shared[name]):  # its compiler failed: compiled here
                del shared[name]
                jobs.append(_start(compiler, work, name, text, flags))
        errors = [job.communicate()[1] for job in jobs]
        failed = [e for job, e in zip(jobs, errors) if job.returncode != 0]
        if not failed:
            objects = [str(shared[name]) if name in shared else f"{name}.o" for name, _, _ in units]
            link = subprocess.run([compiler, "-shared", "-o", "twin.so", *objects, "-lm"],
                                  cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            if link.returncode != 0 and shared:  # a cached object that does not link
                warnings.warn(f"the cached twin objects {', '.join(str(p) for p in shared.values())} do not link "
                              f"({_first_line_of(link.stderr)}); removing and compiling their sources",
                              TwinCacheWarning, stacklevel=4)
                for path in shared.values():
                    path.unlink(missing_ok=True)
                return _compile(units, compiler, target)
            failed = [link.stderr] if link.returncode != 0 else []
        if failed:
            raise CompilerUnavailable(f"{os.path.basename(compiler)} failed: {_first_line_of(failed[0])}")
        os.replace(work / "twin.so", target)
    except OSError as error:
        raise CompilerUnavailable(f"could not run {compiler}: {error.strerror}") from None
    finally:
        for job in jobs:  # a source that could not be made stops the compilers already started
            if job.poll() is None:
                job.kill()
                job.communicate()
        shutil.rmtree(work, ignore_errors=True)
    return target
