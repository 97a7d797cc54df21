"""The z_L profile: the whole range on a fine grid, every level's best optimum, intervals that hold every z_L within chi2(1, 0.95)/2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.model.fits.demarcation import candidate_levels, estimate_z_l, profile_set
from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.result import HALF_CHI2_95, FitResult
from pipeline.model.synthetic import Layout, simulated_observations, table1_schemes


def _markers(levels) -> MarkerObservations:
    z = np.repeat(np.asarray(levels, float), 3)
    n = z.size
    return MarkerObservations(np.zeros(n), z, np.full(n, -np.inf), np.full(n, np.inf), np.zeros(n, int), 55.0, "dm")


LEVELS = np.arange(1, 13) * 0.5  # 12 levels, 0.5 dm apart


class Profile:
    """A fitter whose objective at z_L is ``shape(z_L)``, with a trap: in the levels where
    ``trap(z_L)`` holds, a start carried in from outside them (or from a trapped optimum)
    lands in a local optimum 10 above the global one; a fresh start, or one from an optimum
    found there afresh, reaches the global one."""

    def __init__(self, shape, trap=None):
        self.shape, self.trap, self.calls = shape, trap, []

    def __call__(self, obs, z_l, start=None):
        self.calls.append((z_l, start))
        trapped = False
        if self.trap is not None and self.trap(z_l) and start is not None:
            trapped = bool(start["trapped"]) or not self.trap(start["z"])
        value = self.shape(z_l) + (10.0 if trapped else 0.0)
        return FitResult("robust", "ok", "", "dm", 55.0, z_l=z_l, objective=float(value),
                         estimate={"alpha": 1.0 + 0.01 * z_l, "z": float(z_l), "trapped": float(trapped)})


def _estimate(shape, trap=None):
    fit = Profile(shape, trap)
    best, z, obj = estimate_z_l(_markers(LEVELS), fit)
    return best, z, obj, fit


def test_the_grid_covers_every_level_at_a_quarter_spacing():
    grid = candidate_levels(_markers(LEVELS))
    assert grid[0] == LEVELS[0] and math.isclose(grid[-1], LEVELS[-1])
    assert np.allclose(np.diff(grid), 0.125)


def test_a_sharp_profile_gives_its_minimum_and_a_narrow_interval():
    best, *_ = _estimate(lambda z: 200.0 * (z - 2.3) ** 2)
    assert best.z_l == pytest.approx(2.3, abs=0.01)
    half = math.sqrt(HALF_CHI2_95 / 200.0)
    assert best.z_l_low == pytest.approx(2.3 - half, abs=0.02) and best.z_l_high == pytest.approx(2.3 + half, abs=0.02)
    assert "multimodal" not in best.message


def test_a_flat_profile_gives_an_interval_across_the_flat():
    best, *_ = _estimate(lambda z: 0.05 * (z - 3.0) ** 2 if 1.5 <= z <= 4.5 else 10.0)
    assert best.z_l_low <= 1.6 and best.z_l_high >= 4.4  # every z_L within 1.92 of the best is inside


def test_a_bimodal_profile_is_said_to_be_so_and_its_hull_is_the_interval():
    def two(z):
        return min(50.0 * (z - 1.5) ** 2, 50.0 * (z - 4.5) ** 2 + 0.5)

    best, z, obj, _ = _estimate(two)
    assert best.z_l == pytest.approx(1.5, abs=0.02)  # the global one
    assert "multimodal" in best.message
    assert best.z_l_low < 1.5 < 4.5 < best.z_l_high  # the hull of both pieces
    found = profile_set(z, obj)
    assert len(found.pieces) == 2 and found.pieces[1][0] > 4.0


def test_a_level_whose_neighbour_start_leads_astray_gets_the_global_optimum():
    # the walks carry neighbours' optima; at 3.0-3.5 those land 10 above the global one
    best, z, obj, fit = _estimate(lambda z: 30.0 * (z - 3.2) ** 2, trap=lambda z: 2.9 <= z <= 3.6)
    assert best.z_l == pytest.approx(3.2, abs=0.02) and best.objective == pytest.approx(0.0, abs=0.05)
    inside = (z >= 3.0) & (z <= 3.5)
    assert np.all(obj[inside] < 30.0 * (z[inside] - 3.2) ** 2 + 1.0)  # no level kept the trap


def test_the_profile_set_of_a_profile_touching_the_range_end_ends_there():
    z = np.linspace(1.0, 3.0, 9)
    found = profile_set(z, (z - 3.0) ** 2)
    assert found.high == 3.0 and found.pieces == ((pytest.approx(3.0 - math.sqrt(HALF_CHI2_95), abs=0.05), 3.0),)
    assert profile_set(z, np.full(z.size, np.inf)).pieces == ()


def test_on_simulated_data_the_estimate_is_the_best_of_the_whole_profile():
    spec = table1_schemes()[5]  # z_L not recorded
    obs = simulated_observations(spec, Layout(), [5, 6, 7])
    from pipeline.model.fits import fit_scheme

    fit = fit_scheme(obs, "robust", None)
    z, obj = map(np.array, fit.z_l_profile)
    assert fit.objective == pytest.approx(np.nanmin(obj[np.isfinite(obj)]))
    within = np.isfinite(obj) & (obj <= fit.objective + HALF_CHI2_95)
    assert fit.z_l_low <= z[within].min() and z[within].max() <= fit.z_l_high  # every such z_L inside
    assert abs(fit.z_l - spec.params.z_l) < 0.1


def test_a_profile_still_falling_where_the_fits_stop_has_an_interval_open_to_that_level():
    """The best level next to one without a fit (zone B runs out of markers there, as in a
    granular twin's 55 deg tests): the profile's crossing is unknown, so the interval runs to
    that level and says it is open, instead of ending at the best point."""
    z = np.linspace(1.0, 3.0, 9)
    obj = (z - 3.0) ** 2
    obj[-2:] = np.inf  # no fit at 2.75 and 3.0
    found = profile_set(z, obj)
    assert found.high == pytest.approx(2.75) and found.open_high and not found.open_low
    lower = profile_set(z[::-1], obj[::-1])  # order does not matter
    assert lower.high == pytest.approx(2.75) and lower.open_high
    closed = profile_set(z, (z - 2.0) ** 2)
    assert not (closed.open_low or closed.open_high)


class Failing(Profile):
    """A Profile without a fit above ``top`` (a zone left with too few markers)."""

    def __init__(self, shape, top):
        super().__init__(shape)
        self.top = top

    def __call__(self, obs, z_l, start=None):
        res = super().__call__(obs, z_l, start)
        if z_l > self.top:
            res.status, res.objective = "failed", math.nan
        return res


def test_a_profile_falling_to_where_the_fits_stop_is_followed_to_that_edge():
    """The best z_L is the highest that can be fitted, within a 64th of a grid step, and
    the interval is open above (the profile's crossing beyond it is unknown)."""
    fit = Failing(lambda z: -10.0 * z, top=5.43)
    best, *_ = estimate_z_l(_markers(LEVELS), fit)
    assert 5.43 - 0.125 / 64 <= best.z_l <= 5.43
    assert best.z_l_high >= 5.43 and "open above" in best.message


def test_a_level_without_a_fit_amid_fitted_ones_does_not_split_the_interval():
    """A fit that failed inside a flat stretch says nothing about the profile there: the
    interval is one piece, not two pieces around the failure (no false 'multimodal')."""
    z = np.linspace(1.0, 3.0, 17)
    obj = 0.1 * (z - 2.0) ** 2
    obj[8] = np.inf  # 2.0: no fit
    found = profile_set(z, obj)
    assert not found.multimodal and not (found.open_low or found.open_high)
    assert found.low == 1.0 and found.high == 3.0
