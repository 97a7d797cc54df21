"""Properties of the density and velocity field (Eqs. 1-6), each checked from outside the code:
quadrature, finite differences, mirror images and streamlines integrated here."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad, solve_ivp

from pipeline.model.theory import TwoZoneParams, density, velocity
from tests.theory.strategies import moderate_params

DIPS = [45.0, 55.0, 90.0]


def table1_55_40(dip: float) -> TwoZoneParams:
    return TwoZoneParams(1.427, 0.663, 0.420, 1.027, 3.40, 2.5, dip)  # dm, z_l ours


def flow_axis(z, p: TwoZoneParams):
    """x of the flow axis at levels z: 0 in zone A, parallel to the wall in zone B."""
    return np.maximum(0.0, np.asarray(z, float) - p.z_l) * p.cot_dip


def flow_width(z, p: TwoZoneParams):
    """sqrt(beta z**alpha) of the level's zone [L]."""
    z = np.asarray(z, float)
    return np.sqrt(np.where(z > p.z_l, p.beta1 * z**p.alpha1, p.beta * z**p.alpha))


def points_in_flow(p: TwoZoneParams, n: int, seed: int, widths: float = 2.0):
    """n points in each zone within ``widths`` flow widths of the flow axis."""
    rng = np.random.default_rng(seed)
    z = np.concatenate([rng.uniform(0.1, 0.95, n) * p.z_l, rng.uniform(1.05, 2.5, n) * p.z_l])
    return flow_axis(z, p) + rng.uniform(-widths, widths, 2 * n) * flow_width(z, p), z


@pytest.mark.parametrize("dip", DIPS)
@pytest.mark.parametrize("z", [0.2, 1.0, 2.5, 2.6, 4.0, 6.0])
def test_density_integrates_to_one_in_a_and_one_over_f_in_b(dip, z):
    p = table1_55_40(dip)
    u, w = float(flow_axis(z, p)), float(flow_width(z, p))
    total, _ = quad(lambda x: float(density(x, z, p)), u - 40 * w, u + 40 * w, points=[u], limit=200)
    assert total == pytest.approx(1.0 if z <= p.z_l else 1.0 / p.f, rel=1e-10)


@pytest.mark.parametrize("dip", DIPS)
def test_velocity_is_divergence_free_within_the_flow(dip):
    """Continuity, d v_x/dx + d v_z/dz = 0, by central differences inside each zone."""
    p = table1_55_40(dip)
    x, z = points_in_flow(p, 20, seed=1)
    h = 1e-5
    dvx_dx = (velocity(x + h, z, p)[0] - velocity(x - h, z, p)[0]) / (2 * h)
    dvz_dz = (velocity(x, z + h, p)[1] - velocity(x, z - h, p)[1]) / (2 * h)
    scale = np.abs(dvx_dx) + np.abs(dvz_dz)
    assert np.all(scale > 0)
    assert np.max(np.abs(dvx_dx + dvz_dz) / scale) < 1e-6


@settings(deadline=None, max_examples=60)
@given(p=moderate_params, seed=st.integers(0, 2**16))
def test_velocities_point_down_and_toward_the_flow_axis(p, seed):
    """Material descends everywhere, its offset from the flow axis shrinks as it does, and in zone A
    it heads for the drawpoint."""
    x, z = points_in_flow(p, 10, seed, widths=3.0)
    v_x, v_z = velocity(x, z, p, q=2.0)
    assert np.all(v_z < 0)
    s = x - flow_axis(z, p)
    # the axis drifts by cot(dip) per unit descent in zone B; relative to it, motion is inward
    inward = v_x - np.where(z > p.z_l, p.cot_dip, 0.0) * v_z
    off_axis = np.abs(s) > 1e-9 * flow_width(z, p)
    assert np.all(inward[off_axis] * s[off_axis] < 0)
    # in zone A the velocity has a positive component along the line to the drawpoint (0, 0)
    zone_a = z <= p.z_l
    assert np.all(-(x * v_x + z * v_z)[zone_a] > 0)


@settings(deadline=None, max_examples=60)
@given(p=moderate_params, seed=st.integers(0, 2**16))
def test_the_field_mirrors_about_the_flow_axis(p, seed):
    """Zone A: P and v_z even in x, v_x odd. Zone B: the same about the inclined flow axis."""
    x, z = points_in_flow(p, 10, seed)
    u = flow_axis(z, p)
    mirror = 2 * u - x
    np.testing.assert_allclose(density(mirror, z, p), density(x, z, p), rtol=1e-12)
    (vx, vz), (mvx, mvz) = velocity(x, z, p), velocity(mirror, z, p)
    np.testing.assert_allclose(mvz, vz, rtol=1e-12)
    drift = np.where(z > p.z_l, p.cot_dip, 0.0)
    np.testing.assert_allclose(mvx - drift * mvz, -(vx - drift * vz), rtol=1e-9, atol=1e-12 * np.abs(vz).max())
    zone_a = z <= p.z_l
    np.testing.assert_allclose(velocity(-x[zone_a], z[zone_a], p)[0], -vx[zone_a], rtol=1e-12)


@pytest.mark.parametrize("dip", DIPS)
@pytest.mark.parametrize("x0,z0", [(0.4, 1.5), (-0.6, 2.0), (1.9, 4.5), (0.2, 6.0), (-0.5, 3.5)])
def test_every_streamline_ends_at_the_drawpoint(dip, x0, z0):
    """Integrate dx/dz = v_x / v_z of the velocity field down to z = 1e-6 z0: x reaches 0."""
    p = table1_55_40(dip)
    x0 = x0 + float(flow_axis(z0, p))

    def slope(z, x):
        v_x, v_z = velocity(x[0], z, p)
        return [float(v_x / v_z)]

    sol = solve_ivp(slope, (z0, 1e-6 * z0), [x0], rtol=1e-10, atol=1e-12, method="LSODA")
    assert sol.success
    assert abs(sol.y[0, -1]) < 1e-3 * max(abs(x0), float(flow_width(z0, p)))
