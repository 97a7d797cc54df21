"""The held-out check (pipeline.analysis.heldout): folds, PITs, the preferred law's check."""

import dataclasses

import numpy as np

from pipeline.analysis.comparison import compare_laws
from pipeline.analysis.heldout import leave_one_out, two_zone_folds, uniforms_for, validate_scheme
from pipeline.model.fits import DEFAULT_METHOD, fit_scheme
from pipeline.model.laws import make_law
from pipeline.model.synthetic import Layout, simulate_law_observations, simulated_observations, table1_schemes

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


def test_a_suspect_fold_or_unpredicted_markers_make_the_check_suspect_and_name_the_test():
    obs = simulated_observations(SPEC, Layout(), [61, 62, 63])
    pooled = fit_scheme(obs, DEFAULT_METHOD, SPEC.params.z_l)
    honest = two_zone_folds(pooled, lambda _: SPEC.params.z_l)

    def second_fold_suspect(train, held_out):
        pred, status, message = honest(train, held_out)
        return (pred, "suspect", "bounds: alpha1 at its edge") if held_out == 1 else (pred, status, message)

    labels = ["D55-W32-R1", "D55-W32-R2", "D55-W32-R3"]
    v = uniforms_for("k", obs.x.size)
    check = leave_one_out(obs, "two_zone", second_fold_suspect, v, labels)
    assert check.status == "suspect" and check.n_folds == 3 and check.n_markers == obs.x.size
    assert "D55-W32-R2 left out: the fold's fit is suspect (bounds: alpha1 at its edge)" in check.message
    assert leave_one_out(obs, "two_zone", honest, v, labels).status == "ok"

    def nan_predictor(train, held_out):
        pred, status, message = honest(train, held_out)
        if held_out == 2:  # a predictor whose ln Q0 is NaN for every marker
            pred = dataclasses.replace(pred, mu=lambda x, z: np.full(np.shape(x), np.nan))
        return pred, status, message

    check = leave_one_out(obs, "two_zone", nan_predictor, v, labels)
    held = int((obs.test_index == 2).sum())
    assert check.status == "suspect" and check.n_folds == 2 and check.n_markers == obs.x.size - held
    assert f"D55-W32-R3 left out: {held} of {held} markers without a finite PIT" in check.message
