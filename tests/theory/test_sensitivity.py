import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.theory import log_discharge
from pipeline.model.theory.sensitivity import PARAMETER_ORDER, log_discharge_gradient
from tests.theory.strategies import moderate_params


@settings(deadline=None)
@given(p=moderate_params, seed=st.integers(0, 2**31))
def test_gradient_matches_central_differences(p, seed):
    rng = np.random.default_rng(seed)
    z = p.z_l * rng.uniform(0.1, 3.0, 30)
    z = z[np.abs(z - p.z_l) > 1e-3 * p.z_l]
    x = rng.uniform(-2, 2, z.size) * np.sqrt(p.beta1 * z**p.alpha1) + np.maximum(0, z - p.z_l) * p.cot_dip
    mu, grad = log_discharge_gradient(x, z, p)
    np.testing.assert_allclose(mu, log_discharge(x, z, p), rtol=0, atol=1e-12 * max(1, np.abs(mu).max()))
    for j, name in enumerate(PARAMETER_ORDER):
        v = getattr(p, name)
        h = 1e-6 * v
        up = log_discharge(x, z, dataclasses.replace(p, **{name: v + h}))
        down = log_discharge(x, z, dataclasses.replace(p, **{name: v - h}))
        fd = (up - down) / (2 * h)
        scale = np.maximum(1.0, np.abs(mu)) / v
        np.testing.assert_allclose(grad[:, j], fd, rtol=1e-5, atol=1e-6 * scale.max(), err_msg=name)
