"""Invariants of the forecast curves (hypothesis) and the bands, stop point and grades."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.forecast.areas import iez_areas, log_draw_height
from pipeline.model.forecast.curve import first_crossing, forecast, sample_params
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.theory import TwoZoneParams

PAPER = TwoZoneParams(alpha=1.427, beta=0.663, alpha1=0.420, beta1=1.027, f=3.40, z_l=2.5, dip_deg=55)
COV = np.diag([0.02, 0.05, 0.15, 0.15, 0.05]) ** 2


@st.composite
def scheme_and_band(draw):
    p = TwoZoneParams(
        alpha=draw(st.floats(0.6, 1.6)), beta=draw(st.floats(0.5, 6.0)), alpha1=draw(st.floats(0.2, 0.6)),
        beta1=draw(st.floats(0.8, 1.2)), f=draw(st.floats(1.5, 4.0)), z_l=draw(st.floats(1.0, 3.0)),
        dip_deg=draw(st.floats(40.0, 90.0)))
    width = draw(st.floats(0.1, 0.5))
    return p, default_geometry(p.dip_deg, width).in_unit("dm")


@settings(max_examples=40, deadline=None)
@given(scheme_and_band())
def test_recovery_dilution_invariants(case):
    p, vertices = case
    fc = forecast(vertices, p, draws=60)
    for curve in (fc.recovery, fc.dilution, fc.waste_fraction):
        assert np.isfinite(curve).all() and (curve >= -1e-12).all() and (curve <= 1 + 1e-12).all()
    assert (np.diff(fc.recovery) >= -1e-9).all()  # more drawn, never less ore inside the IEZ
    assert (np.diff(fc.iez_area) > 0).all()
    h = np.exp(log_draw_height(np.log(fc.drawn), p))
    np.testing.assert_allclose(fc.mass_balance[h <= p.z_l], 1.0, rtol=1e-4)  # zone A conserves volume


def test_bands_are_seeded_and_bracket_the_median():
    v = default_geometry(55, 0.40).in_unit("dm")
    a = forecast(v, PAPER, draws=50, log_cov=COV, samples=40, seed=3)
    b = forecast(v, PAPER, draws=50, log_cov=COV, samples=40, seed=3)
    c = forecast(v, PAPER, draws=50, log_cov=COV, samples=40, seed=4)
    np.testing.assert_array_equal(a.recovery_band, b.recovery_band)
    assert not np.array_equal(a.recovery_band, c.recovery_band)
    for band, central in ((a.recovery_band, a.recovery), (a.dilution_band, a.dilution)):
        assert (band[0] <= band[1] + 1e-15).all() and (band[1] <= band[2] + 1e-15).all()
        assert np.abs(band[1] - central).max() < 0.03  # the median sample sits near the fit
    assert (a.recovery_band[2] - a.recovery_band[0]).max() > 0.005  # the uncertainty shows
    none = forecast(v, PAPER, draws=50)
    assert np.isnan(none.recovery_band).all() and none.n_samples == 0


def test_samples_follow_the_log_covariance():
    ps = sample_params(PAPER, COV, 4000, seed=1)
    logs = np.log([[q.alpha, q.beta, q.alpha1, q.beta1, q.f] for q in ps])
    np.testing.assert_allclose(logs.std(axis=0), np.sqrt(np.diag(COV)), rtol=0.05)
    assert all(q.z_l == PAPER.z_l and q.dip_deg == PAPER.dip_deg for q in ps)


def test_stop_point_is_where_the_waste_fraction_first_reaches_the_cutoff():
    v = default_geometry(55, 0.40).in_unit("dm")
    fc = forecast(v, PAPER, draws=200, cutoff=0.3)
    assert math.isfinite(fc.stop_drawn)
    i = int(np.searchsorted(fc.drawn, fc.stop_drawn))
    assert (fc.waste_fraction[:i] < 0.3).all() and fc.waste_fraction[i] >= 0.3
    at = iez_areas(np.log([fc.stop_drawn]), v, PAPER)
    assert fc.recovery_at_stop == pytest.approx(at.ore[0] / fc.ore_area)
    assert fc.dilution_entry.drawn <= fc.stop_drawn  # no waste arrives before waste is inside the IEZ
    never = forecast(v, PAPER, draws=50, cutoff=0.99)
    assert math.isnan(never.stop_drawn) and math.isnan(never.recovery_at_stop)


def test_first_crossing_interpolates():
    q = np.array([1.0, 2.0, 3.0])
    assert first_crossing(q, np.array([0.0, 0.4, 0.8]), 0.6) == pytest.approx(2.5)
    assert first_crossing(q, np.array([0.7, 0.4, 0.8]), 0.6) == 1.0
    assert math.isnan(first_crossing(q, np.zeros(3), 0.5))


def test_grades():
    v = default_geometry(55, 0.40).in_unit("dm")
    fc = forecast(v, PAPER, draws=40, ore_grade=2.0, waste_grade=0.5)
    grade = fc.drawn_grade(fc.dilution)
    np.testing.assert_allclose(grade, 2.0 * (1 - fc.dilution) + 0.5 * fc.dilution)
    metal = fc.metal_recovery(fc.drawn, fc.recovery, fc.dilution)
    expected = (fc.recovery * fc.ore_area * 2.0 + (fc.iez_area - fc.recovery * fc.ore_area) * 0.5) / (fc.ore_area * 2)
    np.testing.assert_allclose(metal, expected, rtol=1e-9)
    assert forecast(v, PAPER, draws=5).drawn_grade(fc.dilution) is None


def test_the_forecast_modules_are_pure():
    import subprocess
    import sys

    code = ("import sys, pipeline.model.forecast.curve, pipeline.model.forecast.defaults; "
            "bad = [m for m in ('sqlalchemy', 'prefect', 'xarray', 'matplotlib') if m in sys.modules]; "
            "print(','.join(bad))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == ""
