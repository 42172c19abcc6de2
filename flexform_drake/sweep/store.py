"""The rows of a sweep on disk: an SQLite database next to the table, the table exported from it.

Files for ``--out PATH`` (``.parquet``, or ``.csv``):

- ``PATH.sweep.sqlite``, the store (standard library ``sqlite3``, WAL journal, ``synchronous=FULL``):
  table ``meta`` (key, value) holds the spec and its fingerprint, table ``samples`` one row per
  finished sample keyed on ``sample_id`` (the row as JSON). Each row is committed, durably, as
  its sample finishes, so a ``kill -9`` loses at most the samples still running; resuming reads
  the finished ids back with one query and skips them. Other processes may read the database
  while a sweep runs (``sqlite3 PATH.sweep.sqlite 'select count(*) from samples'``).
- ``PATH``, the table, exported from the database at the end of a run (and on interruption),
  written to a temporary name in the same directory and renamed, so it is always a complete
  table: of the last run that finished or was interrupted.

One sweep at a time per output: the store holds an exclusive ``flock`` on the database file for
its lifetime (released by the OS when the process dies). SQLite's own locks last one transaction
only (its EXCLUSIVE locking mode would last longer but also shuts out every reader), so the lock
is this one advisory lock; a second store in the same process is refused before it opens the
file, so that no descriptor of a locked database is ever closed beside SQLite's (closing one
would drop SQLite's POSIX locks).

``--overwrite`` replaces the results of a different spec only in ``begin_run``, called once the
cluster has been reached: until then the old database and table stay byte-identical; then one
transaction drops the old rows and writes the new spec (the table follows at the export). The
results of the same spec are resumed, so "rerun the same command" resumes an interrupted
``--overwrite`` run too.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import threading
from pathlib import Path

from flexform_drake import checks
from flexform_drake.sweep.outcome import OUTCOME_DEFAULTS
from flexform_drake.sweep.spec import SPEC_VERSION, SweepSpec

SUFFIXES = (".parquet", ".csv")
BOOKKEEPING = ["error", "seed", "wall_seconds", "worker", "spec_id", "run_id", "finished_at"]
_LOCKED: set[tuple[int, int]] = set()  # (device, inode) of the databases locked by this process
_SCHEMA = ("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
           "CREATE TABLE samples (sample_id INTEGER PRIMARY KEY, row TEXT NOT NULL)")


def database_path(output: str | Path) -> Path:
    """The store of the sweep whose table is ``output``: ``<output>.sweep.sqlite``."""
    output = Path(output)
    return output.with_name(output.name + ".sweep.sqlite")


def _spec_differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _spec_differences(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}")
    return out


def _kind(value) -> type:
    return bool if isinstance(value, bool) else str if isinstance(value, str) else float


def _row_columns(spec: SweepSpec) -> dict[str, type]:
    """The columns every stored row of ``spec`` has, with their kinds (bool, str, float = any number)."""
    columns = {v.field: float for v in spec.vary} | {k: _kind(v) for k, v in OUTCOME_DEFAULTS.items()}
    return columns | {"error": str, "seed": float}


def _row_problem(row, key: int, total: int, columns: dict[str, type]) -> str | None:
    """None if ``row`` (parsed JSON) is a row of sample ``key`` with ``columns``, else what is wrong."""
    if not isinstance(row, dict):
        return f"expected a JSON object, got {type(row).__name__}"
    if row.get("sample_id") != key:
        return f"its sample_id {row.get('sample_id')!r} differs from its key {key}"
    if not 0 <= key < total:
        return f"sample_id {key} lies outside [0, {total})"
    for column, kind in columns.items():
        if column not in row:
            return f"column {column!r} is missing"
        value = row[column]
        ok = isinstance(value, kind) if kind is not float else (
            isinstance(value, (int, float)) and not isinstance(value, bool))
        if not ok:
            return f"column {column!r} holds {value!r}"
    return None


class ResultStore:
    """The rows of one sweep on disk (see the module docstring).

    Opening checks the output location, takes the lock (ValueError "another sweep is writing"
    when a live sweep holds it), checks that an existing store belongs to ``spec`` (ValueError
    listing the differing fields; skipped with ``overwrite``) and reads its rows back. Nothing is
    written until ``begin_run``. ``rows`` maps sample id -> row of every finished sample;
    ``malformed`` lists ``(sample_id, reason)`` of stored rows that were skipped (they are
    recomputed and replaced).
    """

    def __init__(self, output: str | Path, spec: SweepSpec, *, overwrite: bool = False):
        self.output = checks.output_file("output", output, suffixes=SUFFIXES)  # nothing is created yet
        checks.output_file("output", database_path(self.output))
        self.format = "csv" if self.output.suffix.lower() == ".csv" else "parquet"
        self.database = database_path(self.output)
        self.spec = spec
        self.spec_dict = json.loads(json.dumps(spec.to_dict()))  # as it reads back from JSON
        self.overwrite = overwrite
        self.rows: dict[int, dict] = {}
        self.malformed: list[tuple[int, str]] = []
        self._created = not self.database.exists()
        if self.output.exists() and self._created and not overwrite:
            raise ValueError(f"output: {self.output} exists but has no {self.database.name} (not a flexform sweep, "
                             "or its store was deleted); choose another --out or use --overwrite")
        self._fd = None
        self._db = None
        self._begun = False
        self._made_dirs: list[Path] = []  # directories created for the store (removed with an unused store)
        try:
            self._lock()
            self._open()
        except BaseException:
            self.close()
            raise

    # -- the lock ---------------------------------------------------------------------------

    def _lock(self) -> None:
        import fcntl

        busy = ValueError(f"output: another sweep is writing {self.output} (its store {self.database.name} is locked)")
        with contextlib.suppress(FileNotFoundError):
            st = self.database.stat()
            if (st.st_dev, st.st_ino) in _LOCKED:
                raise busy
        missing = [d for d in [self.database.parent, *self.database.parent.parents] if not d.exists()]
        try:
            for directory in reversed(missing):
                directory.mkdir()
                self._made_dirs.append(directory)
            fd = os.open(self.database, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise ValueError(f"output: cannot open {self.database}: {exc.strerror or exc}") from None
        st = os.fstat(fd)
        if (st.st_dev, st.st_ino) in _LOCKED:
            os.close(fd)
            raise busy
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise busy from None
        self._fd, self._inode = fd, (st.st_dev, st.st_ino)
        _LOCKED.add(self._inode)

    # -- reading ----------------------------------------------------------------------------

    def _open(self) -> None:
        try:
            self._db = sqlite3.connect(self.database, isolation_level=None, timeout=5.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            tables = {name for (name,) in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as exc:
            raise ValueError(f"output: {self.database} is not a flexform sweep store ({exc}); choose another --out "
                             "or delete it") from None
        if not tables:
            self._created = True  # e.g. left by a sweep killed before it began: nothing to keep
            return
        header = {}
        if "meta" in tables and "samples" in tables:
            header = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        try:
            stored = json.loads(header["spec"])
        except (KeyError, ValueError):
            stored = None
        if not isinstance(stored, dict):
            if self.overwrite:
                return
            raise ValueError(f"output: {self.database} is not a flexform sweep store (no spec in its meta table); "
                             "choose another --out or use --overwrite")
        diffs = _spec_differences(stored, self.spec_dict)
        if diffs:
            if self.overwrite:
                return  # replaced in begin_run
            raise ValueError(f"output: {self.output} holds a different sweep (spec differs in: {', '.join(diffs)}); "
                             "rerun with the original settings to resume, or choose another --out, or --overwrite")
        columns = _row_columns(self.spec)
        for key, text in self._db.execute("SELECT sample_id, row FROM samples ORDER BY sample_id"):
            try:
                row = json.loads(text)
            except (TypeError, ValueError) as exc:
                self.malformed.append((key, f"not JSON ({exc})"))
                continue
            problem = _row_problem(row, key, self.spec.total, columns)
            if problem:
                self.malformed.append((key, problem))
            else:
                self.rows[key] = row
        self._begun = True  # resuming the stored sweep: nothing to replace

    def describe_malformed(self) -> str | None:
        """One line naming the stored rows that were skipped (None if there were none)."""
        if not self.malformed:
            return None
        shown = "; ".join(f"sample_id {k}: {why}" for k, why in self.malformed[:3])
        more = f" (and {len(self.malformed) - 3} more)" if len(self.malformed) > 3 else ""
        return (f"{self.database}: skipped {len(self.malformed)} malformed stored row(s), recomputing them: "
                f"{shown}{more}")

    # -- writing ----------------------------------------------------------------------------

    def begin_run(self) -> None:
        """Makes the store this spec's: creates it, or (``overwrite``) drops the old rows and
        spec in one transaction. Call it once the work can start (the cluster is reached)."""
        if self._begun:
            return
        header = {"flexform_sweep": str(SPEC_VERSION), "spec_id": self.spec.fingerprint,
                  "spec": json.dumps(self.spec_dict, sort_keys=True)}
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            db.execute("DROP TABLE IF EXISTS samples")
            db.execute("DROP TABLE IF EXISTS meta")
            for statement in _SCHEMA:
                db.execute(statement)
            db.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", header.items())
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise
        self._begun = True
        self._created = False

    def add(self, row: dict) -> None:
        """Stores a finished row (committed and synced before it returns); replaces a stored row
        of the same sample id (a malformed one)."""
        if not self._begun:
            self.begin_run()
        key = int(row["sample_id"])
        text = json.dumps(row, allow_nan=True)
        with _interrupt_deferred():  # a Ctrl-C between the two would leave the table short of a stored row
            try:
                self._db.execute("INSERT OR REPLACE INTO samples (sample_id, row) VALUES (?, ?)", (key, text))
            except sqlite3.Error as exc:
                raise OSError(f"{self.database}: cannot store the row of sample {key}: {exc}") from None
            self.rows[key] = row

    def frame(self):
        """The rows as a pandas DataFrame: sample_id, the varied fields, the outcome, bookkeeping."""
        import pandas as pd

        columns = ["sample_id"] + [v.field for v in self.spec.vary] + list(OUTCOME_DEFAULTS) + BOOKKEEPING
        df = pd.DataFrame([self.rows[k] for k in sorted(self.rows)])
        if df.empty:
            df = pd.DataFrame(columns=columns)
        extra = [c for c in df.columns if c not in columns]
        return df[[c for c in columns if c in df.columns] + extra].reset_index(drop=True)

    def write_table(self) -> Path:
        """Exports the table (Parquet with the spec in its metadata, or CSV) to a temporary name
        in the same directory, then renames it onto ``output``."""
        df = self.frame()
        tmp = self.output.with_name(f".{self.output.name}.{os.getpid()}.tmp")
        try:
            if self.format == "csv":
                df.to_csv(tmp, index=False)
            else:
                import pyarrow as pa
                import pyarrow.parquet as pq

                table = pa.Table.from_pandas(df, preserve_index=False)
                meta = dict(table.schema.metadata or {})
                meta[b"flexform_sweep"] = json.dumps({"spec_id": self.spec.fingerprint,
                                                      "spec": self.spec_dict}).encode()
                pq.write_table(table.replace_schema_metadata(meta), tmp)
            os.replace(tmp, self.output)
        except OSError as exc:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise OSError(f"output: cannot write {self.output}: {exc.strerror or exc}; the rows are kept in "
                          f"{self.database.name} (rerun the same command to export them)") from None
        return self.output

    def close(self) -> None:
        """Closes the store and releases the lock. A store created by this call that never
        began (e.g. the cluster could not be reached) is removed: nothing is left behind."""
        if self._db is not None:
            self._db.close()
            self._db = None
        if self._fd is not None:
            if self._created and not self._begun:
                for path in (self.database, Path(f"{self.database}-wal"), Path(f"{self.database}-shm")):
                    with contextlib.suppress(FileNotFoundError):
                        path.unlink()
            os.close(self._fd)  # after SQLite's descriptors: closing it drops this process's POSIX locks
            self._fd = None
            _LOCKED.discard(self._inode)
        if not self._begun:
            for directory in reversed(self._made_dirs):
                with contextlib.suppress(OSError):
                    directory.rmdir()  # only if still empty

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@contextlib.contextmanager
def _interrupt_deferred():
    """Holds a SIGINT that arrives inside the block and delivers it to the previous handler at its end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(frame))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received and callable(previous):
            previous(signal.SIGINT, received[0])


def read_table(path: str | Path):
    """A sweep table (Parquet or CSV) as a pandas DataFrame."""
    import pandas as pd

    path = Path(path)
    if path.suffix.lower() == ".csv":
        return pd.read_csv(path, keep_default_na=False, na_values=["nan", "NaN"])
    return pd.read_parquet(path)


def stored_rows(output: str | Path) -> dict[int, dict]:
    """The rows stored for ``output`` so far, read-only (works while a sweep is writing them)."""
    database = database_path(output)
    if not database.exists():
        return {}
    db = sqlite3.connect(f"file:{database}?mode=ro", uri=True, timeout=5.0)
    try:
        return {k: json.loads(text) for k, text in db.execute("SELECT sample_id, row FROM samples")}
    except sqlite3.OperationalError as exc:
        if "no such table" in str(exc):
            return {}
        raise
    finally:
        db.close()
