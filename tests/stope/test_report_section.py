"""The report's stope section, and a stored stope changing the report's keys."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy.orm import Session
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.publish.report.data import read_report_data
from pipeline.publish.report.render import report_key, write_report
from pipeline.run.plan import report_verify_key
from tests.forecast.test_store import add_fitted_scheme
from tests.stope.layouts import mine_layout


def test_a_stored_stope_appears_in_the_report_and_changes_its_keys(sqlite_engine, tmp_path):
    add_fitted_scheme(sqlite_engine, tmp_path)
    url, out = str(sqlite_engine.url), tmp_path / "out"
    layout = tmp_path / "panel.toml"
    layout.write_text(mine_layout(count=2, resolution=12))

    def keys():
        with Session(sqlite_engine) as session:
            verify = report_verify_key(session, Path(out), url)
        return report_key(read_report_data(url)), verify

    before = keys()
    assert read_report_data(url).stopes == []
    result = CliRunner().invoke(app, ["stope", "--scheme", "D55-W40", "--layout", str(layout), "--db", url,
                                      "--out", str(out), "--samples", "3"])
    assert result.exit_code == 0, result.output
    after = keys()
    assert after[0] != before[0] and after[1] != before[1]
    data = read_report_data(url)
    (row,) = data.stopes
    assert row["layout"] == "mine" and [lv["sublevel"] for lv in row["levels"]] == [1, 2]
    html, md = write_report(data, out / "report")
    text = md.read_text()
    assert "## Stope design: D55-W40 on layout mine" in text and "of which footwall side" in text
    assert "Stope design: D55-W40 on layout mine" in html.read_text()
