"""The bands' samples tracked in worker processes are the samples tracked here: the same bands."""

from __future__ import annotations

import numpy as np

from pipeline.core.workerpool import mapping_pool
from pipeline.model.stope.bands import FIGURES, bands, track_samples
from pipeline.model.stope.layout import parse_layout
from pipeline.model.stope.track import mine_params, run_layout
from tests.stope.layouts import LOG_SE, PAPER_DM, mine_layout


def test_bands_from_a_process_pool_equal_the_bands_tracked_in_this_process():
    lay = parse_layout(mine_layout(count=2, resolution=16), "mine")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay), split=False)
    cov = np.diag(np.square(LOG_SE)) * 4.0  # wider, so that the samples differ visibly
    here = bands(lay, PAPER_DM, "dm", cov, run, samples=12, seed=3, resolution=8)
    with mapping_pool(2, ("pipeline.model.stope.bands",)) as mapper:
        pooled = bands(lay, PAPER_DM, "dm", cov, run, samples=12, seed=3, resolution=8, mapper=mapper, workers=2)
    assert mapper is not map
    for k in FIGURES:
        np.testing.assert_array_equal(pooled.values[k], here.values[k])
        assert np.all(np.diff(here.values[k], axis=0) >= 0)  # 5 <= 50 <= 95 %
    assert here.values["recovery"][2, 0] - here.values["recovery"][0, 0] > 0.01  # the samples spread
    assert pooled.samples == here.samples == 12 and pooled.at_edge == here.at_edge


def test_every_sample_is_tracked_once_in_order_whatever_the_chunks():
    lay = parse_layout(mine_layout(count=2, resolution=16), "mine")
    run = run_layout(lay, mine_params(PAPER_DM, "dm", lay), split=False)
    seen = []

    def recording_map(fn, *columns):
        for args in zip(*columns):
            seen.append(len(args[1]))
            yield fn(*args)

    b = bands(lay, PAPER_DM, "dm", np.diag(np.square(LOG_SE)), run, samples=10, seed=0, resolution=8,
              mapper=recording_map, workers=2)
    assert sum(seen) == 10 and len(seen) == 8 and b.samples == 10
    one = track_samples(lay, [PAPER_DM], "dm", run.box)
    assert len(one) == 1 and set(one[0][0]) == set(FIGURES)


def test_a_wild_sample_is_tracked_in_bounded_increments():
    # alpha1 = 40 (a sample of a fit whose zone B is unidentified): the lower sublevel's cap
    # lies ~1e9 increments beyond its slice's draw; it once asked for 16 GiB
    from dataclasses import replace

    from pipeline.model.stope.track import MAX_INCREMENTS, caps, increment_of, track

    lay = parse_layout(mine_layout(count=2, resolution=16), "mine")
    wild = mine_params(replace(PAPER_DM, alpha1=39.7, beta1=0.435), "dm", lay)
    assert (caps(lay, wild) / increment_of(lay, wild))[1] > 1e6
    run = track(lay, wild, run_layout(lay, mine_params(PAPER_DM, "dm", lay), split=False).box)
    assert all(s.drawn.size <= MAX_INCREMENTS for s in run.sublevels)
    assert all(0 <= r <= 1 for r in run.dilution())
