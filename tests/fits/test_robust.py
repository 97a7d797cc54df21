"""The robust fit on contaminated records, its suspect markers, and what status means."""

import dataclasses
import math

import numpy as np
import pytest

from pipeline.model.fits import FLOW_PARAMETERS, fit_scheme
from pipeline.model.fits.censored import fit_censored
from pipeline.model.fits.robust import SUSPECT_PROBABILITY, fit_robust
from pipeline.model.fits.status import run_checks, status_of
from pipeline.model.synthetic import Layout, contaminate_observations, simulated_observations, table1_schemes

SPEC = table1_schemes()[1]  # 55 degrees, 32 cm, z_L 2.2 dm
Z_L = SPEC.params.z_l


@pytest.fixture(scope="module")
def clean():
    return simulated_observations(SPEC, Layout(), [31, 32, 33])


@pytest.fixture(scope="module")
def dirty(clean):
    return contaminate_observations(clean, misread=0.02, lost=0.05, seed=7)


def test_contamination_changes_the_stated_share_of_drawn_markers(clean, dirty):
    n_drawn = clean.drawn.sum()
    assert clean.drawn.sum() - dirty.drawn.sum() == round(0.05 * n_drawn)
    changed = (dirty.step != clean.step) & dirty.drawn
    assert 0 < changed.sum() <= round(0.02 * n_drawn)
    i = np.flatnonzero(changed)[0]  # the interval follows the recorded step
    assert dirty.ln_hi[i] == clean.ln_cum[clean.test_index[i]][dirty.step[i] - 1]


def test_on_clean_records_robust_agrees_with_censored(clean):
    robust = fit_scheme(clean, "robust", Z_L)
    censored = fit_scheme(clean, "censored", Z_L)
    assert robust.status == "ok" and robust.message == "", robust.message
    assert robust.estimate["p_misread"] < 0.005 and robust.estimate["p_lost"] < 0.01
    for name in ("alpha", "beta", "f", "sigma"):
        assert robust.estimate[name] == pytest.approx(censored.estimate[name], rel=0.01)


def test_robust_recovers_the_truth_and_the_contamination_where_censored_does_not(dirty):
    robust = fit_scheme(dirty, "robust", Z_L)
    censored = fit_censored(dirty, Z_L)
    assert robust.status == "ok", robust.message
    for name in ("alpha", "beta", "f"):
        assert robust.estimate[name] == pytest.approx(getattr(SPEC.params, name), rel=0.03)
    assert robust.estimate["sigma"] == pytest.approx(0.12, rel=0.1)
    assert abs(robust.estimate["p_lost"] - 0.05) < 3 * robust.se["p_lost"] + 0.005
    assert robust.ci_low["p_misread"] < 0.02 < robust.ci_high["p_misread"] or \
        abs(robust.estimate["p_misread"] - 0.02) < 0.01
    worst = max(abs(censored.estimate[k] / getattr(SPEC.params, k) - 1) for k in FLOW_PARAMETERS)
    assert not censored.usable or worst > 0.1  # the contamination-free model is thrown off


def test_suspect_markers_are_mostly_the_contaminated_ones(clean, dirty):
    res = fit_scheme(dirty, "robust", Z_L)
    lost = {(s.test_index, s.marker_id) for s in res.suspects if s.kind == "lost"}
    truly_lost = {(int(t), str(m)) for t, m, c, d in zip(dirty.test_index, dirty.marker_id, clean.drawn, dirty.drawn)
                  if c and not d}
    assert len(lost & truly_lost) >= 0.5 * len(truly_lost)
    assert len(lost - truly_lost) <= 0.2 * len(lost)
    for s in res.suspects:
        assert s.probability >= SUSPECT_PROBABILITY
        assert s.kind in ("misread", "lost")
        assert (s.recorded_step == 0) == (s.kind == "lost")
        assert s.expected_low == 0 or s.expected_high == 0 or s.expected_low <= s.expected_high


def test_per_repetition_fits_can_hold_the_contamination_fixed(dirty):
    one = dirty.subset(dirty.test_index == 0)
    res = fit_robust(one, Z_L, fixed=(0.02, 0.05))
    assert res.usable, res.message
    assert res.estimate["p_misread"] == 0.02 and res.se["p_misread"] == 0.0


def _step_one(obs):
    """Every drawn marker recorded in step 1."""
    k = np.where(obs.drawn, 1, 0)
    return dataclasses.replace(obs, step=k, ln_lo=np.where(obs.drawn, -np.inf, obs.ln_lo),
                               ln_hi=np.where(obs.drawn, np.array([c[0] for c in obs.ln_cum])[obs.test_index],
                                              np.inf))


@pytest.mark.parametrize("method", ["censored", "paper", "robust"])
@pytest.mark.parametrize("z_l", [Z_L, None], ids=["given", "estimated"])
def test_a_scheme_drawn_entirely_in_step_one_is_never_ok(clean, method, z_l):
    res = fit_scheme(_step_one(clean), method, z_l)
    assert res.status != "ok", res
    assert res.message


@pytest.mark.parametrize("method", ["censored", "robust"])
def test_a_scheme_with_nothing_drawn_fails(clean, method):
    nothing = dataclasses.replace(clean, ln_lo=np.full(clean.x.size, 4.0), ln_hi=np.full(clean.x.size, np.inf),
                                  step=np.zeros(clean.x.size, int))
    assert fit_scheme(nothing, method, Z_L).status == "failed"


START = dict(alpha=1.0, beta=1.0, alpha1=0.5, beta1=1.0, f=2.0, sigma=0.3)
PD = np.diag([2.0, 3.0])


def test_a_fit_that_never_left_its_start_is_suspect():
    failed = run_checks(grad=np.zeros(2), hess=PD, estimate=dict(START), start=START)
    assert list(failed) == ["moved"]
    assert status_of(failed)[0] == "suspect"


@pytest.mark.parametrize("estimate, grad, hess, check", [
    (dict(START, alpha1=1e-3), np.zeros(2), PD, "bounds"),
    (dict(START, alpha=1.3, sigma=7.8), np.zeros(2), PD, "scatter"),
    (dict(START, alpha=1.3), np.array([0.5, 0.0]), PD, "converged"),
    (dict(START, alpha=1.3), np.zeros(2), np.diag([1.0, -1.0]), "information"),
    (dict(START, alpha=1.3, p_lost=0.49), np.zeros(2), PD, "bounds"),
])
def test_each_check_names_itself_when_it_fails(estimate, grad, hess, check):
    failed = run_checks(grad=grad, hess=hess, estimate=estimate, start=START)
    assert list(failed) == [check]
    status, message = status_of(failed)
    assert status == "suspect" and message
    if check == "bounds":
        assert message.startswith("at a bound: ")


def test_all_checks_passing_is_ok_with_no_message():
    assert status_of(run_checks(grad=np.zeros(2), hess=PD, estimate=dict(START, alpha=1.3), start=START)) == ("ok", "")


def test_contamination_estimates_are_nan_on_failure(clean):
    res = fit_scheme(clean.subset(clean.z <= Z_L), "robust", Z_L)
    assert res.status == "failed" and math.isnan(res.estimate["p_lost"])
