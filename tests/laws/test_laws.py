"""Every law's formula checked against an independent route: exact zone A of the theory,
quadrature of dz / P along the trace, the area of the drawn region, finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from pipeline.model.laws import LAW_NAMES, NESTED_IN, ellipse, make_law, one_zone
from pipeline.model.synthetic import simulate_law_observations
from pipeline.model.theory import TwoZoneParams, log_discharge

fl = st.floats
POINTS = dict(x=fl(-3.0, 3.0), z=fl(0.05, 6.0))


def _theta(name, draw):
    if name == "two_zone":
        return np.array([draw(fl(0.2, 2.0)), draw(fl(0.05, 10.0)), draw(fl(0.2, 2.0)), draw(fl(0.05, 10.0)),
                         draw(fl(0.5, 5.0))])
    if name == "one_zone":
        return np.array([draw(fl(0.2, 2.0)), draw(fl(0.05, 10.0))])
    if name == "kinematic":
        return np.array([draw(fl(0.05, 10.0))])
    return np.array([draw(fl(0.05, 0.99))])


@settings(deadline=None, max_examples=60)
@given(alpha=fl(0.05, 3.0), beta=fl(1e-3, 1e3), x=POINTS["x"], z=POINTS["z"])
def test_one_zone_is_theory_zone_a_to_the_bit(alpha, beta, x, z):
    p = TwoZoneParams(alpha, beta, 0.5, 1.0, 2.0, z_l=10.0, dip_deg=55.0)  # every point below z_L
    assert one_zone.log_discharge(x, z, alpha, beta) == log_discharge(x, z, p)


@pytest.mark.parametrize("alpha, beta, x0, z0", [(1.4, 0.66, 0.8, 3.0), (0.7, 5.8, -1.5, 1.2), (1.0, 0.3, 0.2, 5.0)])
def test_one_zone_discharge_is_the_quadrature_of_dz_over_p_along_the_trace(alpha, beta, x0, z0):
    # trace x(z) = x0 (z/z0)**(alpha/2); P = exp(-x**2/(beta z**alpha)) / sqrt(pi beta z**alpha)
    def inv_p(z):
        x = x0 * (z / z0) ** (alpha / 2)
        return np.sqrt(np.pi * beta * z**alpha) * np.exp(x * x / (beta * z**alpha))

    q, _ = quad(inv_p, 0.0, z0, epsabs=0, epsrel=1e-12)
    assert one_zone.log_discharge(x0, z0, alpha, beta) == pytest.approx(np.log(q), abs=1e-10)


@pytest.mark.parametrize("name, theta", [("one_zone", [1.4, 0.66]), ("kinematic", [0.7]), ("ellipse", [0.93]),
                                         ("one_zone", [0.6, 6.0])])
@pytest.mark.parametrize("height", [1.0, 5.5])
def test_area_inside_the_outline_is_the_apex_discharge(name, theta, height):
    """The IEZ of height H is the region drawn when Q_F has been drawn: its area is Q_F."""
    law = make_law(name)
    area, _ = quad(lambda z: float(np.diff(law.outline(height, z, theta))[0]), 0.0, height, epsrel=1e-11, limit=200)
    assert np.log(area) == pytest.approx(float(law.log_discharge(0.0, height, theta)), abs=1e-8)


@pytest.mark.parametrize("epsilon, x0, z0", [(0.93, 0.4, 2.0), (0.5, -1.0, 0.7), (0.99, 0.05, 4.0)])
def test_ellipse_discharge_is_the_area_of_its_ellipse(epsilon, x0, z0):
    # the ellipse through (x0, z0): semi-axes a = h/2 (vertical), b = a sqrt(1 - eps**2), tip at 0
    q = 1 - epsilon**2
    a = 0.5 * (z0 + x0 * x0 / (q * z0))
    b = a * np.sqrt(q)
    assert x0**2 / b**2 + (z0 - a) ** 2 / a**2 == pytest.approx(1.0, rel=1e-12)
    width = lambda z: 2 * b * np.sqrt(max(0.0, 1 - (z - a) ** 2 / a**2))  # noqa: E731
    area, _ = quad(width, 0.0, 2 * a, epsrel=1e-12, limit=200)
    assert ellipse.log_discharge(x0, z0, epsilon) == pytest.approx(np.log(area), abs=1e-9)


@settings(deadline=None, max_examples=40)
@given(name=st.sampled_from(LAW_NAMES), data=st.data(), seed=st.integers(0, 2**31))
def test_gradient_matches_central_differences(name, data, seed):
    law = make_law(name, z_l=data.draw(fl(0.5, 4.0)), dip_deg=data.draw(fl(40.0, 90.0)))
    theta = _theta(name, data.draw)
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.1, 6.0, 25)
    if name == "two_zone":
        z = z[np.abs(z - law.z_l) > 1e-3]
    x = rng.uniform(-1.5, 1.5, z.size) * np.sqrt(z)
    mu, grad = law.log_discharge_gradient(x, z, theta)
    np.testing.assert_allclose(mu, law.log_discharge(x, z, theta), rtol=0, atol=1e-12 * max(1, np.abs(mu).max()))
    assert grad.shape == (x.size, theta.size)
    for j in range(theta.size):
        h = 1e-6 * theta[j]
        up, down = theta.copy(), theta.copy()
        up[j] += h
        down[j] -= h
        fd = (law.log_discharge(x, z, up) - law.log_discharge(x, z, down)) / (2 * h)
        scale = np.maximum(1.0, np.abs(mu)) / theta[j]
        np.testing.assert_allclose(grad[:, j], fd, rtol=1e-5, atol=1e-6 * scale.max(), err_msg=law.names[j])


@settings(deadline=None, max_examples=40)
@given(name=st.sampled_from(LAW_NAMES), data=st.data(), height=fl(0.5, 6.0))
def test_ln_q0_on_the_outline_is_the_apex_discharge(name, data, height):
    law = make_law(name, z_l=data.draw(fl(0.5, 4.0)), dip_deg=data.draw(fl(40.0, 90.0)))
    theta = _theta(name, data.draw)
    z = height * np.linspace(0.02, 1.0, 40)
    left, right = law.outline(height, z, theta)
    target = float(law.log_discharge(*law.apex(height), theta))
    for side in (left, right):
        ok = np.isfinite(side)
        assert ok.sum() >= 30
        np.testing.assert_allclose(law.log_discharge(side[ok], z[ok], theta), target, rtol=0,
                                   atol=1e-8 * max(1.0, abs(target)))
    assert np.isnan(law.outline(height, [1.01 * height, 0.0], theta)[0]).all()


def test_nested_laws_agree_where_they_meet():
    x, z = np.linspace(-1, 1, 9), np.linspace(0.2, 5.0, 9)
    assert NESTED_IN == {"kinematic": "one_zone", "one_zone": "two_zone"}
    np.testing.assert_array_equal(make_law("kinematic").log_discharge(x, z, [0.7]),
                                  make_law("one_zone").log_discharge(x, z, [1.0, 0.7]))
    above = make_law("two_zone", z_l=5.0, dip_deg=55.0)  # z_L at the top marker: all in zone A
    np.testing.assert_array_equal(above.log_discharge(x, z, [1.4, 0.66, 0.4, 1.0, 3.0]),
                                  make_law("one_zone").log_discharge(x, z, [1.4, 0.66]))


def test_free_coordinates_round_trip_and_unknown_law_is_refused():
    for name in LAW_NAMES:
        law = make_law(name)
        theta = law.starts()[0]
        np.testing.assert_allclose(law.from_free(law.to_free(theta)), theta, rtol=1e-13)
    with pytest.raises(ValueError, match="unknown flow law 'cone'"):
        make_law("cone")


@pytest.mark.parametrize("name, theta", [("one_zone", [1.4, 0.66]), ("kinematic", [0.7]), ("ellipse", [0.93]),
                                         ("two_zone", [1.427, 0.663, 0.42, 1.027, 3.4])])
def test_simulator_is_seeded_and_draws_a_plausible_test(name, theta):
    law = make_law(name, z_l=2.5, dip_deg=55.0)
    a = simulate_law_observations(law, theta, [1, 2], dip_deg=55.0)
    b = simulate_law_observations(law, theta, [1, 2], dip_deg=55.0)
    c = simulate_law_observations(law, theta, [3, 4], dip_deg=55.0)
    np.testing.assert_array_equal(a.ln_hi, b.ln_hi)
    assert not np.array_equal(a.ln_hi, c.ln_hi)
    assert a.n_tests == 2 and 0.1 < a.drawn.mean() < 0.5
    # drawn markers lie inside the final IEZ give or take the scatter: their recorded upper
    # bound is no more than the whole draw
    assert np.all(a.ln_hi[a.drawn] <= a.ln_lo[~a.drawn].max() + 1e-12)
