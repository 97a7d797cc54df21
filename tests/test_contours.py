import numpy as np
import pytest

from pipeline.analysis.contours import agreement, experimental_iez, level_contours
from pipeline.model.synthetic import Layout, simulated_observations, table1_schemes
from pipeline.model.theory import iez_outline, level_coefficients

SPEC = table1_schemes()[0]


def test_level_fits_recover_the_model_coefficients_without_scatter():
    p = SPEC.params
    obs = simulated_observations(SPEC, Layout(sigma=0.01, step_mass_kg=0.2, step_mass_cv=0.0), [3])
    c = level_contours(obs, p.z_l, 0.01)
    fitted = np.isfinite(c.c0)
    assert fitted.sum() >= 8
    coef = level_coefficients(c.z[fitted], p)
    # in zone A ln Q0 is exactly c0 + c2 x**2; in zone B the sum of two such terms is close to one
    in_a = c.z[fitted] <= p.z_l
    np.testing.assert_allclose(c.c0[fitted][in_a], coef.a1[in_a], atol=0.02)
    np.testing.assert_allclose(c.c2[fitted][in_a], coef.k1[in_a], rtol=0.05)
    np.testing.assert_allclose(c.c0[fitted][~in_a], np.logaddexp(coef.a1, coef.a2)[~in_a], atol=0.05)


def test_experimental_iez_is_close_to_the_theoretical_outline():
    p = SPEC.params
    obs = simulated_observations(SPEC, Layout(), [1, 2, 3])
    iez = experimental_iez(level_contours(obs, p.z_l, 0.12))
    assert iez.height.size > 20
    for h in (2.0, 4.0):
        sel = np.isclose(iez.height, h)
        left, right = iez_outline(h, iez.z[sel], p)
        a = agreement(h, iez.z[sel], iez.x_left[sel], iez.x_right[sel], left, right)
        assert a.n_levels >= 3
        assert a.mean_distance < 0.15  # dm
        assert a.overlap > 0.8
    # each height's outline closes at its apex: the top point has zero width
    top = iez.z == iez.height
    np.testing.assert_allclose(iez.x_left[top], iez.x_right[top], atol=1e-12)


def test_agreement_of_identical_and_disjoint_outlines():
    z = np.linspace(0.5, 3, 6)
    left, right = -np.ones(6), np.ones(6)
    same = agreement(3.0, z, left, right, left, right)
    assert same.mean_distance == 0 and same.max_distance == 0 and same.overlap == pytest.approx(1.0)
    apart = agreement(3.0, z, left, right, left + 5, right + 5)
    assert apart.overlap == 0 and apart.max_distance == pytest.approx(5.0)
    none = agreement(3.0, z, left * np.nan, right * np.nan, left, right)
    assert none.n_levels == 0 and np.isnan(none.overlap)
