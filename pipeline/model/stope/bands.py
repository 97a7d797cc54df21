"""The stope's figures under the fit's uncertainty: 5/50/95 % bands from parameter samples.

As ``drawlab forecast``: ln(alpha, beta, alpha1, beta1, f) drawn from a normal law with the
fit's log-scale covariance (``pipeline.model.forecast.curve.sample_params``, seeded), in the
fit's unit, each set then scaled to the mine (``track.mine_params``); z_l and the dip held.
Each sample is tracked on a coarser lattice (``SAMPLE_RESOLUTION`` cells across the ore)
over the fitted run's region widened by ``SAMPLE_MARGIN``; the coarse lattice's own bias,
measured once at the fitted parameters, is taken off every sample (the fine run minus the
coarse run at the estimates), so the bands sit on the fine run's discretisation.

A sample tracks only the cells it may draw: those within REACH_CELLS cells of the cells the
coarse run at the estimates drew (``reach``). Each cell moves by itself; cells couple only
through each increment's waste share, which decides the stop, and a cell enters that only
once the draw reaches it. So leaving the others out changes nothing as long as the draw
does not reach them up to the increment after the stop; a sample that draws from the outer
RING_CELLS of the kept cells is tracked again on the whole lattice. That ring is a
safeguard by distance between starting positions, not a proof (a cell stretched by an
earlier sublevel's draw could in principle carry the draw further between its
neighbours); the tests compare with the whole lattice on wide samples.

Units: recoveries and dilutions are fractions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.forecast.curve import sample_params
from pipeline.model.stope.layout import StopeLayout
from pipeline.model.stope.track import Box, StopeRun, cell_size, lattice, mine_params, track

SAMPLE_RESOLUTION = 16
REACH_CELLS, RING_CELLS = 5.0, 2.5  # a sample tracks the cells within 5 cells of those drawn at the estimates
SAMPLE_MARGIN = 0.15  # the sampled lattices reach this share of the fitted run's box further out
FIGURES = ("recovery", "dilution", "recovery_cum", "dilution_cum")
PERCENTILES = (5.0, 50.0, 95.0)


@dataclass(frozen=True)
class Bands:
    """Per figure: (3, count) percentiles over the samples; how many samples, and how many touched the edge."""

    values: dict[str, np.ndarray]
    samples: int
    at_edge: int  # samples that drew from their lattice's edge (their figures are a little low)


def figures_of(run: StopeRun) -> dict[str, np.ndarray]:
    return {name: np.asarray(getattr(run, name)(), float) for name in FIGURES}


def sample_box(box: Box, layout: StopeLayout, resolution: int) -> Box:
    """The samples' lattice: the fitted run's ``box`` widened by SAMPLE_MARGIN, ``resolution`` cells across."""
    b = box.grow(SAMPLE_MARGIN)
    return Box(b.x_lo, b.x_hi, b.z_lo, b.z_hi, cell_size(layout, resolution))


def reach(layout: StopeLayout, box: Box, fates: np.ndarray,
          margin_cells: float = REACH_CELLS) -> tuple[np.ndarray, np.ndarray]:
    """The cells of the lattice ``box`` a sample may draw (``keep``: within ``margin_cells`` cells,
    by start position, of a cell the run at the estimates drew: its ``fates``) and the outer
    ring of them (``ring``: the last RING_CELLS of that margin)."""
    from scipy.spatial import cKDTree

    pts = lattice(layout, box)
    drawn = fates.sum(axis=0) > 0
    if not drawn.any():  # nothing to go by: every cell is kept, none left out
        return np.ones(pts.size, bool), np.zeros(pts.size, bool)
    start = np.column_stack([pts.x0, pts.z0])
    dist, _ = cKDTree(start[drawn]).query(start, distance_upper_bound=margin_cells * box.h)
    keep = np.isfinite(dist)
    return keep, keep & (dist > (margin_cells - RING_CELLS) * box.h)


def track_samples(layout: StopeLayout, samples: list, fit_unit: str, box: Box,
                  keep: np.ndarray | None = None, ring: np.ndarray | None = None) -> list[tuple[dict, bool]]:
    """Each sample's figures on the lattice ``box`` and whether it drew from the lattice's edge.

    With ``keep`` (``reach``), only those cells are tracked; a sample that draws from their
    outer ``ring`` may reach beyond them and is tracked again on the whole lattice."""
    out = []
    kept_ring = None if ring is None else ring[keep]
    for p in samples:
        law = mine_params(p, fit_unit, layout)
        run = track(layout, law, box, keep=keep)
        if keep is not None and run.fates[:, kept_ring].sum() > 0:
            run = track(layout, law, box)
        out.append((figures_of(run), bool(run.edge_drawn > 1e-9 * run.ore_in_place)))
    return out


def bands(layout: StopeLayout, params_fit, fit_unit: str, log_cov: np.ndarray, fitted: StopeRun, *, samples: int,
          seed: int, resolution: int = SAMPLE_RESOLUTION) -> Bands:
    """Percentiles of the per-sublevel figures over ``samples`` parameter sets (see the module)."""
    box = sample_box(fitted.box, layout, resolution)
    estimates = track(layout, fitted.params, box, keep=np.ones(lattice(layout, box).size, bool))
    keep, ring = reach(layout, box, estimates.fates)
    shift = {k: figures_of(fitted)[k] - v for k, v in figures_of(estimates).items()}
    results = track_samples(layout, sample_params(params_fit, log_cov, samples, seed), fit_unit, box, keep, ring)
    rows = {k: np.array([fig[k] + shift[k] for fig, _ in results]) for k in FIGURES}
    values = {k: np.percentile(v, PERCENTILES, axis=0) for k, v in rows.items()}
    return Bands(values, samples, sum(edge for _, edge in results))
