"""A fit's named checks one by one (pipeline.model.fits.status): each reason in the user's
words, each threshold on its edge, and the recorded checks' messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.model.fits.result import FitResult
from pipeline.model.fits.status import (CONTAMINATION_MAX, GRADIENT_TOL, SCATTER_RANGE, WALL, add_failed_check,
                                        bounds, converged, information, moved, pinned, run_checks, scatter)

START = dict(alpha=1.0, beta=1.0, alpha1=0.5, beta1=1.0, f=2.0, sigma=0.3)
PD = np.diag([2.0, 3.0])


def test_converged_judges_by_the_newton_decrement_when_the_information_is_usable():
    # decrement 0.01**2 / 0.5 = 2e-4: converged, although the gradient exceeds GRADIENT_TOL
    assert converged([0.01], [[0.5]]) is None
    assert converged([0.01, 0.0], np.diag([1e6, 1.0])) is None
    assert converged([0.1], [[1.0]]) == "Newton decrement 0.01 >= 0.001"


def test_without_usable_information_converged_falls_back_to_the_largest_gradient_component():
    assert converged([0.5, 0.0], np.diag([1.0, -1.0])) == f"largest gradient component 0.5 >= {GRADIENT_TOL:g}"
    assert converged([0.5, 0.0], np.full((2, 2), np.nan)) == "largest gradient component 0.5 >= 0.001"
    assert converged([1e-4, 0.0], np.diag([1.0, -1.0])) is None
    assert converged([np.nan], [[1.0]]) == "gradient not finite"


def test_information_is_positive_definite_relative_to_its_largest_eigenvalue():
    assert information(np.diag([1.0, 1.5e-12])) is None
    assert information(np.diag([1.0, 1e-12])) == "observed information not positive definite"
    assert information(np.diag([1e6, 1e-7])) == "observed information not positive definite"
    assert information([[np.inf]]) == "observed information not finite"


def test_moved_compares_only_finite_estimates_of_positive_starts():
    stuck = "estimates did not leave the start values"
    start = dict(START, p_lost=0.0)
    assert moved(dict(start), start) == stuck
    assert moved(dict(START, f=np.nan), START) == stuck  # a NaN estimate is no move
    assert moved({k: v for k, v in START.items() if k != "f"}, START) == stuck  # nor a missing one
    assert moved(dict(START, alpha=1.001), START) is None


def test_pinned_holds_a_coordinate_at_an_edge_only_while_the_gradient_pushes_outwards():
    lower, upper = np.zeros(6), np.full(6, WALL)
    # at the lower edge (log_x - lower = 0 < WALL) with the gradient of -ln L > 0 (pushing down): held
    log_x = np.array([0.0, 0.0, 0.0, 0.0, WALL, WALL / 2])
    grad = np.array([0.5, 0.0, -0.5, 2.0, 0.0, 0.0])
    #      lower/out, lower/none, lower/in, lower/out, at upper/none, both within WALL/none
    assert pinned(log_x, grad, lower, upper).tolist() == [True, False, False, True, False, False]
    # at the upper edge (upper - log_x = 0) pushed up: held; exactly WALL away: not
    wide = np.full(6, 1.0)
    assert pinned([1.0, 1.0, 1.0, 0.0, 0.0, 0.5], [-0.5, 0.5, 0.0, 0.5, 0.0, -0.5], np.zeros(6), wide).tolist() \
        == [True, False, False, True, False, False]
    # the distance from the edge, whatever the edge's sign
    assert pinned([1.0, -1.0], [0.5, 0.5], [1.0, -1.0], [3.0, 3.0]).tolist() == [True, True]
    # exactly WALL from an edge is not at it
    assert pinned([WALL, 0.0], [0.5, -0.5], [0.0, -1.0], [1.0, WALL]).tolist() == [False, False]


def test_bounds_uses_its_own_wall_and_names_every_estimate_there():
    assert bounds(dict(START, alpha=1e-3 * math.exp(0.03))) == "at a bound: alpha"  # within WALL, not 0.01
    assert bounds(dict(START, p_lost=CONTAMINATION_MAX)) is None  # at the limit is not above it
    assert bounds(dict(START, alpha=1e-3, p_lost=0.49)) == "at a bound: alpha, p_lost"


def test_scatter_accepts_its_range_ends():
    lo, hi = SCATTER_RANGE
    assert scatter(lo) is None and scatter(hi) is None
    assert scatter(1.5) == "sigma 1.5 outside 0.01..1"


def test_run_checks_judges_identification_with_the_given_intervals():
    estimate = dict(START, alpha=1.3)
    se = {k: 0.1 * v for k, v in estimate.items()}
    low = {k: 0.8 * v for k, v in estimate.items()}
    high = {k: 1.25 * v for k, v in estimate.items()}
    assert run_checks(grad=np.zeros(2), hess=PD, estimate=estimate, start=START, se=se, ci_low=low,
                      ci_high=high) == {}
    wide = dict(high, f=60 * low["f"])
    failed = run_checks(grad=np.zeros(2), hess=PD, estimate=estimate, start=START, se=se, ci_low=low, ci_high=wide)
    assert failed == {"identified": "f not identified: 95 % interval spans a factor 60"}
    # no sigma estimated: the scatter check says so rather than failing
    no_sigma = {k: v for k, v in estimate.items() if k != "sigma"}
    assert run_checks(grad=np.zeros(2), hess=PD, estimate=no_sigma, start=START) == \
        {"scatter": "sigma nan outside 0.01..1"}


def _fit(message=""):
    return FitResult("robust", "ok" if not message else "suspect", message, "dm", 55.0)


def test_a_recorded_check_replaces_only_its_own_part_of_a_message():
    fit = _fit("residuals: trend with height; walls: beyond the hanging wall")
    add_failed_check(fit, "residuals", "asymmetry")
    assert fit.message == "walls: beyond the hanging wall; residuals: asymmetry"
    fit = _fit("residuals: trend with height")
    add_failed_check(fit, "walls", "beyond the footwall")
    assert fit.message == "residuals: trend with height; walls: beyond the footwall"
    assert fit.checks_failed == ("walls",) and fit.status == "suspect"


@pytest.mark.parametrize("check", ["converged", "information", "moved"])
def test_every_reason_reads_in_full(check):
    reason = run_checks(grad=np.array([0.5, 0.0]) if check == "converged" else np.zeros(2),
                        hess=np.diag([1.0, -1.0]) if check == "information" else PD,
                        estimate=dict(START) if check == "moved" else dict(START, alpha=1.3), start=START)
    assert reason == {"converged": {"converged": "Newton decrement 0.12 >= 0.001"},
                      "information": {"information": "observed information not positive definite"},
                      "moved": {"moved": "estimates did not leave the start values"}}[check]
