"""Shared fixtures. Database fixtures (engine, db_url) run on SQLite, and also on
PostgreSQL when DRAWLAB_TEST_PG_URL is set (e.g. postgresql+psycopg://u:p@localhost/db):
a test taking ``db_url`` shows as ``[sqlite]`` and ``[postgresql]``. The tests that prove
a behaviour end to end take it (flow runs and skips, ``drawlab run``, SIGKILL and concurrent
runs, query, export, report); variants of one behaviour stay on SQLite to keep the suite short.

Under CI (``CI`` set to true, as ``.ci/run`` is run) a skipped test is a failed test: a
missing backend, browser or tool must not let the suite pass by not running. Locally
tests may skip, and pytest's summary (``-ra``) names every skip and its reason.
"""

from __future__ import annotations

import os
import tempfile
import uuid

import pytest
from sqlalchemy import create_engine
from sqlalchemy.engine import make_url

from pipeline.store.db import make_engine, upgrade_to_head

PG_URL_ENV = "DRAWLAB_TEST_PG_URL"
# a warm `drawlab server` of the developer's must not serve the tests' runs
os.environ["DRAWLAB_SERVER_HOME"] = tempfile.mkdtemp(prefix="drawlab-server-")
IN_CI = os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}
#: The Prefect test harness's server start on a loaded machine (measured: over 30 s at load 7).
PREFECT_STARTUP_TIMEOUT_S = 180


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under CI, turn a skip into a failure that says what was missing."""
    outcome = yield
    report = outcome.get_result()
    if IN_CI and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped under CI, which must run every test: {reason}"


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path) -> str:
    """URL of an empty database: a SQLite file in tmp_path, or a fresh PostgreSQL schema."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'drawlab.db'}"
        return
    pg_url = os.environ.get(PG_URL_ENV)
    if not pg_url:
        pytest.skip(f"{PG_URL_ENV} not set")
    schema = f"drawlab_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(pg_url)
    with admin.begin() as connection:
        connection.exec_driver_sql(f"CREATE SCHEMA {schema}")
    url = make_url(pg_url).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.begin() as connection:
            connection.exec_driver_sql(f"DROP SCHEMA {schema} CASCADE")
        admin.dispose()


@pytest.fixture
def engine(db_url):
    """An engine on ``db_url``, migrated to head."""
    engine = make_engine(db_url)
    upgrade_to_head(engine)
    yield engine
    engine.dispose()


@pytest.fixture
def sqlite_engine(tmp_path):
    """A migrated SQLite engine (for SQLite-only checks)."""
    engine = make_engine(f"sqlite:///{tmp_path / 'drawlab.db'}")
    upgrade_to_head(engine)
    yield engine
    engine.dispose()

