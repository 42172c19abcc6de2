"""Output files: checked before any work starts, written atomically when the work is done.

Every command that writes files (figures, tables, animations, diagrams, drawings) follows one policy:

1. **Check first.** Before any simulation or cluster work, ``checks.output_file`` / ``checks.output_dir``
   (``flexform_drake.checks.paths``) make sure the location can be written, naming the flag.
2. **Write atomically.** ``atomic_path`` yields a temporary name in the same directory with the same
   suffix (so matplotlib, Meshcat or a table writer see the right format); the temporary file is
   renamed onto the target only when the block succeeds, and removed when it fails (ENOSPC, an
   exception, Ctrl-C). So a failed command leaves nothing partial, and an old file stays intact until
   a complete new one replaces it. ``atomic_write_text``, ``atomic_write_bytes`` and ``save_figure``
   are shorthands for the usual cases.
3. **One line per OS error.** ``os_error_message`` turns any ``OSError`` into ``<path>: <reason>``;
   ``checks.OutputError`` (a ``ValueError``) is what the checks raise, so the CLI prints one line, exit 2.

Functions:
    atomic_path(path) -> context manager yielding a temporary Path beside ``path``
    staged_directory(directory) -> context manager yielding a temporary directory whose files are moved
        into ``directory`` together on success (a set of figures appears whole or not at all)
    atomic_write_text(path, text, encoding="utf-8") -> Path
    atomic_write_bytes(path, data) -> Path
    save_figure(fig, path, **savefig_kwargs) -> Path      (matplotlib Figure, atomically)
    os_error_message(exc, path=None) -> str               ('<path>: <strerror>')

Plain Python (no argparse, no Drake). It lives in cli/ because writing files is the command line's job: the
library returns figures and text, the commands wrap its writers in ``atomic_path``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from flexform_drake.checks.paths import nearest_existing

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "os_error_message", "save_figure",
           "staged_directory"]


def os_error_message(exc: OSError, path: str | os.PathLike | None = None) -> str:
    """One line ``<path>: <reason>`` for any OSError (the path from the error, else ``path``)."""
    where = exc.filename if exc.filename is not None else path
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    return f"{where}: {reason}" if where is not None else reason


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path`` (same directory and suffix); on success it is renamed onto
    ``path`` (``os.replace``, atomic on POSIX), on any exception it is removed and the exception re-raised.

    Missing parent directories are created. A symlink at ``path`` is followed (its target is replaced).
    """
    raw = Path(path)
    target = Path(os.path.realpath(raw)) if raw.is_symlink() else raw
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}-", suffix=f".partial{target.suffix}", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        mode = 0o666 & ~_UMASK
        os.chmod(tmp_path, mode)  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


@contextlib.contextmanager
def staged_directory(directory: str | os.PathLike) -> Iterator[Path]:
    """Yields an empty temporary directory on the same file system as ``directory``; when the block succeeds,
    every file written into it is moved (``os.replace``) into ``directory`` (created if missing) and the
    temporary directory removed; when the block fails, the temporary directory and its files are removed
    and ``directory`` is left as it was. Use it for a set of files written by one call (``save_figures``).
    """
    directory = Path(directory)
    base = directory if directory.is_dir() else nearest_existing(directory)
    staging = Path(tempfile.mkdtemp(prefix=".flexform-staging-", dir=base))
    try:
        yield staging
        directory.mkdir(parents=True, exist_ok=True)
        for item in sorted(staging.iterdir()):
            os.replace(item, directory / item.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _read_umask() -> int:
    # Read once, at import: os.umask can only be read by setting it, which is not thread-safe.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Writes ``text`` to ``path`` atomically (see ``atomic_path``); returns ``Path(path)``."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding=encoding) as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically (see ``atomic_path``); returns ``Path(path)``."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


def save_figure(fig, path: str | os.PathLike, **savefig_kwargs) -> Path:
    """``fig.savefig(path, **savefig_kwargs)`` atomically; the format follows ``path``'s suffix."""
    path = Path(path)
    savefig_kwargs.setdefault("format", path.suffix.lstrip(".").lower() or None)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **savefig_kwargs)
    return path
