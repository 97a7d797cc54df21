import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.theory import apex, iez_outline, log_apex_discharge, log_discharge
from tests.theory.strategies import TABLE1_55_40, moderate_params


@settings(deadline=None)
@given(p=moderate_params, r=st.floats(0.2, 3.0))
def test_outline_is_an_iso_line_of_the_apex_discharge(p, r):
    h = r * p.z_l
    z = np.linspace(h / 60, h, 60)
    left, right = iez_outline(h, z, p)
    target = float(log_apex_discharge(h, p))
    for side in (left, right):
        ok = np.isfinite(side)
        assert ok[:-1].all()  # every level below the apex has a boundary
        err = np.abs(log_discharge(side[ok], z[ok], p) - target)
        assert np.all(err <= 1e-10 * max(1.0, abs(target)))
    assert np.all(left[:-1] < right[:-1])


def test_eq_11_when_the_height_is_in_zone_a():
    p = TABLE1_55_40
    h = 2.0
    z = np.linspace(0.05, h, 30)
    _, right = iez_outline(h, z, p)
    eq11 = np.sqrt((p.alpha + 2) / 2 * p.beta * z**p.alpha * np.log(h / z))
    np.testing.assert_allclose(right, eq11, rtol=1e-12, atol=1e-12)


def test_outline_is_nan_above_the_height_and_apex_is_on_the_axis():
    p = TABLE1_55_40
    h = 5.0
    left, right = iez_outline(h, [5.5, 6.0, 0.0, -1.0], p)
    assert np.all(np.isnan(left)) and np.all(np.isnan(right))
    x_apex, _ = apex(h, p)
    left, right = iez_outline(h, h, p)
    np.testing.assert_allclose([left, right], [x_apex, x_apex], atol=1e-6)


def test_the_apex_itself_is_on_the_outline_in_both_zones():
    p = TABLE1_55_40
    for h in (2.0, 2.5, 3.7, 5.5):
        left, right = iez_outline(h, h, p)
        x_apex, _ = apex(h, p)
        assert np.isfinite(left) and np.isfinite(right)
        np.testing.assert_allclose([left, right], [x_apex, x_apex], atol=1e-6)


def test_heights_broadcast_against_levels():
    p = TABLE1_55_40
    heights = np.array([2.0, 4.0, 6.0])[:, None]
    z = np.linspace(0.1, 6.0, 25)[None, :]
    left, right = iez_outline(heights, z, p)
    assert left.shape == (3, 25)
    np.testing.assert_array_equal(right[1], iez_outline(4.0, z[0], p)[1])
    # a higher draw contains the lower one
    both = np.isfinite(right[0])
    assert np.all(right[2][both] > right[0][both]) and np.all(left[2][both] < left[0][both])
