import numpy as np
import pytest
from scipy.integrate import quad

from pipeline.theory import TwoZoneParams, density, trace_slope, velocity
from tests.theory.strategies import TABLE1_55_40


@pytest.mark.parametrize("z,expected", [(1.0, 1.0), (2.5, 1.0), (3.0, 1 / 3.40), (6.0, 1 / 3.40)])
def test_density_integrates_to_one_in_a_and_one_over_f_in_b(z, expected):
    p = TABLE1_55_40
    u = max(0.0, (z - p.z_l) * p.cot_dip)
    total, _ = quad(lambda x: float(density(x, z, p)), u - 30, u + 30, points=[u], limit=200)
    assert total == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("dip", [45.0, 55.0, 90.0])
def test_velocity_satisfies_the_continuity_equation(dip):
    p = TwoZoneParams(1.427, 0.663, 0.420, 1.027, 3.40, 2.5, dip)
    rng = np.random.default_rng(1)
    z = np.concatenate([rng.uniform(0.3, 2.3, 20), rng.uniform(2.7, 6.0, 20)])
    x = rng.uniform(-1.5, 1.5, 40) + np.maximum(0, z - p.z_l) * p.cot_dip
    h = 1e-5
    dvx_dx = (velocity(x + h, z, p)[0] - velocity(x - h, z, p)[0]) / (2 * h)
    dvz_dz = (velocity(x, z + h, p)[1] - velocity(x, z - h, p)[1]) / (2 * h)
    scale = np.abs(dvx_dx) + np.abs(dvz_dz) + 1e-12
    assert np.max(np.abs(dvx_dx + dvz_dz) / scale) < 1e-6


def test_velocity_ratio_is_the_trace_slope_and_descent_is_downward():
    p = TABLE1_55_40
    x, z = np.array([0.3, -0.8, 1.9]), np.array([1.0, 2.0, 4.5])
    v_x, v_z = velocity(x, z, p, q=2.0)
    assert np.all(v_z < 0)
    np.testing.assert_allclose(v_x / v_z, trace_slope(x, z, p), rtol=1e-14)
    np.testing.assert_allclose(v_z, -2.0 * density(x, z, p), rtol=1e-15)
