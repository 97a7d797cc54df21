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
        pred, status, message, checks = honest(train, held_out)
        if held_out == 1:
            return pred, "suspect", "at a bound: alpha1", {"bounds"}
        return pred, status, message, checks

    labels = ["D55-W32-R1", "D55-W32-R2", "D55-W32-R3"]
    v = uniforms_for("k", obs.x.size)
    check = leave_one_out(obs, "two_zone", second_fold_suspect, v, labels)
    assert check.status == "suspect" and check.n_folds == 3 and check.n_markers == obs.x.size
    assert "D55-W32-R2 left out: the fold's fit is suspect (at a bound: alpha1)" in check.message
    assert leave_one_out(obs, "two_zone", honest, v, labels).status == "ok"

    def nan_predictor(train, held_out):
        pred, status, message, checks = honest(train, held_out)
        if held_out == 2:  # a predictor whose ln Q0 is NaN for every marker
            pred = dataclasses.replace(pred, mu=lambda x, z: np.full(np.shape(x), np.nan))
        return pred, status, message, checks

    check = leave_one_out(obs, "two_zone", nan_predictor, v, labels)
    held = int((obs.test_index == 2).sum())
    assert check.status == "suspect" and check.n_folds == 2 and check.n_markers == obs.x.size - held
    assert f"D55-W32-R3 left out: {held} of {held} markers without a finite PIT" in check.message


# --- the folds never see their held-out test -----------------------------------------------


def _odd_one_out():
    """Three repetitions of which the third was drawn from other parameters (a zone B half
    as wide): a fit that saw it predicts it measurably better than one that did not."""
    from pipeline.model.synthetic import SchemeSpec

    p = SPEC.params
    other = SchemeSpec(SPEC.dip_deg, SPEC.ore_width_mm, dataclasses.replace(p, beta1=0.5 * p.beta1, f=1.2 * p.f))
    same = simulated_observations(SPEC, Layout(), [71, 72])
    odd = simulated_observations(other, Layout(), [73])
    cat = lambda a, b: np.concatenate([a, b])  # noqa: E731
    return dataclasses.replace(
        same, x=cat(same.x, odd.x), z=cat(same.z, odd.z), ln_lo=cat(same.ln_lo, odd.ln_lo),
        ln_hi=cat(same.ln_hi, odd.ln_hi), test_index=cat(same.test_index, odd.test_index + 2),
        step=cat(same.step, odd.step), ln_cum=(*same.ln_cum, *odd.ln_cum), marker_id=cat(same.marker_id, odd.marker_id))


def test_a_fold_predicts_its_held_out_test_only_from_the_others():
    obs = _odd_one_out()
    z_l = SPEC.params.z_l
    pooled = fit_scheme(obs, DEFAULT_METHOD, z_l)
    honest = two_zone_folds(pooled, lambda _: z_l)

    def leaky(train, held_out):  # the leak this test must catch: the fold fits every marker
        return honest(obs, held_out)

    v = uniforms_for("leak", obs.x.size)
    held = obs.test_index == 2

    def odd_log_score(fold_fit):
        from pipeline.analysis.heldout import marker_pits

        seen = []

        def spy(train, held_out):
            out = fold_fit(train, held_out)
            if held_out == 2:
                seen.append(out[0])
            return out

        leave_one_out(obs, "two_zone", spy, v)
        return float(np.mean(marker_pits(obs.subset(held), seen[0], v[held])[2]))

    # seeing the odd test improves its prediction: by far more than the margin asserted below
    assert odd_log_score(leaky) > odd_log_score(honest) + 0.02


def test_a_folds_z_l_comes_from_its_own_tests_never_the_held_out_one(monkeypatch):
    from pipeline.analysis import heldout
    from pipeline.analysis.scheme import SchemeData, TestInfo

    tests = tuple(TestInfo(i, f"T{i}", i + 1, f"{i}" * 64, z) for i, z in enumerate((0.20, 0.25, 0.30)))
    data = SchemeData(1, 55.0, 0.4, tests, simulated_observations(SPEC, Layout(), [81, 82, 83]))
    fold_z_l = data.fold_z_l("dm")
    assert [fold_z_l(i) for i in range(3)] == [2.75, 2.5, 2.25]  # the mean of the other two, in dm
    unrecorded = SchemeData(1, 55.0, 0.4, tuple(dataclasses.replace(t, z_demarcation_m=None) for t in tests),
                            data.observations)
    assert unrecorded.fold_z_l("dm")(0) is None  # estimated in the fold, not the pooled estimate

    calls = []
    real = heldout.fit_scheme

    def spy(obs, method, z_l=None, **options):
        calls.append((obs.x.size, z_l, options))
        res = real(obs, method, z_l, **options)
        fits.append(res)
        return res

    fits = []
    monkeypatch.setattr(heldout, "fit_scheme", spy)
    obs = data.observations
    pooled = real(obs, DEFAULT_METHOD, None)
    train = obs.subset(obs.test_index != 0)
    pred, status, _, _ = heldout.two_zone_folds(pooled, unrecorded.fold_z_l("dm"))(train, 0)
    n_train = int((obs.test_index != 0).sum())
    assert calls and all(size == n_train for size, _, _ in calls)  # the fold's markers only
    assert calls[0][1] is None  # z_L profiled in the fold, started from the pooled profile (for speed)
    assert calls[0][2]["warm"] is pooled.z_l_profile_estimates and pooled.z_l_profile_estimates
    assert calls[0][2]["warm_profile"] is pooled.z_l_profile
    assert status == fits[0].status != "failed" and pred is not None  # the fold's own fit predicts
    np.testing.assert_array_equal(pred.mu(obs.x, obs.z), heldout.predictor_of_fit(fits[0]).mu(obs.x, obs.z))
    calls.clear()  # a recorded z_L: the fold's own mean (2.75 dm leaving T0 out), not the scheme's 2.5
    heldout.two_zone_folds(pooled, fold_z_l)(train, 0)
    assert calls[0][1] == 2.75


def test_a_folds_profile_started_from_the_pooled_one_finds_the_same_optimum():
    spec = table1_schemes()[5]  # 45 degrees: no z_demarcation recorded
    obs = simulated_observations(spec, Layout(), [91, 92, 93])
    pooled = fit_scheme(obs, DEFAULT_METHOD, None)
    train = obs.subset(obs.test_index != 1)
    fresh = fit_scheme(train, DEFAULT_METHOD, None)
    warm = fit_scheme(train, DEFAULT_METHOD, None, warm=pooled.z_l_profile_estimates, warm_profile=pooled.z_l_profile)
    assert warm.objective <= fresh.objective + 1e-6 and abs(warm.z_l - fresh.z_l) < 0.01
    assert len(warm.z_l_profile[0]) < len(fresh.z_l_profile[0])  # it profiled near the pooled optimum only


def test_a_fold_keeps_the_better_of_its_own_start_and_the_pooled_start(monkeypatch):
    from pipeline.analysis import heldout

    obs = simulated_observations(SPEC, Layout(), [81, 82, 83])
    z_l = SPEC.params.z_l
    pooled = fit_scheme(obs, DEFAULT_METHOD, z_l)
    train = obs.subset(obs.test_index != 0)
    fresh = fit_scheme(train, DEFAULT_METHOD, z_l)
    real = heldout.FITTERS[DEFAULT_METHOD]
    starts = []

    def carried_fit(o, z, start, shift):
        # the fold's fit from the pooled start, made to land elsewhere (a 10 % larger alpha) with
        # an objective ``shift`` away from the fold's own
        starts.append((o.x.size, z, start))
        res = real(o, z, start=start)
        res.estimate = dict(res.estimate, alpha=1.1 * res.estimate["alpha"])
        res.objective = fresh.objective + shift
        return res

    xs, zs = obs.x[:50], obs.z[:50]
    own = heldout.predictor_of_fit(fresh).mu(xs, zs)
    for shift, carried_kept in ((+5.0, False), (-0.5, True)):  # better by half a log-likelihood unit: kept
        monkeypatch.setattr(heldout, "FITTERS", {DEFAULT_METHOD: lambda o, z, start=None: carried_fit(o, z, start,
                                                                                                      shift)})
        starts.clear()
        pred, status, _, _ = two_zone_folds(pooled, lambda _: z_l)(train, 0)
        assert starts == [(train.x.size, z_l, pooled.estimate)]  # the fold's markers, its z_L, the pooled start
        if carried_kept:  # the carried fit is better: it is kept
            assert not np.allclose(pred.mu(xs, zs), own) and status in ("ok", "suspect")
        else:  # the carried fit is worse: the fold's own start decides
            np.testing.assert_array_equal(pred.mu(xs, zs), own)

    def unlucky(o, z, start=None):
        raise np.linalg.LinAlgError("singular matrix")

    monkeypatch.setattr(heldout, "FITTERS", {DEFAULT_METHOD: unlucky})  # a start that raises: the own start decides
    pred, status, _, _ = two_zone_folds(pooled, lambda _: z_l)(train, 0)
    np.testing.assert_array_equal(pred.mu(xs, zs), own)


def test_a_laws_fold_starts_from_the_laws_pooled_estimates(monkeypatch):
    from pipeline.analysis import heldout
    from pipeline.analysis.comparison import fit_law
    from pipeline.analysis.heldout import law_folds

    obs = simulated_observations(SPEC, Layout(), [81, 82, 83])
    pooled = fit_law(make_law("one_zone"), obs)
    starts = []

    def spy(law, train, *args, **kw):
        starts.append((law.name, train.x.size, kw.get("start")))
        return fit_law(law, train, *args, **kw)

    monkeypatch.setattr(heldout, "fit_law", spy)
    train = obs.subset(obs.test_index != 2)
    pred, status, _, _ = law_folds(pooled)(train, 2)
    assert starts == [("one_zone", train.x.size, pooled.estimate)] and pred is not None and status != "failed"
