"""The held-out check (pipeline.validation): folds, PITs, the preferred law's check."""

import numpy as np

from pipeline.comparison import compare_laws
from pipeline.fits import DEFAULT_METHOD, fit_scheme
from pipeline.laws import make_law
from pipeline.laws.simulate import simulate_law_observations
from pipeline.simulate import Layout, simulated_observations, table1_schemes
from pipeline.validation import leave_one_out, two_zone_folds, validate_scheme

SPEC = table1_schemes()[1]


def test_every_marker_of_every_left_out_repetition_is_predicted_and_reruns_are_identical():
    obs = simulated_observations(SPEC, Layout(), [41, 42, 43])
    z_l = SPEC.params.z_l
    pooled = fit_scheme(obs, DEFAULT_METHOD, z_l)
    first = validate_scheme(obs, pooled, [], lambda _: z_l, "key")
    check = first.checks[0]
    assert [c.model for c in first.checks] == ["two_zone"]
    assert check.status == "ok" and check.n_folds == 3 and check.n_markers == obs.x.size
    assert np.all(np.isfinite(first.heldout_pit)) and np.all(np.isfinite(first.residual))
    assert 0.85 <= check.coverage_90 <= 0.95 and check.ks_p_value > 0.01
    # the held-out PIT differs from the pooled one (other estimates), but not by much
    assert 0 < np.mean(np.abs(first.heldout_pit - first.pit)) < 0.05
    again = validate_scheme(obs, pooled, [], lambda _: z_l, "key")
    assert np.array_equal(again.heldout_pit, first.heldout_pit) and np.array_equal(again.pit, first.pit)
    other = validate_scheme(obs, pooled, [], lambda _: z_l, "another key")
    assert not np.array_equal(other.pit, first.pit)


def test_one_repetition_is_a_failed_check_not_a_crash():
    obs = simulated_observations(SPEC, Layout(), [44])
    pooled = fit_scheme(obs, DEFAULT_METHOD, SPEC.params.z_l)
    check = leave_one_out(obs, "two_zone", two_zone_folds(pooled, lambda _: SPEC.params.z_l), np.full(obs.x.size, .5))
    assert check.status == "failed" and check.n_folds == 0 and "at least 2" in check.message


def test_the_preferred_law_is_checked_too_when_it_is_not_two_zone():
    law = make_law("one_zone")
    obs = simulate_law_observations(law, np.array([1.3, 0.8]), [51, 52, 53], dip_deg=55.0)
    fits = compare_laws(obs, 2.5)
    assert [lf.model for lf in fits if lf.preferred] == ["one_zone"]
    sv = validate_scheme(obs, fit_scheme(obs, DEFAULT_METHOD, 2.5), fits, lambda _: 2.5, "k")
    by = {c.model: c for c in sv.checks}
    assert set(by) == {"two_zone", "one_zone"}
    assert by["one_zone"].status == "ok" and by["one_zone"].n_folds == 3
    assert 0.85 <= by["one_zone"].coverage_90 <= 0.95
    if by["two_zone"].n_markers:  # the two-zone model at the recorded z_L predicts one-zone data worse
        assert by["one_zone"].log_score > by["two_zone"].log_score
