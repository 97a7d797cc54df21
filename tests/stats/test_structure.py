"""The check ``residuals``: structure in randomized quantile residuals (pipeline.model.stats.structure)."""

import dataclasses
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtr
from scipy.stats import binom

from pipeline.analysis.heldout import marker_pits, predictor_of_fit, uniforms_for
from pipeline.model.fits import fit_scheme
from pipeline.model.fits.result import SuspectMarker
from pipeline.model.stats.contaminated import marker_posteriors
from pipeline.model.stats.structure import (
    FAIL,
    NOT_APPLICABLE,
    PASS,
    RESIDUAL_LEVEL,
    axis_offset,
    check_fit_residuals,
    check_residuals,
    detectable_markers,
    detection_weights,
    grid_spacing,
    holm,
    informative_markers,
    modal_probability,
    relabel_suspects,
    structure_inputs,
    suspect_mask,
)
from pipeline.model.synthetic import (
    Layout,
    contaminate_observations,
    pool_tests,
    simulate_test,
    simulated_observations,
    table1_schemes,
)
from pipeline.model.theory import log_discharge

DX, DZ = 0.15, 0.5  # row and level spacing [dm], as the sample layout


def grid(n_tests=3, n_levels=12, per_side=15):
    """Marker positions of n_tests repetitions on one vertical axis: x = offset [dm]."""
    k = np.arange(-per_side, per_side + 1)
    x1 = np.tile(DX * k, n_levels)
    z1 = np.repeat(DZ * np.arange(1, n_levels + 1), k.size)
    return np.tile(x1, n_tests), np.tile(z1, n_tests), np.repeat(np.arange(n_tests), x1.size)


def null_case(seed, keep=0.8, n_suspects=(2, 16)):
    """iid N(0, 1) residuals at random positions (a random share of the grid), random suspects."""
    rng = np.random.default_rng(seed)
    x, z, t = grid()
    m = rng.random(x.size) < keep
    x, z, t = x[m], z[m], t[m]
    suspect = np.zeros(x.size, bool)
    suspect[rng.choice(x.size, rng.integers(*n_suspects), replace=False)] = True
    return {"x": x, "z": z, "test_index": t, "residual": rng.standard_normal(x.size), "offset": x,
                "informative": np.ones(x.size, bool), "suspect": suspect, "detectable": np.ones(x.size, bool)}


def run(case, **kw):
    return check_residuals(case["x"], case["z"], case["test_index"], case["residual"], case["offset"],
                           case["informative"], case["suspect"], case["detectable"], **kw)


# --- under the null ---------------------------------------------------------------------------

def test_under_the_null_the_check_passes_at_its_stated_rate():
    n = 300
    fails = sum(not run(null_case(seed), rng=seed, n_permutations=299).passed for seed in range(n))
    # the family-wise rate is at most 1 %: allow what Bin(300, 0.01) exceeds once in 10^4
    assert fails <= binom.ppf(0.9999, n, RESIDUAL_LEVEL), fails


def test_at_a_high_level_each_family_rejects_at_its_share():
    """At level 0.3 every family is tested at 0.1: the rejection rates show the calibration
    (neither anticonservative nor dead), which the 1 % level cannot in a few hundred seeds.
    With few suspects T is mostly 0 or 1 and the permutation p too coarse to reach 0.1 (it
    stays valid, only conservative): 30 to 60 suspects here."""
    n = 300
    verdicts = np.array([[t.verdict == FAIL for t in run(null_case(1000 + s, n_suspects=(30, 60)), rng=s, level=0.3,
                                                         n_permutations=199).tests] for s in range(n)])
    rates = verdicts.mean(axis=0)
    hi = binom.ppf(0.9995, n, 0.1) / n
    assert np.all(rates <= hi), rates
    # Holm over 12 levels and a discrete permutation p are a little conservative; not dead
    assert np.all(rates >= 0.05), rates


# --- planted structure --------------------------------------------------------------------------

def planted(seed, shift=0.0, flank=+1, below=1.5, slope=0.0):
    case = null_case(seed, keep=1.0, n_suspects=(0, 1))
    low = (np.sign(case["offset"]) == flank) & (case["z"] <= below + 1e-9)
    case["residual"] = case["residual"] + shift * low + slope * (case["z"] - case["z"].mean())
    return case


@pytest.mark.parametrize("flank, name", [(+1, "right"), (-1, "left")])
def test_a_flank_with_higher_residuals_at_low_levels_is_flagged_there(flank, name):
    for seed in range(10):
        res = run(planted(seed, shift=1.0, flank=flank), rng=seed)
        assert not res.passed and res.asymmetry.verdict == FAIL, res.message
        hit = [lv for lv in res.levels if lv.p_holm <= RESIDUAL_LEVEL / 3]
        assert hit and all(lv.higher == name and lv.z <= 1.5 for lv in hit), hit
        assert f"{name} flank at levels" in res.asymmetry.message and "Holm over 12 levels" in res.asymmetry.message
        assert res.trend.verdict != FAIL or abs(res.trend.statistic) < 0.2
    # and a lower flank is named as the other's higher
    res = run(planted(0, shift=-1.0, flank=flank), rng=0)
    assert {lv.higher for lv in res.levels if lv.p_holm <= RESIDUAL_LEVEL / 3} == {"left" if flank > 0 else "right"}


def test_a_trend_with_height_is_flagged_with_its_sign():
    for seed in range(10):
        up = run(planted(seed, slope=0.15), rng=seed)
        assert up.trend.verdict == FAIL and up.trend.statistic > 0 and "rise with height" in up.trend.message
        assert up.asymmetry.verdict == PASS  # a trend is no asymmetry
        down = run(planted(seed, slope=-0.15), rng=seed)
        assert down.trend.verdict == FAIL and "fall with height" in down.trend.message


def clustered_case(seed, n_scattered=8):
    """Scattered suspects plus a block of 12 on the right flank at 0.5-1.0 dm (4 positions x 2 levels,
    in two repetitions and half the third's)."""
    case = null_case(seed, keep=1.0, n_suspects=(0, 1))
    x, z, t = case["x"], case["z"], case["test_index"]
    block = np.flatnonzero((x > 0.1) & (x < 0.65) & (z <= 1.0) & ((t < 2) | (x < 0.35)))
    rng = np.random.default_rng(seed)
    others = np.setdiff1d(np.arange(x.size), block)
    scattered = rng.choice(others, n_scattered, replace=False)
    case["suspect"][block] = True
    case["suspect"][scattered] = True
    return case, block, scattered


def test_a_planted_cluster_of_suspects_is_flagged_and_its_members_returned():
    for seed in range(10):
        case, block, scattered = clustered_case(seed)
        res = run(case, rng=seed)
        assert res.clustering.verdict == FAIL and not res.passed, res.clustering.message
        members = set(res.misfit_markers)
        assert set(block) <= members
        assert len(members & set(scattered)) <= 1  # a scattered suspect next to the block by chance
        big = res.clusters[0]
        assert big.flank == "right" and big.z_low == 0.5 and big.z_high == 1.0
        assert "right flank at 0.5-1 dm" in res.clustering.message


def test_scattered_random_suspects_are_not_a_cluster():
    n = 100
    fails = 0
    for seed in range(n):
        case = null_case(seed, keep=1.0, n_suspects=(20, 21))
        res = run(case, rng=seed, n_permutations=499)
        fails += res.clustering.verdict == FAIL
        if res.clustering.verdict != FAIL:
            assert res.misfit_markers == () and res.clusters == ()
    assert fails <= binom.ppf(0.999, n, RESIDUAL_LEVEL / 3), fails


def test_clustering_permutes_only_among_the_detectable_markers():
    """Suspects spread evenly over a small detectable region are not a cluster, though they
    are close together in the whole grid."""
    fails = whole = 0
    for seed in range(30):
        case = null_case(seed, keep=1.0, n_suspects=(0, 1))
        region = (np.abs(case["x"]) <= 0.45) & (case["z"] <= 1.5)  # 63 of 1116 markers
        rng = np.random.default_rng(seed)
        case["detectable"] = region
        case["suspect"] = np.zeros(region.size, bool)
        case["suspect"][rng.choice(np.flatnonzero(region), 12, replace=False)] = True
        fails += run(case, rng=seed).clustering.verdict == FAIL
        case["detectable"] = np.ones(region.size, bool)  # against the whole grid they are
        whole += run(case, rng=seed).clustering.verdict == FAIL
    assert fails <= 2 and whole >= 27, (fails, whole)


def test_the_null_draws_suspects_where_errors_are_detected():
    """Suspects drawn from a detection map that favours a region are not a cluster when
    the map is the null's weights; the same suspects against uniform weights are."""
    weighted = uniform = 0
    for seed in range(40):
        case = null_case(seed, keep=1.0, n_suspects=(0, 1))
        rng = np.random.default_rng(seed)
        w = np.where((np.abs(case["x"]) <= 0.6) & (case["z"] <= 2.0), 1.0, 0.01)
        case["suspect"] = np.zeros(w.size, bool)
        case["suspect"][rng.choice(w.size, 20, replace=False, p=w / w.sum())] = True
        weighted += run({**case, "detectable": w}, rng=seed, n_permutations=499).clustering.verdict == FAIL
        uniform += run({**case, "detectable": np.ones(w.size)}, rng=seed, n_permutations=499).clustering.verdict == FAIL
    assert weighted <= 2 and uniform >= 30, (weighted, uniform)


def test_the_null_keeps_each_tests_suspects_in_that_test():
    """A sloppy repetition with many scattered errors, on a grid of its own: its suspects
    are dense only because they are its own; redrawn across both tests they would look clustered."""
    fails = 0
    for seed in range(30):
        rng = np.random.default_rng(seed)
        x, z, t = grid(n_tests=2, n_levels=8, per_side=10)
        x = np.where(t == 1, x + 10.0, x)  # the second test's markers far from the first's
        suspect = np.zeros(x.size, bool)
        suspect[rng.choice(np.flatnonzero(t == 0), 30, replace=False)] = True
        suspect[rng.choice(np.flatnonzero(t == 1), 2, replace=False)] = True
        case = {"x": x, "z": z, "test_index": t, "residual": rng.standard_normal(x.size), "offset": x,
                "informative": np.ones(x.size, bool), "suspect": suspect, "detectable": np.ones(x.size)}
        fails += run(case, rng=seed).clustering.verdict == FAIL
    assert fails <= 2, fails


def test_only_informative_markers_enter_the_asymmetry_and_trend_tests():
    """Structure planted in markers the model calls uninformative (and NaN residuals) is not seen."""
    for seed in range(5):
        case = planted(seed)
        rng = np.random.default_rng(seed)
        off = rng.random(case["x"].size) < 0.5
        case["informative"] = ~off
        case["residual"] = np.where(off, 2.0 * (case["offset"] > 0) + case["z"], case["residual"])
        case["residual"][np.flatnonzero(~off)[:200]] = np.nan
        res = run(case, rng=seed)
        assert res.asymmetry.verdict == PASS and res.trend.verdict == PASS, res.message
        assert res.n_informative == int((~off).sum()) - 200
        assert not run({**case, "informative": np.ones(off.size, bool)}, rng=seed).passed  # seen when they enter


def test_detection_weights_agree_with_the_posteriors_of_the_robust_fit():
    cum = np.log(np.arange(1.0, 21.0))  # twenty steps of 1 U**2
    rng = np.random.default_rng(3)
    mu = np.concatenate([rng.uniform(-1.0, 3.5, 40), [np.log(200.0)]])  # the last far beyond the draw
    sigma, p_m, p_l = 0.15, 0.03, 0.06
    w = detection_weights(mu, sigma, [cum], np.zeros(mu.size, int), p_m, p_l)
    n, k = mu.size, cum.size
    # a misread recorded in each step k in turn: the share called misread by marker_posteriors
    steps = np.arange(1, k + 1)
    lo = np.where(steps > 1, cum[np.maximum(steps - 2, 0)], -np.inf)
    post_m, _ = marker_posteriors(np.repeat(mu, k), sigma, np.tile(lo, n), np.tile(cum, n), np.full(n * k, cum[-1]),
                                  np.full(n * k, float(k)), p_m, p_l)
    share = (post_m.reshape(n, k) >= 0.5).mean(axis=1)
    _, post_l = marker_posteriors(mu, sigma, np.full(n, cum[-1]), np.full(n, np.inf), np.full(n, cum[-1]),
                                  np.full(n, float(k)), p_m, p_l)
    d = ndtr((cum[-1] - mu) / sigma)
    np.testing.assert_allclose(w, d * (p_m * share + p_l * (post_l >= 0.5)), rtol=1e-12, atol=1e-15)
    assert w[-1] < 1e-12 and w.max() > p_l  # far beyond the draw no error is seen; inside, lost ones are


# --- degenerate inputs -------------------------------------------------------------------------

def empty():
    e = np.zeros(0)
    return {"x": e, "z": e, "test_index": np.zeros(0, int), "residual": e, "offset": e, "informative": e.astype(bool),
                "suspect": e.astype(bool), "detectable": e.astype(bool)}


@pytest.mark.parametrize("make", [
    "no markers", "one level", "no suspects", "one suspect", "all residuals NaN", "all on the axis",
    "every detectable marker suspect", "nothing informative"])
def test_degenerate_inputs_pass_as_not_applicable(make):
    case = empty() if make == "no markers" else null_case(3, keep=1.0, n_suspects=(0, 1))
    if make == "one level":
        one = case["z"] == 1.0
        case = {k: v[one] for k, v in case.items()}
        case["suspect"][:2] = True
    elif make == "one suspect":
        case["suspect"][5] = True
    elif make == "all residuals NaN":
        case["residual"][:] = np.nan
    elif make == "all on the axis":
        case["offset"] = np.zeros(case["x"].size)
    elif make == "every detectable marker suspect":
        case["detectable"] = case["suspect"] = case["z"] == 1.0
    elif make == "nothing informative":
        case["informative"][:] = False
    res = run(case, rng=0)
    assert res.passed, res.message
    na = {t.name for t in res.tests if t.verdict == NOT_APPLICABLE}
    expected = {"no markers": {"asymmetry", "clustering", "trend"}, "one level": {"trend"},
                "no suspects": {"clustering"}, "one suspect": {"clustering"},
                "all residuals NaN": {"asymmetry", "trend", "clustering"}, "all on the axis": {"asymmetry"},
                "every detectable marker suspect": set(), "nothing informative": {"asymmetry", "trend"}}[make]
    assert expected <= na, (make, na)
    if make == "every detectable marker suspect":  # nothing to permute: p = 1
        assert res.clustering.p_value == 1.0
    for t in res.tests:
        if t.verdict == NOT_APPLICABLE:
            assert "not applicable" in t.message and np.isnan(t.p_value)
    if make == "no markers":
        assert not res.applicable and res.message.startswith("not applicable")


arrays = st.integers(0, 40).flatmap(lambda n: st.tuples(
    st.lists(st.integers(-4, 4), min_size=n, max_size=n),
    st.lists(st.integers(1, 4), min_size=n, max_size=n),
    st.lists(st.integers(0, 2), min_size=n, max_size=n),
    st.lists(st.one_of(st.floats(-8, 8), st.just(float("nan")), st.just(float("inf"))), min_size=n, max_size=n),
    st.lists(st.booleans(), min_size=n, max_size=n),
    st.lists(st.booleans(), min_size=n, max_size=n),
    st.lists(st.booleans(), min_size=n, max_size=n)))


@settings(max_examples=150, deadline=None)
@given(data=arrays)
def test_any_input_gives_a_result_never_an_exception(data):
    xi, zi, t, r, inf, sus, det = (np.array(v) for v in data)
    x, z = DX * xi.astype(float), DZ * zi.astype(float)
    res = check_residuals(x, z, t.astype(int), r.astype(float), x, inf.astype(bool), sus.astype(bool),
                          det.astype(bool), rng=1, n_permutations=49)
    assert res.passed == all(tt.verdict != FAIL for tt in res.tests)
    for tt in res.tests:
        assert tt.verdict in (PASS, FAIL, NOT_APPLICABLE)
        assert np.isnan(tt.p_value) if tt.verdict == NOT_APPLICABLE else 0.0 <= tt.p_value <= 1.0
    assert set(res.misfit_markers) <= set(np.flatnonzero(sus.astype(bool)))


# --- invariants ---------------------------------------------------------------------------------

@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), shift=st.floats(-1.5, 1.5), dz=st.floats(-3, 3), scale=st.sampled_from([1, 10]))
def test_mirroring_reordering_and_units_change_no_p_value(seed, shift, dz, scale):
    case = planted(seed, shift=shift)
    case["suspect"][np.random.default_rng(seed).choice(case["x"].size, 10, replace=False)] = True
    base = run(case, rng=seed, n_permutations=99)
    mirrored = run({**case, "x": -case["x"], "offset": -case["offset"]}, rng=seed, n_permutations=99)
    for a, b in zip(base.tests, mirrored.tests):
        assert a.verdict == b.verdict and a.p_value == pytest.approx(b.p_value, rel=1e-12, nan_ok=True)
    assert [lv.higher for lv in base.levels] == [{"left": "right", "right": "left"}[lv.higher]
                                                 for lv in mirrored.levels]
    order = np.random.default_rng(seed + 1).permutation(case["x"].size)
    shuffled = run({k: v[order] for k, v in case.items()}, rng=seed, n_permutations=99)
    moved = run({**case, "x": scale * case["x"], "offset": scale * case["offset"],
                 "z": scale * (case["z"] + dz)}, rng=seed, n_permutations=99)
    for other in (shuffled, moved):
        for name in ("asymmetry", "trend"):
            assert getattr(other, name).p_value == pytest.approx(getattr(base, name).p_value, rel=1e-9)
    # the permutations draw the same sets under a change of units: the clustering p is the same
    assert moved.clustering.p_value == base.clustering.p_value


@settings(max_examples=200, deadline=None)
@given(p=st.lists(st.floats(0, 1), min_size=0, max_size=20))
def test_holm_adjustment(p):
    p = np.array(p)
    adj = holm(p)
    assert adj.shape == p.shape
    if p.size:
        assert np.all(adj >= p - 1e-15) and np.all(adj <= 1)
        order = np.argsort(p, kind="stable")
        assert np.all(np.diff(adj[order]) >= -1e-15)  # monotone in p
        assert adj.min() == pytest.approx(min(1.0, p.size * p.min()))
        # the step-down definition, term by term
        m = p.size
        ref = [max(min(1.0, (m - j) * p[order[j]]) for j in range(i + 1)) for i in range(m)]
        np.testing.assert_allclose(adj[order], ref, rtol=1e-12)


# --- the inputs from a model ---------------------------------------------------------------------

def test_axis_offset_follows_the_two_zone_axis():
    off = axis_offset([0.0, 1.0, 1.0, 0.7], [1.0, 2.5, 3.5, 3.5], z_l=2.5, dip_deg=45.0)
    np.testing.assert_allclose(off, [0.0, 1.0, 0.0, -0.3], atol=1e-12)
    np.testing.assert_allclose(axis_offset([0.2], [9.0], z_l=1.0, dip_deg=90.0), [0.2])


def test_modal_probability_and_informative_markers():
    cum = [np.log(np.arange(1.0, 11.0))]  # ten steps of 1 U**2
    mu = np.array([np.log(50.0), np.log(4.5), np.log(0.01), np.log(9.9), np.nan])
    modal = modal_probability(mu, 0.1, cum, np.zeros(5, int))
    assert modal[0] > 0.999 and modal[2] > 0.999 and modal[4] == 1.0  # certainly undrawn, in step 1, outside
    assert modal[1] < 0.9 and modal[3] < 0.9  # between steps; at the edge of the draw
    np.testing.assert_array_equal(informative_markers(mu, 0.1, cum, np.zeros(5, int)), [0, 1, 0, 1, 0])
    det = detectable_markers([0.9, 0.1, 0.1, 0.6], [False, True, False, False], [False, False, True, False])
    np.testing.assert_array_equal(det, [1, 1, 1, 1])
    assert not detectable_markers([0.1], [False])[0]


def test_grid_spacing():
    x, z, t = grid(n_levels=4, per_side=3)
    assert grid_spacing(x, z, t) == pytest.approx((DX, DZ))
    one = z == DZ
    assert grid_spacing(x[one], z[one], t[one]) == pytest.approx((DX, DX))
    assert grid_spacing([], [], []) == (1.0, 1.0)


def test_suspects_map_to_markers_and_relabel_as_misfit():
    ids = np.array(["a", "b", "c", "a"], object)
    t = np.array([0, 0, 0, 1])
    sus = [SuspectMarker(1, "a", "lost", 0, 3, 5, 0.9), SuspectMarker(0, "c", "misread", 2, 8, 9, 0.7)]
    np.testing.assert_array_equal(suspect_mask(t, ids, sus), [0, 0, 1, 1])
    obs = type("Obs", (), {"test_index": t, "marker_id": ids})()
    check = replace(run(empty()), misfit_markers=(3,))
    out = relabel_suspects(obs, sus, check)
    assert [s.kind for s in out] == ["misfit", "misread"] and out[0].probability == 0.9
    np.testing.assert_array_equal(suspect_mask(t, ids, out), [0, 0, 1, 0])  # a misfit is no record error


# --- end to end on simulated two-zone data ----------------------------------------------------------

SPEC = table1_schemes()[0]


def pooled_residuals(obs, key):
    fit = fit_scheme(obs, "robust", SPEC.params.z_l)
    assert fit.usable
    _, residual, _ = marker_pits(obs, predictor_of_fit(fit), uniforms_for(key, obs.x.size))
    return fit, residual


def test_clean_two_zone_data_pass_the_check():
    obs = simulated_observations(SPEC, Layout(), [101, 102, 103])
    fit, residual = pooled_residuals(obs, "clean")
    res = check_fit_residuals(obs, fit, residual, rng=1)
    assert res.passed and res.applicable, res.message
    inputs = structure_inputs(obs, fit)
    assert 0.1 < inputs.informative.mean() < 0.6  # the zone, not the far field
    assert inputs.detectable.sum() >= obs.drawn.sum()


def test_a_wall_truncating_one_flank_fails_and_its_lost_markers_become_misfits():
    """A 55 degree footwall from 0.4 dm right of the drawpoint: drawn markers beyond it stay
    undrawn (a dead zone the symmetric model cannot follow)."""
    layout = Layout()
    tests = []
    for i, seed in enumerate([201, 202, 203]):
        test = simulate_test(SPEC, i + 1, layout, np.random.default_rng(seed))
        beyond = test.x0_mm / 100 > 0.4 + test.z0_mm / 100 * SPEC.params.cot_dip
        test.step = np.where(beyond, 0, test.step)
        tests.append(test)
    obs = pool_tests(tests, layout, SPEC.dip_deg)
    fit, residual = pooled_residuals(obs, "wall")
    res = check_fit_residuals(obs, fit, residual, rng=1)
    assert not res.passed, res.message
    assert res.clustering.verdict == FAIL and res.clusters[0].flank == "right" and res.clusters[0].z_high <= 2.5
    relabelled = relabel_suspects(obs, fit.suspects, res)
    misfit = [s for s in relabelled if s.kind == "misfit"]
    assert len(misfit) >= 10 and all(s.recorded_step == 0 for s in misfit)


def test_scattered_record_errors_stay_record_errors():
    """2 % misread and 5 % lost records: the check passes, no suspect becomes a misfit, and
    the null weighs the markers by where the fit's p_misread and p_lost could be seen."""
    clean = simulated_observations(SPEC, Layout(), [301, 302, 303])
    obs = contaminate_observations(clean, 0.02, 0.05, seed=4)
    fit, residual = pooled_residuals(obs, "dirty")
    res = check_fit_residuals(obs, fit, residual, rng=1)
    assert res.passed and res.clustering.verdict == PASS and res.misfit_markers == (), res.message
    altered = obs.step != clean.step
    suspect = suspect_mask(obs.test_index, obs.marker_id, relabel_suspects(obs, fit.suspects, res))
    assert (suspect & altered).sum() >= 0.7 * altered.sum() and (suspect & altered).sum() >= 0.9 * suspect.sum()
    inputs = structure_inputs(obs, fit)
    mu = log_discharge(obs.x, obs.z, fit.params())
    expected = detection_weights(mu, fit.estimate["sigma"], obs.ln_cum, obs.test_index, fit.estimate["p_misread"],
                                 fit.estimate["p_lost"])
    np.testing.assert_allclose(inputs.detection_weight, expected)
    assert inputs.detection_weight[suspect].min() > 0


def jittered(case, seed, share=0.08):
    """The case with each height scattered about its row by up to ``share`` of the level
    spacing, as a granular simulation's grains nearest the grid points are."""
    rng = np.random.default_rng(seed)
    return {**case, "z": case["z"] + rng.uniform(-share, share, case["z"].size) * DZ}


def test_heights_scattered_about_their_rows_are_still_levels():
    """A one-sided misfit is found on rows whose recorded heights scatter (a DEM twin's
    markers): each scattered height as a level of its own would leave no level with markers
    on both flanks, and the asymmetry test would not apply."""
    for seed in range(5):
        res = run(jittered(planted(seed, shift=1.0, flank=+1), seed), rng=seed)
        assert res.asymmetry.verdict == FAIL and "Holm over 12 levels" in res.asymmetry.message, res.message
        assert not res.passed
    x, z, t = grid(n_levels=4, per_side=3)
    assert grid_spacing(x, jittered({"z": z}, 0)["z"], t) == pytest.approx((DX, DZ), rel=0.1)


# --- the check's inputs, value by value (a wrong weight or offset changes which markers the
# three families test; the families' own tests above would pass on many such slips) ----------

def test_axis_offset_is_the_offset_from_zone_bs_inclined_axis():
    from pipeline.model.stats.structure import axis_offset

    x, z = np.array([0.3, 0.3, 0.3]), np.array([0.5, 1.0, 3.0])
    cot = 1.0 / np.tan(np.radians(55.0))
    assert axis_offset(x, z, 1.0, 55.0) == pytest.approx([0.3, 0.3, 0.3 - 2.0 * cot])
    assert axis_offset(x, z, 1.0, 90.0).tolist() == [0.3, 0.3, 0.3]


def test_drawn_probability_is_phi_of_the_standardised_total():
    from pipeline.model.stats.structure import drawn_probability

    mu, ln_total = np.array([1.0, 2.0, np.nan]), np.array([2.0, 1.0, 2.0])
    assert drawn_probability(mu, 0.5, ln_total) == pytest.approx([ndtr(2.0), ndtr(-2.0), 0.0])


def _outcomes_by_hand(mu, sigma, cum):
    """Step probabilities and D from the definition, one marker and one step at a time."""
    cdf = [ndtr((c - mu) / sigma) for c in cum]
    return [b - a for a, b in zip([0.0, *cdf[:-1]], cdf)], cdf[-1]


def test_modal_probability_per_test_including_one_step_and_stepless_tests():
    from pipeline.model.stats.structure import modal_probability

    ln_cum = [np.array([]), np.array([0.5]), np.log([1.0, 2.0, 3.0])]
    mu = np.array([0.2, 0.3, 0.4, 1.5, np.nan])
    test_index = np.array([0, 1, 2, 2, 2])
    expected = [1.0]  # a test without steps: nothing to judge by
    for m, t in zip(mu[1:4], test_index[1:4]):
        steps, d = _outcomes_by_hand(m, 0.7, ln_cum[t])
        expected.append(max(*steps, 1.0 - d))
    expected.append(1.0)  # outside the model
    assert modal_probability(mu, 0.7, ln_cum, test_index) == pytest.approx(expected)


def test_detection_weights_follow_their_definition_per_test():
    from pipeline.model.stats.structure import detection_weights

    ln_cum = [np.array([]), np.array([0.5]), np.log([1.0, 2.0, 3.0])]
    mu = np.array([0.2, 0.3, 0.4, 0.9, 3.0])
    test_index = np.array([0, 1, 2, 2, 2])
    p_m, p_l, sigma = 0.3, 0.2, 0.6
    expected = [0.0]
    for m, t in zip(mu[1:], test_index[1:]):
        steps, d = _outcomes_by_hand(m, sigma, ln_cum[t])
        k = len(steps)
        misread = np.mean([p_m * d / k >= (1.0 - p_m) * s for s in steps])  # q = 1 at probability 0.5
        lost = p_l * d >= 1.0 - d
        expected.append(d * (p_m * misread + p_l * lost))
    got = detection_weights(mu, sigma, ln_cum, test_index, p_m, p_l)
    assert got == pytest.approx(expected)
    assert len({round(v, 12) for v in got[1:]}) == 4  # the markers differ: the test tells them apart


def test_a_marker_predicted_drawn_at_even_odds_is_detectable():
    from pipeline.model.stats.structure import detectable_markers

    assert detectable_markers([0.5, 0.49, 0.1], [False, False, True]).tolist() == [True, False, True]
    assert detectable_markers([0.1], [False], [True]).tolist() == [True]


def _inputs_by_hand(obs, fit):
    from pipeline.model.stats.structure import (axis_offset, detectable_markers, detection_weights,
                                                drawn_probability)

    params, sigma = fit.params(), fit.estimate["sigma"]
    mu = log_discharge(obs.x, obs.z, params)
    d = drawn_probability(mu, sigma, obs.ln_total())
    p_m, p_l = (fit.estimate.get(k, 0.0) for k in ("p_misread", "p_lost"))
    weight = detection_weights(mu, sigma, obs.ln_cum, obs.test_index, p_m, p_l)
    suspect = suspect_mask(obs.test_index, obs.marker_id, fit.suspects)
    fallback = detectable_markers(d, obs.drawn, suspect).astype(float)
    return axis_offset(obs.x, obs.z, params.z_l, params.dip_deg), d, weight, fallback


def test_structure_inputs_wire_the_fit_into_each_input():
    """The robust fit's contamination weights the detection; without contamination (the
    censored fit, or a share that is not a number) the weight is uniform over where an
    error could be seen."""
    obs = simulated_observations(SPEC, Layout(), [101, 102])
    robust = fit_scheme(obs, "robust", SPEC.params.z_l)
    offset, d, weight, _ = _inputs_by_hand(obs, robust)
    assert weight.max() > 0 and len(np.unique(weight)) > 2
    inputs = structure_inputs(obs, robust)
    np.testing.assert_array_equal(inputs.offset, offset)
    np.testing.assert_array_equal(inputs.drawn_probability, d)
    np.testing.assert_array_equal(inputs.detection_weight, weight)
    censored = fit_scheme(obs, "censored", SPEC.params.z_l)
    assert "p_misread" not in censored.estimate
    _, _, _, fallback = _inputs_by_hand(obs, censored)
    np.testing.assert_array_equal(structure_inputs(obs, censored).detection_weight, fallback)
    nan_shares = replace(robust, estimate=dict(robust.estimate, p_misread=np.nan, p_lost=np.nan))
    np.testing.assert_array_equal(structure_inputs(obs, nan_shares).detection_weight,
                                  _inputs_by_hand(obs, replace(robust, estimate=dict(
                                      robust.estimate, p_misread=0.0, p_lost=0.0)))[3])


def test_check_fit_residuals_is_check_residuals_on_the_fits_inputs():
    # contaminated records: suspects enough for the permutation test, so rng and n_permutations count
    obs = dataclasses.replace(contaminate_observations(simulated_observations(SPEC, Layout(), [301, 302]), 0.03,
                                                       0.06, seed=4), unit="cm")
    fit, residual = pooled_residuals(obs, "wiring")
    i = structure_inputs(obs, fit)

    def direct(**kw):
        return check_residuals(obs.x, obs.z, obs.test_index, residual, i.offset, i.informative, i.suspect,
                               i.detection_weight, unit=obs.unit, **kw)

    assert repr(check_fit_residuals(obs, fit, residual)) == repr(direct(rng=0))
    assert repr(check_fit_residuals(obs, fit, residual, rng=3, n_permutations=19, level=0.2)) == \
        repr(direct(rng=3, n_permutations=19, level=0.2))
    assert check_fit_residuals(obs, fit, residual, level=0.2).level == 0.2
    assert check_fit_residuals(obs, fit, residual).unit == "cm" and direct(rng=0).clustering.verdict != NOT_APPLICABLE
    assert repr(direct(rng=0)) != repr(direct(rng=1))  # the draws show in the result


def test_level_ranges_read_as_runs_of_neighbouring_levels():
    from pipeline.model.stats.structure import _ranges

    assert _ranges([1.5, 0.5, 1.0, 3.0], 0.5, "dm") == "0.5-1.5, 3 dm"
    assert _ranges([0.5, 1.25], 0.5, "dm") == "0.5-1.25 dm"  # 1.5 steps apart: still neighbours
    assert _ranges([0.5, 1.0, 1.5, 2.5], 0.5, "dm") == "0.5-1.5, 2.5 dm"
    assert _ranges([2.0], 0.5, "cm") == "2 cm"


def test_weighted_draws_favour_heavy_items_and_take_all_when_asked_for_all():
    from pipeline.model.stats.structure import _weighted_draws

    rng = np.random.default_rng(0)
    weights = np.array([8.0, 1.0, 1.0, 1.0])
    draws = _weighted_draws(rng, weights, 1, 4000)
    share = np.mean(draws[:, 0] == 0)
    assert abs(share - 8.0 / 11.0) < 0.03  # P(first pick) = w / sum w
    everything = _weighted_draws(rng, weights, 4, 3)
    assert everything.shape == (3, 4) and all(sorted(row) == [0, 1, 2, 3] for row in everything)
