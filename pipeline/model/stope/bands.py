"""The stope's figures under the fit's uncertainty: 5/50/95 % bands from parameter samples.

As ``drawlab forecast``: ln(alpha, beta, alpha1, beta1, f) drawn from a normal law with the
fit's log-scale covariance (``pipeline.model.forecast.curve.sample_params``, seeded), in the
fit's unit, each set then scaled to the mine (``track.mine_params``); z_l and the dip held.
Each sample is tracked on a coarser lattice (``SAMPLE_RESOLUTION`` cells across the ore)
over the fitted run's region widened by ``SAMPLE_MARGIN``; the coarse lattice's own bias,
measured once at the fitted parameters, is taken off every sample (the fine run minus the
coarse run at the estimates), so the bands sit on the fine run's discretisation.

The samples are independent: ``mapper`` (``Executor.map``'s signature; builtin ``map`` by
default) may track them elsewhere, in chunks. They are drawn here first, so the bands are
the same whichever mapper tracks them.

Units: recoveries and dilutions are fractions.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from pipeline.model.forecast.curve import sample_params
from pipeline.model.stope.layout import StopeLayout
from pipeline.model.stope.track import Box, StopeRun, cell_size, mine_params, track

SAMPLE_RESOLUTION = 16
CHUNKS_PER_WORKER = 4  # a mapper's share in chunks: few pickles, the cores kept busy to the end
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


def track_samples(layout: StopeLayout, samples: list, fit_unit: str, box: Box) -> list[tuple[dict, bool]]:
    """Each sample's figures on the lattice ``box`` and whether it drew from the lattice's edge."""
    out = []
    for p in samples:
        run = track(layout, mine_params(p, fit_unit, layout), box)
        out.append((figures_of(run), bool(run.edge_drawn > 1e-9 * run.ore_in_place)))
    return out


@dataclass
class PendingBands:
    """Samples handed to a mapper (``start_bands``), on the lattice planned for the fitted run."""

    layout: StopeLayout
    drawn: list
    fit_unit: str
    planned: Box  # the fitted run's box they were started for
    resolution: int
    tracked: Iterable  # the mapper's results, chunk by chunk


def _chunks(drawn: list, workers: int) -> list[list]:
    parts = np.array_split(np.arange(len(drawn)), max(1, workers) * CHUNKS_PER_WORKER)
    return [[drawn[i] for i in c] for c in parts if c.size]


def _map_samples(mapper: Callable, layout: StopeLayout, drawn: list, fit_unit: str, box: Box, workers: int):
    chunks = _chunks(drawn, workers)
    n = len(chunks)
    return mapper(track_samples, [layout] * n, chunks, [fit_unit] * n, [box] * n)


def start_bands(layout: StopeLayout, params_fit, fit_unit: str, log_cov: np.ndarray, planned: Box, *, samples: int,
                seed: int, resolution: int = SAMPLE_RESOLUTION, mapper: Callable = map,
                workers: int = 1) -> PendingBands:
    """Draw the samples and hand them to ``mapper`` (``workers`` x CHUNKS_PER_WORKER chunks) on the
    lattice of the fitted run's ``planned`` box, before that run: a pool's workers track them meanwhile."""
    drawn = list(sample_params(params_fit, log_cov, samples, seed))
    box = sample_box(planned, layout, resolution)
    return PendingBands(layout, drawn, fit_unit, planned, resolution,
                        _map_samples(mapper, layout, drawn, fit_unit, box, workers))


def finish_bands(pending: PendingBands, fitted: StopeRun) -> Bands:
    """The bands once the fitted run is done: each sample less the coarse lattice's bias at the estimates.

    If the fitted run had to grow its lattice beyond the planned box, the samples are tracked
    again (here) on the lattice of the box it used, so the bands never depend on the mapper."""
    layout = pending.layout
    box = sample_box(fitted.box, layout, pending.resolution)
    tracked = pending.tracked
    if fitted.box != pending.planned:
        tracked = _map_samples(map, layout, pending.drawn, pending.fit_unit, box, 1)
    coarse = figures_of(track(layout, fitted.params, box))
    shift = {k: figures_of(fitted)[k] - coarse[k] for k in FIGURES}
    results = [r for chunk in tracked for r in chunk]
    rows = {k: np.array([fig[k] + shift[k] for fig, _ in results]) for k in FIGURES}
    values = {k: np.percentile(v, PERCENTILES, axis=0) for k, v in rows.items()}
    return Bands(values, len(pending.drawn), sum(edge for _, edge in results))


def bands(layout: StopeLayout, params_fit, fit_unit: str, log_cov: np.ndarray, fitted: StopeRun, *, samples: int,
          seed: int, resolution: int = SAMPLE_RESOLUTION, mapper: Callable = map, workers: int = 1) -> Bands:
    """Percentiles of the per-sublevel figures over ``samples`` parameter sets (see the module),
    after the fitted run (``start_bands`` and ``finish_bands`` overlap the two)."""
    return finish_bands(start_bands(layout, params_fit, fit_unit, log_cov, fitted.box, samples=samples, seed=seed,
                                    resolution=resolution, mapper=mapper, workers=workers), fitted)
