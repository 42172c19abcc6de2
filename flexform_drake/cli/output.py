"""Output locations: checked before any work starts, written atomically when the work is done.

Every command that writes files (figures, tables, animations, diagrams, drawings) follows one policy:

1. **Check first.** Before any simulation or cluster work, ``check_output_file`` / ``check_output_dir``
   make sure the location can be written: the nearest existing ancestor is a directory (not a regular
   file), a file can really be created there (a probe file is created and removed, so read-only file
   systems and permissions are caught even for root), the target is not a directory or a device
   (e.g. a symlink to ``/dev/full``), and an existing file is only replaced when allowed.
2. **Write atomically.** ``atomic_path`` yields a temporary name in the same directory with the same
   suffix (so matplotlib, Meshcat or a table writer see the right format); the temporary file is
   renamed onto the target only when the block succeeds, and removed when it fails (ENOSPC, an
   exception, Ctrl-C). So a failed command leaves nothing partial, and an old file stays intact until
   a complete new one replaces it. ``atomic_write_text``, ``atomic_write_bytes`` and ``save_figure``
   are shorthands for the usual cases.
3. **One line per OS error.** ``os_error_message`` turns any ``OSError`` into ``<path>: <reason>``;
   ``OutputError`` (a ``ValueError``) is what the checks raise, so the CLI prints one line, exit 2.

Functions:
    check_output_file(path, *, what="--out", overwrite=True, suffixes=None) -> Path
    check_output_dir(path, *, what="--out") -> Path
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
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

__all__ = ["OutputError", "atomic_path", "atomic_write_bytes", "atomic_write_text", "check_output_dir",
           "check_output_file", "os_error_message", "save_figure", "staged_directory"]


class OutputError(ValueError):
    """An output location that cannot be written; the message is one line ``<what> <path>: <reason>``."""


def os_error_message(exc: OSError, path: str | os.PathLike | None = None) -> str:
    """One line ``<path>: <reason>`` for any OSError (the path from the error, else ``path``)."""
    where = exc.filename if exc.filename is not None else path
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    return f"{where}: {reason}" if where is not None else reason


def _shown(path) -> str:
    text = repr(str(path))
    return text if len(text) <= 80 else text[:38] + "..." + text[-38:]


def _check_name(raw: Path, what: str, shown: str) -> None:
    for part in raw.parts:
        if len(os.fsencode(part)) > 255:
            raise OutputError(f"{what} {shown}: a file or directory name longer than 255 bytes")


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    return p


def _probe_directory(directory: Path, what: str, shown: str) -> None:
    """Creates and removes a probe file in ``directory``: the only test of writability that holds for root,
    read-only mounts and network file systems alike."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".flexform-probe-", dir=directory)
    except OSError as exc:
        raise OutputError(f"{what} {shown}: cannot write in {str(directory)!r} ({exc.strerror or exc})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def _check_parent_chain(path: Path, what: str, shown: str) -> None:
    existing = _nearest_existing(path.parent if path.parent != Path("") else Path("."))
    if not existing.is_dir():
        kind = "a regular file" if existing.is_file() else "not a directory"
        raise OutputError(f"{what} {shown}: {str(existing)!r} is {kind}, not a directory")
    _probe_directory(existing, what, shown)


def check_output_file(path: str | os.PathLike, *, what: str = "--out", overwrite: bool = True,
                      suffixes: Iterable[str] | None = None) -> Path:
    """Checks that a file can be written at ``path`` (before any work starts); returns it as a Path.

    Missing parent directories are fine (the writer creates them) as long as the nearest existing
    ancestor is a writable directory. A symlink is followed: its target is what gets written.

    Args:
        what: how the message names the location (a flag such as ``--animate``).
        overwrite: allow replacing an existing regular file.
        suffixes: allowed suffixes (e.g. ``(".html", ".htm")``), compared case-insensitively.

    Raises:
        OutputError (a ValueError): one line, e.g. ``--out a/b.png: 'a' is a regular file, not a directory``.
    """
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise OutputError(f"{what}: expected a file name, got {_shown(path)}")
    raw = Path(path)
    shown = _shown(raw)
    _check_name(raw, what, shown)
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if raw.suffix.lower() not in allowed:
            raise OutputError(f"{what}: expected a {' or '.join(allowed)} file, got {shown}")
    try:
        target = Path(os.path.realpath(raw)) if raw.is_symlink() else raw
        mode = os.stat(target).st_mode if os.path.lexists(target) else None
    except OSError as exc:  # a dangling or looping symlink, a path component that is a file, ...
        raise OutputError(f"{what} {shown}: {exc.strerror or exc}") from None
    if mode is not None:
        if stat.S_ISDIR(mode):
            raise OutputError(f"{what} {shown}: is a directory, expected a file")
        if not stat.S_ISREG(mode):
            via = f" (a link to {str(target)!r})" if target != raw else ""
            raise OutputError(f"{what} {shown}{via}: is not a regular file (a device, pipe or socket)")
        if not overwrite:
            raise OutputError(f"{what} {shown}: already exists (remove it or choose another name)")
    _check_parent_chain(target, what, shown)
    return raw


def check_output_dir(path: str | os.PathLike, *, what: str = "--out") -> Path:
    """Checks that ``path`` is (or can be created as) a writable directory; creates nothing.

    Raises:
        OutputError (a ValueError): one line, e.g. ``--out 'x/figs': 'x' is a regular file, not a directory``.
    """
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise OutputError(f"{what}: expected a directory name, got {_shown(path)}")
    raw = Path(path)
    shown = _shown(raw)
    _check_name(raw, what, shown)
    if os.path.lexists(raw):
        if not raw.is_dir():
            raise OutputError(f"{what} {shown}: exists and is not a directory")
        _probe_directory(raw, what, shown)
        return raw
    _check_parent_chain(raw, what, shown)
    return raw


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
    base = directory if directory.is_dir() else _nearest_existing(directory)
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
