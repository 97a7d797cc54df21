"""Recovery and dilution against the drawn quantity, with the fit's uncertainty carried through.

With IEZ(Q) = {Q0 <= Q} (``areas``):

- recovery R(Q) = area(ore and IEZ(Q)) / area(ore);
- dilution D(Q) = area(waste and IEZ(Q)) / area(IEZ(Q));
- waste fraction at the drawpoint w(Q) = d area(waste and IEZ) / d area(IEZ)
  = 1 - (d area(ore and IEZ)/d ln Q) / (d area(IEZ)/d ln Q);
- dilution entry Q_DE: the smallest Q0 over the waste;
- the stop point: the first Q where w(Q) reaches the cutoff, with R and D there;
- with grades, the drawn grade (1 - D) g_ore + D g_waste and the metal recovery
  (metal drawn over the ore's metal).

Bands: ln(alpha, beta, alpha1, beta1, f) sampled from a normal law with the fit's log-scale
covariance (seeded); z_l and the dip are held. Pure numpy. Units: lengths in the
parameters' unit L, Q and areas in L**2 per unit thickness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.model.forecast.areas import DEFAULT_NODES, iez_areas
from pipeline.model.forecast.geometry import polygon_area
from pipeline.model.theory.discharge import log_discharge
from pipeline.model.theory.iez import log_apex_discharge
from pipeline.model.theory.params import TwoZoneParams

FLOW = ("alpha", "beta", "alpha1", "beta1", "f")
DRAW_TOP = 1.5  # the curves run until the IEZ reaches 1.5 times the ore's top
SAMPLE_NODES = 6  # Gauss-Legendre nodes per piece for the sampled curves (bands)
_EDGE_SAMPLES = 1025
_GOLDEN_STEPS = 60


@dataclass(frozen=True)
class DilutionEntry:
    """Smallest Q0 over the waste [L**2] and where it is [L]."""

    drawn: float
    x: float
    z: float


def dilution_entry(vertices: np.ndarray, params: TwoZoneParams) -> DilutionEntry:
    """Q_DE = min Q0 over the waste, {z >= 0} outside the ore polygon (CCW, fit unit).

    Q0 has no stationary point in z > 0 (on a level it is smallest on the flow axis, and
    that minimum rises with z), so the minimum lies on the waste's boundary: the polygon's
    edges off z = 0, and z = 0 itself, where Q0 is +inf except at the drawpoint (Q0 -> 0).
    Unless the drawpoint lies strictly inside a bottom edge of the ore, waste touches it
    and Q_DE = 0. Each edge: dense samples, then golden-section search around the best.
    """
    v = np.asarray(vertices, float)
    w = np.roll(v, -1, axis=0)
    bottom = (v[:, 1] == 0.0) & (w[:, 1] == 0.0)
    covered = bottom & (np.minimum(v[:, 0], w[:, 0]) < 0.0) & (np.maximum(v[:, 0], w[:, 0]) > 0.0)
    if not covered.any():
        return DilutionEntry(0.0, 0.0, 0.0)
    a, b = v[~bottom], w[~bottom]  # (E, 2) edges bordering waste
    t = np.linspace(0.0, 1.0, _EDGE_SAMPLES)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    lq = log_discharge(pts[..., 0], pts[..., 1], params)
    j = np.argmin(np.where(np.isnan(lq), np.inf, lq), axis=1)
    lo = t[np.maximum(j - 1, 0)]
    hi = t[np.minimum(j + 1, t.size - 1)]

    def f(s):
        return log_discharge(a[:, 0] + s * (b - a)[:, 0], a[:, 1] + s * (b - a)[:, 1], params)

    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = f(c), f(d)
    for _ in range(_GOLDEN_STEPS):
        left = fc < fd
        hi, lo = np.where(left, d, hi), np.where(left, lo, c)
        c_new, d_new = hi - g * (hi - lo), lo + g * (hi - lo)
        c, d = c_new, d_new
        fc, fd = f(c), f(d)
    s = np.concatenate([0.5 * (lo + hi), t[j]])
    cand = np.concatenate([f(0.5 * (lo + hi)), lq[np.arange(len(a)), j]])
    k = int(np.argmin(cand))
    e = k % len(a)
    x, z = a[e] + s[k] * (b[e] - a[e])
    return DilutionEntry(float(np.exp(cand[k])), float(x), float(z))


def draw_grid(vertices: np.ndarray, params: TwoZoneParams, draws: int) -> np.ndarray:
    """``draws`` equally spaced drawn quantities [L**2], up to the IEZ's top at DRAW_TOP x the ore's top."""
    q_max = float(np.exp(log_apex_discharge(DRAW_TOP * float(np.max(vertices[:, 1])), params)))
    return q_max * np.arange(1, draws + 1) / draws


def sample_params(params: TwoZoneParams, log_cov: np.ndarray, n: int, seed: int) -> list[TwoZoneParams]:
    """``n`` parameter sets with ln(alpha, beta, alpha1, beta1, f) ~ N(ln estimate, log_cov)."""
    rng = np.random.default_rng(seed)
    mean = np.log([getattr(params, k) for k in FLOW])
    draws = rng.multivariate_normal(mean, log_cov, size=n, method="eigh")
    return [TwoZoneParams(*np.exp(row), z_l=params.z_l, dip_deg=params.dip_deg) for row in draws]


def first_crossing(q: np.ndarray, w: np.ndarray, cutoff: float) -> float:
    """The first Q at which ``w`` reaches ``cutoff`` (linear between points); NaN if never."""
    hit = np.flatnonzero(w >= cutoff)
    if hit.size == 0:
        return math.nan
    i = int(hit[0])
    if i == 0:
        return float(q[0])
    q0, q1, w0, w1 = q[i - 1], q[i], w[i - 1], w[i]
    return float(q0 + (cutoff - w0) / (w1 - w0) * (q1 - q0))


@dataclass(frozen=True)
class Forecast:
    """The curves on the draw grid and the summary figures. Areas and Q in L**2."""

    drawn: np.ndarray
    iez_area: np.ndarray
    recovery: np.ndarray
    dilution: np.ndarray
    waste_fraction: np.ndarray
    recovery_band: np.ndarray  # (3, n): 5, 50, 95 % of the sampled curves; NaN without samples
    dilution_band: np.ndarray
    ore_area: float
    dilution_entry: DilutionEntry
    cutoff: float
    stop_drawn: float  # NaN: w stays below the cutoff on the grid
    recovery_at_stop: float
    dilution_at_stop: float
    n_samples: int
    ore_grade: float | None = None
    waste_grade: float | None = None

    @property
    def mass_balance(self) -> np.ndarray:
        """area(IEZ(Q)) / Q: 1 while the IEZ is in zone A, less above (docs/forecast.md)."""
        return self.iez_area / self.drawn

    def drawn_grade(self, dilution) -> np.ndarray | None:
        if self.ore_grade is None:
            return None
        return (1.0 - np.asarray(dilution)) * self.ore_grade + np.asarray(dilution) * self.waste_grade

    def metal_recovery(self, drawn, recovery, dilution) -> np.ndarray | None:
        """Metal drawn (ore and waste) over the ore's metal; None without grades or with a barren ore."""
        if self.ore_grade is None or self.ore_grade == 0:
            return None
        iez = np.asarray(recovery) * self.ore_area / np.maximum(1.0 - np.asarray(dilution), 1e-300)
        metal = np.asarray(recovery) * self.ore_area * self.ore_grade + np.asarray(dilution) * iez * self.waste_grade
        return metal / (self.ore_area * self.ore_grade)


def forecast(vertices: np.ndarray, params: TwoZoneParams, *, draws: int = 400, log_cov: np.ndarray | None = None,
             samples: int = 200, seed: int = 0, cutoff: float = 0.5, ore_grade: float | None = None,
             waste_grade: float | None = None, nodes: int = DEFAULT_NODES) -> Forecast:
    """The forecast for an ore polygon (CCW, fit unit) under a fitted model.

    ``log_cov`` (5 x 5, on ln alpha, ln beta, ln alpha1, ln beta1, ln f) with ``samples`` > 0
    gives the bands; without it they are NaN.
    """
    v = np.asarray(vertices, float)
    q = draw_grid(v, params, draws)
    lq = np.log(q)
    ore_area = polygon_area(v)
    a = iez_areas(lq, v, params, nodes=nodes)
    recovery = a.ore / ore_area
    dilution = np.where(a.iez > 0, (a.iez - a.ore) / np.where(a.iez > 0, a.iez, 1.0), 0.0)
    waste = np.clip(1.0 - a.d_ore / np.where(a.d_iez > 0, a.d_iez, np.inf), 0.0, 1.0)
    r_band = np.full((3, q.size), np.nan)
    d_band = np.full((3, q.size), np.nan)
    n_used = 0
    if log_cov is not None and samples > 0 and np.isfinite(log_cov).all():
        rs, ds = [], []
        for p in sample_params(params, log_cov, samples, seed):
            s = iez_areas(lq, v, p, nodes=SAMPLE_NODES, derivatives=False)
            rs.append(s.ore / ore_area)
            ds.append(np.where(s.iez > 0, 1.0 - s.ore / np.where(s.iez > 0, s.iez, 1.0), 0.0))
        n_used = len(rs)
        r_band = np.percentile(np.array(rs), [5.0, 50.0, 95.0], axis=0)
        d_band = np.percentile(np.array(ds), [5.0, 50.0, 95.0], axis=0)
    stop = first_crossing(q, waste, cutoff)
    r_stop = d_stop = math.nan
    if math.isfinite(stop):
        at = iez_areas(np.log([stop]), v, params, nodes=nodes, derivatives=False)
        r_stop = float(at.ore[0] / ore_area)
        d_stop = float(1.0 - at.ore[0] / at.iez[0])
    return Forecast(q, a.iez, recovery, dilution, waste, r_band, d_band, ore_area, dilution_entry(v, params),
                    cutoff, stop, r_stop, d_stop, n_used, ore_grade, waste_grade)
