"""The theoretical isolated extraction zone (IEZ): the iso-line Q0(x, z) = Q_F.

Q_F is the discharged quantity of the apex, (0, H) for H <= z_l and (u(H), H) above.
On each level ln Q0 = logaddexp(a1 + k1 w, a2 + k2 w) with w = s**2 (``discharge``):
one term in zone A, solved exactly (Eq. 11 when H <= z_l); a convex increasing function
of w in zone B, solved by Newton's method started right of the root, where it converges
monotonically. No grid is sampled. Units: lengths in L.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.theory.discharge import LevelCoefficients, level_coefficients, log_discharge
from pipeline.model.theory.params import TwoZoneParams

_NEWTON_STEPS = 60


def apex(height, params: TwoZoneParams) -> tuple[np.ndarray, np.ndarray]:
    """(x, z) of the IEZ apex for draw heights ``height`` [L]: on the flow axis at z = H."""
    h = np.asarray(height, dtype=float)
    return np.where(h > params.z_l, (h - params.z_l) * params.cot_dip, 0.0), h


def log_apex_discharge(height, params: TwoZoneParams) -> np.ndarray:
    """ln Q_F, the discharged quantity [ln L**2] of the apex for draw heights ``height`` [L]."""
    return log_discharge(*apex(height, params), params)


def solve_offset_squared(coeffs: LevelCoefficients, ln_target) -> np.ndarray:
    """w = s**2 >= 0 with logaddexp(a1 + k1 w, a2 + k2 w) = ln_target, per level [L**2].

    NaN where even s = 0 exceeds the target (the level lies above the IEZ).
    """
    arrays = np.broadcast_arrays(coeffs.a1, coeffs.k1, coeffs.a2, coeffs.k2, np.asarray(ln_target, float))
    shape = arrays[0].shape
    a1, k1, a2, k2, target = (np.ravel(v) for v in arrays)  # 1-D, so 0-d input works too
    with np.errstate(invalid="ignore", divide="ignore"):
        w1 = (target - a1) / k1  # root of each term alone: an upper bound on the root
        w2 = np.where(np.isfinite(a2), (target - a2) / k2, np.inf)
        w = np.minimum(w1, w2)
        single = ~np.isfinite(a2)  # zone A: exact
        todo = ~single & np.isfinite(w)
        for _ in range(_NEWTON_STEPS):
            if not todo.any():
                break
            t1 = a1[todo] + k1[todo] * w[todo]
            t2 = a2[todo] + k2[todo] * w[todo]
            m = np.maximum(t1, t2)
            e1, e2 = np.exp(t1 - m), np.exp(t2 - m)
            value = m + np.log(e1 + e2) - target[todo]
            slope = (k1[todo] * e1 + k2[todo] * e2) / (e1 + e2)
            step = value / slope
            w_new = w[todo] - step
            idx = np.flatnonzero(todo)
            w[idx] = w_new
            # iterates decrease monotonically: a step that is not clearly positive is rounding
            done = step <= 4e-16 * np.abs(w_new)
            todo[idx[done | ~np.isfinite(w_new)]] = False
        # at the apex the root is w = 0 and Newton may stop one rounding error below it
        slope_min = np.where(np.isfinite(a2), np.minimum(k1, k2), k1)
        rounding = 16 * np.finfo(float).eps * (np.abs(target) + 1.0) / slope_min
        w = np.where((w < 0.0) & (w >= -rounding), 0.0, w)
    ok = np.isfinite(w) & (w >= 0.0)
    return np.where(ok, w, np.nan).reshape(shape)


def iez_outline(height, z, params: TwoZoneParams) -> tuple[np.ndarray, np.ndarray]:
    """Left and right IEZ boundary x [L] at levels ``z`` [L] for draw height ``height`` [L].

    ``height`` and ``z`` broadcast (e.g. heights as a column, levels as a row). Levels
    above the height, or at z <= 0, give NaN. On the outline ln Q0 equals the apex's.
    """
    h, z = np.broadcast_arrays(np.asarray(height, dtype=float), np.asarray(z, dtype=float))
    coeffs = level_coefficients(z, params)
    w = solve_offset_squared(coeffs, log_apex_discharge(h, params))
    half = np.sqrt(w)
    inside = (z > 0.0) & (z <= h)
    left = np.where(inside, coeffs.u - half, np.nan)
    right = np.where(inside, coeffs.u + half, np.nan)
    return left, right
