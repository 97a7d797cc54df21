"""The bands' samples on the cells they may draw give the bands of the whole lattice."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.model.forecast.curve import sample_params
from pipeline.model.stope.bands import FIGURES, REACH_CELLS, RING_CELLS, bands, reach, sample_box, track_samples
from pipeline.model.stope.layout import parse_layout
from pipeline.model.stope.track import MAX_INCREMENTS, caps, increment_of, lattice, mine_params, run_layout, track
from tests.stope.layouts import LOG_SE, PAPER_DM, mine_layout


def _setup(count=2, resolution=16):
    lay = parse_layout(mine_layout(count=count, resolution=resolution), "mine")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay), split=False)
    box = sample_box(run.box, lay, 10)
    estimates = track(lay, run.params, box, keep=np.ones(lattice(lay, box).size, bool))
    return lay, run, box, estimates


@pytest.mark.parametrize("count", [2, 4])
def test_samples_on_the_cells_they_may_draw_give_the_whole_lattices_figures(count):
    lay, run, box, estimates = _setup(count=count)
    keep, ring = reach(lay, box, estimates.fates)
    assert 0.1 < keep.mean() < 0.9  # cells are left out
    samples = sample_params(PAPER_DM, np.diag(np.square(LOG_SE)) * 9.0, 12, 3)  # wide: some reach the ring
    kept = track_samples(lay, samples, "dm", box, keep, ring)
    whole = track_samples(lay, samples, "dm", box)
    hits = sum(track(lay, mine_params(p, "dm", lay), box, keep=keep).fates[:, ring[keep]].sum() > 0 for p in samples)
    assert 0 < hits < len(samples)  # both paths ran
    for (fig_k, edge_k), (fig_w, edge_w) in zip(kept, whole):
        assert edge_k == edge_w
        for k in FIGURES:
            np.testing.assert_allclose(fig_k[k], fig_w[k], rtol=1e-12, atol=1e-14)


def test_what_the_estimates_drew_is_kept_and_the_ring_is_its_outer_edge():
    lay, run, box, estimates = _setup()
    keep, ring = reach(lay, box, estimates.fates)
    drawn = estimates.fates.sum(axis=0) > 0
    assert np.all(keep[drawn]) and not np.any(ring[drawn])
    pts = lattice(lay, box)
    d = np.min(np.hypot(pts.x0[ring][:, None] - pts.x0[drawn][None, :], pts.z0[ring][:, None] - pts.z0[drawn][None, :]),
               axis=1)
    assert np.all(d > (REACH_CELLS - RING_CELLS) * box.h - 1e-9) and np.all(d <= REACH_CELLS * box.h + 1e-9)


def test_bands_are_ordered_and_spread():
    lay, run, _, _ = _setup()
    b = bands(lay, PAPER_DM, "dm", np.diag(np.square(LOG_SE)) * 4.0, run, samples=12, seed=3, resolution=8)
    for k in FIGURES:
        assert np.all(np.diff(b.values[k], axis=0) >= 0)  # 5 <= 50 <= 95 %
    assert b.values["recovery"][2, 0] - b.values["recovery"][0, 0] > 0.01 and b.samples == 12


def test_a_wild_sample_is_tracked_in_bounded_increments():
    # alpha1 = 40 (a sample of a fit whose zone B is unidentified): the lower sublevel's cap
    # lies ~1e9 increments beyond its slice's draw; it once asked for 16 GiB
    lay, run, _, _ = _setup()
    wild = mine_params(replace(PAPER_DM, alpha1=39.7, beta1=0.435), "dm", lay)
    assert (caps(lay, wild) / increment_of(lay, wild))[1] > 1e6
    out = track(lay, wild, run.box)
    assert all(s.drawn.size <= MAX_INCREMENTS for s in out.sublevels)
    assert all(0 <= r <= 1 for r in out.dilution())
