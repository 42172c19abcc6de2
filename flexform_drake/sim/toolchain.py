"""The C toolchain of the compiled twin: compile C sources once, cache the library by their hash.

The cache directory is ``$FLEXFORM_CACHE_DIR`` if set, else the user cache directory
(platformdirs, e.g. ~/.cache/flexform-drake/twin); a library whose sources (and flags and
compiler) were compiled before is reused without running the compiler.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import platform
import shutil
import subprocess
import tempfile

import platformdirs

# -O1 compiles large sources about twice as fast as -O2 and runs them within a few percent
# (benchmarks/bench_twin.py); -ffp-contract=off keeps a*b+c two roundings, as Drake evaluates it.
CFLAGS = ("-O1", "-fPIC", "-fno-math-errno", "-ffp-contract=off", "-std=c99")
CACHE_ENV = "FLEXFORM_CACHE_DIR"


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


def library_key(sources: dict[str, str], compiler: str) -> str:
    """Hash of the sources, the flags and the compiler (path and modification time)."""
    digest = hashlib.sha256()
    stat = os.stat(compiler)
    digest.update(f"{compiler}\0{stat.st_mtime_ns}\0{' '.join(CFLAGS)}\0{platform.machine()}\0".encode())
    for name in sorted(sources):
        digest.update(name.encode() + b"\0" + sources[name].encode() + b"\0")
    return digest.hexdigest()[:32]


def build_library(sources: dict[str, str], cache_dir=None) -> tuple[pathlib.Path, bool]:
    """Compiles the C ``sources`` (file name -> text) into one shared library, or finds it cached.

    The translation units compile in parallel (one compiler process each), then link. The
    library is written under a temporary name and renamed, so concurrent builds never see a
    partial file. Returns (path, compiled): ``compiled`` False on a cache hit.

    Raises:
        CompilerUnavailable: no compiler, or compiling failed (with the compiler's first error line).
    """
    compiler = find_compiler()
    directory = cache_directory(cache_dir)
    target = directory / f"flexform-twin-{library_key(sources, compiler)}.so"
    if target.exists():
        return target, False
    try:
        directory.mkdir(parents=True, exist_ok=True)
        work = pathlib.Path(tempfile.mkdtemp(prefix="build-", dir=directory))
    except OSError as error:
        raise CompilerUnavailable(f"cache directory {directory} is not writable ({error.strerror})") from None
    try:
        jobs = []
        for name, text in sources.items():
            (work / name).write_text(text)
            jobs.append(subprocess.Popen([compiler, *CFLAGS, "-c", name, "-o", f"{name}.o"], cwd=work,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        errors = [job.communicate()[1] for job in jobs]
        failed = [e for job, e in zip(jobs, errors) if job.returncode != 0]
        if not failed:
            link = subprocess.run([compiler, "-shared", "-o", "twin.so", *[f"{n}.o" for n in sources], "-lm"],
                                  cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            failed = [link.stderr] if link.returncode != 0 else []
        if failed:
            first = next((line for line in failed[0].splitlines() if "error" in line), failed[0].strip()[:200])
            raise CompilerUnavailable(f"{os.path.basename(compiler)} failed: {first.strip()}")
        os.replace(work / "twin.so", target)
    except OSError as error:
        raise CompilerUnavailable(f"could not run {compiler}: {error.strerror}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return target, True
