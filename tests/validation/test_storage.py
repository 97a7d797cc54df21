"""The held-out check stored by the analysis: views scheme_validation and marker_residual (both backends)."""

import pytest
from sqlalchemy import text

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes
from pipeline.store.analysis import analyse_database
from pipeline.store.db import current_revision, downgrade_to, upgrade_to_head
from pipeline.store.ingest import ingest_paths

VALIDATION_COLUMNS = ["dip_deg", "ore_width_m", "scheme", "model", "n_folds", "n_markers", "heldout_coverage_90",
                      "heldout_log_score", "ks_statistic", "ks_p_value", "status", "message"]
RESIDUAL_COLUMNS = ["dip_deg", "ore_width_m", "scheme", "test_id", "repetition", "marker_id", "x0_m", "z0_m", "step",
                    "pit", "residual", "heldout_pit", "heldout_residual"]


def quiet(_):
    pass


def rows(engine, sql):
    with engine.connect() as c:
        return [dict(r._mapping) for r in c.execute(text(sql))]


@pytest.fixture
def analysed(engine, tmp_path):
    simulate_batch(tmp_path / "two", [table1_schemes()[0]], repetitions=2, seed=5)
    simulate_batch(tmp_path / "one", [table1_schemes()[3]], repetitions=1, seed=6)
    ingest_paths(engine, [tmp_path / "two", tmp_path / "one"], echo=quiet, echo_err=quiet)
    assert [o.status for o in analyse_database(engine, echo=quiet, laws=("two_zone", "one_zone"))] == ["ran", "ran"]
    return engine


def test_views_hold_the_check_and_every_markers_residual(analysed):
    view = {r["scheme"]: r for r in rows(analysed, "SELECT * FROM scheme_validation")}
    assert list(next(iter(view.values()))) == VALIDATION_COLUMNS
    two, one = view["D55-W40"], view["D55-W16"]
    assert two["model"] == "two_zone" and two["status"] in ("ok", "suspect") and two["n_folds"] == 2
    assert 0.8 <= two["heldout_coverage_90"] <= 1.0 and 0 <= two["ks_p_value"] <= 1
    assert one["status"] == "failed" and one["n_folds"] == 0 and one["heldout_coverage_90"] is None
    res = rows(analysed, "SELECT * FROM marker_residual ORDER BY scheme, test_id, marker_id")
    assert list(res[0]) == RESIDUAL_COLUMNS
    markers = rows(analysed, "SELECT COUNT(*) AS n FROM marker")[0]["n"]
    assert len(res) == markers  # one row per marker, drawn or not
    assert all(r["x0_m"] is not None and 0 < r["pit"] < 1 and r["residual"] is not None for r in res)
    assert all((r["heldout_pit"] is None) == (r["scheme"] == "D55-W16") for r in res)
    assert {r["step"] is None for r in res} == {True, False}
    laws = rows(analysed, "SELECT DISTINCT model FROM model_comparison")
    assert sorted(r["model"] for r in laws) == ["one_zone", "two_zone"]  # --models restricted them


def test_a_rerun_gives_identical_pits_and_replaces_the_rows(analysed):
    before = rows(analysed, "SELECT scheme, test_id, marker_id, pit, heldout_pit FROM marker_residual "
                            "ORDER BY scheme, test_id, marker_id")
    checks = rows(analysed, "SELECT COUNT(*) AS n FROM heldout_check")[0]["n"]
    skipped = analyse_database(analysed, echo=quiet, laws=("two_zone", "one_zone"))
    assert [o.status for o in skipped] == ["skipped", "skipped"]
    other = analyse_database(analysed, echo=quiet)  # all the laws now: the inputs key changed
    assert [o.status for o in other] == ["ran", "ran"]
    after = rows(analysed, "SELECT scheme, test_id, marker_id, pit, heldout_pit FROM marker_residual "
                           "ORDER BY scheme, test_id, marker_id")
    assert after == before  # seeded from the tests' contents
    assert rows(analysed, "SELECT COUNT(*) AS n FROM heldout_check")[0]["n"] == checks


def test_migration_0005_downgrades_and_upgrades_again(analysed):
    downgrade_to(analysed, "0004")
    assert current_revision(analysed) == "0004"
    with analysed.connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM model_comparison")).scalar() > 0
    upgrade_to_head(analysed)
    assert rows(analysed, "SELECT COUNT(*) AS n FROM scheme_validation")[0]["n"] == 0
