"""One meaning of ``ok``: every law of the comparison is judged by the default fit's model checks.

``residuals`` (structure left in the randomized quantile residuals) and ``walls`` (an IEZ
beyond a known wall) judge one_zone, kinematic and ellipse as they judge the two-zone fit,
so a law that leaves structure, or flows through a wall, is not ``ok`` in
``model_comparison`` either.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.analysis.comparison import fit_law
from pipeline.analysis.heldout import marker_pits, predictor_of_law, uniforms_for
from pipeline.analysis.scheme import _judge_law_residuals
from pipeline.analysis.walls import Walls, law_beyond_shares, walls_reason
from pipeline.model.laws import make_law
from pipeline.model.stats.structure import check_law_residuals, check_residuals, law_structure_inputs
from pipeline.model.synthetic import Layout, contaminate_observations, simulated_observations, table1_schemes

SPEC = table1_schemes()[0]  # 55 deg / 40 cm: zone B's axis leans at 55 deg above z_L = 2.5 dm
ZONE_A_ONLY = dataclasses.replace(SPEC, params=dataclasses.replace(SPEC.params, z_l=50.0))  # one_zone's law itself


def law_check(obs, model, key="k"):
    lf = fit_law(make_law(model), obs)
    pred = predictor_of_law(lf)
    _, residual, _ = marker_pits(obs, pred, uniforms_for(key, obs.x.size))
    return lf, check_law_residuals(obs, pred.mu(obs.x, obs.z), lf.estimate, residual, suspect_probability=0.5,
                                   rng=1)


def test_a_vertical_axis_law_on_an_inclined_zone_b_leaves_a_flank_and_fails():
    obs = simulated_observations(SPEC, Layout(), [101, 102, 103])
    lf, check = law_check(obs, "one_zone")
    assert lf.status == "ok"  # the optimiser's checks alone pass it
    assert not check.passed and check.asymmetry.verdict == "fail", check.message
    assert "flank" in check.message and "Holm" in check.message


def test_the_law_that_made_the_data_passes():
    obs = simulated_observations(ZONE_A_ONLY, Layout(), [101, 102, 103])
    _, check = law_check(obs, "one_zone")
    assert check.passed and check.applicable, check.message


def test_a_laws_suspects_are_its_own_posteriors_and_the_check_is_check_residuals_on_its_inputs():
    obs = contaminate_observations(simulated_observations(ZONE_A_ONLY, Layout(), [301, 302]), 0.03, 0.06, seed=4)
    lf = fit_law(make_law("one_zone"), obs)
    assert lf.estimate["p_misread"] > 0
    pred = predictor_of_law(lf)
    mu = pred.mu(obs.x, obs.z)
    inputs = law_structure_inputs(obs, mu, lf.estimate, 0.5)
    np.testing.assert_array_equal(inputs.offset, obs.x)  # the vertical axis
    altered = np.asarray(obs.step) != np.asarray(simulated_observations(ZONE_A_ONLY, Layout(), [301, 302]).step)
    assert inputs.suspect.sum() > 0 and (inputs.suspect & altered).sum() >= 0.8 * inputs.suspect.sum()
    assert law_structure_inputs(obs, mu, lf.estimate, 0.999).suspect.sum() < inputs.suspect.sum()
    _, residual, _ = marker_pits(obs, pred, uniforms_for("w", obs.x.size))
    direct = check_residuals(obs.x, obs.z, obs.test_index, residual, inputs.offset, inputs.informative,
                             inputs.suspect, inputs.detection_weight, rng=3, unit=obs.unit)
    got = check_law_residuals(obs, mu, lf.estimate, residual, suspect_probability=0.5, rng=3)
    assert repr(got) == repr(direct)


def test_the_comparisons_laws_are_marked_suspect_by_residuals_with_the_reason():
    obs = simulated_observations(SPEC, Layout(), [101, 102, 103])
    laws = [fit_law(make_law(m), obs) for m in ("one_zone", "kinematic")]
    assert all(lf.status == "ok" for lf in laws)
    _judge_law_residuals(laws, obs, "scheme-key")
    for lf in laws:
        assert lf.status == "suspect" and "residuals" in lf.checks_failed, lf.message
        assert "residuals: asymmetry" in lf.message
    clean = simulated_observations(ZONE_A_ONLY, Layout(), [101, 102, 103])
    one = fit_law(make_law("one_zone"), clean)
    _judge_law_residuals([one], clean, "scheme-key")
    assert one.status == "ok" and one.checks_failed == ()


def cell_count_share(law, theta, height, walls: Walls, cot, n=900):
    """Independent reference: raster cells with ln Q0 at most the apex's, beyond a wall."""
    ln_qf = law.log_discharge(np.array([0.0]), np.array([height]), theta)[0]
    z = (np.arange(n) + 0.5) / n * height
    x = np.linspace(-3.0, 3.0, 4 * n)
    xx, zz = np.meshgrid(x, z)
    inside = law.log_discharge(xx.ravel(), zz.ravel(), theta).reshape(xx.shape) <= ln_qf
    beyond = np.zeros_like(inside)
    if walls.footwall_x0 is not None:
        beyond |= xx > walls.footwall_x0 + zz * cot
    if walls.hanging_wall_x0 is not None:
        beyond |= xx < walls.hanging_wall_x0 + zz * cot
    return float((inside & beyond).sum() / inside.sum())


@pytest.mark.parametrize("model", ["one_zone", "kinematic", "ellipse"])
def test_a_laws_share_beyond_the_walls_matches_a_cell_count_of_its_own_discharge(model):
    obs = simulated_observations(SPEC, Layout(), [101])
    lf = fit_law(make_law(model), obs)
    law = make_law(model)
    theta = np.array([lf.estimate[k] for k in law.names])
    walls = Walls(0.3, -0.5)
    cot = 1.0 / np.tan(np.radians(SPEC.dip_deg))
    shares = law_beyond_shares(np.array([2.0, 4.0]), law, theta, SPEC.dip_deg, walls)
    for h, share in zip((2.0, 4.0), shares):
        assert share == pytest.approx(cell_count_share(law, theta, h, walls, cot), abs=0.006)
    assert shares.max() > 0.05 and walls_reason(np.array([2.0, 4.0]), shares) is not None
    far = law_beyond_shares(np.array([2.0]), law, theta, SPEC.dip_deg, Walls(40.0, -40.0))
    assert far[0] == 0.0 and walls_reason(np.array([2.0]), far) is None


@pytest.mark.parametrize("p_misread, p_lost", [(0.03, 0.0), (0.0, 0.06), (0.03, 0.06), (0.0, 0.0)])
def test_a_laws_inputs_value_by_value_with_either_share_alone_or_none(p_misread, p_lost):
    from pipeline.model.stats.contaminated import marker_posteriors
    from pipeline.model.stats.structure import (detectable_markers, detection_weights, drawn_probability,
                                                informative_markers)
    from pipeline.model.theory import log_discharge

    obs = contaminate_observations(simulated_observations(ZONE_A_ONLY, Layout(), [301, 302]), 0.03, 0.06, seed=4)
    mu = log_discharge(obs.x, obs.z, ZONE_A_ONLY.params)  # the law that made the markers, with their scatter
    sigma = Layout().sigma
    inputs = law_structure_inputs(obs, mu, dict(sigma=sigma, p_misread=p_misread, p_lost=p_lost), 0.5)
    post_m, post_l = marker_posteriors(mu, sigma, obs.ln_lo, obs.ln_hi, obs.ln_total(), obs.n_steps(), p_misread,
                                       p_lost)
    suspect = (post_m >= 0.5) | (post_l >= 0.5)
    assert inputs.suspect.dtype == bool and inputs.suspect.shape == (obs.x.size,)
    np.testing.assert_array_equal(inputs.suspect, suspect)
    assert suspect.any() == (p_misread > 0 or p_lost > 0)  # each share alone calls some markers suspect
    assert inputs.offset.dtype == float
    np.testing.assert_array_equal(inputs.offset, obs.x)
    d = drawn_probability(mu, sigma, obs.ln_total())
    np.testing.assert_array_equal(inputs.drawn_probability, d)
    np.testing.assert_array_equal(inputs.informative, informative_markers(mu, sigma, obs.ln_cum, obs.test_index))
    weight = detection_weights(mu, sigma, obs.ln_cum, obs.test_index, p_misread, p_lost)
    if p_misread == p_lost == 0:  # no contamination: uniform over where an error could be seen
        weight = detectable_markers(d, obs.drawn, suspect).astype(float)
        assert weight.any()
    np.testing.assert_array_equal(inputs.detection_weight, weight)


def test_a_laws_check_draws_from_seed_0_unless_told_and_is_the_check_on_its_inputs():
    obs = contaminate_observations(simulated_observations(ZONE_A_ONLY, Layout(), [301, 302]), 0.03, 0.06, seed=4)
    from pipeline.model.theory import log_discharge

    mu = log_discharge(obs.x, obs.z, ZONE_A_ONLY.params)
    estimate = dict(sigma=Layout().sigma, p_misread=0.03, p_lost=0.06)
    residual = np.random.default_rng(2).normal(size=obs.x.size)
    default = check_law_residuals(obs, mu, estimate, residual, suspect_probability=0.5)
    assert repr(default) == repr(check_law_residuals(obs, mu, estimate, residual, suspect_probability=0.5, rng=0))
    inputs = law_structure_inputs(obs, mu, estimate, 0.5)
    direct = check_residuals(obs.x, obs.z, obs.test_index, residual, inputs.offset, inputs.informative,
                             inputs.suspect, inputs.detection_weight, rng=0, n_permutations=99, level=0.2,
                             unit=obs.unit)
    told = check_law_residuals(obs, mu, estimate, residual, suspect_probability=0.5, rng=0, n_permutations=99,
                               level=0.2)
    assert repr(told) == repr(direct) and told.level == 0.2


def test_a_share_the_fit_left_undefined_counts_as_zero():
    obs = contaminate_observations(simulated_observations(ZONE_A_ONLY, Layout(), [301, 302]), 0.03, 0.06, seed=4)
    from pipeline.model.theory import log_discharge

    mu = log_discharge(obs.x, obs.z, ZONE_A_ONLY.params)
    undefined = law_structure_inputs(obs, mu, dict(sigma=Layout().sigma, p_misread=np.nan, p_lost=0.06), 0.5)
    zero = law_structure_inputs(obs, mu, dict(sigma=Layout().sigma, p_misread=0.0, p_lost=0.06), 0.5)
    for a, b in zip(dataclasses.astuple(undefined), dataclasses.astuple(zero)):
        np.testing.assert_array_equal(a, b)
