"""The stress box of the model: nothing raises and ln Q0 is always finite for z > 0."""

import warnings

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.theory import density, drawn_funnel, iez_outline, log_discharge, trace_x, velocity
from tests.theory.strategies import params, stress_point

coords = stress_point


@settings(deadline=None, max_examples=300)
@given(p=params(), xz=st.lists(coords, min_size=1, max_size=20))
def test_log_discharge_is_finite_over_the_stress_box(p, xz):
    x, z = np.array(xz).T
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow or invalid-value warnings either
        out = log_discharge(x, z, p)
    assert np.all(np.isfinite(out))


@settings(deadline=None, max_examples=150)
@given(p=params(), xz=st.lists(coords, min_size=1, max_size=10), h=st.floats(1e-6, 1e3), q=st.floats(0, 1e6))
def test_other_functions_never_raise_in_the_stress_box(p, xz, h, q):
    x, z = np.array(xz).T
    with np.errstate(all="ignore"):
        assert np.all(density(x, z, p) >= 0)
        v_x, v_z = velocity(x, z, p)
        assert not np.any(np.isnan(v_z))
        left, right = iez_outline(h, z, p)
        assert np.all(np.isnan(left) == np.isnan(right))
        assert np.all(left[np.isfinite(left)] <= right[np.isfinite(right)])
        tx = trace_x(x, z, z / 2, p)
        assert np.all(np.isfinite(tx))
        fx, fz = drawn_funnel(x, z, q, p)
        assert np.all(np.isnan(fx) == np.isnan(fz))
