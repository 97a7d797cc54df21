"""``drawlab design`` end to end on an analysed database: the table, the view's rows
(replaced on a re-run), the figure, the as-tested prediction against the stored fit's
SEs, and user errors as one line with exit status 2."""

from __future__ import annotations

import sqlite3

import pytest
from sqlalchemy import inspect, text
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.model.synthetic import table1_schemes
from pipeline.store.db import downgrade_to, make_engine, upgrade_to_head
from pipeline.store.ingest import ingest_paths
from tests.labfiles import analysed_database, write_test_folder

COLUMNS = ["dip_deg", "ore_width_m", "scheme", "layout", "parameter", "predicted_se", "predicted_rel_se",
           "n_markers", "repetitions", "step_mass", "length_unit"]
LAYOUT = """length_unit = "mm"
first_level = 50
last_level = 600
level_spacing = 25
markers_per_level = 41
marker_spacing = 15
step_mass = 1.0
repetitions = 4
"""


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    """55/40 x 2 repetitions, analysed; and a 40/30 test without a fit."""
    folder = tmp_path_factory.mktemp("design")
    path = analysed_database(folder, [table1_schemes()[0]], repetitions=2)
    write_test_folder(folder / "more", test_id="D40-W30-R1", dip_deg=40.0, ore_width=300.0)
    engine = make_engine(f"sqlite:///{path}")
    ingest_paths(engine, [folder / "more" / "D40-W30-R1"], echo=lambda _: None, echo_err=lambda _: None)
    engine.dispose()
    return path


def run(*args):
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr


def rows(db_path, sql, *params):
    with sqlite3.connect(f"file:{db_path}?mode=ro", uri=True) as c:
        c.row_factory = sqlite3.Row
        return [dict(r) for r in c.execute(sql, params)]


def test_design_stores_predictions_for_as_tested_the_layout_and_the_greedy_design(db_path, tmp_path):
    layout = tmp_path / "fine.toml"
    layout.write_text(LAYOUT)
    args = ["design", "--scheme", "D55-W40", "--layout", str(layout), "--target", "alpha1=0.10",
            "--db", str(db_path), "--out", str(tmp_path / "out")]
    code, out, err = run(*args)
    assert code == 0, err
    assert "as_tested" in out and "fine" in out and "greedy:fine" in out and "repetitions for target" in out
    assert (tmp_path / "out" / "design" / "design_D55-W40.png").stat().st_size > 10_000
    got = rows(db_path, "SELECT * FROM design_prediction ORDER BY layout, parameter")
    assert list(got[0]) == COLUMNS
    assert {r["layout"] for r in got} == {"as_tested", "fine", "greedy:fine"}
    fine = {r["parameter"]: r for r in got if r["layout"] == "fine"}
    assert set(fine) == {"alpha", "beta", "alpha1", "beta1", "f", "sigma"}
    assert fine["alpha1"]["repetitions"] == 4 and fine["alpha1"]["n_markers"] == 23 * 41
    assert fine["alpha1"]["step_mass"] == pytest.approx(1.0)
    tested = {r["parameter"]: r for r in got if r["layout"] == "as_tested"}
    assert tested["alpha"]["repetitions"] == 2 and tested["alpha"]["step_mass"] == pytest.approx(2.0, rel=0.05)
    # the as-tested prediction against the stored fit's own (observed-information) SEs
    fit = rows(db_path, "SELECT * FROM scheme_fit WHERE scheme = 'D55-W40'")[0]
    for name, r in tested.items():
        assert r["predicted_se"] == pytest.approx(fit[f"{name}_se"], rel=0.3), name
        assert r["predicted_rel_se"] == pytest.approx(r["predicted_se"] / fit[name], rel=1e-6)
    # a re-run replaces the rows of that scheme and layout
    code, _, err = run(*args)
    assert code == 0, err
    assert len(rows(db_path, "SELECT * FROM design_prediction")) == len(got)
    # the report shows them beside each other
    from pipeline.publish.report import build_report

    _, md = build_report(f"sqlite:///{db_path}", tmp_path / "report")
    section = md.read_text().split("### Experiment design: predicted precision per layout", 1)[1].split("\n#", 1)[0]
    lines = [line for line in section.splitlines() if line.startswith("| as_tested") or line.startswith("| fine")]
    assert len(lines) == 2 and "| 2 |" in lines[0] and "| 4 |" in lines[1]


@pytest.mark.parametrize("body, expected", [
    ("markers_per_level = 5\nmarker_spacing = 20\n", "bad.toml: levels: missing"),
    (LAYOUT + "step_mass = 2\n", "bad.toml: toml:"),
    (LAYOUT.replace("step_mass = 1.0", "step_mass = 500.0"), "bad.toml: step_mass: must not exceed total_mass"),
    (LAYOUT.replace('"mm"', '"m"'), "bad.toml: no marker of the layout lies within the draw's reach"),  # mm meant
    ('length_unit = "mm"\nmarkers = [[-5000, 100], [6000, 200]]\n', "bad.toml: no marker of the layout lies"),
])
def test_a_bad_layout_is_one_line_naming_file_and_key(db_path, tmp_path, body, expected):
    bad = tmp_path / "bad.toml"
    bad.write_text(body)
    result = CliRunner().invoke(app, ["design", "--scheme", "D55-W40", "--layout", str(bad), "--db", str(db_path),
                                      "--out", str(tmp_path)], standalone_mode=False, catch_exceptions=True)
    from pipeline.core.errors import UserError

    assert isinstance(result.exception, UserError)
    message = str(result.exception)
    assert message.startswith(str(bad) + ": ") and expected.split(": ", 1)[1] in message
    assert "\n" not in message


def test_entry_point_user_errors_exit_2_with_one_line(db_path, tmp_path):
    import subprocess
    import sys

    wrong_unit = tmp_path / "metres.toml"
    wrong_unit.write_text(LAYOUT.replace('"mm"', '"m"'))

    for args, needle in ((["--scheme", "D99-W1"], "--scheme: no scheme 'D99-W1'"),
                         (["--scheme", "D55-W40", "--target", "gamma=0.1"], "--target 'gamma=0.1'"),
                         (["--scheme", "D55-W40", "--layout", str(tmp_path / "none.toml")], "none.toml: cannot read"),
                         (["--scheme", "D55-W40", "--layout", str(wrong_unit)], "is length_unit right?"),
                         (["--scheme", "D55-W40", "--target", "p_lost=0.5"], "--target p_lost: the fit holds p_lost")):
        proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "design", *args, "--db", str(db_path),
                               "--out", str(tmp_path)], capture_output=True, text=True)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ") and needle in proc.stderr


def test_the_view_is_made_and_dropped_by_its_migration(engine):
    assert "design_prediction" in inspect(engine).get_view_names()
    assert [c["name"] for c in inspect(engine).get_columns("design_prediction")] == COLUMNS
    downgrade_to(engine, "0004")
    assert "design_prediction" not in inspect(engine).get_view_names()
    assert "design_prediction_row" not in inspect(engine).get_table_names()
    upgrade_to_head(engine)
    with engine.connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM design_prediction")).scalar() == 0


PARAMETERS = """
[parameters]
alpha = 1.4
beta = 0.66
alpha1 = 0.42
beta1 = 1.0
f = 3.4
sigma = 0.12
z_l = 2.5
"""


def test_a_scheme_without_a_fit_needs_parameters_from_the_layout(db_path, tmp_path):
    code, _, err = run("design", "--scheme", "D40-W30", "--db", str(db_path), "--out", str(tmp_path))
    assert code != 0  # (the CliRunner shows the UserError; the entry point makes it exit 2)
    layout = tmp_path / "own.toml"
    layout.write_text(LAYOUT + "total_mass = 140.0\n" + PARAMETERS)  # the stored test draws only 12 kg
    code, out, err = run("design", "--scheme", "D40-W30", "--layout", str(layout), "--db", str(db_path),
                         "--out", str(tmp_path))
    assert code == 0, err
    got = rows(db_path, "SELECT layout, parameter, predicted_rel_se FROM design_prediction WHERE scheme = 'D40-W30'")
    assert {r["layout"] for r in got} == {"own", "greedy:own"}  # nothing as tested without a fit
    assert all(0 < r["predicted_rel_se"] < 1 for r in got)


def test_stored_predictions_round_trip_on_both_backends(db_url):
    """store_prediction replaces the rows of one scheme and layout, and the view reads them (SQLite, PostgreSQL)."""
    import numpy as np
    from sqlalchemy.orm import Session

    from models import Scheme
    from pipeline.model.design.information import Precision
    from pipeline.store.design import store_prediction

    engine = make_engine(db_url)
    upgrade_to_head(engine)
    names = ("alpha", "sigma")
    first = Precision(names, {"alpha": 1.4, "sigma": 0.12}, {"alpha": 0.01, "sigma": float("nan")},
                      {"alpha": 0.01 / 1.4, "sigma": float("nan")}, np.eye(2), True)
    with Session(engine) as session:
        scheme = Scheme(dip_deg=55.0, ore_width_m=0.4)
        session.add(scheme)
        session.flush()
        for layout in ("as_tested", "fine"):
            store_prediction(session, scheme.id, layout, first, n_markers=732, repetitions=3, step_mass_kg=2.0, unit="dm")
        second = Precision(("alpha",), {"alpha": 1.4}, {"alpha": 0.02}, {"alpha": 0.02 / 1.4}, np.eye(1), True)
        store_prediction(session, scheme.id, "fine", second, n_markers=900, repetitions=4, step_mass_kg=1.0, unit="dm")
        session.commit()
    with engine.connect() as c:
        got = [dict(r._mapping) for r in c.execute(text("SELECT * FROM design_prediction ORDER BY layout, parameter"))]
    engine.dispose()
    assert [(r["layout"], r["parameter"]) for r in got] == [("as_tested", "alpha"), ("as_tested", "sigma"),
                                                             ("fine", "alpha")]
    assert got[1]["predicted_se"] is None  # NaN is stored as NULL
    assert got[2]["scheme"] == "D55-W40" and got[2]["predicted_se"] == pytest.approx(0.02)
    assert got[2]["n_markers"] == 900 and got[2]["repetitions"] == 4 and got[2]["step_mass"] == pytest.approx(1.0)


def test_stored_predictions_make_the_next_run_rewrite_the_report(db_path, tmp_path):
    from pathlib import Path

    from sqlalchemy.orm import Session

    from pipeline.run.plan import report_verify_key

    url = f"sqlite:///{db_path}"
    engine = make_engine(url)
    try:
        def key():
            with Session(engine) as session:
                return report_verify_key(session, Path(tmp_path / "out"), url)

        before = key()
        assert run("design", "--scheme", "D55-W40", "--db", str(db_path), "--out", str(tmp_path / "out"))[0] == 0
        assert key() != before  # the plan does not skip a report that lacks the new rows
    finally:
        engine.dispose()


def test_a_refit_of_the_scheme_removes_its_predictions(db_path, tmp_path):
    import shutil

    from pipeline.store.analysis import analyse_one

    copy = tmp_path / "copy.db"
    shutil.copy(db_path, copy)
    assert run("design", "--scheme", "D55-W40", "--db", str(copy), "--out", str(tmp_path / "out"))[0] == 0
    assert rows(copy, "SELECT COUNT(*) AS n FROM design_prediction WHERE scheme = 'D55-W40'")[0]["n"] > 0
    figure = tmp_path / "out" / "design" / "design_D55-W40.png"
    assert figure.exists()
    engine = make_engine(f"sqlite:///{copy}")
    try:
        with engine.connect() as c:
            scheme_id = c.execute(text("SELECT id FROM scheme WHERE label = 'D55-W40'")).scalar_one()
        outcome = analyse_one(engine, scheme_id, force=True, out=tmp_path / "out")
    finally:
        engine.dispose()
    assert rows(copy, "SELECT COUNT(*) AS n FROM design_prediction WHERE scheme = 'D55-W40'")[0]["n"] == 0
    assert not figure.exists() and outcome.removed_files == (figure,)  # the figure of the rows removed
    note = outcome.replaced_note()
    assert note.startswith("D55-W40: refitted (--force), so what its old fit made is removed: design predictions (")
    assert "as_tested" in note and f"and 1 file ({figure})" in note
