"""The comparison stored by the analysis: table law_fit, view model_comparison (both backends)."""

import json
import math

import pytest
from sqlalchemy import text

from pipeline.analysis.comparison import uses_contamination
from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.laws import LAW_NAMES
from pipeline.model.synthetic import table1_schemes
from pipeline.store.analysis import analyse_database
from pipeline.store.db import current_revision, downgrade_to, head_revision, upgrade_to_head
from pipeline.store.ingest import ingest_paths

SCHEMES = [table1_schemes()[0], table1_schemes()[5]]  # 55/40 with z_demarcation, 45/40 without
COLUMNS = ["dip_deg", "ore_width_m", "scheme", "model", "n_parameters", "loglik", "aic", "bic", "delta_aic",
           "akaike_weight", "preferred", "indistinct_from", "lrt_against", "lrt_p_value", "status", "message"]


def quiet(_):
    pass


def rows(engine, sql):
    with engine.connect() as c:
        return [dict(r._mapping) for r in c.execute(text(sql))]


@pytest.fixture
def analysed(engine, tmp_path):
    simulate_batch(tmp_path / "batch", SCHEMES, repetitions=2, seed=5)
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet, echo_err=quiet)
    assert [o.status for o in analyse_database(engine, echo=quiet)] == ["ran", "ran"]
    return engine


def test_every_analysed_scheme_has_every_law_ranked_in_the_view(analysed):
    view = rows(analysed, "SELECT * FROM model_comparison ORDER BY scheme, model")
    assert list(view[0]) == COLUMNS
    assert sorted({r["scheme"] for r in view}) == ["D45-W40", "D55-W40"]
    p = 2 if uses_contamination() else 0
    for scheme in ("D45-W40", "D55-W40"):
        mine = {r["model"]: r for r in view if r["scheme"] == scheme}
        assert sorted(mine) == sorted(LAW_NAMES)
        assert [m for m, r in mine.items() if r["preferred"]] == ["two_zone"]  # the data are two-zone
        assert mine["two_zone"]["delta_aic"] == 0.0 and mine["one_zone"]["delta_aic"] > 10
        assert mine["kinematic"]["lrt_against"] == "one_zone" and 0 <= mine["kinematic"]["lrt_p_value"] <= 1
        # two_zone nests one_zone only with z_L estimated (45°); with z_L given (55°) no LRT is made
        assert mine["one_zone"]["lrt_against"] == ("two_zone" if scheme == "D45-W40" else None)
        assert mine["ellipse"]["lrt_against"] is None
        assert math.isclose(sum(r["akaike_weight"] for r in mine.values()), 1.0, rel_tol=1e-9)
        assert mine["ellipse"]["n_parameters"] == 2 + p
    # z_L estimated for the 45 degree scheme: one parameter more for two_zone
    n = {r["scheme"]: r["n_parameters"] for r in view if r["model"] == "two_zone"}
    assert n == {"D55-W40": 6 + p, "D45-W40": 7 + p}


def test_stored_parameters_are_json_with_standard_errors_and_the_default_fit_matches(analysed):
    law = rows(analysed, "SELECT lf.parameters, lf.loglik, lf.length_unit, s.label FROM law_fit lf "
                         "JOIN scheme s ON s.id = lf.scheme_id WHERE lf.model = 'two_zone'")
    fits = {r["scheme"]: r for r in rows(analysed, "SELECT * FROM scheme_fit")}
    for r in law:
        params = json.loads(r["parameters"])
        assert r["length_unit"] == "dm"
        assert params["alpha"]["estimate"] == pytest.approx(fits[r["label"]]["alpha"], rel=1e-12)
        assert params["alpha"]["se"] > 0
    one = json.loads(rows(analysed, "SELECT parameters FROM law_fit WHERE model = 'one_zone'")[0]["parameters"])
    assert set(one) >= {"alpha", "beta", "sigma"} and one["beta"]["se"] > 0


def test_reanalysis_replaces_and_deleting_a_scheme_cascades(analysed):
    analyse_database(analysed, echo=quiet, force=True)
    assert rows(analysed, "SELECT COUNT(*) AS n FROM law_fit")[0]["n"] == 2 * len(LAW_NAMES)
    with analysed.begin() as c:  # a scheme goes with its tests; its law fits go with it (CASCADE)
        c.execute(text("DELETE FROM test WHERE scheme_id = (SELECT id FROM scheme WHERE label = 'D55-W40')"))
        c.execute(text("DELETE FROM scheme WHERE label = 'D55-W40'"))
    assert {r["scheme"] for r in rows(analysed, "SELECT scheme FROM model_comparison")} == {"D45-W40"}


def test_migration_0004_downgrades_and_upgrades_again(analysed):
    downgrade_to(analysed, "0003")
    assert current_revision(analysed) == "0003"
    with analysed.connect() as c:
        names = set(c.dialect.get_view_names(c)) | set(c.dialect.get_table_names(c))
    assert "law_fit" not in names and "model_comparison" not in names
    upgrade_to_head(analysed)
    assert current_revision(analysed) == head_revision()
    assert rows(analysed, "SELECT COUNT(*) AS n FROM model_comparison")[0]["n"] == 0
