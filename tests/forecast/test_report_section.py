"""The report's forecast section, and a stored forecast changing the report's keys."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy.orm import Session

from pipeline.publish.report.data import read_report_data
from pipeline.publish.report.render import report_key, write_report
from pipeline.run.plan import report_verify_key
from tests.forecast.test_store import add_fitted_scheme, run


def test_a_stored_forecast_appears_in_the_report_and_changes_its_keys(sqlite_engine, tmp_path):
    add_fitted_scheme(sqlite_engine, tmp_path)
    url, out = str(sqlite_engine.url), tmp_path / "out"

    def keys():
        with Session(sqlite_engine) as session:
            verify = report_verify_key(session, Path(out), url)
        return report_key(read_report_data(url)), verify

    before = keys()
    assert read_report_data(url).forecasts == []
    assert run("forecast", "--scheme", "D55-W40", "--db", url, "--out", out, "--draws", 30, "--samples", 8)[0] == 0
    after = keys()
    assert after[0] != before[0] and after[1] != before[1]
    assert run("forecast", "--scheme", "D55-W40", "--db", url, "--out", out, "--draws", 31, "--samples", 8)[0] == 0
    assert keys()[0] != after[0]  # replaced rows: a new report

    data = read_report_data(url)
    (row,) = data.forecasts
    assert row["scheme"] == "D55-W40" and row["curve"]["recovery"].size == 31
    html, md = write_report(data, out / "report")
    text = md.read_text()
    assert "## Recovery and dilution forecast: geometry default" in text
    assert "one ore body for all schemes shown" in text and "R at entry" in text
    assert "figures/forecast_default.png" in text and (out / "report" / "figures" / "forecast_default.png").is_file()
    assert "Recovery and dilution forecast: geometry default" in html.read_text()
