"""`drawlab query`: exactly one read-only statement; every write refused; the file untouched."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import sqlite3
from urllib.parse import quote

import pytest
from sqlalchemy.exc import OperationalError

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes
from pipeline.publish.query import (
    EXIT_DB_ERROR,
    EXIT_OK,
    EXIT_REFUSED,
    RefusedSQL,
    check_read_only,
    parse_view_docs,
    query_command,
    run_query,
    run_sqlite_query,
    split_statements,
)
from pipeline.publish.tables import FORMATS
from pipeline.store.db import make_engine, upgrade_to_head
from pipeline.store.ingest import ingest_paths
from pipeline.store.readonly import direct_sqlite_file, read_only_engine, read_only_rows


def quiet(_):
    pass


@pytest.fixture(scope="module")
def db_file(tmp_path_factory):
    """A real database (one simulated test ingested), closed so the file is final."""
    root = tmp_path_factory.mktemp("query")
    simulate_batch(root / "batch", [table1_schemes()[0]], repetitions=1, seed=3)
    path = root / "drawlab.db"
    engine = make_engine(f"sqlite:///{path}")
    upgrade_to_head(engine)
    ingest_paths(engine, [root / "batch"], echo=quiet, echo_err=quiet)
    engine.dispose()
    return path


@pytest.fixture
def url(db_file):
    """The database URL; after each test the file must be byte-identical with the same mtime."""
    before = (hashlib.sha256(db_file.read_bytes()).hexdigest(), db_file.stat().st_mtime_ns, db_file.stat().st_size)
    yield f"sqlite:///{db_file}"
    after = (hashlib.sha256(db_file.read_bytes()).hexdigest(), db_file.stat().st_mtime_ns, db_file.stat().st_size)
    assert after == before, "the database file changed"
    assert not db_file.with_name(db_file.name + "-journal").exists()


def query(url, sql, fmt="table"):
    out = io.StringIO()
    code = run_query(url, sql, fmt, out=out)
    return code, out.getvalue()


REFUSED = {
    "insert": "INSERT INTO scheme (dip_deg, ore_width_m) VALUES (10, 1)",
    "insert or replace": "INSERT OR REPLACE INTO scheme (id, dip_deg, ore_width_m) VALUES (1, 10, 1)",
    "replace": "REPLACE INTO scheme (id, dip_deg, ore_width_m) VALUES (1, 10, 1)",
    "update": "UPDATE scheme SET dip_deg = 0",
    "delete": "DELETE FROM marker",
    "drop": "DROP VIEW test_summary",
    "create": "CREATE TABLE evil (x)",
    "create view": "CREATE TEMP VIEW v AS SELECT 1",
    "alter": "ALTER TABLE scheme RENAME TO s",
    "attach": "ATTACH DATABASE ':memory:' AS other",
    "detach": "DETACH DATABASE main",
    "pragma writable": "PRAGMA journal_mode = DELETE",
    "pragma user_version": "PRAGMA user_version = 7",
    "pragma read": "PRAGMA table_info(scheme)",
    "vacuum": "VACUUM",
    "vacuum into": "VACUUM INTO '/tmp/drawlab_copy.db'",
    "reindex": "REINDEX",
    "analyze": "ANALYZE",
    "begin": "BEGIN IMMEDIATE",
    "commit then delete": "COMMIT; DELETE FROM marker",
    "two selects": "SELECT 1; SELECT 2",
    "select then delete": "SELECT * FROM scheme; DELETE FROM marker",
    "after a line comment": "SELECT 1 -- harmless?\n; DELETE FROM marker",
    "after a block comment": "SELECT 1 /* ; */ ; DROP TABLE marker",
    "comment first": "/* SELECT */ DELETE FROM marker",
    "line comment first": "-- SELECT\nDELETE FROM marker",
    "string then statement": "SELECT 'a;b' ; DELETE FROM marker",
    "quoted name then statement": 'SELECT "x;y" FROM (SELECT 1 AS "x;y"); DELETE FROM marker',
    "cte delete": "WITH t AS (SELECT 1) DELETE FROM marker",
    "cte insert": "WITH t AS (SELECT 1 AS d) INSERT INTO scheme (dip_deg, ore_width_m) SELECT d, d FROM t",
    "explain delete": "EXPLAIN DELETE FROM marker",
    "select into": "SELECT * INTO evil FROM scheme",
    "empty": "  -- nothing\n ; ",
    "unterminated string": "SELECT 'abc",
}


@pytest.mark.parametrize("sql", REFUSED.values(), ids=REFUSED.keys())
def test_writes_and_second_statements_are_refused_with_exit_2(url, sql, capsys):
    code, out = query(url, sql)
    assert code == EXIT_REFUSED and out == ""
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip()) > len("error: ")


def test_refusal_messages_say_why():
    with pytest.raises(RefusedSQL, match="exactly one statement is allowed, found 2"):
        check_read_only("SELECT 1; SELECT 2")
    with pytest.raises(RefusedSQL, match="not 'DELETE'"):
        check_read_only("/* SELECT */ DELETE FROM marker")
    with pytest.raises(RefusedSQL, match="INSERT, INTO is not allowed"):
        check_read_only("WITH t AS (SELECT 1) INSERT INTO scheme SELECT * FROM t")
    with pytest.raises(RefusedSQL, match="unterminated"):
        check_read_only("SELECT 'abc")


def test_strings_comments_and_quoted_names_do_not_fool_the_splitter(url):
    sql = ("SELECT 'x'';DROP TABLE marker;--' AS s, \"a;b\" AS \"delete\" -- ; DELETE FROM marker\n"
           "FROM (SELECT 1 AS \"a;b\") /* ; DROP TABLE test; */ ;")
    assert len(split_statements(sql)) == 1
    code, out = query(url, sql, "json")
    assert code == EXIT_OK
    assert json.loads(out) == [{"s": "x';DROP TABLE marker;--", "delete": 1}]


def test_read_only_pragmas_are_reachable_as_table_functions(url):
    code, out = query(url, "SELECT name FROM pragma_table_info('scheme') ORDER BY cid", "json")
    assert code == EXIT_OK and [r["name"] for r in json.loads(out)] == ["id", "dip_deg", "ore_width_m", "label"]


def test_the_connection_itself_refuses_writes(url):
    """Defence in depth: a write that got past the check still cannot change the file."""
    engine = read_only_engine(url)
    try:
        with pytest.raises(OperationalError, match="readonly"):
            read_only_rows(engine, "DELETE FROM marker")
        with engine.connect() as connection:
            assert connection.exec_driver_sql("PRAGMA query_only").scalar() == 1
    finally:
        engine.dispose()


def test_postgresql_quoting_is_understood():
    check_read_only("SELECT $$; DELETE FROM t;$$, $tag$ ; $tag$", "postgresql")
    check_read_only(r"SELECT E'it\'s; DELETE FROM t'", "postgresql")
    with pytest.raises(RefusedSQL):
        check_read_only("SELECT $a$ ; $a$; DELETE FROM t", "postgresql")
    # with standard_conforming_strings off, 'a\'' ends later: both readings must be one statement
    with pytest.raises(RefusedSQL):
        check_read_only(r"SELECT 'a\'' ; COMMIT ; DELETE FROM t ; SELECT '", "postgresql")
    check_read_only(r"SELECT 'a\'' ; COMMIT ; DELETE FROM t ; SELECT '", "sqlite")  # one string on SQLite


def test_csv_and_json_parse_back_to_the_rows(url, db_file):
    sql = "SELECT test_id, n_markers, n_drawn, total_mass_kg, content_sha256 FROM test_summary"
    with sqlite3.connect(f"file:{db_file}?mode=ro", uri=True) as c:
        expected = c.execute(sql).fetchall()
    code, out = query(url, sql, "csv")
    assert code == EXIT_OK
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [(r["test_id"], int(r["n_markers"]), int(r["n_drawn"]), float(r["total_mass_kg"]), r["content_sha256"])
            for r in rows] == expected
    code, out = query(url, sql, "json")
    assert code == EXIT_OK
    assert [tuple(r.values()) for r in json.loads(out)] == expected
    code, out = query(url, sql, "table")
    assert code == EXIT_OK and out.splitlines()[0].split() == ["test_id", "n_markers", "n_drawn", "total_mass_kg",
                                                              "content_sha256"]
    assert out.rstrip().endswith("(1 row)")


def test_csv_writes_null_as_empty_and_json_as_null(url):
    sql = "SELECT marker_id, step, mass_hi_kg FROM marker_discharge WHERE step IS NULL LIMIT 1"
    code, out = query(url, sql, "csv")
    assert code == EXIT_OK and out.splitlines()[1].endswith(",,")
    code, out = query(url, sql, "json")
    assert json.loads(out)[0]["step"] is None


def test_without_sql_it_lists_views_and_columns_with_their_docs(url):
    code, out = query(url, None, "json")
    assert code == EXIT_OK
    rows = json.loads(out)
    views = {r["view"] for r in rows}
    assert {"test_summary", "marker_discharge", "scheme_fit", "scheme_fit_all", "iez_point",
            "iez_agreement"} <= views
    by_key = {(r["view"], r["column"]): r for r in rows}
    assert by_key[("test_summary", "")]["meaning"] == "one row per stored test"
    assert by_key[("marker_discharge", "q_lo_m2")]["unit"] == "m²"
    assert ("scheme_fit", "alpha") in by_key
    code, out = query(url, None, "table")
    assert code == EXIT_OK and "test_summary — one row per stored test" in out
    lines = out.splitlines()
    assert any(line == "scheme_fit" or line.startswith("scheme_fit — ") for line in lines)
    assert any(line.startswith("  total_mass_kg ") for line in lines)


def test_view_docs_parser():
    docs = parse_view_docs("# Views\n\n## `v1` — first view\n\n| column | type | unit | meaning |\n"
                           "|---|---|---|---|\n"
                           "| `a` | real | m | a length |\n\n## `v2`\n\ntext\n")
    assert docs == {"v1": {"doc": "first view", "columns": {"a": {"type": "real", "unit": "m", "meaning": "a length"}}},
                    "v2": {"doc": "", "columns": {}}}


def test_a_view_without_its_own_docs_section_uses_the_one_its_name_begins_with():
    from pipeline.publish.query import _documented_as

    docs = {"scheme_fit": {}, "iez_point": {}}
    assert _documented_as(docs, "scheme_fit_all") == "scheme_fit"
    assert _documented_as(docs, "scheme_fit") == "scheme_fit" and _documented_as(docs, "other") is None


def test_database_errors_exit_1(url, capsys):
    code, _ = query(url, "SELECT * FROM no_such_view")
    assert code == EXIT_DB_ERROR and "no such table: no_such_view" in capsys.readouterr().err


def test_a_missing_database_is_an_error_and_is_not_created(tmp_path, capsys):
    missing = tmp_path / "missing.db"
    code, out = query(f"sqlite:///{missing}", "SELECT 1")
    assert code == EXIT_REFUSED and out == ""
    assert "no database file" in capsys.readouterr().err
    assert not missing.exists() and list(tmp_path.iterdir()) == []
    assert query(f"sqlite:///{missing}", None)[0] == EXIT_REFUSED and not missing.exists()


def test_unknown_format_is_refused(url):
    assert query(url, "SELECT 1", "xml")[0] == EXIT_REFUSED


def test_query_command_resolves_the_url_from_the_environment(url, monkeypatch, capsys):
    monkeypatch.setenv("DRAWLAB_DB", url)
    assert query_command("SELECT COUNT(*) AS n FROM test_summary", None, "json") == EXIT_OK
    assert json.loads(capsys.readouterr().out) == [{"n": 1}]
    assert query_command("DELETE FROM marker", None, "table") == EXIT_REFUSED


def test_paths_with_uri_special_characters(tmp_path, db_file):
    odd = tmp_path / "a dir#1?x%20" / "my db.db"
    odd.parent.mkdir()
    odd.write_bytes(db_file.read_bytes())
    # in a URL, '#', '?' and '%' in a path must be percent-encoded (SQLAlchemy URL rules)
    code, out = query(f"sqlite:///{quote(str(odd))}", "SELECT COUNT(*) AS n FROM scheme", "json")
    assert code == EXIT_OK and json.loads(out) == [{"n": 1}]


def test_the_connection_is_read_only_on_both_backends(engine, db_url, tmp_path):
    """SQLite opens the file read-only; PostgreSQL runs a read-only transaction."""
    simulate_batch(tmp_path / "b", [table1_schemes()[0]], repetitions=1, seed=3)
    ingest_paths(engine, [tmp_path / "b"], echo=quiet, echo_err=quiet)
    code, out = query(db_url, "SELECT COUNT(*) AS n FROM marker_discharge WHERE test_id LIKE 'D55%'", "json")
    assert code == EXIT_OK and json.loads(out)[0]["n"] > 0
    assert query(db_url, "DELETE FROM marker")[0] == EXIT_REFUSED
    ro = read_only_engine(db_url)
    try:
        with pytest.raises(Exception, match="read-only transaction|readonly database"):
            read_only_rows(ro, "DELETE FROM marker")
    finally:
        ro.dispose()
    with engine.connect() as connection:
        assert connection.exec_driver_sql("SELECT COUNT(*) FROM marker").scalar() > 0


ENDLESS = "WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n) SELECT COUNT(*) FROM n"


def test_a_query_that_never_ends_is_stopped_at_its_timeout(url, capsys):
    """SQLite: the progress handler stops it; the file stays untouched (the url fixture checks)."""
    out = io.StringIO()
    assert run_query(url, ENDLESS, out=out, timeout_s=0.5) == EXIT_REFUSED
    assert capsys.readouterr().err == "error: query stopped after 0.5 s (--timeout)\n" and out.getvalue() == ""
    # the same connection pool serves the next query with no limit left behind
    assert query(url, "SELECT COUNT(*) AS n FROM scheme", "json") == (EXIT_OK, '[\n {\n  "n": 1\n }\n]\n')


def test_the_timeout_flag_of_the_command(url):
    import subprocess
    import sys
    from pathlib import Path

    drawlab = str(Path(sys.executable).with_name("drawlab"))
    done = subprocess.run([drawlab, "query", "--db", url, "--timeout", "0.5", ENDLESS], capture_output=True, text=True)
    assert (done.returncode, done.stderr, done.stdout) == (2, "error: query stopped after 0.5 s (--timeout)\n", "")
    fine = subprocess.run([drawlab, "query", "--db", url, "--timeout", "0", "SELECT 1 AS one"], capture_output=True,
                          text=True)
    assert fine.returncode == 0 and "one" in fine.stdout, fine.stderr


def test_a_query_that_never_ends_is_stopped_at_its_timeout_on_both_backends(engine, db_url, capsys):
    """SQLite: the progress handler; PostgreSQL: statement_timeout, set for the read-only transaction only."""
    out = io.StringIO()
    assert run_query(db_url, ENDLESS, out=out, timeout_s=0.5) == EXIT_REFUSED
    assert capsys.readouterr().err == "error: query stopped after 0.5 s (--timeout)\n" and out.getvalue() == ""
    assert query(db_url, "SELECT COUNT(*) AS n FROM scheme", "json") == (EXIT_OK, '[\n {\n  "n": 0\n }\n]\n')
    if engine.dialect.name == "postgresql":
        with engine.connect() as connection:  # a new session: the limit was local to that transaction
            assert connection.exec_driver_sql("SHOW statement_timeout").scalar() == "0"


# --- the direct SQLite route (sqlite3 alone, for a quick start) ---------------------

ANSWERED = [
    "SELECT * FROM scheme",
    "SELECT * FROM test_summary",
    "SELECT * FROM marker_discharge ORDER BY marker_id LIMIT 7",
    "SELECT 'a;b' AS s, 1.5 AS f, NULL AS z, 3 AS i, x'00ff' AS b, 1e308 * 10 AS inf",
    "SELECT 1 AS one WHERE 0",
    "SELECT * FROM no_such_view",
    "SELECT * FROM pragma_table_info('scheme_fit')",
    "EXPLAIN SELECT 1",
    "VALUES (1, 'x')",
]


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_direct_sqlite_route_answers_exactly_as_the_general_one(url, db_file, fmt, capsys):
    for sql in [*ANSWERED, *REFUSED.values()]:
        general_out, direct_out = io.StringIO(), io.StringIO()
        general = run_query(url, sql, fmt, out=general_out), general_out.getvalue(), capsys.readouterr().err
        direct = run_sqlite_query(db_file, sql, fmt, out=direct_out), direct_out.getvalue(), capsys.readouterr().err
        assert direct == general, sql


def test_the_direct_route_stops_at_its_timeout_and_refuses_writes_by_itself(url, db_file, capsys):
    out = io.StringIO()
    assert run_sqlite_query(db_file, ENDLESS, out=out, timeout_s=0.5) == EXIT_REFUSED
    assert capsys.readouterr().err == "error: query stopped after 0.5 s (--timeout)\n" and out.getvalue() == ""
    with pytest.raises(sqlite3.OperationalError, match="readonly"):  # the connection flags alone, no checker
        connection = sqlite3.connect(f"file:{quote(str(db_file))}?mode=ro", uri=True)
        connection.execute("PRAGMA query_only = ON")
        connection.execute("DELETE FROM marker")


def test_which_databases_take_the_direct_route(db_file, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    odd = tmp_path / "a dir#1" / "my lab.sqlite"
    odd.parent.mkdir()
    odd.write_bytes(db_file.read_bytes())
    (tmp_path / "text.db").write_text("not a database")
    assert direct_sqlite_file(str(db_file)) == db_file and direct_sqlite_file(f"sqlite:///{db_file}") == db_file
    assert direct_sqlite_file(str(odd)) == odd
    for general in [f"sqlite:///{db_file}?mode=ro", f"sqlite:///{quote(str(odd))}", "postgresql+psycopg://u@h/d",
                    str(tmp_path / "missing.db"), "text.db", "sqlite://", str(tmp_path)]:
        assert direct_sqlite_file(general) is None, general
    monkeypatch.setenv("DRAWLAB_DB", str(odd))
    assert direct_sqlite_file(None) == odd
    monkeypatch.delenv("DRAWLAB_DB")
    assert direct_sqlite_file(None) is None  # no drawlab.db here: the general route says so
