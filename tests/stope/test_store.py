"""``drawlab stope`` end to end on a real database: views on SQLite and PostgreSQL, netCDF, errors."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from sqlalchemy import inspect, text
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.core.errors import UserError
from pipeline.model.stope.layout import parse_layout
from pipeline.model.stope.scheme import compute
from pipeline.store.db import downgrade_to, upgrade_to_head
from pipeline.store.stope import read_stope_inputs, stope_dataset, stope_path, write_stope_file
from tests.forecast.test_store import add_fitted_scheme, run_exe
from tests.stope.layouts import mine_layout

SEARCH = '''
[search]
interval = [10, 12]
offset = [2, 5]
cutoff = [0.5]
dilution_limit = 0.2
'''


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def write_layout(tmp_path, text, name="mine.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_stope_stores_its_views_replaces_its_rows_and_writes_netcdf_and_figures(engine, db_url, tmp_path):
    add_fitted_scheme(engine, tmp_path)
    layout = write_layout(tmp_path, mine_layout(count=2, resolution=16, extra='ore_grade = 1.2\nwaste_grade = 0.1')
                          + SEARCH)
    out = tmp_path / "out"
    for _ in range(2):  # the second run replaces the first's rows
        code, stdout, stderr = run("stope", "--scheme", "D55-W40", "--layout", layout, "--db", db_url, "--out", out,
                                   "--samples", 4, "--search")
        assert code == 0, stderr
    assert "sublevel 2:" in stdout and "search of 4 layouts" in stdout
    with engine.connect() as c:
        levels = c.execute(text("SELECT * FROM stope_level ORDER BY sublevel")).mappings().all()
        summary = c.execute(text("SELECT * FROM stope_summary")).mappings().all()
        tried = c.execute(text("SELECT * FROM stope_search")).mappings().all()
    assert [r["sublevel"] for r in levels] == [1, 2] and len(summary) == 1 and len(tried) == 4
    s = summary[0]
    assert s["scheme"] == "D55-W40" and s["layout"] == "mine" and s["length_unit"] == "m" and s["scale"] == 25
    assert len(s["layout_sha256"]) == 64 and bool(s["searched"]) and s["status"] in ("ok", "suspect")
    assert 0 <= s["dilution"] <= 1 and 0 <= s["recovery"] <= 1 and s["metal_recovery"] is not None
    assert s["recovery_p05"] <= s["recovery"] + 0.05 and s["recovery_p95"] >= s["recovery"] - 0.05
    assert levels[-1]["recovery_cum"] == pytest.approx(s["recovery"])
    assert sum(bool(r["best"]) for r in tried) == 1 and any(bool(r["pareto"]) for r in tried)
    best = next(r for r in tried if r["best"])
    assert s["sublevel_interval"] == best["sublevel_interval"] and levels[0]["drift_offset"] == best["drift_offset"]
    path = stope_path(out, "D55-W40", "mine")
    assert path.is_file() and (out / "stope" / "stope_D55-W40_mine_sections.png").is_file()
    assert (out / "stope" / "stope_D55-W40_mine_front.png").is_file()
    with xr.open_dataset(path) as ds:
        assert ds.attrs["scheme"] == "D55-W40" and ds.sizes["sublevel"] == 2
        np.testing.assert_allclose(ds["recovery_cum"].values[-1], s["recovery"])


def test_the_netcdf_round_trips(sqlite_engine, tmp_path):
    add_fitted_scheme(sqlite_engine, tmp_path)
    with Session(sqlite_engine) as session:
        inputs = read_stope_inputs(session, "D55-W40")
    res = compute(inputs, parse_layout(mine_layout(count=2, resolution=12), "mine"), do_search=False, samples=3,
                  seed=1)
    ds = stope_dataset(inputs, res)
    path = write_stope_file(ds, stope_path(tmp_path, "D55-W40", "mine"))
    with xr.open_dataset(path) as back:
        xr.testing.assert_identical(back.load(), ds)
    assert ds["ore"].dtype == np.int8
    np.testing.assert_allclose(ds["drawn_by"].sum("sublevel") + ds["mass_left"], ds["mass"], rtol=1e-9, atol=1e-15)


def test_a_bad_layout_file_is_one_line_and_exit_2(sqlite_engine, tmp_path):
    """The installed ``drawlab``, error boundary included: one line on stderr, exit 2."""
    url = str(sqlite_engine.url)
    bad = write_layout(tmp_path, mine_layout().replace("count = 4", "count = 0"), "bad.toml")
    code, stdout, stderr = run_exe("stope", "--scheme", "D55-W40", "--layout", bad, "--db", url, "--out", tmp_path)
    assert code == 2 and stderr.count("\n") == 1
    assert stderr.startswith(f"error: {bad}: sublevels.count: must be >= 1")
    code, _, stderr = run_exe("stope", "--scheme", "D55-W40", "--layout", tmp_path / "none.toml", "--db", url)
    assert code == 2 and "is not a file" in stderr and stderr.count("\n") == 1
    good = write_layout(tmp_path, mine_layout(count=1, resolution=12))
    for args, says in ((("--samples", -1), "--samples"), (("--out", tmp_path), "no scheme D55-W40")):
        result = CliRunner().invoke(app, ["stope", "--scheme", "D55-W40", "--layout", str(good), "--db", url,
                                          *map(str, args)])
        assert isinstance(result.exception, UserError) and says in str(result.exception)


def test_migration_0010_adds_and_removes_the_stope_tables_and_views(engine):
    names = lambda: (set(inspect(engine).get_table_names()), set(inspect(engine).get_view_names()))  # noqa: E731
    tables, views = names()
    assert {"stope_result", "stope_level_row", "stope_candidate"} <= tables
    assert {"stope_level", "stope_summary", "stope_search"} <= views
    downgrade_to(engine, "0009")
    tables, views = names()
    assert not {"stope_result", "stope_level_row", "stope_candidate"} & tables and not {"stope_level"} & views
    upgrade_to_head(engine)
    assert {"stope_summary"} <= names()[1]
