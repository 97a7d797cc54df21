"""drawlab's database defaults and what a SQLite file looks like, without SQLAlchemy (so
`drawlab query` and `drawlab run --plan` on a SQLite file start quickly); ``pipeline.store.db``
builds on them."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import quote, unquote

DEFAULT_DB_URL = "sqlite:///drawlab.db"
DB_URL_ENV = "DRAWLAB_DB"
SQLITE_BUSY_TIMEOUT_S = 30.0
SQLITE_SUFFIXES = (".db", ".sqlite", ".sqlite3", ".db3")  # a plain --db path with one is a SQLite file
SQLITE_HEADER = b"SQLite format 3\x00"  # the first 16 bytes of every SQLite database file
_SQLITE_PREFIX = "sqlite:///"


def sqlite_file_url(path: Path) -> str:
    """The URL of a SQLite file as SQLAlchemy renders it (``URL.render_as_string`` quotes the
    database part so), so both routes name the file with the same text."""
    return _SQLITE_PREFIX + quote(path.as_posix(), safe=" +/")


def plain_sqlite_path(url: str) -> Path | None:
    """The file of a ``sqlite:///PATH`` URL written as ``sqlite_file_url`` writes it (no query,
    no ``file:`` URI, no in-memory database); None for any other URL, which the SQLAlchemy
    route reads. For such a URL ``pipeline.store.db.display_url`` is the URL itself."""
    if not url.startswith(_SQLITE_PREFIX) or "?" in url:
        return None
    database = unquote(url[len(_SQLITE_PREFIX):])
    if database in ("", ":memory:") or database.startswith("file:"):
        return None
    path = Path(database)
    return path if sqlite_file_url(path) == url else None
