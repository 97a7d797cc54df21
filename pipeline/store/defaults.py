"""drawlab's database defaults and what a SQLite file looks like, without SQLAlchemy (so
`drawlab query` and `drawlab run --plan` on a SQLite file start quickly); ``pipeline.store.db``
builds on them."""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import quote, unquote

DEFAULT_DB_URL = "sqlite:///drawlab.db"
DB_URL_ENV = "DRAWLAB_DB"
SQLITE_BUSY_TIMEOUT_S = 30.0
SQLITE_SUFFIXES = (".db", ".sqlite", ".sqlite3", ".db3")  # a plain --db path with one is a SQLite file
SQLITE_HEADER = b"SQLite format 3\x00"  # the first 16 bytes of every SQLite database file
_SQLITE_PREFIX = "sqlite:///"
#: Bytes 18 and 19 of a SQLite file's header, its file format versions: 1 for a rollback
#: journal, 2 for a write-ahead log (https://www.sqlite.org/fileformat.html).
JOURNAL_BYTE_OFFSET, ROLLBACK_FORMAT, WAL_FORMAT = 18, 1, 2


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


def sqlite_in_wal_mode(path: Path) -> bool:
    """Whether the SQLite file at ``path`` is in write-ahead-log mode (its header says so)."""
    try:
        with open(path, "rb") as file:
            file.seek(JOURNAL_BYTE_OFFSET)
            return file.read(1) == bytes([WAL_FORMAT])
    except OSError:
        return False


def sqlite_unwritable(path: Path) -> str | None:
    """Why this process cannot write the SQLite file at ``path`` (None: it can): the file
    itself is read-only, or its folder is (SQLite creates the file there, and its journal or
    log beside it). A read-only mount, an immutable file or folder, or missing permissions
    alike; a folder that does not exist is for the caller to say."""
    path = Path(path)
    if path.exists() and not os.access(path, os.W_OK):
        return "the file is read-only"
    if path.parent.is_dir() and not os.access(path.parent, os.W_OK):
        return f"its folder {path.parent} is read-only (SQLite writes its journal beside the file)"
    return None


def sqlite_read_options(path: Path, *, untouched: bool = False) -> dict[str, str]:
    """The URI options that open the SQLite file at ``path`` read-only: ``mode=ro``.

    With ``immutable=1`` besides when no write-ahead log lies beside the file and either
    ``untouched`` (not a byte written beside it) or the file is in WAL mode on storage this
    process cannot write (a read-only mount, CD, shared folder): a WAL reader must otherwise
    create ``-shm``/``-wal`` files, which there fails as "unable to open database file"
    (https://www.sqlite.org/wal.html, read-only databases). Nothing writes such a file
    (a writer would need the same folder), so reading it as immutable is safe. A file in
    rollback mode, as every writing drawlab command leaves it, needs neither: ``mode=ro``
    reads it anywhere and creates nothing beside it.
    """
    path = Path(path)
    options = {"mode": "ro"}
    if not Path(f"{path}-wal").exists() and (
            untouched or (sqlite_in_wal_mode(path) and sqlite_unwritable(path) is not None)):
        options["immutable"] = "1"
    return options


def sqlite_read_uri(path: Path, *, untouched: bool = False) -> str:
    """The ``file:`` URI for sqlite3 (``uri=True``) with ``sqlite_read_options``."""
    options = sqlite_read_options(path, untouched=untouched)
    return "file:" + quote(str(Path(path).resolve())) + "?" + "&".join(f"{k}={v}" for k, v in options.items())
