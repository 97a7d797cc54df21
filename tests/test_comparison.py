"""The comparison of flow laws: fitted with one likelihood, ranked, failures kept."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from pipeline.analysis.comparison import LawFit, compare_laws, fit_law, preference_sentence, rank, uses_contamination
from pipeline.model.fits import DEFAULT_METHOD, fit_scheme
from pipeline.model.laws import LAW_NAMES, make_law
from pipeline.model.synthetic import simulate_law_observations

TRUTH = {"two_zone": [1.427, 0.663, 0.42, 1.027, 3.4], "one_zone": [1.427, 0.663], "kinematic": [0.7],
         "ellipse": [0.93]}
Z_L, DIP = 2.5, 55.0
P = 2 if uses_contamination() else 0  # the contamination terms every law then fits too


def _obs(name, seeds=(1, 2, 3)):
    return simulate_law_observations(make_law(name, z_l=Z_L, dip_deg=DIP), TRUTH[name], list(seeds), dip_deg=DIP)


@pytest.fixture(scope="module", params=LAW_NAMES)
def compared(request):
    return request.param, compare_laws(_obs(request.param), Z_L)


def test_every_law_is_fitted_ranked_and_exactly_one_preferred(compared):
    truth, fits = compared
    assert [lf.model for lf in fits] == list(LAW_NAMES)
    assert sum(lf.preferred for lf in fits) == 1
    usable = [lf for lf in fits if lf.usable]
    assert math.isclose(sum(lf.akaike_weight for lf in usable), 1.0, rel_tol=1e-12)
    assert min(lf.delta_aic for lf in usable) == 0.0
    for lf in fits:
        assert lf.n_observations == 12 * 61 * 3
        if lf.usable:
            assert lf.aic == pytest.approx(2 * lf.n_parameters - 2 * lf.loglik)
            assert lf.bic == pytest.approx(lf.n_parameters * math.log(lf.n_observations) - 2 * lf.loglik)
        else:
            assert lf.message and math.isnan(lf.aic) and lf.akaike_weight == 0.0 and not lf.preferred


def test_the_generating_law_is_preferred_or_not_rejected(compared):
    truth, fits = compared
    by = {lf.model: lf for lf in fits}
    if truth == "kinematic":
        # nested in one_zone at alpha = 1: AIC may pick the larger law (P(chi2_1 > 2) = 0.157);
        # the LRT must not reject the truth, and the preference stays in the family
        assert by["kinematic"].lrt_p_value > 0.01
        assert next(lf.model for lf in fits if lf.preferred) in ("kinematic", "one_zone")
        assert by["one_zone"].estimate["alpha"] == pytest.approx(1.0, abs=0.05)
    else:
        assert by[truth].preferred, preference_sentence(fits)
        others = [lf.delta_aic for lf in fits if lf.usable and lf.model != truth]
        assert min(others) > 10
    assert by[truth].estimate["sigma"] == pytest.approx(0.12, rel=0.15)


def test_parameters_are_recovered_with_standard_errors():
    for name in ("one_zone", "kinematic", "ellipse"):
        lf = fit_law(make_law(name), _obs(name))
        assert lf.status == "ok", lf.message
        law = make_law(name)
        for k, true in zip(law.names, TRUTH[name]):
            assert abs(lf.estimate[k] - true) < 4 * lf.se[k], (name, k, lf.estimate[k], lf.se[k])
        assert lf.parameters()["sigma"]["se"] > 0
        assert lf.n_parameters == len(law.parameters) + 1 + P


def test_nested_pairs_get_a_likelihood_ratio_test(compared):
    _, fits = compared
    by = {lf.model: lf for lf in fits}
    assert (by["kinematic"].lrt_against, by["kinematic"].lrt_df) == ("one_zone", 1)
    # two_zone at a given z_L does not nest one_zone (it does with z_L estimated: z_L above the markers)
    assert by["one_zone"].lrt_against is None
    assert by["ellipse"].lrt_against is None and by["two_zone"].lrt_against is None
    k, o = by["kinematic"], by["one_zone"]
    assert k.lrt_statistic == pytest.approx(max(0.0, 2 * (o.loglik - k.loglik)))
    assert k.lrt_p_value == pytest.approx(chi2.sf(k.lrt_statistic, 1))


def test_two_zone_is_the_default_fit_reused_not_refitted():
    obs = _obs("two_zone")
    fit = fit_scheme(obs, DEFAULT_METHOD, Z_L)
    fits = compare_laws(obs, Z_L, ("two_zone", "one_zone"), two_zone_fit=fit)
    assert fits[0].loglik == -fit.objective
    assert fits[0].n_parameters == 6 + P and fits[0].estimate["beta1"] == fit.estimate["beta1"]
    assert fits[0].seconds == fit.seconds  # no second fit was made


def test_an_estimated_z_l_counts_as_a_parameter():
    obs = _obs("two_zone", seeds=(4,))
    fits = compare_laws(obs, None, ("two_zone",))
    assert fits[0].n_parameters == 7 + P and fits[0].usable
    assert 1.5 < fits[0].estimate["z_l"] < 3.5


def test_a_law_that_cannot_be_fitted_is_a_stored_failure_not_a_crash():
    obs = _obs("ellipse", seeds=(1,))
    few = obs.subset(obs.drawn.cumsum() <= 2)  # two drawn markers: nothing is identified
    fits = compare_laws(few, Z_L)
    assert all(lf.status == "failed" and lf.message for lf in fits)
    assert not any(lf.preferred for lf in fits)
    assert preference_sentence(fits).startswith("no law could be fitted (two_zone: too few drawn markers")
    # markers at the drawpoint level: ln Q0 is not representable anywhere, every start fails
    bad = type(obs)(obs.x, obs.z * 0.0, obs.ln_lo, obs.ln_hi, obs.test_index, obs.dip_deg, obs.unit)
    lf = fit_law(make_law("ellipse"), bad)
    assert lf.status == "failed" and "representable" in lf.message
    with pytest.raises(ValueError, match="unknown flow law"):
        compare_laws(obs, Z_L, ("cone",))


def _lf(model, k, loglik, status="ok", **fields):
    z_l = {"z_l_source": "estimated"} if model == "two_zone" else {}
    return LawFit(model=model, status=status, message="", n_parameters=k, n_observations=100, loglik=loglik,
                  **{**z_l, **fields})


def test_rank_numbers_and_the_sentence():
    fits = rank([_lf("two_zone", 6, -100.0), _lf("one_zone", 3, -101.0), _lf("kinematic", 2, -110.0),
                 _lf("ellipse", 2, math.nan, "failed")])
    by = {lf.model: lf for lf in fits}
    assert by["one_zone"].preferred and by["one_zone"].aic == 208.0
    assert by["two_zone"].delta_aic == pytest.approx(4.0)
    w = np.exp(-0.5 * np.array([0.0, 4.0, 16.0]))
    assert by["one_zone"].akaike_weight == pytest.approx(w[0] / w.sum())
    assert by["ellipse"].akaike_weight == 0.0 and math.isnan(by["ellipse"].delta_aic)
    assert by["one_zone"].lrt_statistic == pytest.approx(2.0) and by["one_zone"].lrt_df == 3
    assert by["one_zone"].bic == pytest.approx(3 * math.log(100) + 202.0)
    assert preference_sentence(fits) == \
        "one_zone preferred: BIC 11.8 lower than two_zone's (ΔAIC +4.0, Akaike weight 0.881)"
    # AIC takes the larger nested law here (205 < 206), BIC the smaller: the data do not tell them apart
    fits = rank([_lf("two_zone", 6, -96.5), _lf("one_zone", 3, -100.0)])
    split = {lf.model: lf for lf in fits}
    assert split["two_zone"].aic < split["one_zone"].aic and split["one_zone"].bic < split["two_zone"].bic
    assert not any(lf.preferred for lf in fits) and split["two_zone"].delta_aic == 0.0
    assert (split["two_zone"].indistinct_from, split["one_zone"].indistinct_from) == ("one_zone", "two_zone")
    assert preference_sentence(fits) == \
        "one_zone and two_zone not distinguishable: BIC prefers one_zone by 6.8, AIC prefers two_zone by 1.0"
    close = rank([_lf("two_zone", 3, -100.0), _lf("ellipse", 3, -102.0)])  # ΔBIC 4 < 6, AIC agrees
    assert not any(lf.preferred for lf in close) and close[0].indistinct_from == "ellipse"
    assert preference_sentence(close) == \
        "two_zone and ellipse not distinguishable: BIC prefers two_zone by only 4.0 (ΔAIC +4.0)"
    # a law whose maximum is in doubt (its information not positive definite) is not preferred
    doubtful = rank([_lf("two_zone", 6, -90.0, "suspect", checks_failed=("information",)),
                     _lf("one_zone", 3, -120.0)])
    assert [lf.model for lf in doubtful if lf.preferred] == ["one_zone"]
    assert [lf.model for lf in rank([_lf("two_zone", 6, -90.0, "suspect", checks_failed=("identified",)),
                                     _lf("one_zone", 3, -120.0)]) if lf.preferred] == ["two_zone"]
    only = rank([_lf("ellipse", 2, -5.0), _lf("kinematic", 2, math.nan, "failed")])
    assert preference_sentence(only) == "ellipse preferred: the only law that could be fitted"
    tie = rank([_lf("one_zone", 3, -50.0), _lf("kinematic", 2, -49.0)])
    assert [lf.model for lf in tie if lf.preferred] == ["kinematic"]


def test_ellipse_data_with_z_l_estimated_compare_without_a_crash():
    """The issue's case: the two-zone fit of ellipse data used to raise 'beta1 must be finite'."""
    fits = compare_laws(_obs("ellipse"), None, ("two_zone", "ellipse"))
    assert [lf.model for lf in fits if lf.preferred] == ["ellipse"]
    assert fits[0].n_parameters == 7 + P and (fits[0].usable or fits[0].message)


def _misread(obs, share=0.05, seed=0):
    """The same markers with ``share`` of the drawn ones recorded in another marker's step."""
    rng = np.random.default_rng(seed)
    drawn = np.flatnonzero(obs.drawn & (obs.test_index == 0))
    pick = rng.choice(drawn, max(2, int(share * drawn.size)), replace=False)
    lo, hi = obs.ln_lo.copy(), obs.ln_hi.copy()
    lo[pick], hi[pick] = lo[np.roll(pick, 1)], hi[np.roll(pick, 1)]
    return type(obs)(obs.x, obs.z, lo, hi, obs.test_index, obs.dip_deg, obs.unit)


def test_every_law_shares_the_default_fits_contamination_terms():
    assert uses_contamination()  # the default fit is robust: the comparison must follow it
    clean = _obs("one_zone")
    with_terms = fit_law(make_law("one_zone"), clean)
    without = fit_law(make_law("one_zone"), clean, contamination=False)
    assert with_terms.n_parameters == without.n_parameters + 2 == 5
    assert {"p_misread", "p_lost"} <= set(with_terms.estimate)
    # nested at p = 0: the contaminated likelihood is never worse, and on clean records barely better
    assert without.loglik - 1e-3 <= with_terms.loglik <= without.loglik + 3.0
    dirty = _misread(clean)
    fits = {lf.model: lf for lf in compare_laws(dirty, Z_L)}
    assert fits["one_zone"].preferred
    assert fits["one_zone"].estimate["p_misread"] > 0.005
    assert fits["one_zone"].estimate["alpha"] == pytest.approx(TRUTH["one_zone"][0], rel=0.05)


# 26 markers of one simulated 55°/40 test: the ellipse law's BFGS stops on a precision loss
# with the gradient still large (a real stop, not a constructed one)
PRECISION_LOSS_MARKERS = [35, 37, 65, 106, 142, 145, 164, 216, 290, 319, 408, 419, 449, 488, 502, 547, 553, 566,
                          608, 635, 648, 650, 654, 681, 688, 715]


def test_an_optimiser_stop_is_said_in_the_users_words_not_scipys():
    from pipeline.model.synthetic import Layout, simulated_observations, table1_schemes

    obs = simulated_observations(table1_schemes()[0], Layout(), [1], unit="dm")
    mask = np.zeros(obs.x.size, bool)
    mask[PRECISION_LOSS_MARKERS] = True
    lf = fit_law(make_law("ellipse"), obs.subset(mask))
    assert lf.status == "failed" and lf.message.startswith("did not converge: ")
    assert "Desired error" not in lf.message and "precision loss" not in lf.message
    assert "largest gradient component" in lf.message  # what is left undone, in the checks' own terms


@pytest.mark.parametrize("message, success, expected", [
    ("Desired error not necessarily achieved due to precision loss.", True, ""),
    ("Optimization terminated successfully.", True, ""),
    ("Desired error not necessarily achieved due to precision loss.", False,
     "the optimiser could gain nothing more within the likelihood's rounding"),
    ("Maximum number of iterations has been exceeded.", False, "the optimiser ran out of iterations"),
    ("NaN result encountered.", False, "the likelihood was not a number"),
    ("The maximum number of function evaluations is exceeded.", False,
     "the optimiser ran out of function evaluations"),
    ("something new from a later SciPy", False, "the optimiser stopped early"),
])
def test_optimiser_messages_have_one_translation(message, success, expected):
    from pipeline.model.fits.status import optimiser_stop

    said = optimiser_stop(message, success)
    assert said.startswith(expected) if expected else said == ""
    assert message.rstrip(".") not in said
