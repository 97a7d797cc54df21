"""The stope's figures under the fit's uncertainty: 5/50/95 % bands from parameter samples.

As ``drawlab forecast``: ln(alpha, beta, alpha1, beta1, f) drawn from a normal law with the
fit's log-scale covariance (``pipeline.model.forecast.curve.sample_params``, seeded), in the
fit's unit, each set then scaled to the mine (``track.mine_params``); z_l and the dip held.
Each sample is tracked on a coarser lattice (``SAMPLE_RESOLUTION`` cells across the ore)
over the fitted run's region widened by ``SAMPLE_MARGIN``; the coarse lattice's own bias,
measured once at the fitted parameters, is taken off every sample (the fine run minus the
coarse run at the estimates), so the bands sit on the fine run's discretisation.

Units: recoveries and dilutions are fractions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.forecast.curve import sample_params
from pipeline.model.stope.layout import StopeLayout
from pipeline.model.stope.track import Box, StopeRun, cell_size, mine_params, track

SAMPLE_RESOLUTION = 16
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


def bands(layout: StopeLayout, params_fit, fit_unit: str, log_cov: np.ndarray, fitted: StopeRun, *, samples: int,
          seed: int, resolution: int = SAMPLE_RESOLUTION) -> Bands:
    """Percentiles of the per-sublevel figures over ``samples`` parameter sets (see the module)."""
    box = sample_box(fitted, layout, resolution)
    coarse = figures_of(track(layout, fitted.params, box))
    shift = {k: figures_of(fitted)[k] - coarse[k] for k in FIGURES}
    rows = {k: [] for k in FIGURES}
    at_edge = 0
    for p in sample_params(params_fit, log_cov, samples, seed):
        run = track(layout, mine_params(p, fit_unit, layout), box)
        at_edge += run.edge_drawn > 1e-9 * run.ore_in_place
        for k, v in figures_of(run).items():
            rows[k].append(v + shift[k])
    values = {k: np.percentile(np.array(v), PERCENTILES, axis=0) for k, v in rows.items()}
    return Bands(values, samples, at_edge)
