"""The check ``identified``, and one meaning of ``ok``: a check recorded on any fit says so the same way."""

from __future__ import annotations

import math

import pytest

from pipeline.model.fits.result import FitResult
from pipeline.model.fits.status import add_failed_check, identified, status_of
from pipeline.model.identification import parameter_problem


@pytest.mark.parametrize("name, value, se, low, high, problem", [
    ("beta1", 1.1e-4, 2.2e-4, 2e-6, 6e-3, "SE 2.0× its value"),  # the DEM case of the issue
    ("beta1", 1.0, 0.4, 0.46, 2.2, None),  # relative SE 0.4, interval a factor 4.8
    ("f", 3.4, 1.5, 0.2, 12.0, "95 % interval spans a factor 60"),  # SE below half, interval too wide
    ("sigma", 0.12, math.nan, math.nan, math.nan, "no standard error"),
    ("alpha1", 0.05, 0.18, 1e-5, 80.0, None),  # an exponent near 0: judged by its own SE
    ("alpha1", 13.8, 69.0, 0.0, math.inf, "SE 69 (above 0.5)"),
    ("p_misread", 0.0, 0.001, 0.0, 0.004, None),  # a share estimated at 0 is fine
    ("p_lost", 0.1, 0.12, 0.0, 0.34, "95 % interval 0-0.34"),
])
def test_a_parameter_is_identified_when_its_uncertainty_is_small_enough(name, value, se, low, high, problem):
    assert parameter_problem(name, value, se, low, high) == problem


def test_the_message_names_each_unidentified_parameter():
    estimate = dict(alpha=1.2, beta=0.47, alpha1=4.66, beta1=2.37e4, f=0.001, sigma=0.1)
    se = dict(alpha=0.03, beta=0.01, alpha1=5.7, beta1=1.2e9, f=26.1, sigma=0.004)
    lo = {k: v * 0.9 for k, v in estimate.items()} | dict(beta1=1e-6, f=1e-9)
    hi = {k: v * 1.1 for k, v in estimate.items()} | dict(beta1=1e9, f=10.0)
    reason = identified(estimate, se, lo, hi)
    assert reason.startswith("alpha1 not identified: SE 5.7 (above 0.5); beta1 not identified: SE ")
    assert "f not identified" in reason and "alpha " not in reason


def _fit(status="ok", message="", checks=()):
    return FitResult("robust", status, message, "dm", 55.0, checks_failed=tuple(checks))


def test_a_recorded_check_makes_an_ok_fit_suspect_and_names_itself_once():
    fit = _fit()
    add_failed_check(fit, "residuals", "asymmetry: right flank at levels 0.5-1.5 dm")
    assert (fit.status, fit.checks_failed) == ("suspect", ("residuals",))
    assert fit.message == "residuals: asymmetry: right flank at levels 0.5-1.5 dm"
    add_failed_check(fit, "residuals", "trend with height")  # again: replaced, not repeated
    assert fit.message == "residuals: trend with height" and fit.checks_failed == ("residuals",)
    add_failed_check(fit, "identified", "beta1 not identified: SE 2.0× its value")
    add_failed_check(fit, "identified", "zone B not identified: one_zone fits better", replace=False)
    assert fit.message == ("residuals: trend with height; beta1 not identified: SE 2.0× its value; "
                           "zone B not identified: one_zone fits better")
    failed = _fit("failed", "too few drawn markers")
    add_failed_check(failed, "walls", "beyond a wall")
    assert failed.status == "failed" and failed.message == "too few drawn markers"


def test_status_of_writes_self_naming_reasons_without_their_check_name():
    status, message = status_of({"bounds": "at a bound: f", "identified": "f not identified: SE 3.0× its value",
                                 "scatter": "sigma 2 outside 0.01..1"})
    assert status == "suspect"
    assert message == "at a bound: f; f not identified: SE 3.0× its value; scatter: sigma 2 outside 0.01..1"
