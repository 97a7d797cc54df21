"""Advice: the greedy picks against brute force, repetitions and step mass against the targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.model.design.advice import (
    candidate_grid,
    candidate_information,
    factor,
    greedy_design,
    largest_step,
    repetitions_needed,
    target_weights,
)
from pipeline.model.design.information import ModelPoint, TestPlan, information, precision
from pipeline.model.synthetic import Layout, table1_schemes

SPEC = table1_schemes()[0]
PT = ModelPoint(SPEC.params, 0.12)
LAYOUT = Layout(step_mass_cv=0.0)
LN_UNIT = math.log(LAYOUT.bulk_density_kg_m3 * LAYOUT.model_thickness_mm * 1e-3 * 0.01)  # kg per dm**2
TOTAL = 140.0  # kg
CUM = np.log(2.0 * np.arange(1, 71)) - LN_UNIT


@pytest.fixture(scope="module")
def candidates():
    x, z = candidate_grid(0.5, 6.0, 4.0, 12, 30, SPEC.params.z_l, SPEC.params.cot_dip)
    return x, z, candidate_information(x, z, CUM, PT)


def test_factor_reproduces_each_information(candidates):
    infos = candidates[2]
    v = factor(infos)
    np.testing.assert_allclose(np.einsum("npr,nqr->npq", v, v), infos, atol=1e-9 * np.abs(infos).max())


def test_greedy_design_among_candidates_without_information_takes_them_in_order():
    x, z = candidate_grid(5000.0, 6000.0, 300.0, 4, 5, SPEC.params.z_l, SPEC.params.cot_dip)  # far beyond the draw
    infos = candidate_information(x, z, CUM, PT)
    assert not infos.any()
    chosen = greedy_design(infos, 3)
    assert chosen.chosen.tolist() == [0, 1, 2] and not chosen.information.any()


def test_each_greedy_pick_is_the_brute_force_best(candidates):
    """The rank updates against ln det (D) and trace of the inverse (A) recomputed from scratch."""
    infos = candidates[2]
    ridge = 1e-6 * np.mean(np.trace(infos, axis1=1, axis2=2)) / infos.shape[1]
    w = target_weights({"alpha1": 0.1, "beta1": 0.1}, PT)
    for weights in (None, w):
        design = greedy_design(infos, 12, weights)
        m = ridge * np.eye(infos.shape[1])
        for i, pick in enumerate(design.chosen):
            cand = m + infos
            if weights is None:
                crit = np.linalg.slogdet(cand)[1]
            else:
                crit = -np.einsum("nii,i->n", np.linalg.inv(cand), weights)
            crit[design.chosen[:i]] = -np.inf  # taken already
            assert crit[pick] >= crit.max() - 1e-6 * abs(crit.max())
            m = m + infos[pick]
        assert len(set(design.chosen)) == 12
        np.testing.assert_allclose(design.information, infos[design.chosen].sum(axis=0))


def test_a_optimal_on_a_target_beats_d_optimal_on_it(candidates):
    infos = candidates[2]
    w = target_weights({"alpha1": 0.1}, PT)
    d, a = greedy_design(infos, 150), greedy_design(infos, 150, w)
    rel_d, rel_a = precision(d.information, PT).rel_se, precision(a.information, PT).rel_se
    assert rel_a["alpha1"] <= rel_d["alpha1"]


def test_repetitions_needed_is_the_smallest_that_meets_the_target(candidates):
    x, z, infos = candidates
    one = precision(infos.sum(axis=0), PT).rel_se
    targets = {"alpha1": 0.15, "f": 0.01}
    r = repetitions_needed(one, targets)
    for reps, ok in ((r, True), (r - 1, False)):
        rel = precision(reps * infos.sum(axis=0), PT).rel_se
        assert all(rel[k] <= t for k, t in targets.items()) is ok
    assert repetitions_needed({"alpha1": math.nan}, {"alpha1": 0.1}) is None


def test_largest_step_meets_the_target_and_a_coarser_one_does_not(candidates):
    x, z, _ = candidates
    reps = 3
    coarse = TestPlan(x, z, np.log(np.minimum(10.0 * np.arange(1, 15), TOTAL)) - LN_UNIT, reps)
    # a target between what 10 kg steps and 2 kg steps give
    rel10 = precision(information([coarse], PT), PT).rel_se["sigma"]
    rel2 = precision(information([TestPlan(x, z, CUM, reps)], PT), PT).rel_se["sigma"]
    assert rel2 < rel10
    target = {"sigma": 0.5 * (rel2 + rel10)}
    step = largest_step(x, z, LN_UNIT, TOTAL, reps, PT, target, finest=1.0)
    assert step is not None and 2.0 <= step < 10.0

    def rel(s):
        n = math.ceil(TOTAL / s - 1e-9)
        plan = TestPlan(x, z, np.log(np.minimum(s * np.arange(1, n + 1), TOTAL)) - LN_UNIT, reps)
        return precision(information([plan], PT), PT).rel_se["sigma"]

    assert rel(step) <= target["sigma"] < rel(step * (TOTAL / 3 / 1.0) ** (1 / 23))
    assert largest_step(x, z, LN_UNIT, TOTAL, reps, PT, {"sigma": 1e-6}, finest=1.0) is None
