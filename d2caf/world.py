"""The world model (paper III.C): what an instance knows of tasks and collaborators, with history.

Everything an instance learns is an :class:`Event`: at ``time_s`` (the instance's clock when it
learnt it), the subject ``subject`` (``"task:3/17"``, ``"collaborator:5"``) of kind ``kind``
(``"task"``, ``"collaborator"``, ``"link"``) changed, and ``data`` is the subject's full state after
the change. A :class:`Store` keeps the events in the order they were recorded, each with a
sequence number; the :class:`WorldModel` answers from them:

- the present: the data of the last event of every subject (:meth:`WorldModel.state`);
- the past: the same, counting only events with ``time_s <= as_of_s``;
- a subject's history, and every event after a sequence number (RPC clients, rebroadcast).

"Last" is always the highest sequence number, i.e. recording order, not the largest ``time_s``:
the store never reorders what the instance learnt.

Durability: :meth:`Store.append` returns only once its events are committed (in
:class:`SQLiteStore`, fsynced to the write-ahead log). Record an event before acknowledging,
acting upon or rebroadcasting it, and a restart (even SIGKILL, even power loss) finds it. A store
reopened holds every committed event and continues the sequence numbers; :meth:`Store.meta_get` /
:meth:`Store.meta_set` keep the small state an instance needs back after a restart (frame
counter, replay windows).

Lifetimes (:class:`Lifetimes`, applied by :meth:`WorldModel.expire`, which takes the time as an
argument like everything else here):

1. ``history_s[kind]``: events of that kind older than this are dropped (kinds not listed keep
   their whole history);
2. ``terminal_summary_after_s``: a subject whose last event is in a terminal state (a task
   ``done`` or ``cancelled``) and older than this is reduced to that last event;
3. ``forget_collaborator_after_s``: a collaborator whose last event is older than this (not heard
   since) is reduced to its last event.

Whatever the lifetimes, the last event of every subject is kept: that is what a vehicle joining
the squad late is told (the present state of every task ever created and every collaborator ever
heard), and what :meth:`WorldModel.state` returns. Only history goes. As-of queries older than a
lifetime see the state that survived, not the one dropped.

Event ``data`` is JSON: it is stored as JSON text by both stores, and read back as fresh ``dict``
and ``list`` objects (tuples become lists, keys become strings). Non-finite floats are refused.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import threading
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import MappingProxyType, TracebackType
from typing import Any, Protocol, Self

from d2caf.errors import ConfigError, D2cafError, StoreError, UsageError
from d2caf.numbers import is_finite

__all__ = [
    "COLLABORATOR",
    "LINK",
    "SCHEMA_VERSION",
    "TASK",
    "TERMINAL_TASK_STATES",
    "Event",
    "Lifetimes",
    "MemoryStore",
    "SQLiteStore",
    "Store",
    "WorldModel",
]

TASK = "task"
COLLABORATOR = "collaborator"
LINK = "link"

TERMINAL_TASK_STATES = frozenset({"done", "cancelled"})
"""Task states after which nothing more happens to a task (failed and abandoned can be reopened)."""

SCHEMA_VERSION = 1
"""The version of the SQLite schema this d2caf writes and reads (meta key ``schema_version``)."""

_SCHEMA_KEY = "schema_version"
_APPLICATION_ID = 0x64326366  # "d2cf": tells a d2caf world store from any other SQLite file
_INT64 = 1 << 63
_SUBJECTS_PER_STATEMENT = 500  # well below SQLite's bound-parameter limit


@dataclass(frozen=True)
class Event:
    """One change of one subject, as the instance learnt it.

    ``time_s``: the instance's clock (s) when it learnt the change. ``kind``: ``"task"``,
    ``"collaborator"``, ``"link"``, ... ``subject``: what changed (``"task:3/17"``). ``data``: the
    subject's full state after the change, plus what the caller adds (JSON-serialisable; treat as
    read-only). ``source``: the instance the information came from (``None``: this one, or
    unknown). ``cause``: why, for people (``"heard d2caf.TaskUpdate from 4"``,
    ``"operator inject"``).
    """

    time_s: float
    kind: str
    subject: str
    data: Mapping[str, Any]
    source: int | None = None
    cause: str = ""

    def __post_init__(self) -> None:
        time_s = self.time_s
        if isinstance(time_s, bool) or not is_finite(time_s):
            raise UsageError(
                f"event {self.subject!r}: time_s must be a finite number, not {time_s!r}"
            )
        object.__setattr__(self, "time_s", float(time_s))
        for name in ("kind", "subject"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise UsageError(f"event: {name} must be a non-empty string, not {value!r}")
        if not isinstance(self.cause, str):
            raise UsageError(f"event {self.subject!r}: cause must be a string, not {self.cause!r}")
        if not isinstance(self.data, Mapping):
            raise UsageError(f"event {self.subject!r}: data must be a mapping, not {self.data!r}")
        source = self.source
        if source is not None and (
            isinstance(source, bool)
            or not isinstance(source, int)
            or not -_INT64 <= source < _INT64
        ):
            raise UsageError(
                f"event {self.subject!r}: source must be an instance id, not {source!r}"
            )


class Store(Protocol):
    """Where the world model keeps its events. Every method raises ``UsageError`` once closed."""

    def append(self, events: Sequence[Event]) -> list[int]:
        """Add events (all or none) and return their sequence numbers once they are committed."""
        ...

    def events(
        self,
        *,
        subject: str | None = None,
        kind: str | None = None,
        since_s: float | None = None,
        until_s: float | None = None,
        after_seq: int | None = None,
        limit: int | None = None,
    ) -> list[tuple[int, Event]]:
        """Events in sequence order: ``since_s <= time_s <= until_s``, ``seq > after_seq``; at most
        ``limit`` of them (the first ones)."""
        ...

    def latest(
        self, *, kind: str | None = None, as_of_s: float | None = None
    ) -> dict[str, tuple[int, Event]]:
        """The last event (highest seq) of every subject, among the events of ``kind`` with
        ``time_s <= as_of_s``; ordered by that event's sequence number."""
        ...

    def compact(
        self,
        *,
        subjects: Collection[str] | None = None,
        kind: str | None = None,
        before_s: float | None = None,
    ) -> int:
        """Delete the events of ``subjects`` of ``kind`` with ``time_s < before_s`` (``None``: any),
        except the last event of every subject; return how many were deleted."""
        ...

    def last_seq(self) -> int:
        """The highest sequence number ever given (0 for a new store); deletion never lowers it."""
        ...

    def meta_get(self, key: str, default: Any = None) -> Any:
        """A persistent JSON value, or ``default`` if ``key`` was never set."""
        ...

    def meta_set(self, key: str, value: Any) -> None:
        """Set a persistent JSON value, committed on return (``schema_version`` is read-only)."""
        ...

    def close(self) -> None:
        """Release the store; safe to call twice."""
        ...


_Row = tuple[float, str, str, str, int | None, str]
# (time_s, kind, subject, data as JSON, source, cause): both stores keep it: they agree exactly.


def _json_default(value: object) -> object:
    if isinstance(value, Mapping):
        return dict(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _dumps(value: object, what: str) -> str:
    try:
        # ASCII output: lone surrogates in strings are escaped, not refused by SQLite later.
        return json.dumps(value, allow_nan=False, separators=(",", ":"), default=_json_default)
    except (TypeError, ValueError, RecursionError) as exc:
        raise UsageError(f"{what} is not JSON-serialisable: {exc}") from exc


def _check_text(value: str, what: str) -> None:
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise UsageError(f"{what} is not valid text: {exc}") from exc


def _encode(event: Event) -> _Row:
    if not isinstance(event, Event):
        raise UsageError(f"a store takes Events, not {event!r}")
    for name in ("kind", "subject", "cause"):
        _check_text(getattr(event, name), f"event {event.subject!r}: {name}")
    data = _dumps(dict(event.data), f"event {event.subject!r}: data")
    return (event.time_s, event.kind, event.subject, data, event.source, event.cause)


def _decode(row: _Row) -> Event:
    time_s, kind, subject, data, source, cause = row
    return Event(float(time_s), kind, subject, json.loads(data), source, cause)


def _check_time(name: str, value: float | None) -> None:
    if value is not None and (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        # ±inf bounds a query; an int beyond float range fits no store (and float() overflows)
        or (isinstance(value, float) and math.isnan(value))
        or (isinstance(value, int) and not is_finite(value))
    ):
        raise UsageError(f"{name} must be a number of seconds, not {value!r}")


def _check_count(name: str, value: int | None) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
        raise UsageError(f"{name} must be an integer, not {value!r}")


def _check_query(
    since_s: float | None, until_s: float | None, after_seq: int | None, limit: int | None
) -> None:
    _check_time("since_s", since_s)
    _check_time("until_s", until_s)
    _check_count("after_seq", after_seq)
    _check_count("limit", limit)
    if limit is not None and limit < 0:
        raise UsageError(f"limit must be >= 0, not {limit}")


def _check_meta_key(key: str, *, writing: bool) -> None:
    if not isinstance(key, str) or not key:
        raise UsageError(f"a meta key must be a non-empty string, not {key!r}")
    _check_text(key, "meta key")
    if writing and key == _SCHEMA_KEY:
        raise UsageError(f"meta key {_SCHEMA_KEY!r} belongs to the store and is read-only")


class MemoryStore:
    """A :class:`Store` in memory, for tests and simulations; it behaves as :class:`SQLiteStore`."""

    def __init__(self) -> None:
        self._rows: dict[int, _Row] = {}  # insertion order is sequence order
        self._last_seq = 0
        self._meta: dict[str, str] = {_SCHEMA_KEY: str(SCHEMA_VERSION)}
        self._closed = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise UsageError("the memory world store is closed")

    def append(self, events: Sequence[Event]) -> list[int]:
        self._check_open()
        rows = [_encode(event) for event in events]  # all or none: encode before storing any
        seqs = list(range(self._last_seq + 1, self._last_seq + 1 + len(rows)))
        self._rows.update(zip(seqs, rows, strict=True))
        self._last_seq += len(rows)
        return seqs

    def events(
        self,
        *,
        subject: str | None = None,
        kind: str | None = None,
        since_s: float | None = None,
        until_s: float | None = None,
        after_seq: int | None = None,
        limit: int | None = None,
    ) -> list[tuple[int, Event]]:
        self._check_open()
        _check_query(since_s, until_s, after_seq, limit)
        found: list[tuple[int, Event]] = []
        for seq, row in self._rows.items():
            if limit is not None and len(found) >= limit:
                break
            time_s, row_kind, row_subject = row[0], row[1], row[2]
            if (
                (subject is None or row_subject == subject)
                and (kind is None or row_kind == kind)
                and (since_s is None or time_s >= since_s)
                and (until_s is None or time_s <= until_s)
                and (after_seq is None or seq > after_seq)
            ):
                found.append((seq, _decode(row)))
        return found

    def latest(
        self, *, kind: str | None = None, as_of_s: float | None = None
    ) -> dict[str, tuple[int, Event]]:
        self._check_open()
        _check_time("as_of_s", as_of_s)
        last: dict[str, int] = {}
        for seq, row in self._rows.items():
            if (kind is None or row[1] == kind) and (as_of_s is None or row[0] <= as_of_s):
                last[row[2]] = seq
        return {
            subject: (seq, _decode(self._rows[seq]))
            for subject, seq in sorted(last.items(), key=lambda item: item[1])
        }

    def compact(
        self,
        *,
        subjects: Collection[str] | None = None,
        kind: str | None = None,
        before_s: float | None = None,
    ) -> int:
        self._check_open()
        _check_time("before_s", before_s)
        wanted = None if subjects is None else set(subjects)
        last = {row[2]: seq for seq, row in self._rows.items()}
        doomed = [
            seq
            for seq, (time_s, row_kind, subject, *_) in self._rows.items()
            if last[subject] != seq
            and (wanted is None or subject in wanted)
            and (kind is None or row_kind == kind)
            and (before_s is None or time_s < before_s)
        ]
        for seq in doomed:
            del self._rows[seq]
        return len(doomed)

    def last_seq(self) -> int:
        self._check_open()
        return self._last_seq

    def meta_get(self, key: str, default: Any = None) -> Any:
        self._check_open()
        _check_meta_key(key, writing=False)
        text = self._meta.get(key)
        return default if text is None else json.loads(text)

    def meta_set(self, key: str, value: Any) -> None:
        self._check_open()
        _check_meta_key(key, writing=True)
        self._meta[key] = _dumps(value, f"meta {key!r}")

    def close(self) -> None:
        self._closed = True


_CREATE_SCHEMA = (
    "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    # AUTOINCREMENT: a sequence number is never given twice, even after its event is deleted,
    # so a client's "everything after seq N" stays meaningful across expiry and restarts.
    "CREATE TABLE events ("
    " seq INTEGER PRIMARY KEY AUTOINCREMENT,"
    " time_s REAL NOT NULL,"
    " kind TEXT NOT NULL,"
    " subject TEXT NOT NULL,"
    " data TEXT NOT NULL,"
    " source INTEGER,"
    " cause TEXT NOT NULL)",
    "CREATE INDEX events_by_subject ON events (subject, seq)",
    "CREATE INDEX events_by_kind ON events (kind, subject, seq)",
    "CREATE INDEX events_by_time ON events (time_s)",
)
_COLUMNS = "seq, time_s, kind, subject, data, source, cause"


class SQLiteStore:
    """The default :class:`Store`: one SQLite file, in WAL mode with ``synchronous=FULL``.

    Every append is one transaction, fsynced before :meth:`append` returns. Opening checks the
    file (``PRAGMA quick_check``), that it is a d2caf world store and that its schema version is
    one this d2caf reads; any problem with the file is a :class:`ConfigError` naming it. A new
    or empty file becomes a new store. One instance may be used from several threads.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._path = os.fspath(path)
        self._lock = threading.RLock()
        self._conn: sqlite3.Connection | None = None
        if self._path in ("", ":memory:") or self._path.startswith("file:"):
            raise ConfigError(
                f"{self._path!r}: a world store needs a file path (MemoryStore keeps one in memory)"
            )
        if os.path.isdir(self._path):
            raise ConfigError(f"{self._path}: is a directory, not a world store file")
        parent = os.path.dirname(os.path.abspath(self._path))
        if not os.path.isdir(parent):
            raise ConfigError(f"{self._path}: directory {parent} does not exist")
        try:
            conn = sqlite3.connect(self._path, isolation_level=None, check_same_thread=False)
        except sqlite3.Error as exc:
            raise ConfigError(f"{self._path}: cannot open the world store: {exc}") from exc
        try:
            self._open(conn)
        except BaseException:
            conn.close()
            raise
        self._conn = conn

    @property
    def path(self) -> str:
        """The file, as given."""
        return self._path

    def __repr__(self) -> str:
        return f"SQLiteStore({self._path!r})"

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @contextmanager
    def _errors(self, doing: str, error: type[D2cafError] = StoreError) -> Iterator[None]:
        # sqlite3 errors never escape: they become one line that names the file (ConfigError
        # while opening: the file is unusable; StoreError afterwards: the store failed in use).
        try:
            yield
        except sqlite3.Error as exc:
            raise error(f"{self._path}: world store: {doing}: {exc}") from exc
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise error(f"{self._path}: world store holds unreadable data: {exc}") from exc

    def _open(self, conn: sqlite3.Connection) -> None:
        with self._errors("not a usable SQLite database", ConfigError):
            conn.execute("PRAGMA busy_timeout = 5000")  # another process may hold the write lock
            problems = [str(row[0]) for row in conn.execute("PRAGMA quick_check(5)")]
            if problems != ["ok"]:
                raise ConfigError(
                    f"{self._path}: the world store is corrupt: {'; '.join(problems)}"
                )
            # Identify the file before writing to it: someone else's database stays as it was.
            existing = bool(self._tables(conn))
            if existing:
                self._check_identity(conn)
            mode = str(conn.execute("PRAGMA journal_mode = WAL").fetchone()[0])
            if mode.lower() != "wal":
                raise ConfigError(
                    f"{self._path}: the world store needs WAL mode, the file system gave {mode!r}"
                )
            # FULL: the WAL is fsynced at every commit: an acknowledged event survives power loss.
            conn.execute("PRAGMA synchronous = FULL")
            if not existing:
                self._create_schema(conn)
                self._check_identity(conn)

    def _tables(self, conn: sqlite3.Connection) -> set[str]:
        rows = conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        return {str(name) for (name,) in rows}

    def _create_schema(self, conn: sqlite3.Connection) -> None:
        conn.execute("BEGIN IMMEDIATE")
        try:
            if not self._tables(conn):  # another process may have created it meanwhile
                for statement in _CREATE_SCHEMA:
                    conn.execute(statement)
                conn.execute(
                    "INSERT INTO meta (key, value) VALUES (?, ?)",
                    (_SCHEMA_KEY, str(SCHEMA_VERSION)),
                )
                conn.execute(f"PRAGMA application_id = {_APPLICATION_ID}")
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise

    def _check_identity(self, conn: sqlite3.Connection) -> None:
        tables = self._tables(conn)
        application_id = int(conn.execute("PRAGMA application_id").fetchone()[0])
        if application_id != _APPLICATION_ID or not {"meta", "events"} <= tables:
            raise ConfigError(
                f"{self._path}: not a d2caf world store (an SQLite file with tables "
                f"{', '.join(sorted(tables)) or 'none'})"
            )
        row = conn.execute("SELECT value FROM meta WHERE key = ?", (_SCHEMA_KEY,)).fetchone()
        version = None if row is None else str(row[0])
        if version != str(SCHEMA_VERSION):
            raise ConfigError(
                f"{self._path}: world store schema version {version} is not supported "
                f"(this d2caf reads version {SCHEMA_VERSION})"
            )

    def _connection(self) -> sqlite3.Connection:
        if self._conn is None:
            raise UsageError(f"the world store {self._path} is closed")
        return self._conn

    def _write(
        self, conn: sqlite3.Connection, statements: Iterable[tuple[str, Sequence[Any]]]
    ) -> list[sqlite3.Cursor]:
        """Run statements in one transaction, committed (fsynced) before this returns."""
        cursors: list[sqlite3.Cursor] = []
        conn.execute("BEGIN IMMEDIATE")
        try:
            cursors.extend(conn.execute(sql, parameters) for sql, parameters in statements)
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        return cursors

    def append(self, events: Sequence[Event]) -> list[int]:
        rows = [_encode(event) for event in events]
        with self._lock, self._errors("append"):
            conn = self._connection()
            if not rows:
                return []
            insert = (
                "INSERT INTO events (time_s, kind, subject, data, source, cause)"
                " VALUES (?, ?, ?, ?, ?, ?)"
            )
            cursors = self._write(conn, [(insert, row) for row in rows])
            return [int(cursor.lastrowid or 0) for cursor in cursors]

    def _select(self, sql: str, parameters: Sequence[Any]) -> list[tuple[int, Event]]:
        with self._lock, self._errors("query"):
            rows = self._connection().execute(sql, parameters).fetchall()
            return [(int(seq), _decode(tuple(rest))) for seq, *rest in rows]

    def events(
        self,
        *,
        subject: str | None = None,
        kind: str | None = None,
        since_s: float | None = None,
        until_s: float | None = None,
        after_seq: int | None = None,
        limit: int | None = None,
    ) -> list[tuple[int, Event]]:
        _check_query(since_s, until_s, after_seq, limit)
        where, parameters = _where(
            subject=subject, kind=kind, since_s=since_s, until_s=until_s, after_seq=after_seq
        )
        sql = f"SELECT {_COLUMNS} FROM events{where} ORDER BY seq"
        if limit is not None:
            sql += " LIMIT ?"
            parameters.append(limit)
        return self._select(sql, parameters)

    def latest(
        self, *, kind: str | None = None, as_of_s: float | None = None
    ) -> dict[str, tuple[int, Event]]:
        _check_time("as_of_s", as_of_s)
        where, parameters = _where(kind=kind, until_s=as_of_s)
        sql = (
            f"SELECT {_COLUMNS} FROM events WHERE seq IN"
            f" (SELECT MAX(seq) FROM events{where} GROUP BY subject) ORDER BY seq"
        )
        return {event.subject: (seq, event) for seq, event in self._select(sql, parameters)}

    def compact(
        self,
        *,
        subjects: Collection[str] | None = None,
        kind: str | None = None,
        before_s: float | None = None,
    ) -> int:
        _check_time("before_s", before_s)
        where, parameters = _where(kind=kind, before_s=before_s)
        # Never the last event of a subject (whatever its kind): the present state stays.
        keep_last = (
            "seq < (SELECT MAX(seq) FROM events AS later WHERE later.subject = events.subject)"
        )
        where = f"{where} AND {keep_last}" if where else f" WHERE {keep_last}"
        statements: list[tuple[str, Sequence[Any]]] = []
        if subjects is None:
            statements.append((f"DELETE FROM events{where}", parameters))
        else:
            chosen = sorted(set(subjects))
            for start in range(0, len(chosen), _SUBJECTS_PER_STATEMENT):
                chunk = chosen[start : start + _SUBJECTS_PER_STATEMENT]
                marks = ", ".join("?" * len(chunk))
                sql = f"DELETE FROM events{where} AND subject IN ({marks})"
                statements.append((sql, [*parameters, *chunk]))
        if not statements:
            with self._lock:
                self._connection()
            return 0
        with self._lock, self._errors("compact"):
            return sum(cursor.rowcount for cursor in self._write(self._connection(), statements))

    def last_seq(self) -> int:
        with self._lock, self._errors("query"):
            row = (
                self._connection()
                .execute("SELECT seq FROM sqlite_sequence WHERE name = 'events'")
                .fetchone()
            )
            return 0 if row is None else int(row[0])

    def meta_get(self, key: str, default: Any = None) -> Any:
        _check_meta_key(key, writing=False)
        with self._lock, self._errors("meta"):
            row = (
                self._connection()
                .execute("SELECT value FROM meta WHERE key = ?", (key,))
                .fetchone()
            )
            return default if row is None else json.loads(row[0])

    def meta_set(self, key: str, value: Any) -> None:
        _check_meta_key(key, writing=True)
        text = _dumps(value, f"meta {key!r}")
        with self._lock, self._errors("meta"):
            upsert = (
                "INSERT INTO meta (key, value) VALUES (?, ?)"
                " ON CONFLICT (key) DO UPDATE SET value = excluded.value"
            )
            self._write(self._connection(), [(upsert, (key, text))])

    def close(self) -> None:
        with self._lock:
            conn, self._conn = self._conn, None
            if conn is not None:
                with self._errors("close"):
                    conn.close()  # the last connection checkpoints and removes the WAL


def _where(
    *,
    subject: str | None = None,
    kind: str | None = None,
    since_s: float | None = None,
    until_s: float | None = None,
    before_s: float | None = None,
    after_seq: int | None = None,
) -> tuple[str, list[Any]]:
    clauses: list[str] = []
    parameters: list[Any] = []
    for clause, value in (
        ("subject = ?", subject),
        ("kind = ?", kind),
        ("time_s >= ?", since_s),
        ("time_s <= ?", until_s),
        ("time_s < ?", before_s),
        ("seq > ?", after_seq),
    ):
        if value is not None:
            clauses.append(clause)
            parameters.append(value)
    return (" WHERE " + " AND ".join(clauses) if clauses else ""), parameters


def _duration(name: str, value: object) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not value >= 0
        or (isinstance(value, int) and not is_finite(value))  # inf is allowed, 10**400 not
    ):
        raise ConfigError(f"{name}: {value!r} is not a duration >= 0 s")
    return float(value)


def _default_terminal_states() -> Mapping[str, Collection[str]]:
    return MappingProxyType({TASK: TERMINAL_TASK_STATES})


@dataclass(frozen=True)
class Lifetimes:
    """How long the world model keeps history (see the module docstring for the whole policy).

    ``history_s``: per kind, how long (s) events are kept; kinds not listed keep all.
    ``terminal_summary_after_s``: once a subject's last event has been terminal (its
    ``data[state_key]`` in ``terminal_states[kind]``) for this long (s), only that event is kept;
    ``None``: never. ``forget_collaborator_after_s``: once a collaborator has had no event for this
    long (s), only its last event is kept; ``None``: never. The last event of every subject is
    kept whatever the lifetimes. ``math.inf`` is the same as not setting a lifetime.
    """

    history_s: Mapping[str, float] = field(default_factory=dict)
    terminal_summary_after_s: float | None = None
    forget_collaborator_after_s: float | None = None
    terminal_states: Mapping[str, Collection[str]] = field(default_factory=_default_terminal_states)
    state_key: str = "state"

    def __post_init__(self) -> None:
        if not isinstance(self.history_s, Mapping):
            raise ConfigError(
                f"lifetimes.history_s: expected a mapping of kind to seconds, "
                f"got {self.history_s!r}"
            )
        history = {
            str(kind): _duration(f"lifetimes.history_s.{kind}", keep_s)
            for kind, keep_s in self.history_s.items()
        }
        object.__setattr__(self, "history_s", MappingProxyType(history))
        for name in ("terminal_summary_after_s", "forget_collaborator_after_s"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _duration(f"lifetimes.{name}", value))
        if not isinstance(self.terminal_states, Mapping):
            raise ConfigError(
                f"lifetimes.terminal_states: expected a mapping of kind to states, "
                f"got {self.terminal_states!r}"
            )
        terminal: dict[str, frozenset[str]] = {}
        for kind, states in self.terminal_states.items():
            if isinstance(states, str) or not all(isinstance(state, str) for state in states):
                raise ConfigError(
                    f"lifetimes.terminal_states.{kind}: expected a list of state names"
                )
            terminal[str(kind)] = frozenset(states)
        object.__setattr__(self, "terminal_states", MappingProxyType(terminal))
        if not isinstance(self.state_key, str) or not self.state_key:
            raise ConfigError(f"lifetimes.state_key: expected a field name, got {self.state_key!r}")


class WorldModel:
    """Tasks and collaborators, their present, their past and their history, over a :class:`Store`.

    The model holds no state of its own: every answer comes from the store, so a model over a
    reopened store is exactly where the previous one was.
    """

    def __init__(self, store: Store, lifetimes: Lifetimes | None = None) -> None:
        self._store = store
        self._lifetimes = Lifetimes() if lifetimes is None else lifetimes

    @property
    def store(self) -> Store:
        return self._store

    @property
    def lifetimes(self) -> Lifetimes:
        return self._lifetimes

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def record(self, events: Iterable[Event]) -> list[int]:
        """Commit events (all or none) and return their sequence numbers.

        Call this before acknowledging, acting upon or rebroadcasting what the events say: when it
        returns, they survive a crash.
        """
        return self._store.append(list(events))

    def state(self, kind: str, *, as_of_s: float | None = None) -> dict[str, Mapping[str, Any]]:
        """The data of the last event of every subject of ``kind``; as of ``as_of_s`` (counting
        events with ``time_s <= as_of_s``) if given. Ordered by when each subject last changed."""
        latest = self._store.latest(kind=kind, as_of_s=as_of_s)
        return {subject: event.data for subject, (_, event) in latest.items()}

    def tasks(self, *, as_of_s: float | None = None) -> dict[str, Mapping[str, Any]]:
        """Every task's state (kind ``"task"``), now or as of ``as_of_s``."""
        return self.state(TASK, as_of_s=as_of_s)

    def collaborators(self, *, as_of_s: float | None = None) -> dict[str, Mapping[str, Any]]:
        """Every collaborator's state (kind ``"collaborator"``), now or as of ``as_of_s``."""
        return self.state(COLLABORATOR, as_of_s=as_of_s)

    def history(
        self, subject: str, *, since_s: float | None = None, until_s: float | None = None
    ) -> list[Event]:
        """The kept events of ``subject`` in recording order, ``since_s <= time_s <= until_s``."""
        found = self._store.events(subject=subject, since_s=since_s, until_s=until_s)
        return [event for _, event in found]

    def since(self, seq: int, *, limit: int | None = None) -> list[tuple[int, Event]]:
        """Every event kept after sequence number ``seq`` (0: all), with its sequence number.

        A client polling with the last number it saw gets each event once; events that expired
        between two polls are missed, but the last event of every subject never expires.
        """
        return self._store.events(after_seq=seq, limit=limit)

    def last_seq(self) -> int:
        """The highest sequence number given so far (0 for a new store)."""
        return self._store.last_seq()

    def expire(self, now_s: float) -> int:
        """Apply the lifetimes as of ``now_s``; return how many events were dropped."""
        _check_time("now_s", now_s)
        lifetimes = self._lifetimes
        dropped = 0
        for kind, keep_s in lifetimes.history_s.items():
            if keep_s < math.inf:  # an infinite lifetime drops nothing: spare the transaction
                dropped += self._store.compact(kind=kind, before_s=now_s - keep_s)
        if lifetimes.terminal_summary_after_s is not None:
            cutoff_s = now_s - lifetimes.terminal_summary_after_s
            for kind, states in lifetimes.terminal_states.items():
                finished = [
                    subject
                    for subject, (_, event) in self._store.latest(kind=kind).items()
                    if event.time_s < cutoff_s and _state(event, lifetimes.state_key) in states
                ]
                if finished:
                    dropped += self._store.compact(subjects=finished, kind=kind)
        if lifetimes.forget_collaborator_after_s is not None:
            cutoff_s = now_s - lifetimes.forget_collaborator_after_s
            silent = [
                subject
                for subject, (_, event) in self._store.latest(kind=COLLABORATOR).items()
                if event.time_s < cutoff_s
            ]
            if silent:
                dropped += self._store.compact(subjects=silent, kind=COLLABORATOR)
        return dropped

    def meta_get(self, key: str, default: Any = None) -> Any:
        """A value persisted with :meth:`meta_set` (frame counter, replay state, ...)."""
        return self._store.meta_get(key, default)

    def meta_set(self, key: str, value: Any) -> None:
        """Persist a small JSON value; committed when this returns."""
        self._store.meta_set(key, value)

    def close(self) -> None:
        """Close the store; safe to call twice."""
        self._store.close()


def _state(event: Event, key: str) -> str | None:
    value = event.data.get(key)
    return value if isinstance(value, str) else None
