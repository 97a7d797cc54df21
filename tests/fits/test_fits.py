"""Recovery tests: simulate from known parameters, fit them back (seeded)."""

import math
import warnings

import numpy as np
import pytest

from pipeline.model.fits import FLOW_PARAMETERS, fit_scheme
from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.synthetic import Layout, SchemeSpec, simulated_observations, table1_schemes
from pipeline.model.theory import TwoZoneParams

SPEC = table1_schemes()[1]  # 55 degrees, 32 cm
OFF_TABLE = SchemeSpec(60.0, 300.0, TwoZoneParams(1.2, 1.2, 0.6, 0.8, 2.5, 2.0, 60.0))


@pytest.fixture(scope="module")
def pooled():
    return simulated_observations(SPEC, Layout(), [101, 102, 103])


@pytest.mark.parametrize("spec", [SPEC, OFF_TABLE], ids=["55-32", "off-table"])
def test_censored_fit_recovers_the_truth_within_its_uncertainty(spec):
    obs = simulated_observations(spec, Layout(), [7, 8, 9])
    res = fit_scheme(obs, "censored", spec.params.z_l)
    assert res.status == "ok", res.message
    for name in FLOW_PARAMETERS:
        truth = getattr(spec.params, name)
        assert abs(res.estimate[name] - truth) <= 4 * res.se[name], (name, res.estimate[name], truth, res.se[name])
        assert res.ci_low[name] < res.estimate[name] < res.ci_high[name]
    for name in ("alpha", "beta", "f"):
        assert res.estimate[name] == pytest.approx(getattr(spec.params, name), rel=0.05)
    assert res.estimate["sigma"] == pytest.approx(0.12, rel=0.15)
    assert 0.9 < res.r_a <= 1 and 0.9 < res.r_b <= 1
    assert res.n_tests == 3 and res.n_markers == obs.x.size


def test_paper_fit_runs_the_two_zones_in_turn(pooled):
    res = fit_scheme(pooled, "paper", SPEC.params.z_l)
    assert res.usable, res.message
    assert res.estimate["alpha"] == pytest.approx(SPEC.params.alpha, rel=0.05)
    assert res.estimate["beta"] == pytest.approx(SPEC.params.beta, rel=0.05)
    assert res.status == "ok" and res.message == ""  # a good fit says nothing more


def test_z_l_is_estimated_within_one_marker_level_when_not_given(pooled):
    res = fit_scheme(pooled, "censored", None)
    assert res.z_l_source == "estimated"
    assert abs(res.z_l - SPEC.params.z_l) < 0.5  # dm: one 50 mm level
    assert res.z_l_low <= res.z_l <= res.z_l_high


def _degenerate(obs: MarkerObservations, **changes) -> MarkerObservations:
    values = dict(x=obs.x, z=obs.z, ln_lo=obs.ln_lo, ln_hi=obs.ln_hi, test_index=obs.test_index,
                  dip_deg=obs.dip_deg, unit=obs.unit)
    values.update(changes)
    return MarkerObservations(**values)


@pytest.mark.parametrize("case", ["nothing drawn", "one level", "no markers", "all zone A"])
@pytest.mark.parametrize("method", ["censored", "paper"])
def test_degenerate_data_give_a_failed_result_with_a_reason(pooled, case, method):
    obs = pooled
    if case == "nothing drawn":
        obs = _degenerate(obs, ln_lo=np.full(obs.x.size, 3.0), ln_hi=np.full(obs.x.size, np.inf))
    elif case == "one level":
        obs = obs.subset(np.isclose(obs.z, 1.0))
    elif case == "no markers":
        obs = obs.subset(np.zeros(obs.x.size, bool))
    elif case == "all zone A":
        obs = obs.subset(obs.z <= SPEC.params.z_l)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = fit_scheme(obs, method, SPEC.params.z_l)
        estimated = fit_scheme(obs, method, None)
    assert res.status == "failed" and res.message
    assert all(math.isnan(v) for v in res.estimate.values())
    if case == "all zone A":  # estimating z_L splits them into two zones: a fit, not a crash
        levels = np.unique(obs.z)
        assert estimated.usable and estimated.z_l_source == "estimated", estimated.message
        assert levels[0] < estimated.z_l < levels[-1]  # inside the markers' levels [dm]
        for name in ("alpha", "beta"):  # the lower levels still carry zone A's law
            assert estimated.estimate[name] == pytest.approx(getattr(SPEC.params, name), rel=0.05), name
    else:
        assert estimated.status == "failed" and estimated.message


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="unknown fit method"):
        fit_scheme(simulated_observations(SPEC, Layout(), [1]), "magic", 2.0)


@pytest.mark.parametrize("method", ["censored", "robust"])
def test_an_estimated_z_l_widens_the_other_intervals_and_has_its_own(pooled, method):
    estimated = fit_scheme(pooled, method, None)
    at_best = fit_scheme(pooled, method, estimated.z_l)  # the same level, taken as known
    assert estimated.status == "ok", estimated.message
    assert estimated.z_l_low < estimated.z_l < estimated.z_l_high
    assert estimated.z_l_high - estimated.z_l_low < 1.0  # dm: the profile is informative
    wider = 0
    for name in (*FLOW_PARAMETERS, "sigma"):
        assert estimated.estimate[name] == pytest.approx(at_best.estimate[name], rel=1e-3)
        w_est = math.log(estimated.ci_high[name] / estimated.ci_low[name])
        w_given = math.log(at_best.ci_high[name] / at_best.ci_low[name])
        assert w_est >= w_given * (1 - 1e-3), name
        wider += w_est > w_given * 1.01
    assert wider >= 1  # z_L's uncertainty reaches at least one parameter


def test_the_paper_fit_model_at_a_huge_step_warns_nothing():
    """LM may try ln alpha = 800: exp overflows to inf inside the fit, silently."""
    from pipeline.model.fits.paper import _model

    obs = simulated_observations(SPEC, Layout(), [1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mu, jac = _model(np.array([800.0, 0.0]), ("alpha", "beta"), dict(alpha1=1.0, beta1=1.0, f=1.0),
                         obs.x, obs.z, 2.2, 55.0)
    assert mu.shape == obs.x.shape and jac.shape == (obs.x.size, 2)
    assert np.all(np.isnan(mu)) and np.all(jac == 0)  # no model there: LM backs off
