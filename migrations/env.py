"""Alembic environment for drawlab.

Programmatic use (``pipeline.store.db.upgrade_to_head``) passes an open connection, already
in a transaction with SQLite foreign keys off, in ``config.attributes["connection"]``.
From the alembic CLI (``alembic upgrade head`` with the repo's alembic.ini) the URL is
``-x db=URL``, else ``$DRAWLAB_DB``, else ``sqlite:///drawlab.db``.
"""

from __future__ import annotations

from alembic import context

from models import Base

config = context.config
target_metadata = Base.metadata


def _configure_and_run(connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def _cli_url() -> str:
    from pipeline.store.db import resolve_url

    return resolve_url(context.get_x_argument(as_dictionary=True).get("db"))


def run_migrations_offline() -> None:
    """Emit SQL to stdout (``alembic upgrade head --sql``)."""
    url = _cli_url()
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=url.startswith("sqlite"),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure_and_run(connection)
        return
    from pipeline.store.db import make_engine, migration_connection

    engine = make_engine(_cli_url())
    try:
        with migration_connection(engine) as connection:
            _configure_and_run(connection)
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
