"""Stress: fits on degenerate data never raise, always say what happened, and never let a
NaN or inf reach the database; ``pipeline.model.theory`` properties over the stress box that
tests/theory/test_stress.py does not cover.

Lengths of the fits are in dm (the default fit unit), marker files in mm; ln discharge in
ln dm**2. Schemes are Table 1's 55 degree / 32 cm one (z_L 2.2 dm) unless said otherwise.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import text

from pipeline.labfiles.simulated import write_test
from pipeline.model.fits import FLOW_PARAMETERS, METHODS, FitResult, MarkerObservations, fit_scheme
from pipeline.model.fits.result import PLAUSIBLE, STATUSES
from pipeline.model.synthetic import Layout, SchemeSpec, simulate_test, simulated_observations, table1_schemes
from pipeline.model.theory import (
    apex,
    drawn_funnel,
    iez_outline,
    level_coefficients,
    log_apex_discharge,
    log_density,
    log_discharge,
    trace_slope,
    velocity,
)
from pipeline.model.theory.discharge import combine
from pipeline.model.theory.sensitivity import log_discharge_gradient
from pipeline.store.analysis import analyse_database
from pipeline.store.ingest import ingest_paths
from tests.theory.strategies import params, stress_point

SPEC = table1_schemes()[1]  # 55 / 32, z_L 2.2 dm
Z_L = SPEC.params.z_l
SLOW = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def quiet(_message):
    pass


@pytest.fixture(scope="module")
def one_rep() -> MarkerObservations:
    """One simulated repetition (732 markers on 12 levels, 50 mm apart)."""
    return simulated_observations(SPEC, Layout(), [21])


def edited(obs: MarkerObservations, **changes) -> MarkerObservations:
    return dataclasses.replace(obs, **changes)


def degenerate(obs: MarkerObservations, case: str) -> MarkerObservations:
    """The degenerate variants of ``obs`` named in issue 8."""
    n = obs.x.size
    if case == "one level":
        return obs.subset(np.isclose(obs.z, 1.5))
    if case == "nothing drawn":
        return edited(obs, ln_lo=np.full(n, 4.0), ln_hi=np.full(n, np.inf))
    if case == "everything drawn":  # undrawn markers come out in one last, large step
        last = np.where(obs.drawn, obs.ln_hi, obs.ln_lo + math.log(3.0))
        return edited(obs, ln_hi=last)
    if case == "one repetition":
        return obs
    if case == "wild outliers":  # five drawn markers off by e**+-12 (a mislabelled marker, a typo)
        idx = np.flatnonzero(obs.drawn)[:: max(1, obs.drawn.sum() // 5)][:5]
        shift = np.zeros(n)
        shift[idx] = np.array([12.0, -12.0, 12.0, -12.0, 12.0])[: idx.size]
        return edited(obs, ln_lo=obs.ln_lo + shift, ln_hi=obs.ln_hi + shift)
    if case == "all in zone A":
        return obs.subset(obs.z <= Z_L)
    if case == "only above z_L":
        return obs.subset(obs.z > Z_L)
    if case == "duplicated markers":
        return MarkerObservations(*(np.r_[v, v] for v in (obs.x, obs.z, obs.ln_lo, obs.ln_hi, obs.test_index)),
                                  obs.dip_deg, obs.unit)
    raise AssertionError(case)


CASES = ["one level", "nothing drawn", "everything drawn", "one repetition", "wild outliers", "all in zone A",
         "only above z_L", "duplicated markers"]


def check_result(res, obs: MarkerObservations, method: str) -> None:
    """A FitResult with a known status, a message unless ok, consistent counts; estimates finite or NaN."""
    assert isinstance(res, FitResult)
    assert res.method == method and res.status in STATUSES
    assert isinstance(res.message, str) and (res.ok or res.message.strip())
    assert res.ok == (res.usable and not res.checks_failed)
    assert res.n_markers == obs.x.size and res.n_drawn == int(obs.drawn.sum())
    assert res.z_l_source in ("given", "estimated")
    if res.usable:
        for name in (*FLOW_PARAMETERS, "sigma"):
            value = res.estimate[name]
            assert math.isfinite(value) and value > 0, (name, value)
        assert math.isfinite(res.objective) and math.isfinite(res.z_l)
        res.params()  # a valid TwoZoneParams
    else:
        with pytest.raises(ValueError):
            res.params()


def fit_quietly(obs, method, z_l):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fit_scheme(obs, method, z_l)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("method", METHODS)
def test_degenerate_data_give_a_result_with_status_and_message(one_rep, case, method):
    obs = degenerate(one_rep, case)
    res = fit_quietly(obs, method, Z_L)
    check_result(res, obs, method)
    if case in ("one level", "nothing drawn", "all in zone A", "only above z_L"):
        assert res.status == "failed" and "too few drawn markers" in res.message
    if case in ("one repetition", "duplicated markers", "everything drawn"):
        assert res.usable, res.message


@pytest.mark.parametrize("case", ["one level", "nothing drawn", "only above z_L", "wild outliers"])
def test_degenerate_data_with_z_l_estimated(one_rep, case):
    obs = degenerate(one_rep, case)
    res = fit_quietly(obs, "censored", None)
    check_result(res, obs, "censored")
    assert res.z_l_source == "estimated"


@pytest.mark.parametrize("case,z_l", [("wild outliers", Z_L), ("one level", None)])
def test_a_failed_fit_carries_nan_estimates(one_rep, case, z_l):
    """fits/result.py: a failed fit has NaN estimates (stored as NULL), whatever made it fail."""
    res = fit_quietly(degenerate(one_rep, case), "censored", z_l)
    assert res.status == "failed", res.message
    assert all(math.isnan(v) for v in res.estimate.values()), f"failed fit with estimates {res.estimate}"


@pytest.mark.parametrize("method", METHODS)
def test_duplicating_every_marker_leaves_the_estimates(one_rep, method):
    """Each marker twice: the same likelihood surface (doubled), so the same optimum."""
    once = fit_quietly(one_rep, method, Z_L)
    twice = fit_quietly(degenerate(one_rep, "duplicated markers"), method, Z_L)
    assert once.usable and twice.usable
    for name in FLOW_PARAMETERS:
        assert twice.estimate[name] == pytest.approx(once.estimate[name], rel=2e-3), name


@pytest.mark.filterwarnings("ignore::hypothesis.errors.HypothesisWarning")  # the fixture's long repr
@settings(SLOW, max_examples=25)
@given(data=st.data())
def test_random_degenerations_never_raise(one_rep, data):
    """Random level subsets, censoring, outliers, duplicates and z_L: a result every time."""
    obs = one_rep
    levels = np.unique(obs.z)
    keep = data.draw(st.sets(st.sampled_from(list(levels)), min_size=1), label="levels")
    obs = obs.subset(np.isin(obs.z, sorted(keep)))
    n = obs.x.size
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    mode = data.draw(st.sampled_from(["as is", "none drawn", "all drawn", "random undrawn"]), label="mode")
    if mode == "none drawn":
        obs = edited(obs, ln_hi=np.full(n, np.inf))
    elif mode == "all drawn":
        obs = edited(obs, ln_hi=np.where(obs.drawn, obs.ln_hi, obs.ln_lo + 1.0))
    elif mode == "random undrawn":
        gone = rng.random(n) < data.draw(st.floats(0.0, 1.0), label="share undrawn")
        obs = edited(obs, ln_hi=np.where(gone, np.inf, obs.ln_hi))
    n_out = data.draw(st.integers(0, min(5, n)), label="outliers")
    if n_out:
        idx = rng.choice(n, n_out, replace=False)
        shift = np.zeros(n)
        shift[idx] = rng.choice([-1.0, 1.0], n_out) * rng.uniform(5.0, 40.0, n_out)
        obs = edited(obs, ln_lo=obs.ln_lo + shift, ln_hi=obs.ln_hi + shift)
    if data.draw(st.booleans(), label="duplicate"):
        obs = degenerate(obs, "duplicated markers")
    z_l = data.draw(st.sampled_from([Z_L, 0.01, 100.0, float(np.median(obs.z))]), label="z_l")
    for method in METHODS:
        check_result(fit_quietly(obs, method, z_l), obs, method)


# --- the same cases through ingest and analysis, into a real SQLite database ---------------


def _edit_test(test, keep=None, steps=None, duplicate=False):
    keep = np.ones(test.x0_mm.size, bool) if keep is None else keep
    ids = [m for m, k in zip(test.marker_id, keep) if k]
    x, z, s = test.x0_mm[keep], test.z0_mm[keep], (test.step if steps is None else steps)[keep]
    if duplicate:  # the same positions again, under new ids
        ids, x, z, s = ids + [f"{m}-bis" for m in ids], np.r_[x, x], np.r_[z, z], np.r_[s, s]
    return dataclasses.replace(test, marker_id=ids, x0_mm=x, z0_mm=z, step=s)


def _case_test(case: str, index: int, record_z_l: bool):
    """One test folder's content for ``case``, as its own scheme (ore width 100 + index mm)."""
    spec = SchemeSpec(SPEC.dip_deg, 100.0 + 10 * index, SPEC.params, record_z_demarcation=record_z_l)
    test = simulate_test(spec, 1, Layout(), np.random.default_rng(100 + index))
    z_l_mm = Z_L * 100.0
    last = test.mass_kg.size
    if case == "one level":
        return _edit_test(test, keep=test.z0_mm == 150.0)
    if case == "nothing drawn":
        return _edit_test(test, steps=np.zeros_like(test.step))
    if case == "everything drawn":
        return _edit_test(test, steps=np.where(test.step > 0, test.step, last))
    if case == "wild outliers":  # far-off markers drawn in step 1, axis markers never drawn
        steps = test.step.copy()
        far = np.flatnonzero(test.step == 0)[:3]
        near = np.flatnonzero(test.step > 0)[:3]
        steps[far], steps[near] = 1, 0
        return _edit_test(test, steps=steps)
    if case == "all in zone A":
        return _edit_test(test, keep=test.z0_mm <= z_l_mm)
    if case == "only above z_L":
        return _edit_test(test, keep=test.z0_mm > z_l_mm)
    if case == "duplicated markers":
        return _edit_test(test, duplicate=True)
    return test  # one repetition


def _numeric_problems(engine, view: str) -> list:
    with engine.connect() as c:
        rows = [dict(r._mapping) for r in c.execute(text(f"SELECT * FROM {view}"))]
    return rows, [(view, k, v) for r in rows for k, v in r.items() if isinstance(v, float) and not math.isfinite(v)]


def test_degenerate_tests_through_ingest_and_analysis_store_no_nan_or_inf(sqlite_engine, tmp_path):
    cases = [(c, True) for c in CASES] + [("one level", False), ("nothing drawn", False), ("wild outliers", False)]
    for i, (case, record) in enumerate(cases):
        test = _case_test(case, i, record)
        write_test(tmp_path / "batch" / test.meta["test_id"], test)
    stored = ingest_paths(sqlite_engine, [tmp_path / "batch"], echo=quiet, echo_err=quiet)
    assert [o.status for o in stored] == ["stored"] * len(cases)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        outcomes = analyse_database(sqlite_engine, echo=quiet)
    assert len(outcomes) == len(cases)
    assert all(o.status == "ran" for o in outcomes), [(o.label, o.reason) for o in outcomes if o.status != "ran"]
    fits, bad = _numeric_problems(sqlite_engine, "scheme_fit_all")
    points, bad_points = _numeric_problems(sqlite_engine, "iez_point")
    _, bad_agreement = _numeric_problems(sqlite_engine, "iez_agreement")
    assert not bad + bad_points + bad_agreement
    assert len(fits) == len(cases) * len(METHODS) * 2  # pooled + the one repetition, per method
    assert all(r["status"] in STATUSES and (r["status"] == "ok" or r["message"]) for r in fits)
    usable = [r for r in fits if r["status"] != "failed"]
    assert usable and points  # the sane cases did fit and produce IEZ points
    for r in usable:  # "ok" lies inside the plausible box; at or beyond its edge is "suspect"
        inside = all(PLAUSIBLE[k][0] < r[k] < PLAUSIBLE[k][1] for k in FLOW_PARAMETERS)
        assert inside or (r["status"] == "suspect" and "bounds" in r["failed_checks"]), r
    failed = {(r["ore_width_m"], r["method"]) for r in fits if r["status"] == "failed" and r["test_id"] is None}
    width_of = {case: round(0.1 + 0.01 * i, 6) for i, (case, rec) in enumerate(cases) if rec}
    for case in ("one level", "nothing drawn", "all in zone A", "only above z_L"):
        assert {(width_of[case], m) for m in METHODS} <= failed, case


# --- pipeline.model.theory over the stress box (beyond tests/theory/test_stress.py) ------------------

levels_st = st.lists(st.floats(1e-9, 1e3), min_size=1, max_size=12)
offsets_st = st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=12)


@settings(deadline=None, max_examples=200)
@given(p=params(), z=levels_st, x=offsets_st)
def test_per_level_factors_give_log_discharge_bit_for_bit(p, z, x):
    """The grid route (factors once per level, then combine) is log_discharge exactly."""
    z, x = np.array(z), np.array(x)
    with np.errstate(all="ignore"):
        coeffs = level_coefficients(z[:, None], p)
        grid = combine(coeffs, x[None, :])
        direct = log_discharge(x[None, :], z[:, None], p)
    assert np.array_equal(grid.view(np.int64), direct.view(np.int64))


@settings(deadline=None, max_examples=200)
@given(p=params(), h=st.lists(st.floats(1e-6, 1e3), min_size=2, max_size=10), d=offsets_st)
def test_the_apex_is_the_minimum_of_its_level_and_rises_with_the_draw_height(p, h, d):
    h = np.sort(np.array(h))
    ln_qf = log_apex_discharge(h, p)
    assert np.all(np.isfinite(ln_qf))
    assert np.all(np.diff(ln_qf) >= -1e-12 * np.maximum(1.0, np.abs(ln_qf[1:])))
    x_apex, _ = apex(h, p)
    off = log_discharge(x_apex[:, None] + np.array(d)[None, :], h[:, None], p)
    assert np.all(off >= ln_qf[:, None] - 1e-12 * np.maximum(1.0, np.abs(ln_qf[:, None])))


@settings(deadline=None, max_examples=200)
@given(p=params(), h=st.floats(1e-6, 1e3), r=st.lists(st.floats(1e-3, 1.0), min_size=1, max_size=12),
       grow=st.floats(1.01, 10.0))
def test_outline_solves_its_level_equation_and_higher_draws_contain_lower(p, h, r, grow):
    z = h * np.array(r)
    with np.errstate(all="ignore"):
        left, right = iez_outline(h, z, p)
        c = level_coefficients(z, p)
        target = float(log_apex_discharge(h, p))
        w = np.square(0.5 * (right - left))
        got = np.logaddexp(c.a1 + c.k1 * w, c.a2 + c.k2 * w)
        scale = np.maximum.reduce([np.ones_like(w), np.full_like(w, abs(target)), np.abs(c.a1), c.k1 * w, c.k2 * w])
        ok = np.isfinite(left)
        assert np.all(np.abs(got[ok] - target) <= 1e-9 * scale[ok])
        np.testing.assert_allclose(0.5 * (left + right)[ok], c.u[ok], rtol=1e-12, atol=1e-12 * h)
        big_l, big_r = iez_outline(h * grow, z, p)
    tol = 1e-9 * np.maximum(h, np.abs(right))
    both = ok & np.isfinite(big_l)
    assert np.all(np.isfinite(big_l[ok]))  # a level inside the lower IEZ is inside the higher one
    assert np.all(big_r[both] >= right[both] - tol[both]) and np.all(big_l[both] <= left[both] + tol[both])


@settings(deadline=None, max_examples=200)
@given(p=params(), xz=st.lists(stress_point, min_size=1, max_size=12))
def test_gradient_is_finite_where_ln_q0_is_and_its_mu_is_log_discharge(p, xz):
    x, z = np.array(xz).T
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mu, grad = log_discharge_gradient(x, z, p)
    assert np.array_equal(mu, log_discharge(x, z, p))
    assert grad.shape == (x.size, 5) and np.all(np.isfinite(grad))


@settings(deadline=None, max_examples=200)
@given(p=params(), xz=st.lists(stress_point, min_size=1, max_size=12),
       factor=st.sampled_from([0.1, 10.0, 100.0]))
def test_a_change_of_length_unit_shifts_ln_q0_by_the_area_factor(p, xz, factor):
    x, z = np.array(xz).T
    here = log_discharge(x, z, p)
    there = log_discharge(x * factor, z * factor, p.scaled(factor))
    np.testing.assert_allclose(there, here + 2 * math.log(factor), rtol=1e-11, atol=1e-11)


@settings(deadline=None, max_examples=200)
@given(p=params(), xz=st.lists(stress_point, min_size=1, max_size=12))
def test_density_velocity_and_slope_are_finite_and_material_moves_down(p, xz):
    x, z = np.array(xz).T
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ln_p = log_density(x, z, p)
        slope = trace_slope(x, z, p)
    assert np.all(np.isfinite(ln_p)) and np.all(np.isfinite(slope))
    with np.errstate(under="ignore"):
        v_x, v_z = velocity(x, z, p)
    assert np.all(np.isfinite(v_x)) and np.all(v_z <= 0)  # material only ever moves down


@pytest.mark.parametrize("spec", [table1_schemes()[1], table1_schemes()[4]])
def test_velocity_is_the_drawn_funnels_displacement_per_unit_drawn(spec):
    """drawn_funnel (closed form over a finite draw) and velocity (the local field, q = 1) are
    separate routes: a particle's displacement over a small draw dq [dm**2] is v dq."""
    p = spec.params
    x = np.array([0.0, 0.1, -0.2, 0.3, 0.5, 1.2, -0.8])  # dm; zone A below z_L, zone B above
    z = np.array([0.5, 1.0, 1.5, 2.5, 3.0, 4.0, 5.0])
    dq = 1e-5
    v_x, v_z = velocity(x, z, p)
    fx, fz = drawn_funnel(x, z, dq, p)
    np.testing.assert_allclose((fz - z) / dq, v_z, rtol=1e-4)
    np.testing.assert_allclose((fx - x) / dq, v_x, rtol=1e-4, atol=1e-12)


@settings(deadline=None, max_examples=200)
@given(p=params(), xz=st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(1e-6, 1e3)), min_size=1, max_size=12))
def test_drawing_nothing_moves_nothing(p, xz):
    x, z = np.array(xz).T
    with np.errstate(all="ignore"):
        fx, fz = drawn_funnel(x, z, 0.0, p)
    u = np.where(z > p.z_l, (z - p.z_l) * p.cot_dip, 0.0)
    np.testing.assert_allclose(fz, z, rtol=1e-15)
    assert np.all(np.abs(fx - x) <= 1e-12 * np.maximum.reduce([np.abs(x), u, np.ones_like(x)]))
