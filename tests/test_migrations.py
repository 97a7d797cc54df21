"""The Alembic migrations: one head, up/down/up with data, models in step, views present."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import inspect, select, text
from sqlalchemy.exc import IntegrityError

import models
from pipeline.store.db import (
    DEFAULT_DB_URL,
    alembic_config,
    current_revision,
    display_url,
    downgrade_to,
    head_revision,
    make_engine,
    resolve_url,
    upgrade_to_head,
)
from pipeline.store.ingest import ingest_paths
from tests.labfiles import write_batch

TABLES = {"scheme", "test", "marker", "draw_step", "refused_input", "pipeline_run", "run_step",
          "fit_result", "iez_boundary_point", "iez_comparison", "ingest_warning", "suspect_marker_row",
          "law_fit", "heldout_check", "marker_residual_row"}
VIEWS = {"test_summary", "marker_discharge", "test_warning", "scheme_fit", "scheme_fit_all", "iez_point",
         "iez_agreement", "suspect_marker", "model_comparison", "scheme_validation", "marker_residual"}
REPO = Path(__file__).resolve().parents[1]


def quiet(_message: str) -> None:
    pass


def table_and_view_names(engine) -> tuple[set[str], set[str]]:
    inspector = inspect(engine)
    return set(inspector.get_table_names()) - {"alembic_version"}, set(inspector.get_view_names())


def test_single_head():
    heads = ScriptDirectory.from_config(alembic_config()).get_heads()
    assert heads == [head_revision()]


def test_upgrade_creates_tables_and_views(engine):
    assert current_revision(engine) == head_revision()
    tables, views = table_and_view_names(engine)
    assert TABLES <= tables and VIEWS <= views


def test_models_match_migrations(engine):
    with engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        assert compare_metadata(context, models.Base.metadata) == []


def test_upgrade_again_is_a_no_op_that_keeps_rows(engine, tmp_path):
    write_batch(tmp_path / "batch", 3)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet)
    before = current_revision(engine)
    upgrade_to_head(engine)
    assert current_revision(engine) == before == head_revision()
    with engine.connect() as connection:
        assert connection.execute(select(models.TEST_SUMMARY.c.test_id)).all()
        assert connection.scalar(text("SELECT COUNT(*) FROM marker")) == 36


def test_downgrade_to_base_then_upgrade_with_rows(engine, tmp_path):
    write_batch(tmp_path / "batch", 2)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet)
    downgrade_to(engine, "base")
    assert table_and_view_names(engine) == (set(), set())
    assert current_revision(engine) is None
    upgrade_to_head(engine)
    tables, views = table_and_view_names(engine)
    assert TABLES <= tables and VIEWS <= views
    outcomes = ingest_paths(engine, [tmp_path / "batch"], echo=quiet)
    assert [o.status for o in outcomes] == ["stored", "stored"]
    downgrade_to(engine, "base")  # now with rows in every table
    upgrade_to_head(engine)
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT COUNT(*) FROM test")) == 0


def test_sqlite_connection_settings(sqlite_engine):
    with sqlite_engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert connection.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
        assert connection.exec_driver_sql("PRAGMA foreign_key_check").all() == []


def test_sqlite_transactions_begin_immediate(sqlite_engine):
    statements = []
    from sqlalchemy import event

    event.listen(sqlite_engine, "before_cursor_execute", lambda *a: statements.append(a[2]))
    with sqlite_engine.begin() as connection:
        connection.execute(text("SELECT 1"))
    assert statements[0] == "BEGIN IMMEDIATE"


def test_foreign_keys_and_checks_are_enforced(engine):
    with pytest.raises(IntegrityError):
        with engine.begin() as connection:
            connection.execute(
                text("INSERT INTO marker (test_pk, marker_id, x0_m, z0_m) VALUES (12345, 'M', 0.0, 0.1)")
            )
    with engine.begin() as connection:
        connection.execute(
            text("INSERT INTO pipeline_run (started_at, status, code_version) VALUES (:t, 'running', 'x')"),
            {"t": "2024-01-01 00:00:00"},
        )
    with pytest.raises(IntegrityError):
        with engine.begin() as connection:
            connection.execute(
                text("INSERT INTO run_step (run_id, step, subject, status) VALUES (1, 'fit', 'T', 'bogus')")
            )


def test_alembic_command_line(tmp_path):
    """The repo's alembic.ini works for `alembic upgrade head` / `downgrade base`."""
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    alembic = Path(sys.executable).parent / "alembic"
    for args in (["upgrade", "head"], ["downgrade", "base"], ["upgrade", "head"]):
        done = subprocess.run(
            [str(alembic), "-c", str(REPO / "alembic.ini"), "-x", f"db={url}", *args],
            cwd=tmp_path,
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr
    engine = make_engine(url)
    tables, views = table_and_view_names(engine)
    assert TABLES <= tables and VIEWS <= views
    assert current_revision(engine) == head_revision()
    engine.dispose()


def test_database_urls(monkeypatch):
    monkeypatch.delenv("DRAWLAB_DB", raising=False)
    assert resolve_url(None) == DEFAULT_DB_URL == "sqlite:///drawlab.db"
    monkeypatch.setenv("DRAWLAB_DB", "sqlite:///other.db")
    assert resolve_url(None) == "sqlite:///other.db"
    assert resolve_url("sqlite:///explicit.db") == "sqlite:///explicit.db"
    shown = display_url("postgresql+psycopg://lab:s3cret@db.example/drawlab")
    assert "s3cret" not in shown and shown == "postgresql+psycopg://lab:***@db.example/drawlab"


def test_0003_labels_existing_schemes_and_every_view_has_them(engine, tmp_path):
    """Upgrading a database with schemes from 0002 labels them; every scheme view shows the label."""
    downgrade_to(engine, "0002")
    write_batch(tmp_path / "batch", 2)
    with engine.begin() as connection:  # 0002's shape: no label column yet
        connection.execute(text("INSERT INTO scheme (dip_deg, ore_width_m) VALUES (55.0, 0.4), (47.5, 0.16)"))
    upgrade_to_head(engine)
    with engine.connect() as connection:
        labels = connection.execute(text("SELECT label FROM scheme ORDER BY dip_deg")).scalars().all()
        assert labels == ["D47.5-W16", "D55-W40"]
        for view in VIEWS - {"marker_discharge"}:
            columns = connection.execute(text(f"SELECT * FROM {view} WHERE 1 = 0")).keys()
            assert "scheme" in columns, view
        columns = list(connection.execute(text("SELECT * FROM marker_discharge WHERE 1 = 0")).keys())
        assert columns[:2] == ["test_id", "scheme"]
    with pytest.raises(IntegrityError):  # one label, one scheme
        with engine.begin() as connection:
            connection.execute(text("INSERT INTO scheme (dip_deg, ore_width_m, label) VALUES (60, 0.3, 'D55-W40')"))


def test_0003_new_scheme_gets_its_label_from_the_model_default(engine, tmp_path):
    write_batch(tmp_path / "batch", 1)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet)
    with engine.connect() as connection:
        row = connection.execute(text("SELECT dip_deg, ore_width_m, label FROM scheme")).one()
    assert row.label == models.scheme_label(row.dip_deg, row.ore_width_m)


def test_0003_downgrade_keeps_suspect_fits_as_boundary(engine, tmp_path):
    write_batch(tmp_path / "batch", 1)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet)
    with engine.begin() as connection:
        scheme_id = connection.scalar(text("SELECT id FROM scheme"))
        connection.execute(text(
            "INSERT INTO fit_result (scheme_id, method, is_default, length_unit, status, message, n_tests, "
            "n_markers, n_drawn, z_l_source, n_evaluations, seconds, inputs_sha256, code_version, created_at, "
            "p_misread, failed_checks) VALUES (:s, 'robust', TRUE, 'dm', 'suspect', 'at a bound: beta1', 1, 10, "
            "5, 'given', 1, 0.1, 'x', 'y', :t, 0.01, 'bounds')"), {"s": scheme_id, "t": "2026-01-01 00:00:00"})
    downgrade_to(engine, "0002")
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT status FROM fit_result")) == "boundary"
        assert "scheme" not in connection.execute(text("SELECT * FROM scheme_fit WHERE 1 = 0")).keys()
    upgrade_to_head(engine)
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT scheme FROM scheme_fit")) == models.scheme_label(
            *connection.execute(text("SELECT dip_deg, ore_width_m FROM scheme")).one())


def test_0011_takes_the_tests_with_fits_of_their_own_as_analysed(engine, tmp_path):
    """Upgrading keeps a scheme whose every test has its own fit fresh, and calls one with a
    test added after its analysis stale; down and up again with the rows."""
    write_batch(tmp_path / "batch", 3)  # two tests of one scheme, one of another
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet)  # by today's code, at head
    downgrade_to(engine, "0010")
    with engine.begin() as connection:  # 0010's shape: no record of what an analysis used
        connection.execute(text("DELETE FROM fit_result"))
    fit = ("INSERT INTO fit_result (scheme_id, test_pk, method, is_default, length_unit, status, message, n_tests, "
           "n_markers, n_drawn, z_l_source, n_evaluations, seconds, inputs_sha256, code_version, created_at) "
           "VALUES (:s, :t, 'robust', :d, 'dm', 'ok', '', 1, 12, 8, 'given', 1, 0.1, 'x', 'y', :at)")
    with engine.begin() as connection:
        tests = connection.execute(text("SELECT t.id, t.scheme_id, s.label FROM test t JOIN scheme s "
                                        "ON s.id = t.scheme_id ORDER BY t.id")).all()
        for pk, scheme_id, _ in tests[:1] + tests[2:]:  # the second test came after the analysis
            for test_pk, default in ((None, True), (pk, False)):
                connection.execute(text(fit), dict(s=scheme_id, t=test_pk, d=default, at="2026-01-01 00:00:00"))
    upgrade_to_head(engine)
    stale = "SELECT scheme, stale FROM scheme_fit ORDER BY scheme"
    expected = sorted([(tests[0][2], True), (tests[2][2], False)])
    with engine.connect() as connection:
        assert sorted((s, bool(v)) for s, v in connection.execute(text(stale))) == expected
        assert connection.execute(text("SELECT warnings FROM forecast_summary")).all() == []
    downgrade_to(engine, "0010")
    with engine.connect() as connection:
        assert "warnings" not in connection.execute(text("SELECT * FROM forecast_summary WHERE 1 = 0")).keys()
        assert connection.scalar(text("SELECT COUNT(*) FROM scheme_fit")) == 2
    upgrade_to_head(engine)
    with engine.connect() as connection:
        assert sorted((s, bool(v)) for s, v in connection.execute(text(stale))) == expected


def test_0012_a_run_records_its_output_folder_and_older_runs_keep_null(engine):
    downgrade_to(engine, "0011")
    with engine.begin() as connection:  # 0011's shape: no out_dir yet
        connection.execute(text("INSERT INTO pipeline_run (started_at, status, code_version) "
                                "VALUES ('2026-01-01 00:00:00', 'completed', 'old')"))
    upgrade_to_head(engine)
    from sqlalchemy.orm import Session

    from pipeline.store.runlog import grids_of_runs, start_run

    with Session(engine) as session, session.begin():
        new = start_run(session, "new", "/data/out")
    with Session(engine) as session:
        assert grids_of_runs(session) == [(new, "/data/out/grids")]  # the older run recorded no folder
    downgrade_to(engine, "0011")
    assert "out_dir" not in {c["name"] for c in inspect(engine).get_columns("pipeline_run")}
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT COUNT(*) FROM pipeline_run")) == 2
    upgrade_to_head(engine)


def test_0013_names_times_with_their_units_and_0012_gets_the_old_names_back(engine, tmp_path):
    write_batch(tmp_path / "batch", 2)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet)

    def columns(view):
        with engine.connect() as connection:
            return set(connection.execute(text(f"SELECT * FROM {view} WHERE 1 = 0")).keys())

    def names():
        return {view: columns(view) & {"seconds", "created_at", "ingested_at", "fit_time_s", "created_at_utc",
                                       "ingested_at_utc"} for view in ("scheme_fit", "scheme_fit_all", "test_summary")}

    new = {"scheme_fit": {"fit_time_s", "created_at_utc"}, "scheme_fit_all": {"fit_time_s", "created_at_utc"},
           "test_summary": {"ingested_at_utc"}}
    assert names() == new
    downgrade_to(engine, "0012")
    assert names() == {"scheme_fit": {"seconds", "created_at"}, "scheme_fit_all": {"seconds", "created_at"},
                       "test_summary": {"ingested_at"}}
    upgrade_to_head(engine)
    assert names() == new
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT COUNT(*) FROM test_summary WHERE ingested_at_utc IS NOT NULL")) == 2


def test_0014_marks_the_refusals_later_ingests_answered_and_downgrades(engine, tmp_path):
    write_batch(tmp_path / "batch", 1)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet)
    downgrade_to(engine, "0013")
    with engine.begin() as connection:  # 0013's shape: every refusal is current
        test_id = connection.scalar(text("SELECT test_id FROM test"))
        rows = [("A", None, "2000-01-01 00:00:00"),  # its test stored later
                ("B", "elsewhere", "2000-01-01 00:00:00"), ("C", "elsewhere", "2000-01-02 00:00:00"),  # refused again
                ("D", None, "2999-01-01 00:00:00")]  # after the test was stored: still current
        for reason, path, at in rows:
            connection.execute(text("INSERT INTO refused_input (test_id, path, reason, refused_at) "
                                    "VALUES (:t, :p, :r, :at)"),
                               {"t": test_id if path is None else None, "p": path or "x", "r": reason, "at": at})
    upgrade_to_head(engine)
    with engine.connect() as connection:
        current = connection.execute(text("SELECT reason FROM refused_input WHERE superseded_at IS NULL "
                                          "ORDER BY reason")).scalars().all()
    assert current == ["C", "D"]
    downgrade_to(engine, "0013")
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT COUNT(*) FROM refused_input")) == 4
    upgrade_to_head(engine)
