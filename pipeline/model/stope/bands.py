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

from collections.abc import Callable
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


def sample_box(run: StopeRun, layout: StopeLayout, resolution: int) -> Box:
    b = run.box.grow(SAMPLE_MARGIN)
    return Box(b.x_lo, b.x_hi, b.z_lo, b.z_hi, cell_size(layout, resolution))


def track_samples(layout: StopeLayout, samples: list, fit_unit: str, box: Box) -> list[tuple[dict, bool]]:
    """Each sample's figures on the lattice ``box`` and whether it drew from the lattice's edge."""
    out = []
    for p in samples:
        run = track(layout, mine_params(p, fit_unit, layout), box)
        out.append((figures_of(run), bool(run.edge_drawn > 1e-9 * run.ore_in_place)))
    return out


def bands(layout: StopeLayout, params_fit, fit_unit: str, log_cov: np.ndarray, fitted: StopeRun, *, samples: int,
          seed: int, resolution: int = SAMPLE_RESOLUTION, mapper: Callable = map, workers: int = 1) -> Bands:
    """Percentiles of the per-sublevel figures over ``samples`` parameter sets (see the module);
    ``mapper`` tracks ``workers`` x CHUNKS_PER_WORKER chunks of them."""
    box = sample_box(fitted, layout, resolution)
    drawn = list(sample_params(params_fit, log_cov, samples, seed))
    chunks = [c for c in np.array_split(np.arange(len(drawn)), max(1, workers) * CHUNKS_PER_WORKER) if c.size]
    n = len(chunks)
    tracked = mapper(track_samples, [layout] * n, [[drawn[i] for i in c] for c in chunks], [fit_unit] * n, [box] * n)
    coarse = figures_of(track(layout, fitted.params, box))  # while the mapper's workers track the samples
    shift = {k: figures_of(fitted)[k] - coarse[k] for k in FIGURES}
    results = [r for chunk in tracked for r in chunk]
    rows = {k: np.array([fig[k] + shift[k] for fig, _ in results]) for k in FIGURES}
    values = {k: np.percentile(v, PERCENTILES, axis=0) for k, v in rows.items()}
    return Bands(values, samples, sum(edge for _, edge in results))
