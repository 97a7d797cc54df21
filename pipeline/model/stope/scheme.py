"""A scheme's stope from its default fit: the run, its bands, the search, and how far to trust it.

``compute`` takes the stored default fit as ``drawlab forecast`` reads it
(``pipeline.model.forecast.scheme.ForecastInputs``), scales the law to the layout's mine
(``track.mine_params``), runs the search when asked (the best layout within the dilution
limit is then the one tracked in detail), tracks the layout and samples the bands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.model.forecast.scheme import ForecastInputs
from pipeline.model.stope.bands import Bands, bands
from pipeline.model.stope.layout import StopeLayout
from pipeline.model.stope.search import Search, chosen_layout, describe, search
from pipeline.model.stope.track import StopeRun, mine_params, run_layout

BALANCE_TOLERANCE = 0.005  # the tracker's drawn area against the law's, per increment
DIP_TOLERANCE_DEG = 2.5  # a layout's wall dip this far from the scheme's: the law is extrapolated


@dataclass(frozen=True)
class StopeResult:
    """What ``drawlab stope`` found. ``layout`` is the one tracked: the file's, or the search's best."""

    file_layout: StopeLayout
    layout: StopeLayout
    run: StopeRun
    bands: Bands | None
    search: Search | None


def compute(inputs: ForecastInputs, layout: StopeLayout, *, do_search: bool, samples: int, seed: int) -> StopeResult:
    """The stope of ``inputs``' default fit on ``layout`` (see the module)."""
    params = mine_params(inputs.params, inputs.length_unit, layout)
    found = search(layout, params, layout.search) if do_search and layout.search is not None else None
    tracked = (chosen_layout(layout, found) if found is not None else None) or layout
    run = run_layout(tracked, params)
    b = None
    if samples > 0 and inputs.log_cov is not None and np.isfinite(inputs.log_cov).all():
        b = bands(tracked, inputs.params, inputs.length_unit, inputs.log_cov, run, samples=samples, seed=seed)
    return StopeResult(layout, tracked, run, b, found)


def status_of(inputs: ForecastInputs, res: StopeResult, samples: int) -> tuple[str, str]:
    """``ok`` or ``suspect``, and a message that says why and what else to know."""
    notes, status = [], "ok"
    run, lay = res.run, res.layout
    if inputs.fit_status != "ok":
        status = "suspect"
        notes.append(f"the default fit is {inputs.fit_status}")
    dips = {round(w.dip_deg, 6) for w in (lay.footwall, lay.hanging_wall)}
    if any(abs(d - inputs.dip_deg) > DIP_TOLERANCE_DEG for d in dips):
        status = "suspect"
        notes.append(f"the layout's walls dip {'/'.join(f'{d:g}' for d in sorted(dips))} deg, the scheme's "
                     f"{inputs.dip_deg:g} deg: the law (its upper axis at the scheme's dip) is extrapolated")
    if samples > 0 and res.bands is None:
        status = "suspect"
        notes.append("no bands: the fit has no usable standard errors")
    elif res.bands is not None:
        notes.append(f"bands from {res.bands.samples} samples, covariance: {inputs.covariance_note}")
        if res.bands.at_edge:
            notes.append(f"{res.bands.at_edge} samples drew from their lattice's edge (their figures a little low)")
    if run.edge_drawn > 1e-9 * run.ore_in_place:
        status = "suspect"
        notes.append(f"{run.edge_drawn:.3g} {lay.length_unit}2 drawn from the lattice's edge: the lattice was too small")
    short = [s.index for s in run.sublevels if not s.reached]
    if short:
        notes.append(f"sublevel{'s' if len(short) > 1 else ''} {', '.join(map(str, short))} did not reach the "
                     f"cut-off {lay.cutoff:g}: drawn to the cap (the IEZ at 1.5 x the ore's top)")
    worst = float(np.nanmax(run.balance_error())) if np.isfinite(run.balance_error()).any() else math.nan
    if math.isfinite(worst) and worst > BALANCE_TOLERANCE:
        notes.append(f"mass balance per increment within {worst:.2%} (tracked area against the law's IEZ); "
                     f"a finer [grid] resolution tightens it")
    if res.search is not None:
        if res.search.best is None:
            notes.append(f"search: no layout within the dilution limit {res.search.dilution_limit:g}; "
                         f"the file's layout is tracked")
        else:
            notes.append(f"search of {len(res.search.candidates)} layouts: best within dilution "
                         f"{res.search.dilution_limit:g}: {describe(res.search.candidates[res.search.best])}")
    return status, "; ".join(notes)
