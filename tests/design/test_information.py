"""Expected information of the default fit: its structure, an independent score-by-score
reference, and agreement with the spread of fits to simulated data on the same layout."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.design.information import ModelPoint, TestPlan, information, marker_information, predict
from pipeline.model.fits import fit_scheme
from pipeline.model.stats.contaminated import contaminated_loglik
from pipeline.model.synthetic import Layout, pool_tests, simulate_test, table1_schemes
from pipeline.model.theory import log_discharge

SPEC = table1_schemes()[0]  # 55/40, lengths in dm
LAYOUT = Layout(step_mass_cv=0.0)  # equal steps: the design's own draw
PER_KG_DM2 = 1.0 / (LAYOUT.bulk_density_kg_m3 * LAYOUT.model_thickness_mm * 1e-3) * 100.0  # dm**2 per kg


def sample_plan(repetitions=1, seed=1):
    test = simulate_test(SPEC, 1, LAYOUT, np.random.default_rng(seed))
    return TestPlan(test.x0_mm / 100, test.z0_mm / 100, np.log(np.cumsum(test.mass_kg) * PER_KG_DM2), repetitions)


def point(p_m=0.0, p_l=0.0, sigma=0.12):
    return ModelPoint(SPEC.params, sigma, p_m, p_l)


def reference_information(x, z, ln_cum, pt: ModelPoint) -> np.ndarray:
    """Sum over markers and outcomes of p_k s_k s_k^T, with each outcome's score from the
    fit's own likelihood code (stats.contaminated, analytic in mu) and d mu / d ln theta by
    central differences of ln Q0."""
    names = pt.names
    k = ln_cum.size
    lo = np.concatenate([[-np.inf], ln_cum])  # outcome j < k: step j + 1; j = k: undrawn
    hi = np.concatenate([ln_cum, [np.inf]])
    theta = np.array([getattr(pt.params, n) for n in ("alpha", "beta", "alpha1", "beta1", "f")])
    dmu = np.zeros((x.size, 5))
    for j in range(5):
        for sign in (1, -1):
            t = theta.copy()
            t[j] *= np.exp(sign * 1e-6)
            p = type(pt.params)(*t, z_l=pt.params.z_l, dip_deg=pt.params.dip_deg)
            dmu[:, j] += sign * log_discharge(x, z, p) / 2e-6
    mu = log_discharge(x, z, pt.params)
    total = np.zeros((len(names), len(names)))
    for j in range(k + 1):
        ll, d_mu, d_ls, d_pm, d_pl = contaminated_loglik(mu, pt.sigma, np.full(x.size, lo[j]), np.full(x.size, hi[j]),
                                                         np.full(x.size, ln_cum[-1]), np.full(x.size, k),
                                                         pt.p_misread, pt.p_lost, per_marker=True)
        score = np.column_stack([d_mu[:, None] * dmu, d_ls, d_pm, d_pl])[:, :len(names)]
        w = np.exp(ll)
        good = np.isfinite(w) & (w > 0) & np.all(np.isfinite(score), axis=1)
        total += (score[good] * w[good, None]).T @ score[good]
    return total


@pytest.mark.parametrize("p_m, p_l", [(0.0, 0.0), (0.03, 0.05)])
def test_information_matches_the_likelihoods_own_scores(p_m, p_l):
    plan = sample_plan()
    pt = point(p_m, p_l)
    keep = np.arange(0, plan.x.size, 7)  # every seventh marker: all zones, drawn and undrawn
    x, z = plan.x[keep], plan.z[keep]
    ours = marker_information(x, z, plan.ln_cum, pt).sum(axis=0)
    ref = reference_information(x, z, plan.ln_cum, pt)
    assert len(pt.names) == (6 if p_m == 0 else 8)
    scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
    assert np.max(np.abs(ours - ref) / scale) < 1e-4


@settings(max_examples=15, deadline=None)
@given(sigma=st.floats(0.03, 0.6), reps=st.integers(1, 6), p_m=st.sampled_from([0.0, 0.02]))
def test_information_is_symmetric_psd_and_linear_in_repetitions(sigma, reps, p_m):
    plan = sample_plan()
    pt = point(p_m=p_m, sigma=sigma)
    one = information([plan], pt)
    many = information([TestPlan(plan.x, plan.z, plan.ln_cum, reps)], pt)
    assert np.array_equal(one, one.T)
    assert np.linalg.eigvalsh(one).min() > -1e-9 * np.abs(one).max()
    np.testing.assert_allclose(many, reps * one, rtol=1e-12, atol=0)
    # SEs shrink as 1/sqrt(R)
    se1, se_r = predict([plan], pt).se, predict([TestPlan(plan.x, plan.z, plan.ln_cum, reps)], pt).se
    for name in pt.names:
        assert se_r[name] == pytest.approx(se1[name] / np.sqrt(reps), rel=1e-9)


def test_far_markers_carry_no_information_and_more_markers_never_less():
    plan = sample_plan()
    pt = point()
    far = marker_information(np.array([30.0]), np.array([1.0]), plan.ln_cum, pt)
    assert np.all(far == 0)
    half = information([TestPlan(plan.x[::2], plan.z[::2], plan.ln_cum)], pt)
    full = information([plan], pt)
    assert np.linalg.eigvalsh(full - half).min() > -1e-9 * np.abs(full).max()


def test_prediction_agrees_with_the_spread_of_fits_to_simulated_data():
    """30 seeds of three repetitions on the sample layout (equal steps), the default fit
    each time: the empirical SD of each estimate within 35 % of the predicted SE (with 30
    fits an SD is itself uncertain by about 13 %)."""
    reps, seeds = 3, 30
    estimates = []
    for seed in range(seeds):
        tests = [simulate_test(SPEC, r + 1, LAYOUT, np.random.default_rng([seed, r])) for r in range(reps)]
        fit = fit_scheme(pool_tests(tests, LAYOUT, SPEC.dip_deg), "robust", SPEC.params.z_l)
        if fit.usable:
            estimates.append([fit.estimate[k] for k in ("alpha", "beta", "alpha1", "beta1", "f", "sigma")])
    estimates = np.array(estimates)
    assert len(estimates) >= seeds - 2
    pred = predict([sample_plan(reps)], point())
    for j, name in enumerate(("alpha", "beta", "alpha1", "beta1", "f", "sigma")):
        sd = estimates[:, j].std(ddof=1)
        assert sd == pytest.approx(pred.se[name], rel=0.35), name
