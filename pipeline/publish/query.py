"""``drawlab query``: one read-only SQL statement against the results database.

Read-only three times over: the SQL is checked before it is sent (exactly one statement,
which must start with SELECT, WITH, VALUES or EXPLAIN and may not contain a write or
session keyword outside strings, quoted names and comments); the connection is read-only
(SQLite: the file opened with ``mode=ro`` plus ``PRAGMA query_only=ON``; other databases:
``SET TRANSACTION READ ONLY``, then rolled back); and nothing is migrated or created.

SQLite note: a database in WAL mode needs its ``-wal``/``-shm`` side files to be read, so
a reader may create them (empty) when they are missing; the database file itself is never
written. Read-only pragmas are reachable as table-valued functions, e.g.
``SELECT * FROM pragma_table_info('scheme_fit')``; the PRAGMA statement is refused.

A statement runs for at most ``--timeout`` seconds (default 30; 0: no limit), then it is
stopped with "query stopped after N s (--timeout)" and exit code 2, like a refused one.

Exit codes: 0 done, 1 the database reported an error, 2 refused, stopped at the time
limit, or no such database.
"""

from __future__ import annotations

import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from pipeline.publish.tables import FORMATS, write_rows
from pipeline.store.readonly import (
    PROGRESS_INSTRUCTIONS,
    QueryTimeout,
    direct_sqlite_file,
    read_only_engine,
    read_only_rows,
)

if TYPE_CHECKING:  # SQLAlchemy loads only off the direct SQLite route (0.4 s of imports)
    from sqlalchemy import Engine

DEFAULT_TIMEOUT_S = 30.0
EXIT_OK, EXIT_DB_ERROR, EXIT_REFUSED = 0, 1, 2
FIRST_KEYWORDS = {"SELECT", "WITH", "VALUES", "EXPLAIN"}
#: Bare words that only occur in statements that write or change the session.
FORBIDDEN_KEYWORDS = frozenset("""
    INSERT UPDATE DELETE MERGE UPSERT INTO DROP CREATE ALTER TRUNCATE RENAME
    ATTACH DETACH PRAGMA VACUUM REINDEX ANALYZE CHECKPOINT CLUSTER REFRESH
    GRANT REVOKE REASSIGN SECURITY COPY IMPORT LOAD LOCK CALL DO EXECUTE PREPARE DEALLOCATE
    SET RESET DISCARD BEGIN START COMMIT ROLLBACK ABORT SAVEPOINT RELEASE
    LISTEN UNLISTEN NOTIFY COMMENT
""".split())
DOCS_PATH = Path(__file__).resolve().parents[2] / "docs" / "views.md"


class RefusedSQL(ValueError):
    """The SQL is not exactly one read-only statement."""


# --- the statement check ------------------------------------------------------------

@dataclass(frozen=True)
class Token:
    kind: str  # word | string | name | comment | semicolon | other
    text: str


_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_$]*")
_DOLLAR_TAG = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)?\$")


def _quoted_end(sql: str, start: int, quote_char: str, backslash_escapes: bool) -> int:
    """Index just past the quoted run opened at ``start``; doubled quotes escape."""
    i = start + 1
    while i < len(sql):
        c = sql[i]
        if backslash_escapes and c == "\\":
            i += 2
            continue
        if c == quote_char:
            if i + 1 < len(sql) and sql[i + 1] == quote_char:
                i += 2
                continue
            return i + 1
        i += 1
    raise RefusedSQL(f"unterminated {quote_char}...{quote_char} starting at character {start + 1}")


def tokenize(sql: str, dialect: str = "sqlite", backslash_strings: bool = False) -> list[Token]:
    """Split ``sql`` into tokens, respecting strings, quoted names and comments.

    Block comments do not nest (SQLite's rule; for PostgreSQL, whose comments do nest,
    this shows more code than there is, so it can only refuse more, never less).
    ``backslash_strings``: read '...' as PostgreSQL does with standard_conforming_strings
    off. PostgreSQL E'...' strings and $tag$...$tag$ quoting are understood; SQLite's
    [name] and `name` quoting only on SQLite.
    """
    sqlite = dialect == "sqlite"
    tokens: list[Token] = []
    i = 0
    while i < len(sql):
        c = sql[i]
        if c.isspace():
            i += 1
        elif sql.startswith("--", i):
            end = sql.find("\n", i)
            end = len(sql) if end < 0 else end
            tokens.append(Token("comment", sql[i:end]))
            i = end
        elif sql.startswith("/*", i):
            end = sql.find("*/", i + 2)
            end = len(sql) if end < 0 else end + 2  # unterminated: comment to the end (SQLite)
            tokens.append(Token("comment", sql[i:end]))
            i = end
        elif c == "'":
            end = _quoted_end(sql, i, "'", backslash_strings and not sqlite)
            tokens.append(Token("string", sql[i:end]))
            i = end
        elif c in "eE" and sql[i + 1:i + 2] == "'" and not sqlite:
            end = _quoted_end(sql, i + 1, "'", True)
            tokens.append(Token("string", sql[i:end]))
            i = end
        elif c == '"' or (sqlite and c == "`"):
            end = _quoted_end(sql, i, c, False)
            tokens.append(Token("name", sql[i:end]))
            i = end
        elif sqlite and c == "[":
            end = sql.find("]", i)
            if end < 0:
                raise RefusedSQL(f"unterminated [...] starting at character {i + 1}")
            tokens.append(Token("name", sql[i:end + 1]))
            i = end + 1
        elif c == "$" and not sqlite and (tag := _DOLLAR_TAG.match(sql, i)):
            end = sql.find(tag.group(0), tag.end())
            if end < 0:
                raise RefusedSQL(f"unterminated {tag.group(0)} string starting at character {i + 1}")
            end += len(tag.group(0))
            tokens.append(Token("string", sql[i:end]))
            i = end
        elif c == ";":
            tokens.append(Token("semicolon", c))
            i += 1
        elif word := _WORD.match(sql, i):
            tokens.append(Token("word", word.group(0)))
            i = word.end()
        else:
            tokens.append(Token("other", c))
            i += 1
    return tokens


def split_statements(sql: str, dialect: str = "sqlite", backslash_strings: bool = False) -> list[list[Token]]:
    """The statements of ``sql`` as token lists (comments dropped; empty statements skipped)."""
    statements: list[list[Token]] = [[]]
    for token in tokenize(sql, dialect, backslash_strings):
        if token.kind == "semicolon":
            statements.append([])
        elif token.kind != "comment":
            statements[-1].append(token)
    return [s for s in statements if s]


def check_read_only(sql: str, dialect: str = "sqlite") -> None:
    """Raise ``RefusedSQL`` unless ``sql`` is exactly one read-only statement.

    On databases other than SQLite the check runs under both readings of backslashes in
    '...' strings, so a server setting cannot make the check see a different statement.
    """
    readings = (False,) if dialect == "sqlite" else (False, True)
    for backslash_strings in readings:
        statements = split_statements(sql, dialect, backslash_strings)
        if not statements:
            raise RefusedSQL("no SQL statement given")
        if len(statements) > 1:
            raise RefusedSQL(f"exactly one statement is allowed, found {len(statements)}")
        words = [t.text.upper() for t in statements[0] if t.kind == "word"]
        first = words[0] if words else ""
        if first not in FIRST_KEYWORDS:
            raise RefusedSQL(f"only {', '.join(sorted(FIRST_KEYWORDS))} statements are allowed, "
                             f"not {first or statements[0][0].text!r}")
        if bad := sorted(FORBIDDEN_KEYWORDS.intersection(words)):
            raise RefusedSQL(f"{', '.join(bad)} is not allowed in a read-only query "
                             "(write it in double quotes if it is a column or table name)")


# --- view listing with the docs -----------------------------------------------------

_HEADING = re.compile(r"^##\s+`([^`]+)`\s*(?:[—–-]+\s*(.*))?$")


def parse_view_docs(markdown: str) -> dict[str, dict]:
    """``{view: {"doc": one line, "columns": {column: {"unit": ..., "meaning": ...}}}}`` from views.md.

    Reads every ``## `name` — text`` heading and the first Markdown table under it whose
    header has a ``column`` cell (``unit`` and ``meaning`` cells when present).
    """
    views: dict[str, dict] = {}
    current, header = None, None
    for line in markdown.splitlines():
        if m := _HEADING.match(line.strip()):
            current, header = m.group(1), None
            views[current] = {"doc": (m.group(2) or "").strip(), "columns": {}}
        elif current and line.lstrip().startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if header is None:
                header = [c.lower() for c in cells]
            elif set("".join(cells)) <= set("-: ") or "column" not in header:
                continue
            else:
                row = dict(zip(header, cells))
                name = row.get("column", "").strip("`")
                views[current]["columns"][name] = {k: row.get(k, "") for k in ("type", "unit", "meaning")}
        elif current and line.startswith("## "):
            current = None
    return views


def _documented_as(docs: dict[str, dict], view: str) -> str | None:
    """The docs section that describes ``view``: its own, else the longest documented view
    name that begins it (``scheme_fit_all`` is documented with ``scheme_fit``)."""
    if view in docs:
        return view
    prefixes = [v for v in docs if view.startswith(v)]
    return max(prefixes, key=len) if prefixes else None


def view_listing(engine: Engine, docs_path: Path = DOCS_PATH) -> tuple[list[str], list[tuple]]:
    """One row per view column: (view, column, type, unit, meaning), docs from ``docs_path``."""
    docs = parse_view_docs(docs_path.read_text(encoding="utf-8")) if docs_path.is_file() else {}
    from sqlalchemy import inspect
    from sqlalchemy.types import NullType

    rows = []
    with engine.connect() as connection:
        inspector = inspect(connection)
        for view in sorted(inspector.get_view_names()):
            section = _documented_as(docs, view)
            doc = docs.get(section, {})
            line = doc.get("doc", "") if section == view else f"columns as in {section}" if section else ""
            rows.append((view, "", "view", "", line))
            for column in inspector.get_columns(view):
                col_doc = doc.get("columns", {}).get(column["name"], {})
                db_type = "" if isinstance(column["type"], NullType) else str(column["type"])
                rows.append((view, column["name"], db_type or col_doc.get("type", ""),
                             col_doc.get("unit", ""), col_doc.get("meaning", "")))
    return ["view", "column", "type", "unit", "meaning"], rows


# --- entry points -------------------------------------------------------------------

def write_listing(rows: list[tuple], out: TextIO) -> None:
    """The view listing for people: each view with its one-line doc, then its columns."""
    columns = [r for r in rows if r[1]]
    widths = [max([0, *(len(r[i]) for r in columns)]) for i in (1, 2, 3)]
    for view, column, kind, unit, meaning in rows:
        if not column:
            out.write(f"\n{view}" + (f" — {meaning}" if meaning else "") + "\n")
            continue
        cells = (column.ljust(widths[0]), kind.ljust(widths[1]), (unit or "").ljust(widths[2]), meaning)
        out.write(("  " + "  ".join(cells)).rstrip() + "\n")


def _error(message: str, code: int) -> int:
    print(f"error: {message}", file=sys.stderr)
    return code


def run_query(url: str, sql: str | None, fmt: str = "table", out: TextIO | None = None,
              timeout_s: float | None = DEFAULT_TIMEOUT_S) -> int:
    """Run one read-only statement (or, without ``sql``, list the views and their columns).

    Writes to ``out`` (default: the current ``sys.stdout``), errors to stderr. Returns the
    exit code: 0 done, 1 the database reported an error, 2 refused or stopped at
    ``timeout_s`` seconds (None or 0: no limit).
    """
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import DBAPIError, SQLAlchemyError

    from pipeline.store.db import display_url

    out = sys.stdout if out is None else out
    if fmt not in FORMATS:
        return _error(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}", EXIT_REFUSED)
    try:
        dialect = make_url(url).get_backend_name()
        if sql is not None:
            check_read_only(sql, dialect)
        engine = read_only_engine(url)
    except (RefusedSQL, FileNotFoundError) as exc:
        return _error(str(exc), EXIT_REFUSED)
    except (SQLAlchemyError, ImportError, ValueError) as exc:  # a malformed URL or a missing driver
        return _error(f"cannot open {display_url(url) if '://' in url else url!r}: {exc}", EXIT_REFUSED)
    try:
        columns, rows = view_listing(engine) if sql is None else read_only_rows(engine, sql, timeout_s)
    except QueryTimeout as exc:
        return _error(str(exc), EXIT_REFUSED)
    except DBAPIError as exc:
        return _database_error(exc.orig)
    except SQLAlchemyError as exc:
        return _error(str(exc), EXIT_DB_ERROR)
    finally:
        engine.dispose()
    _write(columns, rows, fmt, out, listing=sql is None)
    return EXIT_OK


def _database_error(orig: Exception) -> int:
    """The driver's error in one line: a write refused by a read-only connection exits 2."""
    message = str(orig).strip()
    readonly = "readonly" in message.replace("-", "").replace(" ", "").lower()
    return _error(f"{'refused: ' if readonly else ''}{message}", EXIT_REFUSED if readonly else EXIT_DB_ERROR)


def _write(columns: list[str], rows: list[tuple], fmt: str, out: TextIO, listing: bool) -> None:
    if listing and fmt == "table":
        write_listing(rows, out)
    else:
        write_rows(columns, rows, fmt, out)


def run_sqlite_query(path: Path, sql: str, fmt: str = "table", out: TextIO | None = None,
                     timeout_s: float | None = DEFAULT_TIMEOUT_S) -> int:
    """``run_query`` for a SQLite file through sqlite3 alone (``mode=ro``, ``query_only``)."""
    import sqlite3

    from pipeline.store.defaults import SQLITE_BUSY_TIMEOUT_S, sqlite_read_uri

    out = sys.stdout if out is None else out
    if fmt not in FORMATS:
        return _error(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}", EXIT_REFUSED)
    try:
        check_read_only(sql, "sqlite")
    except RefusedSQL as exc:
        return _error(str(exc), EXIT_REFUSED)
    limit = timeout_s if timeout_s and timeout_s > 0 else None
    uri = sqlite_read_uri(path)  # immutable on read-only media when the file is in WAL mode
    try:
        connection = sqlite3.connect(uri, uri=True, timeout=SQLITE_BUSY_TIMEOUT_S, isolation_level=None)
    except sqlite3.Error as exc:
        return _error(f"cannot open {path}: {exc}", EXIT_REFUSED)
    try:
        connection.execute("PRAGMA query_only = ON")
        if limit:
            deadline = time.monotonic() + limit
            connection.set_progress_handler(lambda: time.monotonic() > deadline, PROGRESS_INSTRUCTIONS)
        connection.execute("BEGIN")
        try:
            cursor = connection.execute(sql)
            columns = [d[0] for d in cursor.description] if cursor.description else []
            rows = [tuple(r) for r in cursor.fetchall()] if cursor.description else []
        except sqlite3.Error as exc:
            if limit and "interrupted" in str(exc).lower():
                return _error(f"query stopped after {limit:g} s (--timeout)", EXIT_REFUSED)
            return _database_error(exc)
        finally:
            if connection.in_transaction:
                connection.execute("ROLLBACK")
    finally:
        connection.close()
    _write(columns, rows, fmt, out, listing=False)
    return EXIT_OK


def query_command(sql: str | None, db: str | None, fmt: str = "table",
                  timeout_s: float | None = DEFAULT_TIMEOUT_S) -> int:
    """CLI entry: ``drawlab query [SQL] [--db URL] [--format table|csv|json] [--timeout S]``;
    returns the exit code."""
    if sql is not None and (path := direct_sqlite_file(db)) is not None:
        return run_sqlite_query(path, sql, fmt, timeout_s=timeout_s)
    from pipeline.store.db import display_url, resolve_url

    url = resolve_url(db)
    if sql is None:
        print(f"views of {display_url(url)}:", file=sys.stderr)
    return run_query(url, sql, fmt, timeout_s=timeout_s)
