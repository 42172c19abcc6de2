"""Output locations, checked before any work starts: ``output_file`` and ``output_dir``.

A location passes when a file can really be written there: the nearest existing ancestor is a directory
(not a regular file), a probe file can be created and removed in it (so read-only file systems and
permissions are caught even for root), the target is not a directory or a device (e.g. a symlink to
``/dev/full``), and an existing file is replaced only when allowed. Nothing is created.

Messages have the one shape of ``flexform_drake.checks``: ``<name>: <reason>, got <path>``, where the name
is an argument (``output``) or a flag (``--out``), e.g.
``--out: 'afile' is a regular file, not a directory, got 'afile/x.png'``. The error is ``OutputError``, a
ValueError. Plain Python (os, stat, tempfile).
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path

__all__ = ["OutputError", "nearest_existing", "output_dir", "output_file"]


class OutputError(ValueError):
    """An output location that cannot be written: one line ``<name>: <reason>, got <path>``."""


def _shown(path) -> str:
    text = repr(str(path))
    return text if len(text) <= 80 else text[:38] + "..." + text[-38:]


def nearest_existing(path: str | os.PathLike) -> Path:
    """``path`` itself if it exists (a dangling symlink counts), else its nearest existing ancestor."""
    p = Path(path)
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    return p


def _fail(name: str, reason: str, raw: Path) -> OutputError:
    return OutputError(f"{name}: {reason}, got {_shown(raw)}")


def _path(name: str, path, what: str) -> Path:
    """``path`` as a Path: a str or PathLike, not blank, no component longer than 255 bytes."""
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        shown = _shown(path) if isinstance(path, str) else f"{type(path).__name__} {repr(path)[:60]}"
        raise OutputError(f"{name}: expected a {what} name, got {shown}")
    raw = Path(path)
    for part in raw.parts:
        if len(os.fsencode(part)) > 255:
            raise _fail(name, "a file or directory name longer than 255 bytes", raw)
    return raw


def _probe_directory(name: str, directory: Path, raw: Path) -> None:
    """Creates and removes a probe file in ``directory``: the only test of writability that holds for root,
    read-only mounts and network file systems alike."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".flexform-probe-", dir=directory)
    except OSError as exc:
        raise _fail(name, f"cannot write in {str(directory)!r} ({exc.strerror or exc})", raw) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def _check_parent_chain(name: str, path: Path, raw: Path) -> None:
    existing = nearest_existing(path.parent if path.parent != Path("") else Path("."))
    if not existing.is_dir():
        kind = "a regular file" if existing.is_file() else "not a directory"
        raise _fail(name, f"{str(existing)!r} is {kind}, not a directory", raw)
    _probe_directory(name, existing, raw)


def output_file(name: str, path, *, overwrite: bool = True, suffixes: Iterable[str] | None = None) -> Path:
    """``path`` as a Path if a file can be written there (see the module docstring); creates nothing.

    Missing parent directories are fine (the writer creates them) as long as the nearest existing
    ancestor is a writable directory. A symlink is followed: its target is what gets written.

    Args:
        name: what the message names (``output``, ``--out``, ``--animate``).
        overwrite: allow replacing an existing regular file.
        suffixes: allowed suffixes (e.g. ``(".html", ".htm")``), compared case-insensitively.

    Raises:
        OutputError (a ValueError): e.g. ``--out: 'a' is a regular file, not a directory, got 'a/b.png'``.
    """
    raw = _path(name, path, "file")
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if raw.suffix.lower() not in allowed:
            raise _fail(name, f"expected a {' or '.join(allowed)} file", raw)
    try:
        target = Path(os.path.realpath(raw)) if raw.is_symlink() else raw
        mode = os.stat(target).st_mode if os.path.lexists(target) else None
    except OSError as exc:  # a dangling or looping symlink, a path component that is a file, ...
        raise _fail(name, str(exc.strerror or exc), raw) from None
    if mode is not None:
        if stat.S_ISDIR(mode):
            raise _fail(name, "expected a file, not a directory", raw)
        if not stat.S_ISREG(mode):
            via = f" (a link to {str(target)!r})" if target != raw else ""
            raise _fail(name, f"expected a regular file, not a device, pipe or socket{via}", raw)
        if not overwrite:
            raise _fail(name, "already exists (remove it or choose another name)", raw)
    _check_parent_chain(name, target, raw)
    return raw


def output_dir(name: str, path) -> Path:
    """``path`` as a Path if it is (or can be created as) a writable directory; creates nothing.

    Raises:
        OutputError (a ValueError): e.g. ``--out: 'x' is a regular file, not a directory, got 'x/figs'``.
    """
    raw = _path(name, path, "directory")
    if os.path.lexists(raw):
        if not raw.is_dir():
            raise _fail(name, "exists and is not a directory", raw)
        _probe_directory(name, raw, raw)
        return raw
    _check_parent_chain(name, raw, raw)
    return raw
