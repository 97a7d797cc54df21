"""Advice from the expected information: where to put markers, how many repetitions,
how coarse the draw steps may be (pure; lengths in the parameters' unit U).

``greedy_design`` picks ``budget`` positions from candidates one at a time, each the one
that most raises ln det I (D-optimal) or most lowers sum_j w_j [I^-1]_jj (A-optimal on
the target parameters, w_j = 1 / target_j**2 in the log coordinates, so a target is a
relative SE). Each candidate's information is computed once and factored as V V^T (rank
<= 4); a step then costs one r x r solve per candidate: the matrix determinant lemma
det(M + V V^T) = det M det(I_r + V^T M^-1 V) and the Woodbury identity for M^-1 (Eqs.
D5, D6 of docs/design.md). The start is a small ridge, so the first picks are defined.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.model.design.information import (
    LOG_PARAMETERS,
    ModelPoint,
    TestPlan,
    information,
    marker_information,
    precision,
)

RIDGE = 1e-6  # of the candidates' mean diagonal information: the greedy start


@dataclass(frozen=True)
class GreedyDesign:
    chosen: np.ndarray  # indices into the candidates, in the order picked
    information: np.ndarray  # of one test with the chosen markers (no ridge), (P, P)


def factor(infos: np.ndarray, rank: int | None = None) -> np.ndarray:
    """V with V V^T = I for every candidate's information (n, P, P) -> (n, P, r).

    ``rank`` None: the largest numerical rank among the candidates (2 when the
    contamination is held, since a marker informs only mu and sigma; 4 otherwise).
    """
    lam, vec = np.linalg.eigh(infos)
    if rank is None:
        top = max(float(lam.max()), 1e-300)
        rank = max(1, int(np.max(np.sum(lam > 1e-12 * top, axis=1))))
    lam, vec = lam[:, -rank:], vec[:, :, -rank:]
    return vec * np.sqrt(np.clip(lam, 0.0, None))[:, None, :]


def greedy_design(infos: np.ndarray, budget: int, weights=None) -> GreedyDesign:
    """Greedy D-optimal (``weights`` None) or A-optimal choice of ``budget`` candidates.

    ``infos``: (n, P, P) per-candidate information of one test; ``weights``: (P,) for the
    A-criterion sum_j w_j [I^-1]_jj. Candidates without information are never picked
    before the informative ones run out.
    """
    n, p, _ = infos.shape
    budget = int(min(budget, n))
    useful = np.flatnonzero(np.trace(infos, axis1=1, axis2=2) > 0)
    if useful.size == 0:  # nothing to learn anywhere: the first candidates, in order
        idx = np.arange(budget)
        return GreedyDesign(idx, infos[idx].sum(axis=0))
    v = factor(infos[useful])
    ridge = RIDGE * max(float(np.mean(np.trace(infos[useful], axis1=1, axis2=2))) / p if useful.size else 0.0,
                        1e-300)
    m_inv = np.eye(p) / ridge
    free = np.ones(useful.size, bool)
    chosen = []
    eye = np.eye(v.shape[2])
    vt = np.swapaxes(v, 1, 2)  # (n, r, P)
    w = None if weights is None else np.asarray(weights, float)
    for _ in range(min(budget, useful.size)):
        wv = m_inv @ v  # M^-1 V, (n, P, r)
        s = eye + vt @ wv  # I + V^T M^-1 V
        if w is None:
            gain = np.linalg.slogdet(s)[1]  # Eq. D5
        else:  # the drop of sum_j w_j [M^-1]_jj, Eq. D6
            sol = np.linalg.solve(s, np.swapaxes(wv, 1, 2))  # S^-1 (M^-1 V)^T, (n, r, P)
            gain = np.einsum("npr,nrp,p->n", wv, sol, w)
        gain[~free] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        free[best] = False
        wb = wv[best]
        m_inv = m_inv - wb @ np.linalg.solve(s[best], wb.T)
        m_inv = 0.5 * (m_inv + m_inv.T)
    idx = useful[np.array(chosen, int)]
    if budget > idx.size:  # what is left carries no information: take it in order
        rest = np.setdiff1d(np.arange(n), idx)[: budget - idx.size]
        idx = np.concatenate([idx, rest])
    return GreedyDesign(idx, infos[idx].sum(axis=0))


def target_weights(targets: dict, point: ModelPoint) -> np.ndarray:
    """A-criterion weights on the targets' coordinates (others 0) so that each weighted
    variance is a squared relative SE: 1 / target**2 on a log coordinate (SE of ln θ is
    θ's relative SE), 1 / (target * p)**2 on p_misread, p_lost (fitted as themselves)."""
    def weight(k):
        return 1.0 / (targets[k] * (1.0 if k in LOG_PARAMETERS else point.value(k))) ** 2
    return np.array([weight(k) if k in targets else 0.0 for k in point.names])


def repetitions_needed(per_repetition_rel_se: dict, targets: dict) -> int | None:
    """Smallest R with rel SE / sqrt(R) <= target for every target (SE ~ R**-1/2); None if unidentified."""
    need = 1
    for k, t in targets.items():
        r = per_repetition_rel_se.get(k, math.nan)
        if not math.isfinite(r):
            return None
        need = max(need, math.ceil((r / t) ** 2 - 1e-9))
    return need


def meets(rel_se: dict, targets: dict) -> bool:
    return all(math.isfinite(rel_se.get(k, math.nan)) and rel_se[k] <= t for k, t in targets.items())


def largest_step(x, z, ln_unit_mass: float, total_mass: float, repetitions: int, point: ModelPoint,
                 targets: dict, finest: float, n_trials: int = 24) -> float | None:
    """The largest step mass on a geometric grid from total/3 down to ``finest`` whose equal
    steps reach every target with ``repetitions`` repetitions; None when none does.

    Finer steps never lose information (each interval splits in two), so the grid is
    bisected. ``ln_unit_mass``: ln of the mass of one U**2 of discharge (density x
    thickness): a cumulative mass m is a discharge m / exp(ln_unit_mass) [U**2].
    """
    steps = np.geomspace(total_mass / 3.0, min(finest, total_mass / 3.0), n_trials)  # coarsest first

    def ok(step):
        n = math.ceil(total_mass / step - 1e-9)
        cum = np.minimum(step * np.arange(1, n + 1), total_mass)
        plan = TestPlan(x, z, np.log(cum) - ln_unit_mass, repetitions)
        return meets(precision(information([plan], point), point).rel_se, targets)

    if not ok(steps[-1]):
        return None
    lo, hi = -1, steps.size - 1  # steps[hi] meets the targets; steps[lo] (lo >= 0) does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(steps[mid]):
            hi = mid
        else:
            lo = mid
    return float(steps[hi])


def candidate_grid(z_min: float, z_max: float, half_width: float, n_z: int, n_x: int, z_l: float,
                   cot_dip: float) -> tuple[np.ndarray, np.ndarray]:
    """n_z x n_x candidate positions: levels from z_min to z_max, rows centred on the flow axis [U]."""
    z = np.linspace(z_min, z_max, n_z)
    centre = np.where(z > z_l, (z - z_l) * cot_dip, 0.0)
    x = centre[:, None] + np.linspace(-half_width, half_width, n_x)[None, :]
    return x.ravel(), np.repeat(z, n_x)


def candidate_information(x, z, ln_cum, point: ModelPoint) -> np.ndarray:
    """Per-candidate information of one test, (n, P, P) (``information.marker_information``)."""
    return marker_information(x, z, ln_cum, point)


__all__ = ["GreedyDesign", "LOG_PARAMETERS", "candidate_grid", "candidate_information", "greedy_design",
           "largest_step", "meets", "repetitions_needed", "target_weights"]
