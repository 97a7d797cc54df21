import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.model.theory import TwoZoneParams, log_discharge, log_discharge_reference
from tests.theory.mp_reference import ln_q0_mp
from tests.theory.strategies import TABLE1_55_40, moderate_params, params

SLOW = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SLOW
@given(p=params(), data=st.data())
def test_closed_form_matches_theory_md_in_50_digits(p, data):
    """Done-when of the foundation issue: agreement to 1e-12 of max(1, |ln Q0|)."""
    z = data.draw(st.floats(1e-6, 1e3) | st.floats(p.z_l * 0.999, p.z_l * 1.001))
    x = data.draw(st.floats(-1e3, 1e3))
    got = float(log_discharge(x, z, p))
    want = ln_q0_mp(x, z, p)
    assert abs(got - want) <= 1e-12 * max(1.0, abs(want))


@settings(deadline=None, max_examples=40)
@given(p=moderate_params, data=st.data())
def test_closed_form_matches_the_numerical_reference(p, data):
    """The paper's route (trace ODE + quadrature) agrees to 1e-10 relative in Q0."""
    z = data.draw(st.floats(0.05, 3.0)) * p.z_l
    width = np.sqrt((p.beta if z <= p.z_l else p.beta1) * z ** (p.alpha if z <= p.z_l else p.alpha1))
    x = data.draw(st.floats(-3.0, 3.0)) * width + (z - p.z_l) * p.cot_dip * (z > p.z_l)
    got = float(log_discharge(x, z, p))
    ref = log_discharge_reference(x, z, p, rtol=1e-12)
    assert abs(got - ref) <= 1e-10 * max(1.0, abs(got))


def test_reference_at_table1_points():
    p = TABLE1_55_40
    for x, z in [(0.0, 1.0), (0.5, 2.0), (0.0, 2.5), (1.0, 4.0), (-1.0, 5.0), (2.0, 6.0)]:
        assert log_discharge_reference(x, z, p) == pytest.approx(float(log_discharge(x, z, p)), abs=1e-10)


def test_continuous_across_the_demarcation_level():
    p = TABLE1_55_40
    x = np.linspace(-2, 2, 9)
    below = log_discharge(x, p.z_l, p)
    above = log_discharge(x, np.nextafter(p.z_l, np.inf), p)
    np.testing.assert_allclose(above, below, rtol=0, atol=1e-12)


def test_exactly_z_l_is_zone_a():
    p = TABLE1_55_40
    ln_q = log_discharge(0.3, p.z_l, p)
    a = np.log(2 / (p.alpha + 2) * np.sqrt(np.pi * p.beta)) + (p.alpha / 2 + 1) * np.log(p.z_l)
    assert ln_q == pytest.approx(a + 0.3**2 / (p.beta * p.z_l**p.alpha), abs=1e-14)


def test_drawpoint_and_below_edges():
    p = TABLE1_55_40
    out = log_discharge([0.0, 0.1, 0.0, 1.0], [0.0, 0.0, -1.0, 1e-300], p)
    assert out[0] == -np.inf and out[1] == np.inf and np.isnan(out[2])
    assert np.isfinite(log_discharge(0.0, 1e-300, p))


def test_far_off_axis_stays_finite_beyond_double_range():
    p = TABLE1_55_40
    ln_q = log_discharge([50.0, -80.0], [1.0, 6.0], p)
    assert np.all(np.isfinite(ln_q)) and np.all(ln_q > np.log(1e300))
    assert ln_q[0] == pytest.approx(ln_q0_mp(50.0, 1.0, p), rel=1e-14)


def test_vertical_wall_zone_b_is_symmetric():
    p = TwoZoneParams(1.4, 0.7, 0.4, 1.0, 3.0, 2.5, 90.0)
    x = np.linspace(0.1, 3, 7)
    np.testing.assert_array_equal(log_discharge(x, 4.0, p), log_discharge(-x, 4.0, p))


def test_broadcasting_and_shapes():
    p = TABLE1_55_40
    x = np.linspace(-2, 2, 5)
    z = np.linspace(0.5, 6, 4)[:, None]
    grid = log_discharge(x, z, p)
    assert grid.shape == (4, 5)
    np.testing.assert_array_equal(grid[2], log_discharge(x, z[2, 0], p))
    assert np.ndim(log_discharge(0.1, 1.0, p)) == 0


def test_increases_away_from_the_flow_axis():
    p = TABLE1_55_40
    for z in (1.0, 4.0):
        u = max(0.0, (z - p.z_l) * p.cot_dip)
        ln_q = log_discharge(u + np.linspace(0, 3, 20), z, p)
        assert np.all(np.diff(ln_q) > 0)
