import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.theory import drawn_funnel, log_discharge, trace_slope, trace_x
from tests.theory.strategies import TABLE1_55_40, moderate_params


@settings(deadline=None)
@given(p=moderate_params, x0=st.floats(-3, 3), r=st.floats(0.1, 3.0))
def test_trace_invariants(p, x0, r):
    z0 = r * p.z_l
    z = np.linspace(1e-3, z0, 50)
    x = trace_x(x0, z0, z, p)
    in_a, in_b = z <= p.z_l, z > p.z_l
    inv_a = x[in_a] ** 2 / z[in_a] ** p.alpha  # Eq. (7a)
    np.testing.assert_allclose(inv_a, inv_a[-1], rtol=1e-9, atol=1e-300)
    if in_b.any():
        s = x[in_b] - (z[in_b] - p.z_l) * p.cot_dip
        inv_b = s**2 / z[in_b] ** p.alpha1
        np.testing.assert_allclose(inv_b, inv_b[-1], rtol=1e-9, atol=1e-300)
    assert abs(x[-1] - x0) <= 1e-13 * max(1.0, abs(x0), z0)  # starts where it started


def test_trace_follows_the_velocity_field():
    p = TABLE1_55_40
    for x0, z0 in [(0.4, 2.0), (1.3, 5.0), (-0.6, 4.0)]:
        z = np.linspace(0.2, z0, 400)
        z = z[np.abs(z - p.z_l) > 0.02]  # the slope jumps at z_l
        x = trace_x(x0, z0, z, p)
        h = 1e-6
        dxdz = (trace_x(x0, z0, z + h, p) - trace_x(x0, z0, z - h, p)) / (2 * h)
        ok = np.isfinite(dxdz)
        np.testing.assert_allclose(dxdz[ok], trace_slope(x[ok], z[ok], p), rtol=1e-6, atol=1e-8)


def test_trace_is_nan_above_start_and_reaches_the_drawpoint():
    p = TABLE1_55_40
    x = trace_x(1.0, 4.0, [5.0, 0.0], p)
    assert np.isnan(x[0]) and x[1] == 0.0


@settings(deadline=None)
@given(p=moderate_params, x0=st.floats(-2, 2), r=st.floats(0.1, 3.0), share=st.floats(0.0, 0.999))
def test_drawn_funnel_moves_particles_along_their_trace_by_the_drawn_amount(p, x0, r, share):
    """After drawing q, the particle's remaining discharge is Q0 - q, and it is on its trace."""
    z0 = r * p.z_l
    ln_q0 = float(log_discharge(x0, z0, p))
    q = share * np.exp(ln_q0)
    x, z = drawn_funnel(x0, z0, q, p)
    assert 0 < z <= z0
    remaining = float(log_discharge(x, z, p))
    np.testing.assert_allclose(np.exp(remaining - ln_q0), 1 - share, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(x, trace_x(x0, z0, z, p), rtol=1e-9, atol=1e-12)


def test_drawn_particles_are_gone():
    p = TABLE1_55_40
    ln_q0 = log_discharge([0.0, 1.0], [3.0, 4.0], p)
    x, z = drawn_funnel([0.0, 1.0], [3.0, 4.0], np.exp(ln_q0) * 1.01, p)
    assert np.all(np.isnan(x)) and np.all(np.isnan(z))
    x, z = drawn_funnel(0.5, 4.0, 0.0, p)
    assert (x, z) == (0.5, 4.0)
