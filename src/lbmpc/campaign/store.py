"""A campaign's draws and results in one SQLite file, ``campaign.sqlite``.

:class:`CampaignStore` keeps three tables in the campaign's output folder:

``meta(key TEXT PRIMARY KEY, value TEXT)``
    The campaign spec as JSON (``spec_json``), its hash (``spec_hash``), the store's
    ``schema_version`` and any other text the caller gives (``meta``).
``draws(draw_id INTEGER PRIMARY KEY, <draw columns>)``
    One row per random draw (its parameters).
``results(draw_id, controller, <result columns>)``
    One row per draw and controller, primary key ``(draw_id, controller)``;
    ``draw_id`` references ``draws``.

Columns are declared once, at :meth:`CampaignStore.create`, as :class:`Column`
objects (``INTEGER``, ``REAL`` or ``TEXT``). A ``REAL`` NaN is stored as NULL and
read back as NaN; ``None`` is NULL in every column; a bool is stored as 0/1.

Crash safety: each :meth:`CampaignStore.write` is one SQLite transaction. The file
uses write-ahead logging (``journal_mode=WAL``) with ``synchronous=NORMAL``: a
commit appends to ``campaign.sqlite-wal`` without waiting for the disk. A process
killed at any point (SIGKILL, Ctrl-C) loses at most the write in progress, and the
next connection sees every committed row; only a power cut or an OS crash can also
lose the last few commits (never corrupt the file), which a resumed campaign simply
recomputes. While a store is open, its recent commits live in the ``-wal`` file
beside it: copy the folder only after :meth:`CampaignStore.close` (which folds them
back in and removes it). Keep the folder on a local file system: SQLite's WAL
needs shared memory, which network file systems (NFS, SMB) do not provide reliably.

Examples
--------
>>> import tempfile
>>> folder = tempfile.mkdtemp()
>>> store = CampaignStore.create(
...     folder, spec_json='{"n_draws": 1}', spec_hash="abc", meta={"created_by": "doctest"},
...     draw_columns=[Column("mass", "REAL")],
...     result_columns=[Column("crashed", "INTEGER"), Column("rms", "REAL")])
>>> store.write([{"draw_id": 0, "mass": 0.5}],
...             [{"draw_id": 0, "controller": "lbmpc", "crashed": False, "rms": float("nan")}])
>>> store.done()
{(0, 'lbmpc')}
>>> store.close()
>>> with CampaignStore.open(folder) as store:
...     store.result_rows()
[{'draw_id': 0, 'controller': 'lbmpc', 'crashed': 0, 'rms': nan}]
"""

from __future__ import annotations

import json
import math
import numbers
import os
import re
import sqlite3
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

__all__ = [
    "SCHEMA_VERSION",
    "SQL_TYPES",
    "STORE_FILENAME",
    "CampaignStore",
    "Column",
    "DuplicateResultError",
    "to_arrays",
]

#: Name of the store's file in the campaign folder.
STORE_FILENAME = "campaign.sqlite"
#: Version of the table layout; :meth:`CampaignStore.open` refuses any other.
SCHEMA_VERSION = 1
#: Column types a :class:`Column` may have.
SQL_TYPES = ("INTEGER", "REAL", "TEXT")

_TABLES = ("draws", "results")
_KEYS: dict[str, tuple[Column, ...]] = {}  # filled below, once Column exists
_RESERVED_META = ("spec_json", "spec_hash", "schema_version")
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_FORBIDDEN_NAMES = {"rowid", "oid", "_rowid_"}
_SIDE_FILES = ("-wal", "-shm", "-journal")
_INT64 = (-(2**63), 2**63 - 1)
_CHUNK = 500  # parameters per IN (...) query


class DuplicateResultError(ValueError):
    """A result for a ``(draw_id, controller)`` already stored (or given twice) was written.

    Attributes
    ----------
    keys : tuple of (int, str)
        The duplicated ``(draw_id, controller)`` pairs.
    """

    def __init__(self, message: str, keys: Sequence[tuple[int, str]]) -> None:
        super().__init__(message)
        self.keys = tuple(keys)


@dataclass(frozen=True)
class Column:
    """A column of the ``draws`` or ``results`` table.

    Parameters
    ----------
    name : str
        An identifier: letters, digits and underscores, not starting with a digit
        (SQL keywords are fine, names are quoted).
    sql_type : {"INTEGER", "REAL", "TEXT"}
        Storage type (case-insensitive).

    Examples
    --------
    >>> Column("rms_error", "real")
    Column(name='rms_error', sql_type='REAL')
    >>> Column("rms error", "REAL")
    Traceback (most recent call last):
    ...
    ValueError: column name must be an identifier (letters, digits, _), got 'rms error'
    """

    name: str
    sql_type: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _IDENTIFIER.match(self.name):
            raise ValueError(f"column name must be an identifier (letters, digits, _), got {self.name!r}")
        if self.name.lower() in _FORBIDDEN_NAMES or self.name.lower().startswith("sqlite_"):
            raise ValueError(f"column name {self.name!r} is reserved by SQLite")
        sql_type = self.sql_type.upper() if isinstance(self.sql_type, str) else self.sql_type
        if sql_type not in SQL_TYPES:
            raise ValueError(
                f"sql_type of column {self.name!r} must be one of {SQL_TYPES}, got {self.sql_type!r}"
            )
        object.__setattr__(self, "sql_type", sql_type)

    def to_sql(self, value: Any, where: str = "value") -> int | float | str | None:
        """``value`` as stored: NaN and None as NULL, bool as 0/1; TypeError if it does not fit."""
        if value is None:
            return None
        if self.sql_type == "REAL":
            if isinstance(value, numbers.Real | np.bool_):
                v = float(value)
                return None if math.isnan(v) else v
            expected = "a real number, NaN or None"
        elif self.sql_type == "INTEGER":
            if isinstance(value, numbers.Integral | np.bool_):
                v = int(value)
                if not _INT64[0] <= v <= _INT64[1]:
                    raise ValueError(f"{where}: {v} does not fit the 64-bit INTEGER column {self.name!r}")
                return v
            expected = "an integer, a bool or None"
        else:
            if isinstance(value, str):
                return str(value)
            expected = "a str or None"
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise TypeError(
            f"{where}: {self.sql_type} column {self.name!r} takes {expected}, "
            f"got {type(value).__name__} {shown}"
        )

    def from_sql(self, value: Any) -> Any:
        """A stored value as read back: NULL is NaN in a REAL column, None otherwise."""
        if value is None and self.sql_type == "REAL":
            return math.nan
        return value


_KEYS["draws"] = (Column("draw_id", "INTEGER"),)
_KEYS["results"] = (Column("draw_id", "INTEGER"), Column("controller", "TEXT"))


def _quote(name: str) -> str:
    return f'"{name}"'


def _check_columns(columns: Sequence[Column], table: str) -> tuple[Column, ...]:
    arg = "draw_columns" if table == "draws" else "result_columns"
    if isinstance(columns, Column | str) or not isinstance(columns, Iterable):
        raise TypeError(f"{arg} must be a sequence of Column, got {type(columns).__name__}")
    cols = tuple(columns)
    for c in cols:
        if not isinstance(c, Column):
            raise TypeError(f"{arg} must hold Column objects, got {type(c).__name__} {c!r}")
    keys = {k.name for k in _KEYS[table]}
    seen = set(keys)
    for c in cols:
        low = c.name.lower()
        if low in seen:
            what = "a key column the store adds itself" if low in keys else "given twice"
            raise ValueError(f"{arg}: column {c.name!r} is {what} (names are case-insensitive)")
        seen.add(low)
    return _KEYS[table] + cols


def _prepare_folder(folder: Path) -> None:
    """Create ``folder`` if needed; clear errors if it is a file, under a file or read-only."""
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"campaign folder {folder} exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        blocker = next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), None)
        if blocker is not None:
            raise NotADirectoryError(f"cannot create campaign folder {folder}: {blocker} is a file") from exc
        raise OSError(exc.errno, f"cannot create campaign folder {folder}: {exc.strerror}") from exc
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"campaign folder {folder} is not writable")


def _remove_store_files(path: Path) -> None:
    for suffix in ("", *_SIDE_FILES):
        Path(str(path) + suffix).unlink(missing_ok=True)


def _connect(path: Path) -> sqlite3.Connection:
    """Open ``path`` in autocommit mode (transactions are explicit) with WAL, NORMAL sync, foreign keys."""
    conn = sqlite3.connect(path, isolation_level=None)
    try:
        mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        # Without WAL (a file system without shared memory), a rollback journal with
        # FULL sync gives the same all-or-nothing commits.
        conn.execute("PRAGMA synchronous=NORMAL" if str(mode).lower() == "wal" else "PRAGMA synchronous=FULL")
        conn.execute("PRAGMA foreign_keys=ON")
    except BaseException:
        conn.close()
        raise
    return conn


class CampaignStore:
    """The SQLite file of one campaign: spec, draws and per-controller results.

    Make one with :meth:`create` or :meth:`open`, not by calling the class. Use it
    from one thread of one process (the campaign's writer); other processes may read
    the file at the same time.

    Attributes
    ----------
    path : pathlib.Path
        The ``campaign.sqlite`` file.
    spec_json : str
        The campaign spec, as given to :meth:`create`.
    spec_hash : str
        Its hash, as given to :meth:`create`.
    """

    def __init__(self, path: Path, conn: sqlite3.Connection) -> None:
        self.path = path
        self._conn: sqlite3.Connection | None = conn
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        version = meta.get("schema_version")
        if version is None or "spec_json" not in meta:
            raise ValueError(f"{path} is not a campaign store (its meta table lacks schema_version)")
        if version != str(SCHEMA_VERSION):
            raise ValueError(
                f"{path} has schema version {version}; this version of lbmpc reads {SCHEMA_VERSION}"
            )
        self.spec_json: str = meta["spec_json"]
        self.spec_hash: str = meta.get("spec_hash", "")
        self._meta = {k: v for k, v in meta.items() if k not in _RESERVED_META}
        self._columns: dict[str, tuple[Column, ...]] = {}
        for table in _TABLES:
            info = conn.execute(f"PRAGMA table_info({table})").fetchall()
            if not info:
                raise ValueError(f"{path} is not a campaign store (no {table} table)")
            self._columns[table] = tuple(Column(row[1], row[2]) for row in info)
        self._sql = {
            table: ", ".join(_quote(c.name) for c in cols) for table, cols in self._columns.items()
        }
        self._marks = {table: ", ".join("?" * len(cols)) for table, cols in self._columns.items()}

    # ------------------------------------------------------------------------- opening
    @classmethod
    def create(
        cls,
        folder: str | os.PathLike[str],
        *,
        spec_json: str,
        spec_hash: str,
        meta: Mapping[str, str] | None = None,
        draw_columns: Sequence[Column],
        result_columns: Sequence[Column],
        overwrite: bool = False,
    ) -> CampaignStore:
        """Create an empty store in ``folder`` (created if missing) and open it.

        Parameters
        ----------
        folder : path
            The campaign's output folder; the store is ``folder / "campaign.sqlite"``.
        spec_json : str
            The campaign spec as JSON (checked to parse).
        spec_hash : str
            A hash of the spec, for resume to compare against.
        meta : mapping of str to str, optional
            Further text to keep (lbmpc version, command line, start time...).
            ``spec_json``, ``spec_hash`` and ``schema_version`` are reserved keys.
        draw_columns : sequence of Column
            Columns of ``draws`` besides ``draw_id``.
        result_columns : sequence of Column
            Columns of ``results`` besides ``draw_id`` and ``controller``.
        overwrite : bool, default False
            Replace an existing store (its ``-wal`` and ``-shm`` files too).

        Raises
        ------
        FileExistsError
            If ``folder`` already holds a store and ``overwrite`` is False.
        NotADirectoryError, PermissionError, OSError
            If ``folder`` is a file, lies under a file, or cannot be written.
        ValueError, TypeError
            If an argument is malformed (the message names it).
        """
        if not isinstance(spec_json, str):
            raise TypeError(f"spec_json must be a str, got {type(spec_json).__name__}")
        try:
            json.loads(spec_json)
        except ValueError as exc:
            raise ValueError(f"spec_json must be valid JSON: {exc}") from exc
        if not isinstance(spec_hash, str) or not spec_hash:
            raise ValueError(f"spec_hash must be a non-empty str, got {spec_hash!r}")
        extra = dict(meta or {})
        for key, value in extra.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"meta must map str to str, got {key!r}: {type(value).__name__}")
            if key in _RESERVED_META:
                raise ValueError(f"meta key {key!r} is reserved (one of {_RESERVED_META})")
        draws = _check_columns(draw_columns, "draws")
        results = _check_columns(result_columns, "results")

        root = Path(folder)
        _prepare_folder(root)
        path = root / STORE_FILENAME
        if (path.exists() or path.is_symlink()) and not overwrite:
            raise FileExistsError(
                f"{root} already holds a campaign store ({STORE_FILENAME}); resume it, "
                "or overwrite it (overwrite=True) to start again"
            )
        # With overwrite, the old store goes; without, only orphaned -wal/-shm files
        # (never to be replayed into a new database of the same name).
        _remove_store_files(path)

        # Build the schema in a side file and move it in place: the store is either
        # absent or complete, even if this process dies halfway.
        for stale in root.glob(f".{STORE_FILENAME}.*.tmp*"):  # left by a create that was killed
            stale.unlink(missing_ok=True)
        tmp = root / f".{STORE_FILENAME}.{os.getpid()}.tmp"

        def cols_sql(cols: Sequence[Column]) -> list[str]:
            return [f"{_quote(c.name)} {c.sql_type}" for c in cols]

        draws_sql = ["draw_id INTEGER PRIMARY KEY", *cols_sql(draws[1:])]
        results_sql = [
            "draw_id INTEGER NOT NULL REFERENCES draws(draw_id)",
            "controller TEXT NOT NULL",
            *cols_sql(results[2:]),
            "PRIMARY KEY (draw_id, controller)",
        ]
        rows = [("spec_json", spec_json), ("spec_hash", spec_hash),
                ("schema_version", str(SCHEMA_VERSION)), *extra.items()]
        try:
            conn = sqlite3.connect(tmp, isolation_level=None)
            try:
                conn.execute("BEGIN")
                conn.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
                conn.execute(f"CREATE TABLE draws ({', '.join(draws_sql)})")
                conn.execute(f"CREATE TABLE results ({', '.join(results_sql)})")
                conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", rows)
                conn.execute("COMMIT")
            finally:
                conn.close()
            os.replace(tmp, path)
        except BaseException:
            _remove_store_files(tmp)
            raise
        return cls._open_file(path)

    @classmethod
    def open(cls, folder: str | os.PathLike[str]) -> CampaignStore:
        """Open the store in ``folder`` to read it or to resume writing.

        Raises
        ------
        FileNotFoundError
            If ``folder`` holds no ``campaign.sqlite``.
        ValueError
            If the file is not a campaign store or has another schema version.
        """
        root = Path(folder)
        path = root / STORE_FILENAME
        if not path.is_file():
            why = "" if root.is_dir() else " (no such folder)"
            raise FileNotFoundError(f"no campaign store in {root}{why}: {path} not found")
        return cls._open_file(path)

    @classmethod
    def _open_file(cls, path: Path) -> CampaignStore:
        try:
            conn = _connect(path)
        except sqlite3.DatabaseError as exc:
            raise ValueError(f"{path} is not a campaign store: {exc}") from exc
        try:
            return cls(path, conn)
        except sqlite3.DatabaseError as exc:
            conn.close()
            raise ValueError(f"{path} is not a campaign store: {exc}") from exc
        except BaseException:
            conn.close()
            raise

    # ------------------------------------------------------------------------- basics
    @property
    def folder(self) -> Path:
        """The campaign folder."""
        return self.path.parent

    @property
    def meta(self) -> dict[str, str]:
        """The caller's metadata (a copy; without the reserved keys)."""
        return dict(self._meta)

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._conn is None

    def _db(self) -> sqlite3.Connection:
        if self._conn is None:
            raise ValueError(f"the campaign store {self.path} is closed")
        return self._conn

    def close(self) -> None:
        """Close the file (idempotent). SQLite folds the ``-wal`` file back in and removes it."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> CampaignStore:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"CampaignStore({str(self.path)!r}, {state})"

    def columns(self, table: str) -> list[Column]:
        """Columns of ``"draws"`` or ``"results"``, key columns first, in table order."""
        if table not in _TABLES:
            raise ValueError(f"table must be one of {_TABLES}, got {table!r}")
        return list(self._columns[table])

    def update_meta(self, items: Mapping[str, str]) -> None:
        """Add or replace metadata entries (not the reserved ones), in one transaction."""
        entries = dict(items)
        for key, value in entries.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"meta must map str to str, got {key!r}: {type(value).__name__}")
            if key in _RESERVED_META:
                raise ValueError(f"meta key {key!r} is reserved (one of {_RESERVED_META})")
        db = self._db()
        with _transaction(db):
            db.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", entries.items())
        self._meta.update(entries)

    # ------------------------------------------------------------------------- writing
    def _convert(self, table: str, rows: Sequence[Mapping[str, Any]]) -> list[tuple[Any, ...]]:
        arg = table
        if isinstance(rows, Mapping) or not isinstance(rows, Iterable):
            raise TypeError(f"{arg} must be a sequence of mappings, got {type(rows).__name__}")
        cols = self._columns[table]
        names = [c.name for c in cols]
        known = set(names)
        out = []
        for i, row in enumerate(rows):
            if not isinstance(row, Mapping):
                raise TypeError(f"{arg}[{i}] must be a mapping, got {type(row).__name__}")
            if row.keys() != known:
                unknown = sorted(set(row) - known, key=str)
                missing = [n for n in names if n not in row]
                parts = ([f"unknown key(s) {unknown}"] if unknown else []) + (
                    [f"missing key(s) {missing}"] if missing else [])
                raise ValueError(f"{arg}[{i}]: {'; '.join(parts)} (the {table} columns are {names})")
            values = tuple(c.to_sql(row[c.name], f"{arg}[{i}][{c.name!r}]") for c in cols)
            if any(v is None for v in values[: len(_KEYS[table])]):
                raise ValueError(f"{arg}[{i}]: key columns {[k.name for k in _KEYS[table]]} must not be None")
            out.append(values)
        return out

    def write(self, draws: Sequence[Mapping[str, Any]], results: Sequence[Mapping[str, Any]]) -> None:
        """Store ``draws`` and ``results`` in one transaction: all of them or, on error, none.

        Parameters
        ----------
        draws : sequence of mapping
            Rows of ``draws``: ``draw_id`` and every draw column, nothing else. A draw
            already stored with the same values is skipped (write each draw with the
            first of its results, or with every one: both are fine).
        results : sequence of mapping
            Rows of ``results``: ``draw_id``, ``controller`` and every result column.
            Their draws must be in ``draws`` or already stored.

        Raises
        ------
        ValueError
            If a row lacks a column or has an unknown one; if a draw is already stored
            with other values; if a result's draw is nowhere to be found.
        DuplicateResultError
            If a result for one of the ``(draw_id, controller)`` pairs is already
            stored or given twice (results are never replaced).
        TypeError
            If a value does not fit its column's type.
        """
        draw_rows = self._convert("draws", draws)
        result_rows = self._convert("results", results)
        if not draw_rows and not result_rows:
            return
        given_draws: dict[int, tuple[Any, ...]] = {}
        for i, row in enumerate(draw_rows):
            if given_draws.setdefault(row[0], row) != row:
                raise ValueError(f"draws[{i}]: draw_id {row[0]} is given twice with different values")
        pairs = [(row[0], row[1]) for row in result_rows]
        twice = sorted(p for p, n in Counter(pairs).items() if n > 1)
        if twice:
            raise DuplicateResultError(f"results: (draw_id, controller) {twice} given twice", twice)

        db = self._db()
        try:
            with _transaction(db):
                stored = self._stored_draws(db, list(given_draws))
                for draw_id, row in given_draws.items():
                    old = stored.get(draw_id)
                    if old is not None and old != row:
                        raise ValueError(
                            f"draws: draw_id {draw_id} is already stored with other values "
                            f"(stored {old[1:]}, given {row[1:]})"
                        )
                new = [row for draw_id, row in given_draws.items() if draw_id not in stored]
                db.executemany(f"INSERT OR IGNORE INTO draws ({self._sql['draws']}) "
                               f"VALUES ({self._marks['draws']})", new)
                db.executemany(f"INSERT INTO results ({self._sql['results']}) "
                               f"VALUES ({self._marks['results']})", result_rows)
        except sqlite3.IntegrityError as exc:  # rolled back by now
            raise self._explain(db, exc, pairs, set(given_draws)) from exc

    def _stored_draws(self, db: sqlite3.Connection, ids: list[int]) -> dict[int, tuple[Any, ...]]:
        found: dict[int, tuple[Any, ...]] = {}
        for k in range(0, len(ids), _CHUNK):
            chunk = ids[k : k + _CHUNK]
            query = (f"SELECT {self._sql['draws']} FROM draws "
                     f"WHERE draw_id IN ({', '.join('?' * len(chunk))})")
            found.update((row[0], tuple(row)) for row in db.execute(query, chunk))
        return found

    def _explain(self, db: sqlite3.Connection, exc: sqlite3.IntegrityError,
                 pairs: list[tuple[int, str]], given: set[int]) -> Exception:
        """A clear error for a results insert that failed (and was rolled back)."""
        if "FOREIGN KEY" in str(exc).upper():
            ids = sorted({d for d, _ in pairs} - given)
            known = self._stored_draws(db, ids)
            orphans = [d for d in ids if d not in known]
            return ValueError(f"results refer to draw_id(s) {orphans} that are neither in draws nor stored")
        done = self._done(db)
        dup = sorted(p for p in pairs if p in done)
        return DuplicateResultError(
            f"results for (draw_id, controller) {dup[:10]}{' ...' if len(dup) > 10 else ''} are already "
            f"stored ({len(dup)} in all); nothing of this write was stored",
            dup,
        )

    # ------------------------------------------------------------------------- reading
    @staticmethod
    def _done(db: sqlite3.Connection) -> set[tuple[int, str]]:
        return {(int(d), str(c)) for d, c in db.execute("SELECT draw_id, controller FROM results")}

    def done(self) -> set[tuple[int, str]]:
        """The ``(draw_id, controller)`` pairs whose results are stored."""
        return self._done(self._db())

    def controllers(self) -> list[str]:
        """The controllers that have results, sorted."""
        query = "SELECT DISTINCT controller FROM results ORDER BY controller"
        return [r[0] for r in self._db().execute(query)]

    def _rows(self, table: str, where: str = "", args: Sequence[Any] = ()) -> list[dict[str, Any]]:
        cols = self._columns[table]
        order = ", ".join(k.name for k in _KEYS[table])
        cursor = self._db().execute(f"SELECT {self._sql[table]} FROM {table} {where} ORDER BY {order}", args)
        return [{c.name: c.from_sql(v) for c, v in zip(cols, row, strict=True)} for row in cursor]

    def draw_rows(self) -> list[dict[str, Any]]:
        """Every draw as a dict (NaN for NULL in REAL columns), by ``draw_id``."""
        return self._rows("draws")

    def result_rows(self, controller: str | None = None) -> list[dict[str, Any]]:
        """Every result (of one controller if given) as a dict, by ``(draw_id, controller)``."""
        if controller is None:
            return self._rows("results")
        if not isinstance(controller, str):
            raise TypeError(f"controller must be a str or None, got {type(controller).__name__}")
        return self._rows("results", "WHERE controller = ?", (controller,))


@contextmanager
def _transaction(db: sqlite3.Connection) -> Iterator[None]:
    """``BEGIN IMMEDIATE`` ... ``COMMIT``, or ``ROLLBACK`` on any exception (Ctrl-C included)."""
    db.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        if db.in_transaction:
            with suppress(sqlite3.Error):  # the original error says more
                db.execute("ROLLBACK")
        raise
    db.execute("COMMIT")


def to_arrays(rows: Sequence[Mapping[str, Any]], columns: Sequence[Column]) -> dict[str, np.ndarray]:
    """Column-wise numpy arrays of ``rows`` (as :meth:`CampaignStore.result_rows` returns them).

    ``REAL`` columns become float64 (NaN for None); ``INTEGER`` columns int64, or
    float64 with NaN if any value is None; ``TEXT`` columns object arrays of str/None.

    Examples
    --------
    >>> cols = [Column("draw_id", "INTEGER"), Column("rms", "REAL"), Column("controller", "TEXT")]
    >>> a = to_arrays([{"draw_id": 0, "rms": 0.5, "controller": "lqr"},
    ...                {"draw_id": 1, "rms": None, "controller": "lqr"}], cols)
    >>> a["draw_id"].dtype, a["rms"].tolist(), a["controller"].tolist()
    (dtype('int64'), [0.5, nan], ['lqr', 'lqr'])
    """
    out: dict[str, np.ndarray] = {}
    for col in columns:
        if not isinstance(col, Column):
            raise TypeError(f"columns must hold Column objects, got {type(col).__name__}")
        try:
            values = [row[col.name] for row in rows]
        except KeyError:
            bad = next(i for i, row in enumerate(rows) if col.name not in row)
            raise ValueError(f"rows[{bad}] has no column {col.name!r}") from None
        if col.sql_type == "REAL":
            out[col.name] = np.array([math.nan if v is None else v for v in values], dtype=np.float64)
        elif col.sql_type == "INTEGER":
            if any(v is None for v in values):
                out[col.name] = np.array([math.nan if v is None else v for v in values], dtype=np.float64)
            else:
                out[col.name] = np.array(values, dtype=np.int64)
        else:
            arr = np.empty(len(values), dtype=object)
            arr[:] = values
            out[col.name] = arr
    return out
