"""BFGS preconditioned by the curvature at the start: the one minimiser of the likelihood fits.

The parameters' scales differ by orders of magnitude; an unscaled first step leaves the
range where the model is representable, so the first inverse-Hessian guess is the inverse
of the observed information at the start (|eigenvalues|, floored).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import OptimizeResult, minimize

# BFGS warns when one of its line searches fails and it falls back to another; whether the
# fit converged is what its result and the fit's own checks say (the fit's status), so on
# the terminal the note only alarmed users. Set once here: catch_warnings is not thread-safe.
warnings.filterwarnings("ignore", message="The line search algorithm did not converge")


def inverse_curvature(hess0) -> np.ndarray | None:
    """A symmetric positive definite inverse of ``hess0``; None when it is not finite or all zero."""
    hess0 = np.asarray(hess0, float)
    if not np.all(np.isfinite(hess0)):
        return None
    lam, vec = np.linalg.eigh(hess0)
    lam = np.abs(lam)  # |curvature|: a saddle direction still gets a step of its own scale
    if not lam.max() > 0:
        return None
    lam = np.maximum(lam, 1e-8 * lam.max())  # floored, so a flat direction gets a finite step
    inv = (vec / lam) @ vec.T
    return 0.5 * (inv + inv.T)  # scipy checks exact symmetry


def central_hessian(gradient, x, h: float = 1e-5) -> np.ndarray:
    """The Hessian at ``x`` by central differences of ``gradient(x)``, symmetrised."""
    x = np.asarray(x, float)
    hess = np.empty((x.size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = h
        hess[:, j] = (gradient(x + e) - gradient(x - e)) / (2 * h)
    return 0.5 * (hess + hess.T)


def preconditioned_bfgs(fun, x0, hess0, args=(), maxiter: int = 500) -> OptimizeResult:
    """``scipy.optimize.minimize(fun, x0, jac=True, method="BFGS")`` started with ``hess0``'s inverse.

    ``fun(x, *args)`` returns the objective and its gradient.
    """
    options = dict(maxiter=maxiter, gtol=1e-6)
    inv = inverse_curvature(hess0)
    if inv is not None:
        options["hess_inv0"] = inv
    return minimize(fun, x0, args=args, jac=True, method="BFGS", options=options)
