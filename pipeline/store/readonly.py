"""Read-only access to the results database, and the one place that opens it so.

``read_only_engine`` is an engine that cannot write (SQLite: the file opened with
``mode=ro`` plus ``PRAGMA query_only=ON``; other databases: ``read_only_rows`` runs in a
``SET TRANSACTION READ ONLY`` transaction, rolled back); ``read_only_rows`` runs one
statement with a time limit. ``open_reader`` gives the plan a tiny read interface,
``rows(sql, params)`` and ``tables()``, in two implementations: a SQLite file through the
standard library's sqlite3 (``drawlab run --plan`` then imports no SQLAlchemy: a third of
a second of start-up) and a SQLAlchemy ``Session`` for everything else (PostgreSQL, the
flows' own sessions). The SQL is plain text with ``:name`` parameters, which both
understand; rows come back as tuples. Nothing here writes, commits or decides a
transaction beyond its own read (rolled back).

SQLite note: every writing command leaves the file in rollback-journal mode
(``pipeline.store.db.checkpoint``), which a ``mode=ro`` reader reads anywhere, read-only
media included, creating nothing beside it. A file still in WAL mode (a run that could not
switch it back, an older copy) needs its ``-wal``/``-shm`` side files to be read: a reader
creates them where it may, and opens the file ``immutable`` where it may not (a read-only
folder or file, no log beside it: ``pipeline.store.defaults.sqlite_read_options``).
``untouched`` readers open a file with no log beside it ``immutable`` in any case, so SQLite
creates nothing beside it either. The database file itself is never written.
"""

from __future__ import annotations

import re
import sqlite3
import time
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable
from urllib.parse import quote, unquote

from pipeline.store.defaults import SQLITE_BUSY_TIMEOUT_S, plain_sqlite_path, sqlite_read_options, sqlite_read_uri

if TYPE_CHECKING:  # SQLAlchemy loads only off the sqlite3 route (0.4 s of imports)
    from sqlalchemy import Engine
    from sqlalchemy.exc import DBAPIError
    from sqlalchemy.orm import Session


# --- read-only engines ----------------------------------------------------------------

def sqlite_path(url: str) -> Path | None:
    """The file of a SQLite URL (None for any other database); raises for in-memory ones."""
    from sqlalchemy.engine import make_url

    sa_url = make_url(url)
    if sa_url.get_backend_name() != "sqlite":
        return None
    database = sa_url.database or ""
    if database.startswith("file:"):
        database = unquote(database[len("file:"):].split("?", 1)[0])
    if database in ("", ":memory:") or sa_url.query.get("mode") == "memory":
        raise FileNotFoundError("an in-memory SQLite database holds nothing to query")
    return Path(database)


def read_only_engine(url: str) -> Engine:
    """An engine that cannot write: SQLite ``mode=ro`` + ``query_only``; elsewhere see ``read_only_rows``.

    Raises FileNotFoundError for a SQLite file that does not exist (and creates nothing).
    """
    from sqlalchemy import event
    from sqlalchemy.engine import URL

    from pipeline.store.db import make_engine

    path = sqlite_path(url)
    if path is None:
        return make_engine(url)
    if not path.is_file():
        raise FileNotFoundError(f"no database file {path} (run `drawlab run` or give --db)")
    # make_url decodes the database part once and SQLite decodes the URI again: quote twice
    ro_url = URL.create("sqlite", database="file:" + quote(str(path.resolve())),
                        query={**sqlite_read_options(path), "uri": "true"})
    engine = make_engine(ro_url.render_as_string(hide_password=False))

    @event.listens_for(engine, "connect")
    def _query_only(dbapi_connection, _record) -> None:
        dbapi_connection.execute("PRAGMA query_only = ON")

    return engine


class QueryTimeout(Exception):
    """The statement ran longer than its time limit and was stopped."""


#: SQLite calls the progress handler every this many virtual-machine instructions.
PROGRESS_INSTRUCTIONS = 10_000


def read_only_rows(engine: Engine, sql: str, timeout_s: float | None = None) -> tuple[list[str], list[tuple]]:
    """Column names and rows of ``sql``, run in a transaction that is read-only and rolled back.

    ``timeout_s`` (None or <= 0: no limit) stops the statement after that many seconds
    and raises ``QueryTimeout``: on SQLite through the connection's progress handler, on
    other databases through ``statement_timeout`` set for this transaction only.
    """
    from sqlalchemy.exc import DBAPIError

    limit = timeout_s if timeout_s and timeout_s > 0 else None
    with engine.connect() as connection:
        sqlite = connection.dialect.name == "sqlite"
        raw = connection.connection.dbapi_connection
        if sqlite and limit:
            deadline = time.monotonic() + limit
            raw.set_progress_handler(lambda: time.monotonic() > deadline, PROGRESS_INSTRUCTIONS)
        try:
            with connection.begin() as transaction:
                if not sqlite:
                    connection.exec_driver_sql("SET TRANSACTION READ ONLY")
                    if limit:
                        connection.exec_driver_sql(f"SET LOCAL statement_timeout = {max(1, round(limit * 1000))}")
                try:
                    # no_parameters: the driver gets the text as is (a % or ? is not a placeholder)
                    result = connection.execution_options(no_parameters=True).exec_driver_sql(sql)
                    if not result.returns_rows:
                        transaction.rollback()
                        return [], []
                    columns, rows = list(result.keys()), [tuple(r) for r in result.fetchall()]
                except DBAPIError as exc:
                    if limit and _timed_out(exc, sqlite):
                        raise QueryTimeout(f"query stopped after {limit:g} s (--timeout)") from None
                    raise
                transaction.rollback()
        finally:
            if sqlite and limit:
                raw.set_progress_handler(None, 0)
    return columns, rows


def _timed_out(exc: DBAPIError, sqlite: bool) -> bool:
    """Whether the database stopped the statement for our limit (SQLite: "interrupted";
    PostgreSQL: SQLSTATE 57014, query_canceled)."""
    if sqlite:
        return "interrupted" in str(exc.orig).lower()
    return getattr(exc.orig, "sqlstate", None) == "57014" or "statement timeout" in str(exc.orig)



# --- the direct SQLite route ----------------------------------------------------------
# `drawlab query SQL` on a plain SQLite file, the everyday case, talks to sqlite3 itself:
# the same checks, connection flags and messages as read_only_engine/read_only_rows, in a
# third of the start-up time (no SQLAlchemy import).

_PLAIN_SQLITE_URL = re.compile(r"^sqlite:///(?P<path>[^?#]+)$")


def direct_sqlite_file(given: str | None) -> Path | None:
    """The SQLite file ``--db``/``$DRAWLAB_DB``/the default names, when it is a plain file
    URL or path with a SQLite header; None when the general route must judge it."""
    import os

    from pipeline.store.defaults import DB_URL_ENV, DEFAULT_DB_URL, SQLITE_HEADER, SQLITE_SUFFIXES

    text = given or os.environ.get(DB_URL_ENV) or DEFAULT_DB_URL
    if "://" in text:
        m = _PLAIN_SQLITE_URL.match(text)
        if not m or "%" in text:
            return None
        path = Path(m["path"])
    else:
        path = Path(text).expanduser()
        if path.suffix.lower() not in SQLITE_SUFFIXES:
            return None
    try:
        with path.open("rb") as file:
            return path if file.read(len(SQLITE_HEADER)) == SQLITE_HEADER else None
    except OSError:
        return None


# --- the plan's reader -----------------------------------------------------------------


@runtime_checkable
class Reader(Protocol):
    def rows(self, sql: str, params: dict | None = None) -> list[tuple]:
        """Every row of one read-only statement."""

    def tables(self) -> set[str]:
        """The names of the database's tables (views left out)."""


class SqliteReader:
    """A SQLite file opened read-only, in one read transaction (one snapshot) until closed.

    ``untouched``: when no write-ahead log lies beside the file, it is opened ``immutable``,
    so SQLite creates no ``-wal``/``-shm`` files either (with a log beside it: read-only as
    usual, which needs the log); otherwise as ``sqlite_read_options`` says. Raises
    FileNotFoundError when there is no such file (and creates none).
    """

    def __init__(self, path: Path, *, untouched: bool = False) -> None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no database file {path}")
        uri = sqlite_read_uri(path, untouched=untouched)
        self._connection = sqlite3.connect(uri, uri=True, timeout=SQLITE_BUSY_TIMEOUT_S, isolation_level=None)
        self._connection.execute("PRAGMA query_only = ON")
        self._connection.execute("BEGIN")

    def rows(self, sql: str, params: dict | None = None) -> list[tuple]:
        return self._connection.execute(sql, params or {}).fetchall()

    def tables(self) -> set[str]:
        # SQLite's own tables (sqlite_sequence, sqlite_stat1) left out, as SQLAlchemy leaves them out
        return {name for (name,) in self.rows(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite~_%' ESCAPE '~'")}

    def close(self) -> None:
        if self._connection.in_transaction:
            self._connection.execute("ROLLBACK")
        self._connection.close()

    def __enter__(self) -> SqliteReader:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()


class SessionReader:
    """The read interface over a SQLAlchemy ``Session`` (whose transaction its owner decides)."""

    def __init__(self, session: Session) -> None:
        self.session = session

    def rows(self, sql: str, params: dict | None = None) -> list[tuple]:
        from sqlalchemy import text

        return [tuple(row) for row in self.session.execute(text(sql), params or {})]

    def tables(self) -> set[str]:
        from sqlalchemy import inspect

        return set(inspect(self.session.connection()).get_table_names())


def reader_of(source: Session | Reader | None) -> Reader | None:
    """``source`` as a Reader: a Reader as it is, a Session wrapped, None (no database) as None."""
    if source is None or isinstance(source, Reader):
        return source
    return SessionReader(source)


def _untouched_engine(db_url: str):
    """A SQLite file with no write-ahead log beside it, opened ``immutable``: SQLite then
    creates no ``-wal``/``-shm`` files either (a log beside it: read-only as usual)."""
    from sqlalchemy.engine import URL

    from pipeline.store.db import make_engine

    path = sqlite_path(db_url)
    if path is None or not path.is_file() or Path(f"{path}-wal").exists():
        return read_only_engine(db_url)
    url = URL.create("sqlite", database="file:" + quote(str(path.resolve())),
                     query={**sqlite_read_options(path, untouched=True), "uri": "true"})
    return make_engine(url.render_as_string(hide_password=False))


class _EngineReader(SessionReader):
    """A read-only engine's session as a Reader: rolled back and disposed when closed."""

    def __init__(self, engine) -> None:
        from sqlalchemy.orm import Session

        self.engine = engine
        super().__init__(Session(engine))

    def __enter__(self) -> _EngineReader:
        return self

    def __exit__(self, *_exc) -> None:
        try:
            self.session.close()  # never committed: rolled back
        finally:
            self.engine.dispose()


def open_reader(db_url: str, *, untouched: bool = False, sqlalchemy: bool = False):
    """A read-only Reader of the database at ``db_url``, to use in a ``with`` block: sqlite3
    for a plain SQLite file URL (``pipeline.store.defaults.plain_sqlite_path``), else a
    SQLAlchemy session (``sqlalchemy``: that route for every URL, as the tests compare them).
    ``untouched``: not a byte written next to the database either. Raises FileNotFoundError
    when a SQLite file does not exist (and creates none)."""
    path = None if sqlalchemy else plain_sqlite_path(db_url)
    if path is not None:
        return SqliteReader(path, untouched=untouched)
    return _EngineReader(_untouched_engine(db_url) if untouched else read_only_engine(db_url))


def shown_url(db_url: str) -> str:
    """``pipeline.store.db.display_url(db_url)``, without SQLAlchemy for a plain SQLite file URL."""
    if plain_sqlite_path(db_url) is not None:
        return db_url
    from pipeline.store.db import display_url

    return display_url(db_url)
