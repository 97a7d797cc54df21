"""Lack of fit: structure in the randomized quantile residuals that a correct model would not leave.

Under a correct model every marker's randomized quantile residual r = Phi^-1(PIT)
(``stats.pit``; the pooled fit's, ``analysis.heldout``) is an independent N(0, 1) draw,
whatever its position. The named check ``residuals`` tests three departures from that
which a symmetric two-zone law cannot produce but a wall, a shifted or truncated zone can:

(a) asymmetry about the flow axis, per marker level: the residuals left of the axis
    (offset s = x - u(z) < 0, u the axis of ``theory``: 0 in zone A, (z - z_L) cot(dip)
    above) against those right of it, by a two-sided Mann-Whitney rank-sum test per level.
    Ranks, not means: one drawn marker the model calls impossible has r = -6 and would
    carry a mean test alone; a flank of records that come out late (or stay undrawn) moves
    many ranks. The levels are one family, Holm-adjusted (it controls the family-wise
    error for any dependence, and names the levels that fail); the family's p-value is the
    smallest adjusted one (= number of levels x smallest raw p).
(b) spatial clustering of the suspect markers (the robust fit's posterior >= 0.5 of
    misread or lost): record errors are made by hand and land at random among the
    markers; a misfit that the contamination terms absorb puts its "errors" side by side,
    and at the same positions in every repetition. Statistic T: the number of pairs of
    suspects within ``CLUSTER_RADIUS`` = 1 grid spacing, distances in units of the row
    spacing (x) and the level spacing (z): a marker's neighbours are the same position in
    the other repetitions and the four nearest positions (left, right, above, below) in
    any repetition. 1.0 rather than 1.5 (which adds the diagonals): with 2 % misread and
    5 % lost records a scheme has ~35 scattered suspects, and the wider neighbourhood lets
    them chain together; benchmarks/bench_residuals.py found 1.0 detects a truncating wall
    more often with and without such errors, at the same false-alarm rate. Null: each
    test's suspects redrawn among its markers, each with probability proportional to the
    chance that an error there would have been detected (``detection_weights``; weighted
    sampling without replacement, B = 999 draws, stratified by test so a sloppy test's
    errors stay in it); p = (1 + #{T* >= T}) / (1 + B). With fewer than 2 suspects it does
    not apply.
(c) a trend with height: Spearman's rank correlation of r on z, two-sided (ranks for the
    reason of (a)). The fit absorbs much of a pure height trend (alpha, alpha1 set the
    growth with z), so this family is the weakest; it is kept because a zone whose width
    or delay is wrong at low or high levels leaves exactly that.

Level: ``RESIDUAL_LEVEL`` = 1 % family-wise per scheme, Bonferroni over the three
families (each tested at 1/3 %). The check passes when no family is significant; a
family without the data to test it is "not applicable" and passes.

Which markers enter (functions of the fitted model only, never of a marker's outcome, so
a selected residual is still exactly N(0, 1), and a suspect's chance is the same under the
null):

- informative (tests a and c): no single record outcome (one draw step, or undrawn) has
  predictive probability above ``INFORMATIVE_MODAL_MAX`` = 0.99. A marker far outside the
  zone (certainly undrawn) or deep inside the first step has a residual that is almost
  pure randomization noise; keeping it only dilutes the tests (about two markers in three
  of the sample layout are such).
- detectable (test b), as a weight: the probability, under the fit, that the marker is
  drawn, its record goes wrong (misread p_m, lost p_l) and the robust fit would call it
  suspect. A lost marker is called lost only where the model predicts it drawn
  (posterior >= 0.5 needs D >= 1 / (1 + p_l)); a misread only when the step it is
  recorded in is unlikely enough, which happens for more of the K steps where the
  predictive distribution is narrow. Uniform weights over the markers where an error
  could be seen at all would put too many of the null's suspects at the zone's edges
  and high levels, where errors are rarely seen, and call scattered errors clustered.
  Without fitted contamination (all weights 0) the weights fall back to a mask
  (``detectable_markers``: predicted drawn D >= 0.5, or recorded drawn). Suspects always
  count as detectable.

Misfit markers (issue 23, item 4): when (b) fails, a suspect is in the cluster when it
has more suspect neighbours than the null gives its position in all but
``LOCAL_LEVEL`` = 5 % of the draws (the local count against the same B draws). That
rule, applied only after the global test has failed, keeps a scattered error that
happens to touch another out of the cluster, and does not let chains of scattered
errors join it. Their indices are ``ResidualCheck.misfit_markers``; ``relabel_suspects``
gives them ``kind = "misfit"``; the others keep their kind.

Lengths are in the fit unit U (dm unless the run says otherwise); residuals are pure
numbers. Pure numpy/scipy; the convenience ``check_fit_residuals`` takes a
``MarkerObservations`` and a ``FitResult`` by duck typing (no import of ``fits``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.special import ndtr
from scipy.stats import mannwhitneyu, spearmanr

from pipeline.model.levels import marker_levels
from pipeline.model.stats.contaminated import marker_posteriors
from pipeline.model.theory import log_discharge

RESIDUAL_LEVEL = 0.01  # family-wise false-alarm rate of the whole check, per scheme
N_FAMILIES = 3  # (a) asymmetry, (b) clustering, (c) trend: Bonferroni, each at RESIDUAL_LEVEL / 3
INFORMATIVE_MODAL_MAX = 0.99  # a marker whose likeliest outcome is more certain carries no information
DETECTABLE_DRAWN = 0.5  # predicted drawn at least this likely: a lost record could be detected
CLUSTER_RADIUS = 1.0  # neighbours: within this many grid spacings (row spacing in x, level spacing in z)
LOCAL_LEVEL = 0.05  # a suspect with more suspect neighbours than all but this share of the draws: in the cluster
N_PERMUTATIONS = 999
MIN_PER_FLANK = 3  # a level is tested when each flank has this many informative markers
MIN_TREND = 10  # informative markers (on 2 levels or more) for the trend test
AXIS_TOLERANCE = 0.25  # |offset| below this many row spacings: on the axis, neither flank

PASS, FAIL, NOT_APPLICABLE = "pass", "fail", "not applicable"


@dataclass(frozen=True)
class StructureTest:
    """One family of the check. ``p_value`` is the family's (adjusted within it); it fails
    when ``p_value <= threshold`` (= RESIDUAL_LEVEL / N_FAMILIES)."""

    name: str  # "asymmetry", "clustering" or "trend"
    verdict: str  # "pass", "fail" or "not applicable"
    statistic: float  # asymmetry: signed z of the most significant level (> 0: left higher);
    # clustering: neighbouring suspect pairs T; trend: Spearman's rho of r on z
    p_value: float
    threshold: float
    message: str  # one line, naming where when it fails

    @property
    def passed(self) -> bool:
        return self.verdict != FAIL


@dataclass(frozen=True)
class LevelAsymmetry:
    """The rank-sum test of one marker level [z in U]."""

    z: float
    n_left: int
    n_right: int
    statistic: float  # z-score of the left flank's rank sum (> 0: left residuals higher)
    p_value: float  # raw, two-sided
    p_holm: float  # Holm-adjusted over the tested levels
    median_left: float
    median_right: float

    @property
    def higher(self) -> str:
        """The flank whose residuals are higher (its records came out later than predicted)."""
        return "left" if self.statistic > 0 else "right"


@dataclass(frozen=True)
class Cluster:
    """A connected group of neighbouring suspects (indices into the inputs)."""

    members: tuple[int, ...]
    flank: str  # "left", "right" or "both" (of the flow axis; majority of 2/3, else both)
    z_low: float  # [U]
    z_high: float
    tests: tuple[int, ...]  # test indices holding members


@dataclass(frozen=True)
class ResidualCheck:
    """The named check ``residuals`` of one scheme."""

    passed: bool
    level: float  # RESIDUAL_LEVEL
    message: str
    asymmetry: StructureTest
    clustering: StructureTest
    trend: StructureTest
    levels: tuple[LevelAsymmetry, ...] = ()
    clusters: tuple[Cluster, ...] = ()  # when clustering fails: the flagged groups
    misfit_markers: tuple[int, ...] = ()  # their members: suspects to call "misfit"
    n_markers: int = 0
    n_informative: int = 0
    n_suspects: int = 0
    n_detectable: int = 0  # effective number: (sum w)^2 / sum w^2 of the detection weights
    unit: str = "dm"

    @property
    def tests(self) -> tuple[StructureTest, StructureTest, StructureTest]:
        return self.asymmetry, self.clustering, self.trend

    @property
    def applicable(self) -> bool:
        return any(t.verdict != NOT_APPLICABLE for t in self.tests)


# --- inputs from a fitted model ------------------------------------------------------------

def axis_offset(x, z, z_l: float, dip_deg: float):
    """x - u(z) [U]: the horizontal offset from the flow axis, u = 0 for z <= z_L (zone A)
    and (z - z_L) cot(dip) above (zone B), as ``theory`` defines it."""
    x, z = np.asarray(x, float), np.asarray(z, float)
    cot = 0.0 if dip_deg == 90.0 else 1.0 / math.tan(math.radians(dip_deg))
    return x - np.where(z > z_l, (z - z_l) * cot, 0.0)


def drawn_probability(mu, sigma: float, ln_total):
    """D = Phi((ln total - mu) / sigma): the predicted probability that a marker is drawn
    (mu, ln_total [ln U**2])."""
    with np.errstate(invalid="ignore"):
        return np.nan_to_num(ndtr((np.asarray(ln_total, float) - np.asarray(mu, float)) / sigma))


def _outcome_probabilities(mu, sigma: float, cum):
    """Per marker of one test: P(drawn in step k) for each of its K steps (n x K) and D."""
    with np.errstate(invalid="ignore"):
        cdf = ndtr((cum[None, :] - mu[:, None]) / sigma)
    return np.diff(cdf, axis=1, prepend=0.0), cdf[:, -1]


def modal_probability(mu, sigma: float, ln_cum, test_index):
    """Per marker: the predictive probability of its likeliest record outcome (a draw
    step, or undrawn), from the model alone. ``ln_cum``: per test, ln cumulative discharge
    after each step [ln U**2]. NaN mu (outside the model): 1."""
    mu = np.asarray(mu, float)
    test_index = np.asarray(test_index, int)
    out = np.ones(mu.size)
    for t in np.unique(test_index):
        sel = np.flatnonzero(test_index == t)
        cum = np.asarray(ln_cum[t], float)
        if cum.size == 0:
            continue
        steps, _ = _outcome_probabilities(mu[sel], sigma, cum)
        with np.errstate(invalid="ignore"):
            undrawn = ndtr((mu[sel] - cum[-1]) / sigma)
        out[sel] = np.where(np.isnan(mu[sel]), 1.0, np.fmax(steps.max(axis=1), undrawn))
    return np.nan_to_num(out, nan=1.0)


def informative_markers(mu, sigma: float, ln_cum, test_index, modal_max: float = INFORMATIVE_MODAL_MAX):
    """Markers whose likeliest outcome has predictive probability <= ``modal_max``."""
    return modal_probability(mu, sigma, ln_cum, test_index) <= modal_max


def detection_weights(mu, sigma: float, ln_cum, test_index, p_misread: float, p_lost: float,
                      probability: float = 0.5):
    """Per marker: the probability, under the fitted model, that it is drawn, its record
    goes wrong and the robust fit would call it suspect (posterior >= ``probability``, the
    fit's SUSPECT_PROBABILITY; ``stats.contaminated.marker_posteriors``).

    With P_k its step probabilities, D = sum P_k, K steps, q = probability / (1 - probability):
    a misread records a step k uniform over the K, and is called one when
    p_m D / K >= q (1 - p_m) P_k; a lost marker is called lost when p_l D >= q (1 - D).
    weight = D [p_m * (share of the K steps where a misread is called) + p_l * (lost called)].
    A function of the model only, never of the record. All zero (no contamination fitted):
    use ``detectable_markers`` instead."""
    mu = np.asarray(mu, float)
    test_index = np.asarray(test_index, int)
    q = probability / (1.0 - probability)
    out = np.zeros(mu.size)
    for t in np.unique(test_index):
        sel = np.flatnonzero(test_index == t)
        cum = np.asarray(ln_cum[t], float)
        if cum.size == 0:
            continue
        steps, d = _outcome_probabilities(mu[sel], sigma, cum)
        misread = np.mean(p_misread * d[:, None] / cum.size >= q * (1.0 - p_misread) * steps, axis=1)
        lost = p_lost * d >= q * (1.0 - d)
        out[sel] = d * (p_misread * misread + p_lost * lost)
    return np.nan_to_num(out)


def detectable_markers(drawn_prob, drawn, suspect=None, threshold: float = DETECTABLE_DRAWN):
    """Where a record error could have been detected, as a mask: predicted drawn
    (D >= threshold), or recorded drawn; suspects always. The fallback of
    ``detection_weights`` (uniform over the mask)."""
    out = (np.asarray(drawn_prob, float) >= threshold) | np.asarray(drawn, bool)
    return out if suspect is None else out | np.asarray(suspect, bool)


def suspect_mask(test_index, marker_id, suspects, kinds=("misread", "lost")) -> np.ndarray:
    """Per marker: is it one of ``suspects`` (objects with test_index, marker_id, kind,
    e.g. ``fits.result.SuspectMarker``) of the given kinds."""
    keys = {(int(s.test_index), str(s.marker_id)) for s in suspects if s.kind in kinds}
    return np.array([(int(t), str(m)) in keys for t, m in zip(test_index, marker_id)], bool)


def _on_levels(z) -> np.ndarray:
    """Each height replaced by its level's (``levels.marker_levels``): heights that scatter
    about a row, as a granular simulation's grains do, are one level; NaN stays NaN."""
    z = np.asarray(z, float).copy()
    finite = np.isfinite(z)
    if finite.any():
        levels, index = marker_levels(z[finite])
        z[finite] = levels[index]
    return z


def grid_spacing(x, z, test_index) -> tuple[float, float]:
    """(row spacing, level spacing) [U]: the median gap between neighbouring markers of a
    level of one test, and between neighbouring levels. A missing one takes the other's
    value (one level: the row spacing), 1.0 when neither exists."""
    x, z = np.asarray(x, float), _on_levels(z)
    t = np.asarray(test_index)
    dx = dz = math.nan
    if x.size > 1:
        order = np.lexsort((x, z, t))
        xs, zs, ts = x[order], z[order], t[order]
        gaps = np.diff(xs)[(zs[1:] == zs[:-1]) & (ts[1:] == ts[:-1])]
        gaps = gaps[gaps > 1e-9]
        dx = float(np.median(gaps)) if gaps.size else math.nan
    levels = np.unique(z[np.isfinite(z)])
    if levels.size > 1:
        dz = float(np.median(np.diff(levels)))
    dx = dx if math.isfinite(dx) else dz
    dz = dz if math.isfinite(dz) else dx
    return (dx, dz) if math.isfinite(dx) else (1.0, 1.0)


# --- the three families ----------------------------------------------------------------------

def holm(p) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error under any dependence)."""
    p = np.asarray(p, float)
    m = p.size
    if m == 0:
        return p.copy()
    order = np.argsort(p)
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adjusted
    return out


def _range(values, unit) -> str:
    lo, hi = float(np.min(values)), float(np.max(values))
    return f"{lo:.3g} {unit}" if lo == hi else f"{lo:.3g}-{hi:.3g} {unit}"


def _ranges(values, step: float, unit: str) -> str:
    """Sorted levels as runs of neighbours: '0.5-1.5, 3 dm'."""
    v = np.sort(np.asarray(values, float))
    breaks = np.flatnonzero(np.diff(v) > 1.5 * step) + 1
    return ", ".join(_range(run, unit).removesuffix(f" {unit}") for run in np.split(v, breaks)) + f" {unit}"


def _asymmetry(level_id, level_z, r, offset, use, tol, threshold, unit, dz):
    rows = []
    for k, zk in enumerate(level_z):
        sel = use & (level_id == k)
        left, right = r[sel & (offset < -tol)], r[sel & (offset > tol)]
        if left.size < MIN_PER_FLANK or right.size < MIN_PER_FLANK:
            continue
        u = mannwhitneyu(left, right, alternative="two-sided").pvalue
        # signed z-score of the left rank sum (normal approximation, for direction and size)
        ranks = np.argsort(np.argsort(np.concatenate([left, right]))) + 1.0
        n1, n2 = left.size, right.size
        zscore = (ranks[:n1].sum() - n1 * (n1 + n2 + 1) / 2) / math.sqrt(n1 * n2 * (n1 + n2 + 1) / 12)
        rows.append((float(zk), n1, n2, float(zscore), float(u), float(np.median(left)), float(np.median(right))))
    if not rows:
        return StructureTest("asymmetry", NOT_APPLICABLE, math.nan, math.nan, threshold,
                             f"asymmetry: not applicable (no level with {MIN_PER_FLANK} informative markers "
                             "on each flank)"), ()
    p_holm = [float(p) for p in holm([row[4] for row in rows])]
    levels = tuple(LevelAsymmetry(zk, n1, n2, zs, p, ph, ml, mr)
                   for (zk, n1, n2, zs, p, ml, mr), ph in zip(rows, p_holm))
    best = int(np.argmin(p_holm))
    family_p = float(p_holm[best])
    m = len(levels)
    if family_p > threshold:
        return StructureTest("asymmetry", PASS, levels[best].statistic, family_p, threshold,
                             f"asymmetry: none (smallest p = {family_p:.2g}, Holm over {m} levels)"), levels
    parts = []
    for flank, other in (("left", "right"), ("right", "left")):
        hit = [lv for lv in levels if lv.p_holm <= threshold and lv.higher == flank]
        if hit:
            p = min(lv.p_holm for lv in hit)
            parts.append(f"{flank} flank at levels {_ranges([lv.z for lv in hit], dz, unit)}: residuals higher "
                         f"than the {other}'s, its records later than predicted (p = {p:.2g}, Holm over {m} levels)")
    return StructureTest("asymmetry", FAIL, levels[best].statistic, family_p, threshold,
                         "asymmetry: " + "; ".join(parts)), levels


def _trend(z, r, use, threshold, unit):
    n = int(use.sum())
    if n < MIN_TREND or np.unique(np.round(z[use], 9)).size < 2:
        return StructureTest("trend", NOT_APPLICABLE, math.nan, math.nan, threshold,
                             f"trend: not applicable ({n} informative markers; needs {MIN_TREND} on 2 levels)")
    # constant residuals: spearmanr would warn and give NaN (the heights differ: two levels)
    res = None if np.ptp(r[use]) == 0 else spearmanr(z[use], r[use])
    if res is None or not math.isfinite(res.pvalue):
        return StructureTest("trend", NOT_APPLICABLE, math.nan, math.nan, threshold,
                             "trend: not applicable (constant residuals or heights)")
    rho, p = float(res.statistic), float(res.pvalue)
    if p > threshold:
        return StructureTest("trend", PASS, rho, p, threshold, f"trend with height: none (rho = {rho:.2g}, "
                             f"p = {p:.2g})")
    zu, ru = z[use], r[use]
    low = zu <= np.median(zu)
    if low.all() or not low.any():
        low = zu < np.median(zu)
    where = (f"median {np.median(ru[low]):+.2f} at {_range(zu[low], unit)}, {np.median(ru[~low]):+.2f} at "
             f"{_range(zu[~low], unit)}") if low.any() and (~low).any() else ""
    return StructureTest("trend", FAIL, rho, p, threshold,
                         f"trend with height: residuals {'rise' if rho > 0 else 'fall'} with height "
                         f"(Spearman rho = {rho:.2g}, p = {p:.2g}): {where}")


def _neighbour_pairs(points, radius):
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray") if len(points) > 1 else np.zeros((0, 2), int)
    return pairs.reshape(-1, 2)


def _weighted_draws(rng, weights, k: int, n_draws: int):
    """n_draws samples of k of len(weights) items without replacement, with probability
    proportional to weight at each draw (Efraimidis & Spirakis 2006: the k largest keys
    ln(U) / w), as an (n_draws x k) index array."""
    with np.errstate(divide="ignore", over="ignore"):
        keys = np.log(rng.random((n_draws, weights.size))) / weights
    if k >= weights.size:
        return np.broadcast_to(np.arange(weights.size), (n_draws, weights.size))
    return np.argpartition(-keys, k - 1, axis=1)[:, :k]


def _clustering(x, z, test_index, offset, suspect, weights, rng, n_permutations, threshold, unit,
                spacing, radius):
    n_s = int(suspect.sum())
    name = "clustering"
    if n_s < 2:
        return StructureTest(name, NOT_APPLICABLE, math.nan, math.nan, threshold,
                             f"clustering of suspect markers: not applicable ({n_s} suspect)"), ()
    det = np.flatnonzero((weights > 0) | suspect)
    w = weights[det]
    # a suspect was detected, so its weight is positive; floor it at the smallest positive one
    w = np.where(w > 0, w, w[w > 0].min() if np.any(w > 0) else 1.0)
    dx, dz = spacing
    pairs = _neighbour_pairs(np.column_stack([x[det] / dx, z[det] / dz]), radius + 1e-9)
    is_s = suspect[det]
    observed = int(np.count_nonzero(is_s[pairs[:, 0]] & is_s[pairs[:, 1]]))
    # where errors could be seen: the effective number of detectable markers, (sum w)^2 / sum w^2
    where = f"among {np.sum(w) ** 2 / np.sum(w ** 2):.0f} detectable markers (effective number)"
    # the null: each test's suspects redrawn among its detectable markers, as likely as an
    # error there would be detected (stratified by test: a sloppy test's errors stay in it)
    t_det = test_index[det]
    strata = [(np.flatnonzero(t_det == t), int(is_s[t_det == t].sum())) for t in np.unique(t_det)]
    free = any(0 < k < idx.size for idx, k in strata)
    if not free:  # every detectable marker of a test is suspect, or none: one possible draw
        return StructureTest(name, PASS, float(observed), 1.0, threshold,
                             f"suspect markers: {n_s} of {det.size} detectable, nothing to permute (p = 1)"), ()
    if observed == 0:  # every draw has T* >= 0
        return StructureTest(name, PASS, 0.0, 1.0, threshold,
                             f"suspect markers scattered: no two of {n_s} suspects are neighbours (p = 1)"), ()
    adjacency = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(det.size, det.size)).tocsr()
    adjacency = adjacency + adjacency.T
    sel = np.concatenate([idx[_weighted_draws(rng, w[idx], k, n_permutations)] for idx, k in strata if k], axis=1)
    chosen = np.zeros((n_permutations, det.size))
    np.put_along_axis(chosen, sel, 1.0, axis=1)
    around = np.asarray(adjacency @ chosen.T).T  # per draw and marker: drawn suspects among its neighbours
    null = (around * chosen).sum(axis=1) / 2
    p = (1.0 + np.count_nonzero(null >= observed - 1e-9)) / (1.0 + n_permutations)
    if p > threshold:
        return StructureTest(name, PASS, float(observed), p, threshold,
                             f"suspect markers scattered: {observed} neighbouring pairs of {n_s} suspects "
                             f"(p = {p:.2g}, {n_permutations} draws {where})"), ()
    # which suspects are the cluster: those with more suspect neighbours than the null gives
    # that position in all but LOCAL_LEVEL of the draws (a scattered error next to a few
    # others is not; chains of scattered errors do not join a cluster)
    s_local = np.flatnonzero(is_s)
    k_obs = np.asarray(adjacency[s_local] @ is_s.astype(float)).ravel()
    local_p = (1.0 + np.count_nonzero(around[:, s_local] >= k_obs[None, :] - 1e-9, axis=0)) / (1.0 + n_permutations)
    core = s_local[local_p <= LOCAL_LEVEL]
    clusters = []
    if core.size:
        inner = adjacency[core][:, core]
        _, label = connected_components(inner, directed=False)
        for c in np.argsort(-np.bincount(label), kind="stable"):
            members = det[core[label == c]]
            side = np.sign(offset[members])
            flank = "left" if np.mean(side < 0) >= 2 / 3 else "right" if np.mean(side > 0) >= 2 / 3 else "both"
            clusters.append(Cluster(tuple(int(i) for i in np.sort(members)), flank, float(z[members].min()),
                                    float(z[members].max()), tuple(int(t) for t in np.unique(test_index[members]))))
    by_flank = {}
    for c in clusters:
        by_flank.setdefault(c.flank, []).append(c)
    desc = "; ".join(f"{sum(len(c.members) for c in cs)} suspects on the "
                     f"{flank + ' flank' if flank != 'both' else 'axis'} at "
                     f"{_range([v for c in cs for v in (c.z_low, c.z_high)], unit)}"
                     for flank, cs in by_flank.items()) or "no suspect stands out alone"
    return StructureTest(name, FAIL, float(observed), p, threshold,
                         f"suspect markers clustered ({desc}): a misfit, not record errors "
                         f"({observed} neighbouring pairs of {n_s} suspects, p = {p:.2g}, "
                         f"{n_permutations} draws {where})"), tuple(clusters)


def _effective_number(weights) -> int:
    """(sum w)^2 / sum w^2: how many markers equally weighted would weigh as much."""
    total = float(np.sum(weights ** 2))
    return round(float(np.sum(weights)) ** 2 / total) if total > 0 else 0


def check_residuals(x, z, test_index, residual, offset, informative, suspect, detectable, *,
                    rng: np.random.Generator | int | None = 0, n_permutations: int = N_PERMUTATIONS,
                    level: float = RESIDUAL_LEVEL, spacing: tuple[float, float] | None = None,
                    radius: float = CLUSTER_RADIUS, unit: str = "dm") -> ResidualCheck:
    """The check ``residuals`` on per-marker arrays (all of one length n; any may be empty).

    Parameters
    ----------
    x, z : marker position [U]; markers of one level share z, or scatter about it (``marker_levels``).
    test_index : the marker's test (repetition); the permutations are stratified by it.
    residual : randomized quantile residual, N(0, 1) under the model [-]; NaN: left out.
    offset : x - u(z), the offset from the flow axis [U] (``axis_offset``); < 0 is "left".
    informative : markers entering the asymmetry and trend tests (``informative_markers``).
    suspect : the fit's misread/lost suspects (``suspect_mask``).
    detectable : where a record error could have been detected: weights >= 0, the chance
        that an error there would be called (``detection_weights``), or a mask
        (``detectable_markers``: uniform over it). The null redraws suspects in proportion.
    rng : the permutations' generator (or its seed); n_permutations : B.
    level : family-wise false-alarm rate; each of the N_FAMILIES families is tested at level/3.
    spacing : (row spacing, level spacing) [U] for the neighbour radius; None: ``grid_spacing``.
    unit : the length unit's name, for the messages.

    Never raises for degenerate inputs: a family without data is "not applicable" and passes.
    """
    x, z, offset, r = (np.asarray(v, float).ravel() for v in (x, z, offset, residual))
    test_index = np.asarray(test_index, int).ravel()
    n = x.size
    informative, suspect = (np.asarray(v, bool).ravel() if np.size(v) else np.zeros(n, bool)
                            for v in (informative, suspect))
    weights = np.asarray(detectable, float).ravel() if np.size(detectable) else np.zeros(n)
    weights = np.where(np.isfinite(weights) & (weights > 0), weights, 0.0)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    threshold = level / N_FAMILIES
    spacing = grid_spacing(x, z, test_index) if spacing is None else spacing
    use = informative & ~np.isnan(r) & np.isfinite(z) & np.isfinite(offset)
    level_z, level_id = np.unique(_on_levels(z), return_inverse=True)  # NaN heights are not in ``use``
    asym, levels = _asymmetry(level_id, level_z, r, offset, use, AXIS_TOLERANCE * spacing[0], threshold, unit,
                              spacing[1])
    clus, clusters = _clustering(x, z, test_index, offset, suspect, weights, rng, n_permutations, threshold,
                                 unit, spacing, radius)
    trend = _trend(z, r, use, threshold, unit)
    tests = (asym, clus, trend)
    passed = all(t.passed for t in tests)
    if passed:
        applicable = [t for t in tests if t.verdict != NOT_APPLICABLE]
        message = (f"no structure at {level * 100:g} % ({', '.join(f'{t.name} p = {t.p_value:.2g}' for t in applicable)};"
                   f" each family at {threshold:.2g})" if applicable
                   else "not applicable: " + "; ".join(t.message for t in tests))
    else:
        message = "; ".join(t.message for t in tests if not t.passed)
    misfit = tuple(sorted({i for c in clusters for i in c.members}))
    return ResidualCheck(passed, level, message, asym, clus, trend, levels, clusters, misfit, n, int(use.sum()),
                         int(suspect.sum()), _effective_number(weights), unit)


# --- from a fit -------------------------------------------------------------------------------

@dataclass(frozen=True)
class StructureInputs:
    """The per-marker inputs of ``check_residuals`` derived from a fit (arrays of length n)."""

    offset: np.ndarray  # x - u(z) [U]
    drawn_probability: np.ndarray  # D under the fit
    informative: np.ndarray  # bool
    suspect: np.ndarray  # bool: misread or lost
    detection_weight: np.ndarray  # >= 0: the null's weights of where a suspect could be

    @property
    def detectable(self) -> np.ndarray:
        return self.detection_weight > 0


def structure_inputs(obs, fit) -> StructureInputs:
    """From ``obs`` (a ``MarkerObservations``) and its usable pooled ``fit`` (a ``FitResult``
    of the robust method: its ``suspects`` are the misread/lost markers, its estimates
    p_misread and p_lost weight where they could have been detected)."""
    params = fit.params()
    with np.errstate(all="ignore"):
        mu = np.asarray(log_discharge(obs.x, obs.z, params), float)
    return _inputs(obs, mu, float(fit.estimate["sigma"]), *_shares(fit.estimate),
                   axis_offset(obs.x, obs.z, params.z_l, params.dip_deg),
                   suspect_mask(obs.test_index, obs.marker_id, fit.suspects))


def _shares(estimate: dict) -> tuple[float, float]:
    p_m, p_l = (float(estimate.get(k, 0.0) or 0.0) for k in ("p_misread", "p_lost"))
    return tuple(v if math.isfinite(v) else 0.0 for v in (p_m, p_l))


def _inputs(obs, mu, sigma: float, p_m: float, p_l: float, offset, suspect) -> StructureInputs:
    d = drawn_probability(mu, sigma, obs.ln_total())
    weight = detection_weights(mu, sigma, obs.ln_cum, obs.test_index, p_m, p_l)
    if not np.any(weight > 0):  # no contamination fitted: uniform over where an error could be seen
        weight = detectable_markers(d, obs.drawn, suspect).astype(float)
    return StructureInputs(offset, d, informative_markers(mu, sigma, obs.ln_cum, obs.test_index), suspect, weight)


def law_structure_inputs(obs, mu, estimate: dict, suspect_probability: float) -> StructureInputs:
    """``structure_inputs`` for a law with a vertical flow axis everywhere (one_zone,
    kinematic, ellipse): ``mu`` its ln Q0 at the markers [ln U**2], ``estimate`` its sigma
    and contamination shares; its suspects are the markers whose posterior of a misread or
    a loss under it reaches ``suspect_probability`` (as the robust fit calls them)."""
    mu = np.asarray(mu, float)
    sigma = float(estimate["sigma"])
    p_m, p_l = _shares(estimate)
    if p_m > 0 or p_l > 0:
        post_m, post_l = marker_posteriors(mu, sigma, obs.ln_lo, obs.ln_hi, obs.ln_total(), obs.n_steps(), p_m, p_l)
        suspect = (post_m >= suspect_probability) | (post_l >= suspect_probability)
    else:
        suspect = np.zeros(mu.size, bool)
    return _inputs(obs, mu, sigma, p_m, p_l, np.asarray(obs.x, float), suspect)


def check_fit_residuals(obs, fit, residual, *, rng: np.random.Generator | int | None = 0,
                        n_permutations: int = N_PERMUTATIONS, level: float = RESIDUAL_LEVEL) -> ResidualCheck:
    """The check ``residuals`` of a pooled fit: ``residual`` is its randomized quantile
    residual per marker of ``obs`` (``analysis.heldout.SchemeValidation.residual``)."""
    return _check_on(obs, residual, structure_inputs(obs, fit), rng, n_permutations, level)


def check_law_residuals(obs, mu, estimate: dict, residual, *, suspect_probability: float,
                        rng: np.random.Generator | int | None = 0, n_permutations: int = N_PERMUTATIONS,
                        level: float = RESIDUAL_LEVEL) -> ResidualCheck:
    """The check ``residuals`` of a pooled fit of a law with a vertical axis (``law_structure_inputs``):
    the same tests at the same level as the default fit's, so that ``ok`` means one thing."""
    return _check_on(obs, residual, law_structure_inputs(obs, mu, estimate, suspect_probability), rng,
                     n_permutations, level)


def _check_on(obs, residual, inputs: StructureInputs, rng, n_permutations: int, level: float) -> ResidualCheck:
    return check_residuals(obs.x, obs.z, obs.test_index, residual, inputs.offset, inputs.informative,
                           inputs.suspect, inputs.detection_weight, rng=rng, n_permutations=n_permutations,
                           level=level, unit=obs.unit)


def relabel_suspects(obs, suspects, check: ResidualCheck) -> list:
    """``suspects`` (SuspectMarker-like, frozen dataclasses) with kind = "misfit" for those
    in a cluster the check flagged; the others unchanged, order kept."""
    flagged = {(int(obs.test_index[i]), str(obs.marker_id[i])) for i in check.misfit_markers}
    return [replace(s, kind="misfit") if (int(s.test_index), str(s.marker_id)) in flagged else s for s in suspects]


__all__ = ["CLUSTER_RADIUS", "DETECTABLE_DRAWN", "INFORMATIVE_MODAL_MAX", "LOCAL_LEVEL", "N_FAMILIES",
           "N_PERMUTATIONS", "RESIDUAL_LEVEL", "Cluster", "LevelAsymmetry", "ResidualCheck", "StructureInputs",
           "StructureTest", "axis_offset", "check_fit_residuals", "check_law_residuals", "check_residuals",
           "detectable_markers", "detection_weights", "drawn_probability", "grid_spacing", "holm",
           "informative_markers", "law_structure_inputs", "modal_probability", "relabel_suspects", "structure_inputs",
           "suspect_mask"]
