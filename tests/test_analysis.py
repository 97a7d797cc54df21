"""The analysis on a real SQLite database: fits stored, incremental, replace, views."""

import math
import shutil

import numpy as np
import pytest
from sqlalchemy import text
from sqlalchemy.orm import Session

from pipeline.labfiles.simulated import simulate_batch, write_test
from pipeline.model.fits import DEFAULT_METHOD, METHODS, MarkerObservations, fit_scheme
from pipeline.model.synthetic import Layout, simulate_test, simulated_observations, table1_schemes
from pipeline.run.plan import scheme_fit_rows
from pipeline.store.analysis import analyse_database
from pipeline.store.ingest import ingest_paths

SCHEMES = [table1_schemes()[0], table1_schemes()[5]]  # 55/40 with z_demarcation, 45/40 without


def quiet(_):
    pass


@pytest.fixture
def batch(tmp_path):
    simulate_batch(tmp_path / "batch", SCHEMES, repetitions=2, seed=5)
    return tmp_path / "batch"


def rows(engine, sql):
    with engine.connect() as c:
        return [dict(r._mapping) for r in c.execute(text(sql))]


def test_analysis_stores_fits_iez_and_agreement_then_skips_unchanged(engine, batch):
    ingest_paths(engine, [batch], echo=quiet, echo_err=quiet)
    first = analyse_database(engine, echo=quiet)
    assert [o.status for o in first] == ["ran", "ran"]
    with Session(engine) as session:
        fits = scheme_fit_rows(session)
    assert len(fits) == 2
    truth = {(s.dip_deg, s.ore_width_mm / 1000): s.params for s in SCHEMES}
    for row in fits:
        p = truth[(row["dip_deg"], row["ore_width_m"])]
        assert row["method"] == DEFAULT_METHOD and row["status"] == "ok" and row["length_unit"] == "dm"
        assert row["failed_checks"] is None
        assert row["f"] == pytest.approx(p.f, rel=0.06) and row["alpha"] == pytest.approx(p.alpha, rel=0.05)
        assert row["alpha_ci_low"] < row["alpha"] < row["alpha_ci_high"]
        assert row["n_tests"] == 2
    sources = {(r["dip_deg"], r["z_l_source"]) for r in fits}
    assert sources == {(55.0, "given"), (45.0, "estimated")}
    all_fits = rows(engine, "SELECT * FROM scheme_fit_all")
    assert len(all_fits) == 2 * len(METHODS) * (1 + 2)  # schemes x methods x (pooled + repetitions)
    for r in all_fits:  # contamination estimates belong to the robust fit only
        assert (r["p_lost"] is not None) == (r["method"] == "robust" and r["status"] != "failed"), r
    assert {r["repetition"] for r in all_fits} == {None, 1, 2}
    points = rows(engine, "SELECT source, COUNT(*) AS n FROM iez_point GROUP BY source")
    assert {p["source"] for p in points} == {"experimental", "theoretical"}
    agree = rows(engine, "SELECT * FROM iez_agreement WHERE method = 'censored' AND n_levels >= 3")
    assert agree and all(a["overlap"] > 0.8 for a in agree)
    # nothing changed: nothing recomputed, results kept
    second = analyse_database(engine, echo=quiet)
    assert [o.status for o in second] == ["skipped", "skipped"]
    assert rows(engine, "SELECT COUNT(*) AS n FROM fit_result")[0]["n"] == 2 * len(METHODS) * 3


def test_no_nan_reaches_the_database(engine, batch):
    ingest_paths(engine, [batch], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    for r in rows(engine, "SELECT * FROM scheme_fit_all") + rows(engine, "SELECT * FROM iez_point"):
        for key, value in r.items():
            assert not (isinstance(value, float) and math.isnan(value)), key


def test_replacing_a_test_reanalyses_only_its_scheme(engine, batch, tmp_path):
    ingest_paths(engine, [batch], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    changed = tmp_path / "changed" / "D55-W40-R1"
    shutil.copytree(batch / "D55-W40-R1", changed)
    with open(changed / "test.toml", "a") as fh:
        fh.write('drawpoint_width = 120.0\n')
    ingest_paths(engine, [changed], replace=True, echo=quiet, echo_err=quiet)
    assert rows(engine, "SELECT stale FROM scheme_fit WHERE dip_deg = 55")[0]["stale"]
    outcomes = {o.label: o.status for o in analyse_database(engine, echo=quiet)}
    assert outcomes == {"D55-W40": "ran", "D45-W40": "skipped"}
    assert not rows(engine, "SELECT stale FROM scheme_fit WHERE dip_deg = 55")[0]["stale"]


def test_a_scheme_whose_fits_fail_is_stored_with_status_and_message(engine, tmp_path):
    # one test drawn so little that nothing above z_L was drawn: zone B cannot be fitted
    layout = Layout(final_height_mm=150.0)
    test = simulate_test(SCHEMES[0], 1, layout, np.random.default_rng(0))
    write_test(tmp_path / "few" / test.meta["test_id"], test)
    ingest_paths(engine, [tmp_path / "few"], echo=quiet, echo_err=quiet)
    outcome = analyse_database(engine, echo=quiet)[0]
    assert outcome.status == "ran"
    fit = rows(engine, "SELECT * FROM scheme_fit")[0]
    assert fit["status"] == "failed" and "too few drawn markers" in fit["message"]
    assert fit["alpha"] is None and fit["f"] is None


def test_fit_unit_changes_only_how_lengths_are_stated():
    spec = SCHEMES[0]
    obs_dm = simulated_observations(spec, Layout(), [1, 2, 3], unit="dm")
    obs_cm = simulated_observations(spec, Layout(), [1, 2, 3], unit="cm")
    dm = fit_scheme(obs_dm, "censored", spec.params.z_l)
    cm = fit_scheme(obs_cm, "censored", spec.params.z_l * 10)
    assert cm.estimate["alpha"] == pytest.approx(dm.estimate["alpha"], rel=1e-4)
    assert cm.estimate["f"] == pytest.approx(dm.estimate["f"], rel=1e-4)
    assert cm.estimate["beta"] == pytest.approx(dm.estimate["beta"] * 10 ** (2 - dm.estimate["alpha"]), rel=1e-3)
    assert isinstance(obs_cm, MarkerObservations) and obs_cm.unit == "cm"


def test_lost_and_misread_markers_are_stored_per_marker_with_the_robust_fit(engine, tmp_path):
    spec = SCHEMES[0]
    for rep in (1, 2, 3):
        test = simulate_test(spec, rep, Layout(), np.random.default_rng(40 + rep))
        drawn = np.flatnonzero(test.step > 0)
        rng = np.random.default_rng(rep)
        lost = rng.choice(drawn, size=len(drawn) // 20, replace=False)
        test.step[lost] = 0  # lost in sorting
        if rep == 1:
            late = drawn[np.argmax(test.step[drawn])]
            test.step[late] = 1  # a label misread as step 1
        write_test(tmp_path / "dirty" / test.meta["test_id"], test)
    ingest_paths(engine, [tmp_path / "dirty"], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    fit = rows(engine, "SELECT * FROM scheme_fit_all WHERE method = 'robust' AND test_id IS NULL")[0]
    assert fit["status"] == "ok", fit["message"]
    assert fit["p_lost_ci_low"] < fit["p_lost"] < fit["p_lost_ci_high"] and fit["p_lost_se"] > 0
    assert fit["p_lost"] == pytest.approx(0.05, abs=0.02)
    suspects = rows(engine, "SELECT s.*, t.test_id FROM suspect_marker_row s JOIN test t ON t.id = s.test_pk")
    kinds = {r["kind"] for r in suspects}
    assert kinds == {"lost", "misread"}
    misread = [r for r in suspects if r["kind"] == "misread"]
    assert any(r["test_id"].endswith("R1") and r["recorded_step"] == 1 and r["expected_step_low"] > 5
               for r in misread)
    assert all(r["recorded_step"] is None for r in suspects if r["kind"] == "lost")
    assert all(0.5 <= r["probability"] <= 1 for r in suspects)
    if DEFAULT_METHOD == "robust":
        view = rows(engine, "SELECT * FROM suspect_marker")
        assert len(view) == len(suspects) and {"x0_m", "z0_m", "scheme", "method"} <= set(view[0])


def test_a_wall_the_model_cannot_follow_is_named_and_its_markers_are_misfit_not_record_errors(engine, tmp_path):
    """A footwall 0.3 dm right of the drawpoint keeps every marker beyond it in the model:
    the symmetric two-zone law cannot follow, and the analysis must say so."""
    spec = SCHEMES[0]
    cot = spec.params.cot_dip
    for rep in (1, 2, 3):
        test = simulate_test(spec, rep, Layout(), np.random.default_rng(60 + rep))
        beyond = test.x0_mm / 100 > 0.3 + test.z0_mm / 100 * cot
        test.step = np.where(beyond, 0, test.step)  # held by the wall: never drawn
        test.meta["footwall_x0"] = 30.0  # mm, where the wall crosses the drawpoint's level
        write_test(tmp_path / "walled" / test.meta["test_id"], test)
    ingest_paths(engine, [tmp_path / "walled"], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    fit = rows(engine, "SELECT * FROM scheme_fit")[0]
    checks = set((fit["failed_checks"] or "").split(","))
    assert fit["status"] == "suspect" and {"residuals", "walls"} <= checks, fit["message"]
    assert "residuals: " in fit["message"] and fit["beyond_wall_share"] > 0.05
    per_height = rows(engine, "SELECT beyond_wall_share FROM iez_agreement WHERE method = 'robust'")
    assert per_height and all(r["beyond_wall_share"] is not None for r in per_height)
    kinds = [r["kind"] for r in rows(engine, "SELECT kind FROM suspect_marker WHERE is_default")]
    assert kinds.count("misfit") >= 0.8 * len(kinds) > 0  # the wall's markers are the model's misfit


def test_clean_data_from_the_two_zone_law_pass_every_check(engine, batch):
    ingest_paths(engine, [batch], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    for fit in rows(engine, "SELECT * FROM scheme_fit"):
        assert fit["status"] == "ok", (fit["scheme"], fit["message"])
        assert fit["beyond_wall_share"] is None  # the tests do not say where the walls are
    assert not rows(engine, "SELECT * FROM suspect_marker WHERE kind = 'misfit'")


def test_a_scheme_whose_tests_differ_from_its_fits_is_stale(engine, batch, tmp_path):
    """A test ingested into an analysed scheme (3 tests, the fit used 2) makes it stale, in
    the views and in ``drawlab schemes``; so does a test gone; the next analysis settles it."""
    from pipeline.publish.catalog import list_schemes

    ingest_paths(engine, [batch], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    simulate_batch(tmp_path / "more", SCHEMES[:1], repetitions=3, seed=5)
    ingest_paths(engine, [tmp_path / "more" / "D55-W40-R3"], echo=quiet, echo_err=quiet)

    def stale():
        with Session(engine) as session:
            shown = {r["scheme"]: r["stale"] for r in list_schemes(session).as_dicts()}
        views = {r["scheme"]: bool(r["stale"]) for r in rows(engine, "SELECT scheme, stale FROM scheme_fit")}
        assert shown == views
        return views

    assert rows(engine, "SELECT n_tests FROM scheme_fit WHERE scheme = 'D55-W40'")[0]["n_tests"] == 2
    assert stale() == {"D55-W40": True, "D45-W40": False}
    assert all(r["stale"] for r in rows(engine, "SELECT stale FROM scheme_fit_all WHERE scheme = 'D55-W40'"))
    assert {o.label: o.status for o in analyse_database(engine, echo=quiet)} == {"D55-W40": "ran",
                                                                                 "D45-W40": "skipped"}
    assert stale() == {"D55-W40": False, "D45-W40": False}
    with engine.begin() as c:  # a test taken out of the database: the fit used it
        c.execute(text("DELETE FROM test WHERE test_id = 'D55-W40-R3'"))
    assert stale() == {"D55-W40": True, "D45-W40": False}
