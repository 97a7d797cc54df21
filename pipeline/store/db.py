"""Database access: URL resolution, engines, the schema migration, sessions.

SQLite engines are set up for several processes writing one file: foreign keys on,
WAL journal (synchronous=NORMAL), a 30 s busy timeout, and every transaction opened
with ``BEGIN IMMEDIATE`` (so a read-then-write transaction never dies with "database
is locked"). A command that wrote ends with ``close_engine``: the log copied into the file
and the file put back in rollback-journal mode, so the ``.db`` alone can be copied, mailed
and read from read-only media (a WAL file there cannot be opened: SQLite would need to
create ``-shm``/``-wal`` beside it). Storage functions take a ``Session`` and never commit;
their caller owns the transaction.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import sqlite3
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

import migrations
from pipeline.store.defaults import DB_URL_ENV, DEFAULT_DB_URL, SQLITE_BUSY_TIMEOUT_S, SQLITE_HEADER, SQLITE_SUFFIXES

if TYPE_CHECKING:  # alembic loads only for the migration (a third of a second of imports)
    from alembic.config import Config

CHECKPOINT_BUSY_TIMEOUT_S = 5.0  # another process still writing: it checkpoints when it closes
MIGRATIONS_DIR = Path(migrations.__file__).parent
_PG_MIGRATION_LOCK = 0x64726177  # "draw": advisory lock key held while migrating


def resolve_url(url: str | None = None) -> str:
    """The database URL to use: ``url`` if given, else ``$DRAWLAB_DB``, else the default.

    A plain path (``drawlab.db``, ``/data/lab.sqlite``) means that SQLite file. The URL is
    checked before anything starts; ``UserError`` says what is wrong with it in one line
    (not a URL, an unknown or uninstalled driver, a folder that does not exist, a file
    that is not a SQLite database).
    """
    given = url or os.environ.get(DB_URL_ENV)
    source = "--db" if url else f"${DB_URL_ENV}" if given else "the default database"
    resolved = _as_url(given or DEFAULT_DB_URL, source)
    _check_url(resolved, source)
    return resolved




def _as_url(text: str, source: str) -> str:
    """``text`` as a URL: a plain path becomes a SQLite URL; anything else must parse."""
    from pipeline.core.errors import UserError

    if "://" not in text:
        path = Path(text).expanduser()
        if path.suffix.lower() in SQLITE_SUFFIXES or os.sep in text or "/" in text or path.exists():
            return f"sqlite:///{path.as_posix()}"
        raise UserError(
            f"{source} {text!r} is neither a database URL (sqlite:///drawlab.db, "
            "postgresql+psycopg://user@host/name) nor the path of a .db file"
        )
    try:
        make_url(text)
    except Exception:  # sqlalchemy raises ArgumentError or ValueError here
        raise UserError(f"{source} {_hide_password(text)!r} is not a valid database URL") from None
    return text


def _hide_password(text: str) -> str:
    scheme, _, rest = text.partition("://")
    if "@" in rest and ":" in rest.split("@", 1)[0]:
        user = rest.split("@", 1)[0].split(":", 1)[0]
        return f"{scheme}://{user}:***@{rest.split('@', 1)[1]}"
    return text


def _check_url(url: str, source: str) -> None:
    """Raise UserError for a URL whose driver is missing or whose SQLite file is unusable."""
    from sqlalchemy.exc import NoSuchModuleError

    from pipeline.core.errors import UserError, missing_extra

    sa_url = make_url(url)
    shown = f"{source} {display_url(url)}"
    try:
        sa_url.get_dialect().import_dbapi()
    except NoSuchModuleError:
        kind = sa_url.drivername
        raise UserError(f"{shown}: unknown database kind {kind!r} (use sqlite or postgresql+psycopg)") from None
    except ImportError as err:
        extra = missing_extra(err)
        raise UserError(f"{shown}: {extra or f'driver {err.name} is not installed'}") from None
    if sa_url.get_backend_name() != "sqlite":
        return
    database = sa_url.database or ""
    if database in ("", ":memory:") or database.startswith("file:") or sa_url.query.get("uri"):
        return
    path = Path(database)
    if path.is_dir():
        raise UserError(f"{shown}: {path} is a folder, not a database file")
    if not path.exists():
        if not path.parent.is_dir():
            raise UserError(f"{shown}: folder {path.parent} does not exist (create it, or choose another --db)")
        return
    try:
        with path.open("rb") as file:
            header = file.read(len(SQLITE_HEADER))
    except OSError as err:
        raise UserError(f"{shown}: cannot be read ({err.strerror or err})") from None
    if header and header != SQLITE_HEADER:
        raise UserError(f"{shown}: {path} is not a SQLite database (its first bytes are not 'SQLite format 3')")


def display_url(url: str) -> str:
    """``url`` with any password replaced by ``***``, for messages."""
    return make_url(url).render_as_string(hide_password=True)


def make_engine(url: str, **engine_kwargs) -> Engine:
    """An engine for ``url``; SQLite gets the pragmas and ``BEGIN IMMEDIATE`` described above."""
    sa_url = make_url(url)
    if sa_url.get_backend_name() != "sqlite":
        return create_engine(sa_url, **engine_kwargs)

    read_only = "mode=ro" in str(sa_url)
    engine_kwargs.setdefault("connect_args", {}).setdefault("timeout", SQLITE_BUSY_TIMEOUT_S)
    engine = create_engine(sa_url, **engine_kwargs)
    if not read_only:
        _WRITABLE_SQLITE.add(engine)

    @event.listens_for(engine, "connect")
    def _set_sqlite_pragmas(dbapi_connection, _connection_record) -> None:
        dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN itself (below)
        cursor = dbapi_connection.cursor()
        cursor.execute(f"PRAGMA busy_timeout = {int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
        cursor.execute("PRAGMA foreign_keys = ON")
        if not read_only:
            cursor.execute("PRAGMA journal_mode = WAL")
            # Safe from corruption under WAL; a power cut may lose the last commits,
            # which re-running the (idempotent) ingest restores.
            cursor.execute("PRAGMA synchronous = NORMAL")
        cursor.close()

    if not read_only:
        @event.listens_for(engine, "close")
        def _rollback_journal_when_last(dbapi_connection, _connection_record) -> None:
            # The last connection to the file, of any process, leaves it in rollback mode
            # (see checkpoint); SQLite refuses at once while another connection has it open.
            with contextlib.suppress(sqlite3.Error):
                if not dbapi_connection.in_transaction:
                    dbapi_connection.execute("PRAGMA journal_mode = DELETE")

    @event.listens_for(engine, "begin")
    def _begin_immediate(connection: Connection) -> None:
        reading = read_only or connection.get_execution_options().get(READING_OPTION)
        connection.exec_driver_sql("BEGIN" if reading else "BEGIN IMMEDIATE")

    return engine


READING_OPTION = "drawlab_reading"  # an execution option: this transaction only reads


def reading_session(engine: Engine) -> Session:
    """A session for reads only: on SQLite its transactions take no write lock (``BEGIN``,
    not ``BEGIN IMMEDIATE``), so a long read-compute step never holds up the writers."""
    return Session(bind=engine.execution_options(**{READING_OPTION: True}), expire_on_commit=False)


#: Every writable SQLite engine of this process, closed (checkpointed) at exit.
_WRITABLE_SQLITE: weakref.WeakSet[Engine] = weakref.WeakSet()


def checkpoint(engine: Engine) -> bool:
    """Copy a SQLite database's WAL into its main file, empty it, and leave the file in
    rollback-journal mode (``journal_mode=DELETE``).

    Afterwards the ``.db`` file alone holds every committed row (it can be copied or
    mailed) and opens anywhere, on read-only media too, with no ``-wal``/``-shm`` beside it;
    the next writer puts it in WAL mode again as it connects. True when done; False when
    another process kept the WAL busy or still has the database open (SQLite then refuses
    the switch: the file stays in WAL mode, and that process settles it when it closes),
    or for databases other than SQLite files.
    """
    if engine.dialect.name != "sqlite" or engine not in _WRITABLE_SQLITE:
        return False
    path = engine.url.database
    if not path or path == ":memory:" or path.startswith("file:") or not Path(path).is_file():
        return False
    engine.dispose()  # our pooled connections hold no snapshot, but close them first anyway
    with contextlib.closing(sqlite3.connect(path, timeout=CHECKPOINT_BUSY_TIMEOUT_S,
                                            isolation_level=None)) as connection:
        try:
            busy, _, _ = connection.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
            if busy:
                return False
            # refused at once ("database is locked") while any other connection has it open
            mode = connection.execute("PRAGMA journal_mode = DELETE").fetchone()[0]
        except sqlite3.OperationalError:  # locked past the timeout, or open elsewhere
            return False
    return mode == "delete"


def close_engine(engine: Engine) -> None:
    """Checkpoint (SQLite) and dispose ``engine``: what every command that wrote ends with."""
    checkpoint(engine)
    engine.dispose()


@atexit.register
def close_all_engines() -> None:
    """At interpreter exit, leave every SQLite file this process wrote self-contained."""
    for engine in list(_WRITABLE_SQLITE):
        with contextlib.suppress(Exception):  # exiting: never turn a clean exit into a traceback
            close_engine(engine)


def session_factory(engine: Engine) -> sessionmaker[Session]:
    """A session factory bound to ``engine``; objects stay readable after commit."""
    return sessionmaker(bind=engine, expire_on_commit=False)


# --- schema migrations ------------------------------------------------------------


def alembic_config(connection: Connection | None = None) -> Config:
    """An Alembic config for drawlab's migrations, with no alembic.ini needed."""
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    if connection is not None:
        config.attributes["connection"] = connection
    return config


@functools.cache
def head_revision() -> str:
    """The revision id of the newest migration (there is exactly one head)."""
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(engine: Engine) -> str | None:
    """The revision the database is at, or None for an empty database."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


@contextlib.contextmanager
def migration_connection(engine: Engine) -> Iterator[Connection]:
    """A connection in one transaction for schema changes, committed on success.

    Concurrent callers wait for each other (SQLite: BEGIN IMMEDIATE; PostgreSQL: an
    advisory lock), so two processes may upgrade the same database at once.

    On SQLite, foreign keys are switched off for it (a batch migration rebuilds
    referenced tables) and ``PRAGMA foreign_key_check`` must come back empty before
    the commit; the pragma is restored before the connection returns to the pool.
    """
    with engine.connect() as connection:
        sqlite = connection.dialect.name == "sqlite"
        if sqlite:  # outside any transaction, or the pragma is a no-op
            connection.connection.dbapi_connection.execute("PRAGMA foreign_keys = OFF")
        try:
            with connection.begin():
                if connection.dialect.name == "postgresql":  # one migrating process at a time
                    connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_PG_MIGRATION_LOCK})")
                yield connection
                if sqlite:
                    violations = connection.exec_driver_sql("PRAGMA foreign_key_check").all()
                    if violations:
                        raise RuntimeError(f"migration broke foreign keys: {violations[:5]}")
        finally:
            if sqlite:
                connection.connection.dbapi_connection.execute("PRAGMA foreign_keys = ON")


def upgrade_to_head(engine: Engine) -> None:
    """Bring the database to the newest schema; a cheap no-op when it is there already."""
    if current_revision(engine) == head_revision():
        return
    from alembic import command

    with migration_connection(engine) as connection:
        command.upgrade(alembic_config(connection), "head")


def downgrade_to(engine: Engine, revision: str = "base") -> None:
    """Take the database back to ``revision`` ("base" drops every table and view)."""
    from alembic import command

    with migration_connection(engine) as connection:
        command.downgrade(alembic_config(connection), revision)
