"""`drawlab tests` / `drawlab schemes`: what is stored, with counts and status, and one item's detail."""

from __future__ import annotations

import csv
import io
import json
import sqlite3

import pytest
from sqlalchemy import text
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.model.synthetic import table1_schemes
from pipeline.publish.catalog import (
    NOT_ANALYSED,
    CatalogError,
    describe_scheme,
    describe_test,
    list_schemes,
    list_tests,
)
from pipeline.store.db import make_engine
from pipeline.store.ingest import ingest_paths
from tests.labfiles import analysed_database, write_test_folder


def quiet(_):
    pass


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    """Two schemes (55/40 with z_demarcation, 45/40 without) x 2 repetitions, analysed, and a
    third scheme with a test but no fit."""
    folder = tmp_path_factory.mktemp("catalog")
    path = analysed_database(folder, [table1_schemes()[0], table1_schemes()[5]])
    write_test_folder(folder / "more", test_id="D40-W30-R1", dip_deg=40.0, ore_width=300.0)
    engine = make_engine(f"sqlite:///{path}")
    ingest_paths(engine, [folder / "more" / "D40-W30-R1"], echo=quiet, echo_err=quiet)
    engine.dispose()
    return path


@pytest.fixture
def session(db_path):
    engine = make_engine(f"sqlite:///{db_path}")
    with Session(engine) as session:
        yield session
    engine.dispose()


def sql_rows(db_path, sql, *params):
    with sqlite3.connect(f"file:{db_path}?mode=ro", uri=True) as c:
        c.row_factory = sqlite3.Row
        return [dict(r) for r in c.execute(sql, params)]


def run(*args):
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_tests_lists_every_test_with_its_counts(session, db_path):
    section = list_tests(session)
    assert section.columns == ("test_id", "scheme", "repetition", "n_markers", "n_drawn", "n_steps", "total_mass_kg",
                               "stale", "n_warnings")
    rows = section.as_dicts()
    stored = {r["test_id"]: r for r in sql_rows(db_path, "SELECT * FROM test_summary")}
    assert [r["test_id"] for r in rows] == ["D55-W40-R1", "D55-W40-R2", "D45-W40-R1", "D45-W40-R2", "D40-W30-R1"]
    for row in rows:
        ref = stored[row["test_id"]]
        assert row["scheme"] == ref["scheme"] == row["test_id"].rsplit("-", 1)[0]
        assert (row["n_markers"], row["n_drawn"], row["n_steps"]) == (ref["n_markers"], ref["n_drawn"],
                                                                      ref["n_steps"])
        assert row["total_mass_kg"] == pytest.approx(ref["total_mass_kg"], abs=1e-9)
        assert row["stale"] is False and row["n_warnings"] == ref["n_warnings"]
    assert rows[-1]["total_mass_kg"] == 12.21  # 2.01 + ... + 2.06, not a running sum's noise


def test_schemes_lists_status_z_l_and_when_analysed(session, db_path):
    rows = {r["scheme"]: r for r in list_schemes(session).as_dicts()}
    assert list(rows) == ["D55-W40", "D45-W40", "D40-W30"]
    fits = {r["scheme"]: r for r in sql_rows(db_path, "SELECT * FROM scheme_fit")}
    for label in ("D55-W40", "D45-W40"):
        row, fit = rows[label], fits[label]
        assert row["n_tests"] == 2 and row["method"] == "robust" and row["status"] == fit["status"]
        assert row["z_l"] == fit["z_l"] and row["z_l_source"] == fit["z_l_source"] and row["length_unit"] == "dm"
        assert row["last_analysed_utc"].endswith("Z") and row["last_analysed_utc"][:10] == fit["created_at_utc"][:10]
    assert rows["D55-W40"]["z_l_source"] == "given" and rows["D45-W40"]["z_l_source"] == "estimated"
    unanalysed = rows["D40-W30"]
    assert unanalysed["status"] == NOT_ANALYSED and unanalysed["n_tests"] == 1
    assert unanalysed["z_l"] is None and unanalysed["last_analysed_utc"] is None


def test_a_scheme_shows_its_default_fit_with_uncertainties_message_and_agreement(session, db_path):
    sections = {s.title.split(" (")[0]: s for s in describe_scheme(session, "D45-W40")}
    assert list(sections) == ["scheme D45-W40", "default fit", "fit", "IEZ agreement", "tests"]
    fit = sql_rows(db_path, "SELECT * FROM scheme_fit WHERE scheme = 'D45-W40'")[0]
    params = {r["parameter"]: r for r in sections["default fit"].as_dicts()}
    for name in ("alpha", "beta", "alpha1", "beta1", "f", "sigma"):
        assert (params[name]["value"], params[name]["se"], params[name]["ci_low"], params[name]["ci_high"]) == (
            fit[name], fit[f"{name}_se"], fit[f"{name}_ci_low"], fit[f"{name}_ci_high"])
    assert params["beta"]["unit"] == "dm^(2-alpha)" and params["alpha"]["unit"] == "1"
    assert params["z_l"]["value"] == fit["z_l"] and params["z_l"]["ci_low"] == fit["z_l_low"] is not None
    about = sections["fit"].as_dicts()[0]
    assert about["message"] == fit["message"] and about["status"] == fit["status"]
    agreement = sql_rows(db_path, "SELECT * FROM iez_agreement WHERE scheme = 'D45-W40' AND method = 'robust' "
                                  "ORDER BY height_m")
    assert [r["height_m"] for r in sections["IEZ agreement"].as_dicts()] == [r["height_m"] for r in agreement]
    assert len(agreement) > 0
    assert [r["test_id"] for r in sections["tests"].as_dicts()] == ["D45-W40-R1", "D45-W40-R2"]
    assert [s.title for s in describe_scheme(session, "D40-W30")] == ["scheme D40-W30", "tests"]  # no fit yet


def test_a_test_shows_metadata_step_masses_and_its_own_fits(session):
    sections = {s.title: s for s in describe_test(session, "D40-W30-R1")}
    assert list(sections) == ["test D40-W30-R1", "step masses (kg)", "fit of this repetition alone",
                              "ingest warnings"]
    meta = sections["test D40-W30-R1"].as_dicts()[0]
    assert meta["scheme"] == "D40-W30" and meta["repetition"] == 1 and meta["operator"] == "A. Tester"
    assert meta["model_thickness_m"] == pytest.approx(0.3) and meta["date"] == "2018-05-14"
    assert meta["n_markers"] == 12 and meta["n_drawn"] == 8 and meta["ingested_at_utc"].endswith("Z")
    steps = sections["step masses (kg)"].as_dicts()[0]
    assert steps == dict(n_steps=6, total_kg=12.21, min_kg=2.01, median_kg=2.035, max_kg=2.06, mean_kg=2.035)
    assert sections["fit of this repetition alone"].rows == ()
    fits = {s.title: s for s in describe_test(session, "D55-W40-R1")}["fit of this repetition alone"].as_dicts()
    assert [f["method"] for f in fits] == ["censored", "paper", "robust"] and all(f["alpha"] for f in fits)


@pytest.mark.parametrize(("call", "name", "expected"), [
    (describe_test, "D55-W40-R9", "no test 'D55-W40-R9'; close matches: D55-W40-R1, D55-W40-R2"),
    (describe_scheme, "d55-w40", "no scheme 'd55-w40'; close matches: D55-W40"),
    (describe_scheme, "nothing", "no scheme 'nothing'; none of the 3 stored is close"),
])
def test_an_unknown_name_lists_close_matches(session, call, name, expected):
    with pytest.raises(CatalogError) as error:
        call(session, name)
    assert str(error.value).startswith(expected)


def test_cli_unknown_test_is_one_line_and_exit_2(db_path):
    code, out, err = run("tests", "D55-W40-R9", "--db", f"sqlite:///{db_path}")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("error: no test 'D55-W40-R9'; close matches: D55-W40-R1")
    code, _, err = run("schemes", "--db", f"sqlite:///{db_path.parent / 'missing.db'}")
    assert code == 2 and "no database file" in err and not (db_path.parent / "missing.db").exists()
    code, _, err = run("schemes", "--format", "xml", "--db", f"sqlite:///{db_path}")
    assert code == 2 and "unknown format 'xml'" in err


def test_cli_formats(db_path):
    url = f"sqlite:///{db_path}"
    code, out, _ = run("tests", "--db", url, "--format", "json")
    rows = json.loads(out)
    assert code == 0 and [r["test_id"] for r in rows][:2] == ["D55-W40-R1", "D55-W40-R2"]
    assert rows[-1]["total_mass_kg"] == 12.21 and rows[-1]["stale"] is False
    code, out, _ = run("schemes", "--db", url, "--format", "csv")
    table = list(csv.DictReader(io.StringIO(out)))
    assert code == 0 and [r["scheme"] for r in table] == ["D55-W40", "D45-W40", "D40-W30"]
    assert table[2]["status"] == NOT_ANALYSED and table[2]["z_l"] == ""
    code, out, _ = run("schemes", "D55-W40", "--db", url, "--format", "json")
    detail = json.loads(out)
    assert code == 0 and detail["scheme D55-W40"]["n_tests"] == 2
    assert {r["parameter"] for r in detail["default fit (robust, pooled over 2 tests)"]} >= {"alpha", "beta1", "f"}
    code, out, _ = run("tests", "D55-W40-R1", "--db", url, "--format", "csv")
    assert code == 0 and out.startswith("# test D55-W40-R1\ntest_id,scheme,repetition,")
    assert "\n# step masses (kg)\nn_steps," in out
    code, out, _ = run("schemes", "--db", url)  # not a terminal: plain aligned text, nothing cut
    assert code == 0 and out.splitlines()[1].split() == ["scheme", "dip_deg", "ore_width_m", "n_tests", "method",
                                                          "status", "z_l", "z_l_source", "length_unit", "stale",
                                                          "last_analysed_utc"]
    assert "(3 rows)" in out


def test_reads_change_nothing(db_path):
    before = db_path.read_bytes()
    for args in (["tests"], ["schemes"], ["schemes", "D55-W40"], ["tests", "D55-W40-R2"]):
        assert run(*args, "--db", f"sqlite:///{db_path}")[0] == 0
    assert db_path.read_bytes() == before


def test_on_both_backends(engine, db_url, tmp_path):
    """SQLite and PostgreSQL: the same rows, booleans as booleans, times as UTC text."""
    for rep in (1, 2):
        write_test_folder(tmp_path / "in", test_id=f"D55-W40-R{rep}", repetition=rep)
    ingest_paths(engine, [tmp_path / "in"], echo=quiet, echo_err=quiet)
    with Session(engine) as session:
        tests = list_tests(session).as_dicts()
        schemes = list_schemes(session).as_dicts()
        meta = describe_test(session, "D55-W40-R2")[0].as_dicts()[0]
    assert [(t["test_id"], t["n_drawn"], t["total_mass_kg"], t["stale"]) for t in tests] == [
        ("D55-W40-R1", 8, 12.21, False), ("D55-W40-R2", 8, 12.21, False)]
    assert schemes == [dict(scheme="D55-W40", dip_deg=55.0, ore_width_m=0.4, n_tests=2, method=None,
                            status=NOT_ANALYSED, z_l=None, z_l_source=None, length_unit=None, stale=None,
                            last_analysed_utc=None)]
    assert meta["stale"] is False and meta["ingested_at_utc"].endswith("Z") and meta["date"] == "2018-05-14"
    code, out, _ = run("tests", "--db", db_url, "--format", "json")
    assert code == 0 and [r["test_id"] for r in json.loads(out)] == ["D55-W40-R1", "D55-W40-R2"]
    with engine.connect() as connection:  # the command left nothing behind
        assert connection.execute(text("SELECT COUNT(*) FROM test")).scalar() == 2


def documented_columns(markdown: str) -> dict[str, set[str]]:
    """Every backticked name in the first cell of a column table, per ``## `view` `` section;
    ``<p>_se`` stands for each fitted parameter's."""
    import re

    sections, current = {}, None
    for line in markdown.splitlines():
        if m := re.match(r"^## `([^`]+)`", line):
            current = sections.setdefault(m.group(1), set())
        elif current is not None and line.startswith("| `"):
            for name in re.findall(r"`([^`]+)`", line.split("|")[1]):
                expanded = [name.replace("<p>", p) for p in ("alpha", "beta", "alpha1", "beta1", "f", "sigma")]
                current.update(expanded if "<p>" in name else [name])
    return sections


def test_docs_views_md_lists_every_column_of_every_view(session):
    from pathlib import Path

    from sqlalchemy import inspect

    docs = documented_columns((Path(__file__).resolve().parents[1] / "docs" / "views.md").read_text())
    inspector = inspect(session.connection())
    views = inspector.get_view_names()
    assert {"test_warning", "suspect_marker"} <= set(views)
    for view in views:
        section = view if view in docs else max((d for d in docs if view.startswith(d)), key=len)
        columns = [c["name"] for c in inspector.get_columns(view)]
        assert "scheme" in columns, view
        assert set(columns) <= docs[section], (view, set(columns) - docs[section])


def test_a_database_older_than_the_labels_is_one_line_and_exit_2(tmp_path):
    from pipeline.store.db import downgrade_to, upgrade_to_head

    url = f"sqlite:///{tmp_path / 'old.db'}"
    engine = make_engine(url)
    upgrade_to_head(engine)
    downgrade_to(engine, "0002")
    engine.dispose()
    code, out, err = run("schemes", "--db", url)
    assert code == 2 and out == "" and err.count("\n") == 1 and "run `drawlab init`" in err


def test_on_a_terminal_the_lists_are_rich_tables(db_path):
    import os
    import pty
    import subprocess
    import sys
    from pathlib import Path

    main, child = pty.openpty()
    env = {**os.environ, "COLUMNS": "200", "TERM": "xterm"}
    drawlab = Path(sys.executable).parent / "drawlab"
    process = subprocess.run([str(drawlab), "schemes", "--db", f"sqlite:///{db_path}"], stdout=child,
                             stderr=subprocess.PIPE, env=env, timeout=120)
    os.close(child)
    chunks = []
    while True:
        try:
            chunk = os.read(main, 65536)
        except OSError:  # the terminal's other side is closed: all read
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(main)
    screen = b"".join(chunks).decode()
    assert process.returncode == 0, process.stderr
    assert "┏" in screen and "last_analysed_utc" in screen and "D45-W40" in screen and "3 rows" in screen
