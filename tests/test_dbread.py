"""The plan's read interface: sqlite3 and SQLAlchemy give the same rows, tables and URLs."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from pipeline.run.launch import absolute_url as _absolute_url
from pipeline.run.launch import run_url as _run_url
from pipeline.store.db import display_url, make_engine, resolve_url, upgrade_to_head
from pipeline.store.defaults import plain_sqlite_path
from pipeline.store.readonly import SessionReader, SqliteReader, open_reader, reader_of, shown_url

NAMES = ["lab.db", "my lab.db", "lab#1.db", "a=b&c.db", "é.db", "a%b.db", "a+b.db", "x@y:z.sqlite"]


def sqlite_file(path: Path) -> Path:
    sqlite3.connect(path).execute("CREATE TABLE t (x)").connection.commit()
    return path


@pytest.mark.parametrize("name", NAMES)
def test_the_run_url_of_a_sqlite_file_is_the_one_sqlalchemy_resolves(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DRAWLAB_DB", raising=False)
    path = sqlite_file(tmp_path / name)
    given = [name, str(path), f"sqlite:///{path}"]
    if "%" not in name and "#" not in name:  # what a URL may say literally
        given.append(f"sqlite:///{name}")
    for db in given:
        url = _run_url(db)
        assert url == _absolute_url(resolve_url(db)), db
        assert plain_sqlite_path(url) == Path(make_url(url).database) == path
        assert shown_url(url) == display_url(url) == url


def test_the_default_and_the_environment_name_the_same_file_both_ways(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DRAWLAB_DB", raising=False)
    sqlite_file(tmp_path / "drawlab.db")
    assert _run_url(None) == _absolute_url(resolve_url(None)) == f"sqlite:///{tmp_path / 'drawlab.db'}"
    monkeypatch.setenv("DRAWLAB_DB", str(sqlite_file(tmp_path / "env.db")))
    assert _run_url(None) == _absolute_url(resolve_url(None)) == f"sqlite:///{tmp_path / 'env.db'}"


@pytest.mark.parametrize("url", ["postgresql+psycopg://u:secret@h/db", "sqlite://", "sqlite:///:memory:",
                                 "sqlite:///file:x.db?mode=ro&uri=true", "sqlite:////tmp/a.db?timeout=5",
                                 "sqlite:////tmp/a#b.db", "sqlite:////tmp/a%2Fb.db"])
def test_other_urls_go_the_sqlalchemy_way(url):
    assert plain_sqlite_path(url) is None
    assert shown_url(url) == display_url(url)


def test_sqlite3_and_a_session_read_the_same_rows_and_tables(tmp_path):
    url = f"sqlite:///{tmp_path / 'r.db'}"
    engine = make_engine(url)
    upgrade_to_head(engine)
    with engine.begin() as c:
        c.exec_driver_sql("INSERT INTO scheme (dip_deg, ore_width_m, label) VALUES (55, 0.4, 'D55-W40'), "
                          "(50, 0.32, 'D50-W32')")
        c.exec_driver_sql("ANALYZE")  # SQLite's own sqlite_stat1: no drawlab table
    sql, params = "SELECT id, dip_deg, ore_width_m, label FROM scheme WHERE dip_deg < :d ORDER BY id", {"d": 60}
    with SqliteReader(tmp_path / "r.db") as reader, Session(engine) as session:
        via_session = reader_of(session)
        assert isinstance(via_session, SessionReader) and reader_of(reader) is reader and reader_of(None) is None
        assert reader.rows(sql, params) == via_session.rows(sql, params) == [(1, 55.0, 0.4, "D55-W40"),
                                                                             (2, 50.0, 0.32, "D50-W32")]
        assert reader.tables() == via_session.tables() and {"scheme", "test", "fit_result"} <= reader.tables()
        assert "sqlite_stat1" not in reader.tables()
    engine.dispose()


def test_untouched_reads_leave_no_side_file_but_read_a_log_beside_the_file(tmp_path):
    path = tmp_path / "w.db"
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("PRAGMA journal_mode = WAL")
    writer.execute("CREATE TABLE t (x)")
    writer.close()  # the last connection: the log is checkpointed and removed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.db"]
    with SqliteReader(path, untouched=True) as reader:
        assert reader.rows("SELECT COUNT(*) FROM t") == [(0,)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.db"]  # immutable: no -wal, no -shm
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("PRAGMA wal_autocheckpoint = 0")  # the row stays in the log only
    writer.execute("INSERT INTO t VALUES (1)")
    with open_reader(f"sqlite:///{path}", untouched=True) as reader:  # immutable would not see it
        assert isinstance(reader, SqliteReader) and reader.rows("SELECT COUNT(*) FROM t") == [(1,)]
    writer.close()


def test_a_missing_sqlite_file_is_not_created_by_either_route(tmp_path):
    for sqlalchemy in (False, True):
        with pytest.raises(FileNotFoundError):
            open_reader(f"sqlite:///{tmp_path / 'none.db'}", sqlalchemy=sqlalchemy)
    assert list(tmp_path.iterdir()) == []
