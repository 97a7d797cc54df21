"""Areas of the IEZ of a drawn quantity Q, and of its part inside an ore polygon, by levels.

IEZ(Q) = {(x, z) : Q0(x, z) <= Q}. On each level z, ln Q0 is increasing in s**2
(``pipeline.model.theory.discharge``), so the IEZ's chord is one interval u(z) -+ sqrt(w(z)),
w the root of Eq. (11)/(12) for ln Q (``pipeline.model.theory.iez.solve_offset_squared``). The
IEZ's top is the draw height H(Q) with Q_F(H) = Q, in closed form in both zones. A
polygon's chord at a level is a union of intervals; its overlap with [L, R] is
sum_e sigma_e clip(x_e(z), L, R) over the edges e crossing the level (sigma_e = +1 for an
edge going up, -1 down, counter-clockwise polygon), so no sorting is needed.

The areas are integrals over z of those lengths, by Gauss-Legendre on pieces split at
z = 0, z_l, the polygon's vertex levels, the levels where the IEZ boundary crosses a
polygon edge (located by bisection), and H. Between breakpoints the lengths are smooth;
each piece is mapped by the smoothstep z = a + (b - a)(3t**2 - 2t**3), which absorbs the
square-root end under the apex (chord ~ sqrt(H - z)); the piece at the drawpoint, where the
chord goes as z**(alpha/2) sqrt(-ln z), by the smoothstep squared.
The derivatives d area / d ln Q come from the same nodes: d half-width / d ln Q =
1 / (2 sqrt(w) dF/dw), finite after the smoothstep.

Units: lengths in the parameters' unit L, areas and Q in L**2 (per unit thickness).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.theory.discharge import level_coefficients, log_discharge, log_prefactor
from pipeline.model.theory.iez import solve_offset_squared
from pipeline.model.theory.params import TwoZoneParams

DEFAULT_NODES = 8  # Gauss-Legendre nodes per piece
_EDGE_SAMPLES = 513  # ln Q0 samples per edge to locate boundary crossings


@dataclass(frozen=True)
class Edges:
    """A counter-clockwise polygon's non-horizontal edges, for chords at levels [L]."""

    x0: np.ndarray
    z0: np.ndarray
    x1: np.ndarray
    z1: np.ndarray
    sign: np.ndarray  # +1 going up, -1 going down
    levels: np.ndarray  # distinct vertex levels

    @classmethod
    def of(cls, vertices: np.ndarray) -> "Edges":
        v = np.asarray(vertices, float)
        w = np.roll(v, -1, axis=0)
        keep = v[:, 1] != w[:, 1]
        return cls(v[keep, 0], v[keep, 1], w[keep, 0], w[keep, 1], np.sign(w[keep, 1] - v[keep, 1]),
                   np.unique(v[:, 1]))

    def crossings(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x of each edge at levels ``z`` (shape z.shape + (edges,)) and whether it crosses there.

        Half-open in z ([lower end, upper end)) so a vertex level counts once per chord end.
        """
        zz = np.asarray(z, float)[..., None]
        lo, hi = np.minimum(self.z0, self.z1), np.maximum(self.z0, self.z1)
        valid = (zz >= lo) & (zz < hi)
        x = self.x0 + (zz - self.z0) * ((self.x1 - self.x0) / (self.z1 - self.z0))
        return x, valid


def chord_overlap(edges: Edges, z, left, right) -> np.ndarray:
    """Length of {x in [left, right] : (x, z) in the polygon} per level [L]."""
    x, valid = edges.crossings(z)
    clipped = np.clip(x, np.asarray(left)[..., None], np.asarray(right)[..., None])
    return np.sum(np.where(valid, edges.sign * clipped, 0.0), axis=-1)


def inside_count(edges: Edges, z, x) -> np.ndarray:
    """1 where (x, z) lies inside the polygon, else 0 (winding number; points on edges: either)."""
    xe, valid = edges.crossings(z)
    return np.sum(np.where(valid & (xe > np.asarray(x)[..., None]), edges.sign, 0.0), axis=-1)


def log_draw_height(log_q, params: TwoZoneParams) -> np.ndarray:
    """ln H, the draw height whose apex is drawn at Q: the IEZ(Q)'s top [ln L].

    Inverse of ``log_apex_discharge`` in closed form: zone A, ln Q = c_A + (alpha/2+1) ln H;
    zone B, Q = Q_L + f C_B (H**(alpha1/2+1) - z_l**(alpha1/2+1)) (docs/theory.md, Eq. 10 at s = 0).
    """
    p = params
    lq = np.asarray(log_q, float)
    pa, pb = 0.5 * p.alpha + 1.0, 0.5 * p.alpha1 + 1.0
    ln_zl = np.log(p.z_l)
    ln_ql = log_prefactor(p.alpha, p.beta) + pa * ln_zl
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        zone_a = (lq - log_prefactor(p.alpha, p.beta)) / pa
        excess = ln_ql + np.log(np.expm1(np.maximum(lq - ln_ql, 0.0)))  # ln(Q - Q_L)
        zone_b = np.logaddexp(pb * ln_zl, excess - np.log(p.f) - log_prefactor(p.alpha1, p.beta1)) / pb
    return np.where(lq <= ln_ql, zone_a, zone_b)


def _crossing_levels(edges: Edges, log_q: np.ndarray, params: TwoZoneParams) -> np.ndarray:
    """Levels where the IEZ(Q) boundary crosses an edge: (nQ, 2 * edges), NaN where none.

    ln Q0 is sampled densely along each edge once; on either side of its smallest sample it
    is taken as monotone (running min/max), and ln Q is located on each side by linear
    interpolation. A breakpoint a little off the true crossing costs accuracy only to
    second order in the offset, not correctness.
    """
    t = np.linspace(0.0, 1.0, _EDGE_SAMPLES)
    ex = edges.x0[:, None] + t * (edges.x1 - edges.x0)[:, None]
    ez = edges.z0[:, None] + t * (edges.z1 - edges.z0)[:, None]
    lq0 = np.minimum(log_discharge(ex, ez, params), 1e300)  # (E, m); +inf at z = 0 off the axis
    out = np.full((log_q.size, 2 * lq0.shape[0]), np.nan)
    for e, f in enumerate(lq0):
        j = int(np.nanargmin(f))
        down = np.maximum.accumulate(f[j::-1])  # from the minimum back to t = 0, rising
        up = np.maximum.accumulate(f[j:])
        for k, (fp, tp) in enumerate(((down, t[j::-1]), (up, t[j:]))):
            if fp.size < 2:
                continue
            tc = np.interp(log_q, fp, tp)
            hit = (log_q > fp[0]) & (log_q < fp[-1])
            out[:, 2 * e + k] = np.where(hit, edges.z0[e] + tc * (edges.z1[e] - edges.z0[e]), np.nan)
    return out


@dataclass(frozen=True)
class IEZAreas:
    """Per drawn quantity: area of IEZ(Q) and of ore inside it [L**2], and their d / d ln Q."""

    log_q: np.ndarray
    height: np.ndarray  # IEZ top [L]
    iez: np.ndarray
    ore: np.ndarray
    d_iez: np.ndarray | None = None
    d_ore: np.ndarray | None = None


def iez_areas(log_q, vertices: np.ndarray, params: TwoZoneParams, *, nodes: int = DEFAULT_NODES,
              derivatives: bool = True) -> IEZAreas:
    """Areas of IEZ(Q) and of the ore polygon ``vertices`` (CCW, fit unit) inside it.

    ``log_q`` is a 1-D array of ln Q [ln L**2]. With ``derivatives``, also d area / d ln Q
    (the waste fraction at the drawpoint is 1 - d_ore / d_iez).
    """
    lq = np.atleast_1d(np.asarray(log_q, float))
    edges = Edges.of(vertices)
    h = np.exp(log_draw_height(lq, params))
    fixed = np.concatenate([[0.0, params.z_l], edges.levels])
    breaks = np.concatenate([np.broadcast_to(fixed, (lq.size, fixed.size)),
                             _crossing_levels(edges, lq, params)], axis=1)
    breaks = np.clip(np.nan_to_num(breaks, nan=0.0), 0.0, h[:, None])
    breaks = np.concatenate([np.sort(breaks, axis=1), h[:, None]], axis=1)
    a, b = breaks[:, :-1], breaks[:, 1:]
    row = np.nonzero(b > a)[0]  # pieces of zero length (above the IEZ top) are left out
    a, b = a[b > a][:, None], b[b > a][:, None]  # (pieces, 1)
    t, wt = np.polynomial.legendre.leggauss(nodes)
    t, wt = 0.5 * (t + 1.0), 0.5 * wt
    step, slope = t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t)
    # the piece at the drawpoint, chord ~ z**(alpha/2) sqrt(-ln z): smoothstep squared
    floor = a == 0.0
    g = np.where(floor, step * step, step)
    z = a + (b - a) * g  # (pieces, nodes)
    weight = (b - a) * (wt * np.where(floor, 2.0 * step * slope, slope))

    def total(values):  # sum over nodes and pieces, per drawn quantity
        return np.bincount(row, weights=np.sum(weight * values, axis=1), minlength=lq.size)

    coeffs = level_coefficients(z, params)
    w = solve_offset_squared(coeffs, lq[row][:, None])
    w = np.where(np.isfinite(w), w, 0.0)  # a node at the top by rounding: zero width
    half = np.sqrt(w)
    left, right = coeffs.u - half, coeffs.u + half
    iez = total(2.0 * half)
    ore = total(chord_overlap(edges, z, left, right))
    if not derivatives:
        return IEZAreas(lq, h, iez, ore)
    # dF/dw at the root, F = logaddexp(a1 + k1 w, a2 + k2 w)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        t1, t2 = coeffs.a1 + coeffs.k1 * w, coeffs.a2 + coeffs.k2 * w
        m = np.maximum(t1, t2)
        e1, e2 = np.exp(t1 - m), np.exp(t2 - m)
        slope = np.where(np.isfinite(coeffs.a2), (coeffs.k1 * e1 + coeffs.k2 * e2) / (e1 + e2), coeffs.k1)
        dhalf = np.where(half > 0, 0.5 / (half * slope), 0.0)
    dhalf = np.nan_to_num(dhalf, nan=0.0, posinf=0.0)
    inside = inside_count(edges, z, left) + inside_count(edges, z, right)
    d_iez = total(2.0 * dhalf)
    d_ore = total(dhalf * inside)
    return IEZAreas(lq, h, iez, ore, d_iez, d_ore)


def iez_area_of_height(height, params: TwoZoneParams, *, nodes: int = 24) -> np.ndarray:
    """Area of the IEZ of draw heights ``height`` [L**2], for the mass balance area / Q_F.

    The polygon is a speck far above every IEZ top, so only the IEZ is measured.
    """
    from pipeline.model.theory.iez import log_apex_discharge

    lq = log_apex_discharge(np.atleast_1d(np.asarray(height, float)), params)
    speck = np.array([[0.0, 1e9], [1.0, 1e9], [0.0, 1e9 + 1.0]])
    return iez_areas(lq, speck, params, nodes=nodes, derivatives=False).iez
