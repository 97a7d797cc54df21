"""Fits of the two-zone model to marker observations, per scheme or per test.

``paper`` reproduces the paper's Levenberg-Marquardt route; ``censored`` is maximum
likelihood that respects what a draw step tells (an interval) and what an undrawn marker
tells (a lower bound); ``robust`` (the default) adds the lab's errors to it: a misread
step and a lost marker, each with a probability fitted per scheme. ``fit_scheme`` runs
one method with z_L given or estimated.
"""

from __future__ import annotations

import copy
import hashlib
import math
import threading
from collections import OrderedDict
from functools import partial

from pipeline.core.units import LENGTH_UNITS_M
from pipeline.model.fits.censored import fit_censored
from pipeline.model.fits.demarcation import better_fit, estimate_z_l
from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.paper import fit_paper
from pipeline.model.fits.result import FLOW_PARAMETERS, FitResult, failed
from pipeline.model.fits.robust import fit_robust
from pipeline.model.fits.status import add_failed_check, identified

METHODS = ("censored", "paper", "robust")


def judge_identified(res: FitResult) -> None:
    """The ``identified`` check on a finished fit (its final uncertainties, z_L's share
    included), recorded in place."""
    if res.usable and (reason := identified(res.estimate, res.se, res.ci_low, res.ci_high)):
        add_failed_check(res, "identified", reason)
DEFAULT_METHOD = "robust"  # bench_recovery.py: as accurate as censored on clean records, far better on real ones


_PAPER_FITS: OrderedDict = OrderedDict()  # (markers' digest, z_L) -> the paper fit
_PAPER_FITS_MAX = 512
_PAPER_FITS_LOCK = threading.Lock()


def shared_paper_fit(obs: MarkerObservations, z_l: float) -> FitResult:
    """``fit_paper(obs, z_l)``, computed once per markers and z_L in this process.

    The paper fit is the ``paper`` method's result and the start of the ``censored`` and
    ``robust`` fits at the same z_L: three uses of one deterministic computation. A copy is
    returned (callers record checks in their fit)."""
    digest = hashlib.blake2b(digest_size=16)
    for array in (obs.x, obs.z, obs.ln_lo, obs.ln_hi, obs.test_index):
        digest.update(memoryview(array.tobytes()))
    key = (digest.digest(), obs.dip_deg, obs.unit, float(z_l))
    with _PAPER_FITS_LOCK:
        cached = _PAPER_FITS.get(key)
        if cached is not None:
            _PAPER_FITS.move_to_end(key)
    if cached is None:
        cached = fit_paper(obs, z_l)
        with _PAPER_FITS_LOCK:
            _PAPER_FITS[key] = cached
            while len(_PAPER_FITS) > _PAPER_FITS_MAX:
                _PAPER_FITS.popitem(last=False)
    return copy.deepcopy(cached)


def _paper(obs, z_l, start=None):
    return shared_paper_fit(obs, z_l)


_paper.uses_start = False  # its own grid of starts at every z_L: a profile needs no walks


def _censored(obs, z_l, start=None):
    if start is None:  # the paper's estimates are a good starting point
        first = shared_paper_fit(obs, z_l)
        start = first.estimate if first.ok else None
    return fit_censored(obs, z_l, start=start)


def _robust(obs, z_l, start=None, fixed=None):
    if start is not None:
        return fit_robust(obs, z_l, start=start, fixed=fixed)
    # the paper's estimates start it (undrawn markers, which lost ones hide among, play no
    # part there); should that fit fail, or fail a check a better start could pass, the
    # censored fit's estimates are tried too
    first = shared_paper_fit(obs, z_l)
    res = fit_robust(obs, z_l, start=first.estimate if first.usable else None, fixed=fixed)
    if not res.usable or set(res.checks_failed) - {"bounds", "scatter"}:  # the data's doing, not the start's
        # the censored fit as _censored would make it, from the paper fit already made
        censored = fit_censored(obs, z_l, start=first.estimate if first.ok else None)
        other = fit_robust(obs, z_l, start=censored.estimate, fixed=fixed)
        if other.usable and (not res.usable or other.objective < res.objective - 1e-6 or
                             (other.ok and other.objective <= res.objective + 1e-6)):
            other.seconds += res.seconds
            res = other
    return res


FITTERS = {"paper": _paper, "censored": _censored, "robust": _robust}


def fit_scheme(obs: MarkerObservations, method: str, z_l: float | None = None, *,
               contamination: tuple[float, float] | None = None, warm: dict | None = None,
               warm_profile: tuple | None = None, starts: list[dict] | None = None) -> FitResult:
    """Fit ``method`` to pooled observations; z_L [U] as given, or estimated when None/NaN.

    ``contamination`` = (p_misread, p_lost) holds the robust fit's contamination fixed
    (ignored by the other methods). ``warm``: start estimates per z_L level for its profile
    (``FitResult.z_l_profile_estimates`` of a fit of the same scheme; ``warm_profile``, its
    ``z_l_profile``, limits the profile to where that one was near its best). ``starts``: further
    start estimates (e.g. a nested law's optimum), tried beside the method's own; the best
    fit is kept. Never raises for bad data: a failed fit comes back with ``status = "failed"``.
    """
    if method not in FITTERS:
        raise ValueError(f"unknown fit method {method!r}; known: {', '.join(METHODS)}")
    fitter = FITTERS[method]
    if method == "robust" and contamination is not None:
        fitter = partial(_robust, fixed=tuple(contamination))
    try:
        if z_l is None or not math.isfinite(z_l):
            warm_objective = dict(zip(*warm_profile)) if warm and warm_profile else None
            res = estimate_z_l(obs, fitter, warm=warm, warm_objective=warm_objective, starts=starts)[0]
        else:
            res = fitter(obs, float(z_l))
            for start in starts or ():
                res = better_fit(res, fitter(obs, float(z_l), start))
        judge_identified(res)
        return res
    except Exception as exc:  # a numerical failure is a result to store, not a crash
        res = failed(method, f"{type(exc).__name__}: {exc}", obs.unit, obs.dip_deg,
                     n_tests=obs.n_tests, n_markers=int(obs.x.size), n_drawn=int(obs.drawn.sum()))
        res.z_l = math.nan if z_l is None else float(z_l)
        res.z_l_source = "given" if z_l is not None and math.isfinite(z_l) else "estimated"
        return res


__all__ = ["DEFAULT_METHOD", "FLOW_PARAMETERS", "FitResult", "LENGTH_UNITS_M", "METHODS",
           "MarkerObservations", "fit_censored", "fit_paper", "fit_robust", "fit_scheme"]
