"""A tiny read interface to the database, for the plan: ``rows(sql, params)`` and ``tables()``.

Two implementations: a SQLite file through the standard library's sqlite3 (``drawlab run
--plan`` then imports no SQLAlchemy: a third of a second of start-up) and a SQLAlchemy
``Session`` for everything else (PostgreSQL, the flows' own sessions). ``open_reader``
picks one for a URL. The SQL is plain text with ``:name`` parameters, which both
understand; rows come back as tuples. Nothing here writes, commits or decides a
transaction beyond its own read (rolled back).
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable
from urllib.parse import quote

from pipeline.dbdefaults import SQLITE_BUSY_TIMEOUT_S, plain_sqlite_path

if TYPE_CHECKING:
    from sqlalchemy.orm import Session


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
    usual, which needs the log). Raises FileNotFoundError when there is no such file (and
    creates none).
    """

    def __init__(self, path: Path, *, untouched: bool = False) -> None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no database file {path}")
        immutable = untouched and not Path(f"{path}-wal").exists()
        uri = "file:" + quote(str(path.resolve())) + "?mode=ro" + ("&immutable=1" if immutable else "")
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

    from pipeline.db import make_engine
    from pipeline.query import read_only_engine, sqlite_path

    path = sqlite_path(db_url)
    if path is None or not path.is_file() or Path(f"{path}-wal").exists():
        return read_only_engine(db_url)
    url = URL.create("sqlite", database="file:" + quote(str(path.resolve())),
                     query={"mode": "ro", "immutable": "1", "uri": "true"})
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
    for a plain SQLite file URL (``pipeline.dbdefaults.plain_sqlite_path``), else a
    SQLAlchemy session (``sqlalchemy``: that route for every URL, as the tests compare them).
    ``untouched``: not a byte written next to the database either. Raises FileNotFoundError
    when a SQLite file does not exist (and creates none)."""
    path = None if sqlalchemy else plain_sqlite_path(db_url)
    if path is not None:
        return SqliteReader(path, untouched=untouched)
    from pipeline.query import read_only_engine

    return _EngineReader(_untouched_engine(db_url) if untouched else read_only_engine(db_url))


def shown_url(db_url: str) -> str:
    """``pipeline.db.display_url(db_url)``, without SQLAlchemy for a plain SQLite file URL."""
    if plain_sqlite_path(db_url) is not None:
        return db_url
    from pipeline.db import display_url

    return display_url(db_url)
