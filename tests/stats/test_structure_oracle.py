"""The check ``residuals`` figure by figure against a plain re-computation written here.

Small constructed inputs whose every number the test computes itself: flanks split by
hand, rank sums from ``scipy.stats.rankdata``, Holm's adjustment as a loop, and, for the
clustering family, the exact null (every draw of the suspects enumerated with its
probability) instead of the check's permutations. Each field and message of the result is
compared, so a change to a formula, a bound or a word fails here (docs/testing.md,
mutation testing)."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
from scipy.stats import mannwhitneyu, rankdata, spearmanr

from pipeline.model.stats.structure import (AXIS_TOLERANCE, FAIL, LOCAL_LEVEL, MIN_PER_FLANK, N_FAMILIES,
                                            NOT_APPLICABLE, PASS, RESIDUAL_LEVEL, check_residuals)

THRESHOLD = RESIDUAL_LEVEL / N_FAMILIES


def holm_by_loop(p):
    order = sorted(range(len(p)), key=lambda i: p[i])
    out, running = [0.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        out[i] = running
    return out


def rank_z(left, right):
    ranks = rankdata(np.concatenate([left, right]))
    n1, n2 = len(left), len(right)
    mean, var = n1 * (n1 + n2 + 1) / 2, n1 * n2 * (n1 + n2 + 1) / 12
    return (ranks[:n1].sum() - mean) / math.sqrt(var)


def level_markers(z, offsets, residuals):
    return [(float(o), float(z), float(r)) for o, r in zip(offsets, residuals)]


def check(markers, suspect=None, weights=None, test_index=None, **kw):
    offset, z, r = (np.array(v, float) for v in zip(*markers))
    n = z.size
    return check_residuals(offset, z, np.zeros(n, int) if test_index is None else test_index, r, offset,
                           np.ones(n, bool), np.zeros(n, bool) if suspect is None else suspect,
                           np.ones(n) if weights is None else weights, spacing=(1.0, 1.0), unit="dm", **kw)


RNG = np.random.default_rng(7)
HIGH, LOW = np.sort(RNG.uniform(1.0, 3.0, 12)), np.sort(RNG.uniform(-3.0, -1.0, 12))
MIXED = RNG.normal(size=40)


def asymmetric_markers():
    """Level 1: twelve high residuals left of the axis, twelve low right, and three markers on
    the axis (offsets 0 and +-AXIS_TOLERANCE: neither flank). Level 2: two left, five right
    (too few left: not tested). Level 3: exactly MIN_PER_FLANK a side, the right higher.
    Level 4: twelve low left, twelve high right."""
    tol = AXIS_TOLERANCE
    one = level_markers(1.0, [*-np.arange(1, 13), *np.arange(1, 13), 0.0, -tol, tol],
                        [*HIGH, *LOW, 5.0, 5.0, -5.0])
    two = level_markers(2.0, [-1, -2, 1, 2, 3, 4, 5], MIXED[:7])
    three = level_markers(3.0, [-1, -2, -3, 1, 2, 3], [-0.3, -0.2, -0.1, 0.1, 0.2, 0.3])
    four = level_markers(4.0, [*-np.arange(1, 13), *np.arange(1, 13)], [*LOW, *HIGH])
    return one + two + three + four


def test_the_asymmetry_family_figure_by_figure():
    result = check(asymmetric_markers())
    expected = []
    for z, left, right in ((1.0, HIGH, LOW), (3.0, [-0.3, -0.2, -0.1], [0.1, 0.2, 0.3]), (4.0, LOW, HIGH)):
        p = mannwhitneyu(left, right, alternative="two-sided").pvalue
        expected.append((z, len(left), len(right), rank_z(left, right), p, float(np.median(left)),
                         float(np.median(right))))
    p_holm = holm_by_loop([row[4] for row in expected])
    assert len(result.levels) == 3  # level 2 has too few markers left of the axis
    for level, (z, n1, n2, zscore, p, ml, mr), ph in zip(result.levels, expected, p_holm):
        assert (level.z, level.n_left, level.n_right) == (z, n1, n2)
        assert level.statistic == pytest.approx(zscore, rel=1e-12)
        assert level.p_value == pytest.approx(p, rel=1e-12) and level.p_holm == pytest.approx(ph, rel=1e-12)
        assert (level.median_left, level.median_right) == (ml, mr)
    assert [lv.higher for lv in result.levels] == ["left", "right", "right"]
    asym = result.asymmetry
    best = int(np.argmin(p_holm))
    assert (asym.name, asym.verdict, asym.threshold) == ("asymmetry", FAIL, THRESHOLD)
    assert asym.statistic == result.levels[best].statistic and asym.p_value == pytest.approx(p_holm[best])
    left_p, right_p = p_holm[0], p_holm[2]  # level 3's three a side cannot reach the threshold
    assert p_holm[1] > THRESHOLD
    assert asym.message == (
        f"asymmetry: left flank at levels 1 dm: residuals higher than the right's, its records later than "
        f"predicted (p = {left_p:.2g}, Holm over 3 levels); right flank at levels 4 dm: residuals higher than "
        f"the left's, its records later than predicted (p = {right_p:.2g}, Holm over 3 levels)")
    assert not result.passed and result.message.split("; ")[0] == asym.message.split("; ")[0]


def test_a_level_with_fewer_than_the_minimum_on_a_flank_is_not_tested_and_without_levels_none_applies():
    short = MIN_PER_FLANK - 1
    markers = level_markers(1.0, [*-np.arange(1, short + 1), *np.arange(1, 13)], MIXED[:short + 12])
    markers += level_markers(2.0, [*-np.arange(1, 13), *np.arange(1, short + 1)], MIXED[:short + 12])
    result = check(markers)
    assert result.levels == ()
    asym = result.asymmetry
    assert (asym.verdict, asym.threshold, asym.passed) == (NOT_APPLICABLE, THRESHOLD, True)
    assert math.isnan(asym.statistic) and math.isnan(asym.p_value)
    assert asym.message == (f"asymmetry: not applicable (no level with {MIN_PER_FLANK} informative markers on "
                            "each flank)")


def test_a_symmetric_scheme_passes_with_the_smallest_adjusted_p():
    markers = level_markers(1.0, [*-np.arange(1, 8), *np.arange(1, 8)], MIXED[:14])
    markers += level_markers(2.0, [*-np.arange(1, 8), *np.arange(1, 8)], MIXED[14:28])
    result = check(markers)
    raw = [mannwhitneyu(MIXED[:7], MIXED[7:14]).pvalue, mannwhitneyu(MIXED[14:21], MIXED[21:28]).pvalue]
    p_holm = holm_by_loop(raw)
    best = int(np.argmin(p_holm))
    asym = result.asymmetry
    assert (asym.name, asym.verdict, asym.threshold) == ("asymmetry", PASS, THRESHOLD)
    assert asym.p_value == pytest.approx(p_holm[best]) and asym.statistic == result.levels[best].statistic
    assert asym.message == f"asymmetry: none (smallest p = {p_holm[best]:.2g}, Holm over 2 levels)"


def trend_markers(slope):
    z = np.repeat(np.arange(1.0, 6.0), 6)
    offsets = np.tile([-3.0, -2.0, -1.0, 1.0, 2.0, 3.0], 5)
    r = slope * z + np.tile([0.3, -0.2, 0.1, -0.1, 0.2, -0.3], 5)
    return [(float(o), float(h), float(v)) for o, h, v in zip(offsets, z, r)]


@pytest.mark.parametrize("slope, word", [(1.0, "rise"), (-1.0, "fall")])
def test_a_trend_family_figure_by_figure(slope, word):
    markers = trend_markers(slope)
    result = check(markers)
    _, z, r = (np.array(v) for v in zip(*markers))
    rho, p = spearmanr(z, r)
    trend = result.trend
    assert (trend.name, trend.verdict, trend.threshold) == ("trend", FAIL, THRESHOLD)
    assert trend.statistic == pytest.approx(rho) and trend.p_value == pytest.approx(p)
    low = z <= np.median(z)
    assert trend.message == (
        f"trend with height: residuals {word} with height (Spearman rho = {rho:.2g}, p = {p:.2g}): median "
        f"{np.median(r[low]):+.2f} at 1-3 dm, {np.median(r[~low]):+.2f} at 4-5 dm")


def test_no_trend_passes_and_too_few_markers_do_not_apply():
    markers = trend_markers(0.0)
    _, z, r = (np.array(v) for v in zip(*markers))
    rho, p = spearmanr(z, r)
    trend = check(markers).trend
    assert (trend.name, trend.threshold) == ("trend", THRESHOLD)
    assert (trend.verdict, trend.statistic, trend.p_value) == (PASS, pytest.approx(rho), pytest.approx(p))
    assert trend.message == f"trend with height: none (rho = {rho:.2g}, p = {p:.2g})"
    nine = check(markers[:9]).trend
    assert (nine.name, nine.verdict, nine.threshold) == ("trend", NOT_APPLICABLE, THRESHOLD)
    assert math.isnan(nine.p_value) and math.isnan(nine.statistic)
    assert nine.message == "trend: not applicable (9 informative markers; needs 10 on 2 levels)"
    one_level = check([(float(o), 1.0, float(v)) for o, v in zip(np.arange(12.0), MIXED)]).trend
    assert one_level.verdict == NOT_APPLICABLE and one_level.message.startswith("trend: not applicable (12 ")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said in the result, not as a warning on the user's terminal
        flat = check([(o, h, 0.5) for o, h, _ in markers]).trend
    assert (flat.name, flat.threshold) == ("trend", THRESHOLD)
    assert math.isnan(flat.statistic) and math.isnan(flat.p_value)
    # heights a tenth of the unit apart are two levels (rounded to 1e-9, not to whole units)
    tenths = check([(o, h / 10, v) for o, h, v in trend_markers(1.0) if h <= 2]).trend
    assert tenths.verdict != NOT_APPLICABLE
    assert (flat.verdict, flat.message) == (NOT_APPLICABLE,
                                            "trend: not applicable (constant residuals or heights)")


def test_the_checks_summary_names_each_applicable_family_and_counts_its_inputs():
    markers = trend_markers(0.0)
    n = len(markers)
    weights = np.r_[np.full(n - 10, 1.0), np.full(10, 3.0)]
    result = check(markers, weights=weights)
    tests = [t for t in (result.asymmetry, result.clustering, result.trend) if t.verdict != NOT_APPLICABLE]
    assert result.passed and result.level == RESIDUAL_LEVEL and result.unit == "dm"
    assert result.message == (f"no structure at 1 % ({', '.join(f'{t.name} p = {t.p_value:.2g}' for t in tests)}; "
                              f"each family at {THRESHOLD:.2g})")
    assert (result.n_markers, result.n_informative, result.n_suspects) == (n, n, 0)
    assert result.n_detectable == round(weights.sum() ** 2 / (weights ** 2).sum())
    nothing = check(markers[:4])
    assert nothing.passed and not nothing.applicable
    assert nothing.message == "not applicable: " + "; ".join(
        t.message for t in (nothing.asymmetry, nothing.clustering, nothing.trend))


# --- clustering, against its exact null ---------------------------------------------------------------


def grid_markers(nx, nz):
    """One test, markers on an nx x nz grid of unit spacing, offsets = x - (nx - 1) / 2."""
    xs, zs = np.meshgrid(np.arange(nx, dtype=float), np.arange(1.0, nz + 1))
    return xs.ravel(), zs.ravel()


def pairs_by_hand(x, z, members):
    return sum(1 for a, b in itertools.combinations(members, 2) if math.hypot(x[a] - x[b], z[a] - z[b]) <= 1.0 + 1e-9)


def exact_null(x, z, weights, k):
    """{neighbouring pairs T: probability} when k of the markers are drawn one after another
    without replacement, each with probability proportional to its weight."""
    dist = {}
    for order in itertools.permutations(range(x.size), k):
        prob, left = 1.0, float(np.sum(weights))
        for i in order:
            prob *= weights[i] / left
            left -= weights[i]
        t = pairs_by_hand(x, z, order)
        dist[t] = dist.get(t, 0.0) + prob
    return dist


def test_the_clustering_p_value_is_the_exact_nulls_tail_within_its_draws_error():
    x, z = grid_markers(3, 3)
    weights = np.array([1.0, 2.0, 1.0, 2.0, 4.0, 2.0, 1.0, 2.0, 1.0])  # the centre is the likeliest
    suspect = np.zeros(9, bool)
    suspect[[0, 1]] = True  # one neighbouring pair: T = 1
    draws = 40_000
    result = check_residuals(x, z, np.zeros(9, int), np.zeros(9), x - 1.0, np.zeros(9, bool), suspect, weights,
                             rng=3, n_permutations=draws, spacing=(1.0, 1.0), unit="dm")
    null = exact_null(x, z, weights, 2)
    tail = sum(p for t, p in null.items() if t >= 1)
    clus = result.clustering
    assert (clus.name, clus.verdict, clus.statistic, clus.threshold) == ("clustering", PASS, 1.0, THRESHOLD)
    assert abs(clus.p_value - tail) < 4 * math.sqrt(tail * (1 - tail) / draws) + 1 / draws
    # a suspect where the weights say no error could be seen was seen all the same: its weight
    # is the smallest positive one (here 0.25, not 1), not 0
    light = weights / 8.0
    light[0] = 0.0
    floored = light.copy()
    floored[0] = light[light > 0].min()
    result = check_residuals(x, z, np.zeros(9, int), np.zeros(9), x - 1.0, np.zeros(9, bool), suspect, light,
                             rng=4, n_permutations=draws, spacing=(1.0, 1.0), unit="dm")
    floor_tail = sum(p for t, p in exact_null(x, z, floored, 2).items() if t >= 1)
    assert abs(result.clustering.p_value - floor_tail) < 4 * math.sqrt(floor_tail * (1 - floor_tail) / draws) + 1 / draws
    unit_floor = light.copy()
    unit_floor[0] = 1.0
    assert abs(floor_tail - sum(p for t, p in exact_null(x, z, unit_floor, 2).items() if t >= 1)) > 0.03
    # uniform weights would give another tail: the weights are used, not only the mask
    assert abs(tail - sum(p for t, p in exact_null(x, z, np.ones(9), 2).items() if t >= 1)) > 0.05
    effective = round(weights.sum() ** 2 / (weights ** 2).sum())
    assert clus.message == (f"suspect markers scattered: 1 neighbouring pairs of 2 suspects (p = {clus.p_value:.2g}, "
                            f"{draws} draws among {effective} detectable markers (effective number))")


def test_a_cluster_is_its_locally_improbable_suspects_with_flank_heights_and_tests():
    x, z = grid_markers(10, 6)
    n = x.size
    offset = x - 4.5
    suspect = np.zeros(n, bool)
    square = [i for i in range(n) if x[i] in (0.0, 1.0) and z[i] in (1.0, 2.0)]  # a corner: few neighbours
    lone = int(np.flatnonzero((x == 8.0) & (z == 5.0))[0])
    suspect[square + [lone]] = True
    test_index = np.zeros(n, int)
    draws = 4_000
    result = check_residuals(x, z, test_index, np.zeros(n), offset, np.zeros(n, bool), suspect, np.ones(n),
                             rng=11, n_permutations=draws, spacing=(1.0, 1.0), unit="dm")
    clus = result.clustering
    assert (clus.verdict, clus.statistic) == (FAIL, 4.0) and clus.p_value <= THRESHOLD
    # each suspect's local tail, exactly: of 5 uniform draws among 60, at least its observed
    # number of suspect neighbours among its grid neighbours (hypergeometric)
    from scipy.stats import hypergeom

    def local_tail(i):
        nb = [j for j in range(n) if j != i and math.hypot(x[i] - x[j], z[i] - z[j]) <= 1.0 + 1e-9]
        k_obs = int(suspect[nb].sum())
        return hypergeom(n, len(nb), 5).sf(k_obs - 1)

    tails = {i: local_tail(i) for i in [*square, lone]}
    # at most 0.032 against the cut 0.05: over six standard errors of 4,000 draws away
    assert all(tails[i] < 0.65 * LOCAL_LEVEL for i in square) and tails[lone] == 1.0
    (cluster,) = result.clusters
    assert cluster.members == tuple(sorted(square)) and result.misfit_markers == tuple(sorted(square))
    assert (cluster.flank, cluster.z_low, cluster.z_high, cluster.tests) == ("left", 1.0, 2.0, (0,))
    assert clus.message == (
        f"suspect markers clustered (4 suspects on the left flank at 1-2 dm): a misfit, not record errors "
        f"(4 neighbouring pairs of 5 suspects, p = {clus.p_value:.2g}, {draws} draws among 60 detectable markers "
        f"(effective number))")
    assert result.message == clus.message and result.n_suspects == 5 and result.n_detectable == 60


@pytest.mark.parametrize("side, flank, words", [(-1.0, "left", "left flank"), (1.0, "right", "right flank"),
                                                (0.0, "both", "axis")])
def test_a_clusters_flank_is_the_side_of_two_thirds_of_its_members(side, flank, words):
    x, z = grid_markers(10, 6)
    n = x.size
    square = [i for i in range(n) if x[i] in (0.0, 1.0) and z[i] in (1.0, 2.0)]
    suspect = np.zeros(n, bool)
    suspect[square] = True
    offset = np.full(n, side)
    if side == 0.0:  # two left and two right of the axis: neither has two thirds
        offset[square] = [-1.0, 1.0, -1.0, 1.0]
    result = check_residuals(x, z, np.zeros(n, int), np.zeros(n), offset, np.zeros(n, bool), suspect, np.ones(n),
                             rng=5, n_permutations=2_000, spacing=(1.0, 1.0), unit="dm")
    (cluster,) = result.clusters
    assert cluster.flank == flank and f"(4 suspects on the {words} at 1-2 dm)" in result.clustering.message


def test_clustering_without_two_suspects_or_anything_to_permute_passes_and_says_why():
    x, z = grid_markers(3, 3)
    one = np.zeros(9, bool)
    one[4] = True
    clus = check_residuals(x, z, np.zeros(9, int), np.zeros(9), x - 1.0, np.zeros(9, bool), one, np.ones(9),
                           spacing=(1.0, 1.0)).clustering
    assert (clus.verdict, clus.threshold, clus.message) == (
        NOT_APPLICABLE, THRESHOLD, "clustering of suspect markers: not applicable (1 suspect)")
    assert math.isnan(clus.statistic) and math.isnan(clus.p_value)
    both = np.zeros(9, bool)
    both[[0, 1]] = True
    only_them = both.astype(float)  # the suspects are the only detectable markers: one possible draw
    for weights in (only_them, np.zeros(9)):  # zero weights: the suspects alone are detectable
        clus = check_residuals(x, z, np.zeros(9, int), np.zeros(9), x - 1.0, np.zeros(9, bool), both, weights,
                               spacing=(1.0, 1.0)).clustering
        assert (clus.name, clus.verdict, clus.statistic, clus.p_value, clus.threshold) == (
            "clustering", PASS, 1.0, 1.0, THRESHOLD)
        assert clus.message == "suspect markers: 2 of 2 detectable, nothing to permute (p = 1)"
    # two tests: the first's two suspects are all it has detectable, the second has no suspect
    # (nothing to redraw in either); one suspect in each of two tests can be redrawn
    tests = np.r_[np.zeros(9, int), np.ones(9, int)]
    x2, z2 = np.r_[x, x], np.r_[z, z + 10.0]
    weights = np.r_[only_them, np.ones(9)]
    clus = check_residuals(x2, z2, tests, np.zeros(18), x2 - 1.0, np.zeros(18, bool), np.r_[both, np.zeros(9, bool)],
                           weights, spacing=(1.0, 1.0)).clustering
    assert clus.message == "suspect markers: 2 of 11 detectable, nothing to permute (p = 1)"
    single = np.zeros(18, bool)
    single[[0, 9]] = True  # the same place in both tests: neighbours across repetitions are not counted here
    clus = check_residuals(x2, z2, tests, np.zeros(18), x2 - 1.0, np.zeros(18, bool), single, np.ones(18),
                           spacing=(1.0, 1.0)).clustering
    assert clus.message == "suspect markers scattered: no two of 2 suspects are neighbours (p = 1)"
    apart = np.zeros(9, bool)
    apart[[0, 8]] = True
    clus = check_residuals(x, z, np.zeros(9, int), np.zeros(9), x - 1.0, np.zeros(9, bool), apart, np.ones(9),
                           spacing=(1.0, 1.0)).clustering
    assert (clus.name, clus.verdict, clus.statistic, clus.p_value, clus.threshold) == (
        "clustering", PASS, 0.0, 1.0, THRESHOLD)
    assert clus.message == "suspect markers scattered: no two of 2 suspects are neighbours (p = 1)"


def test_the_trend_applies_from_its_minimum_and_splits_at_the_median_or_below_it():
    ten = check(trend_markers(1.0)[:10]).trend  # two levels, six and four markers
    assert ten.verdict != NOT_APPLICABLE
    # most markers on the top level: the median is the top, so the low part is what lies below it
    z = np.r_[np.full(6, 1.0), np.full(14, 2.0)]
    r = np.r_[np.linspace(-2.0, -1.5, 6), np.linspace(0.5, 1.5, 14)]
    offsets = np.tile([-2.0, -1.0, 1.0, 2.0], 5)
    trend = check([(float(o), float(h), float(v)) for o, h, v in zip(offsets, z, r)]).trend
    rho, p = spearmanr(z, r)
    assert trend.verdict == FAIL and trend.message == (
        f"trend with height: residuals rise with height (Spearman rho = {rho:.2g}, p = {p:.2g}): median "
        f"{np.median(r[:6]):+.2f} at 1 dm, {np.median(r[6:]):+.2f} at 2 dm")


def test_the_row_spacing_is_the_median_gap_within_a_level_of_one_test():
    from pipeline.model.stats.structure import grid_spacing

    # two markers 0.3 apart on one level: the row spacing is their gap, the level spacing too
    assert grid_spacing([0.0, 0.3], [1.0, 1.0], [0, 0]) == pytest.approx((0.3, 0.3))
    # gaps from one level (or test) to the next are not gaps of a row: 1, not 4-5
    assert grid_spacing([0.0, 1.0, 5.0, 10.0, 15.0, 20.0], [1.0, 1.0, 2.0, 3.0, 4.0, 5.0], [0] * 6) == \
        pytest.approx((1.0, 1.0))
    # every level's rows count, not only the first level's (or test's)
    assert grid_spacing([0.0, 10.0, 0.0, 1.0, 2.0, 3.0], [1.0, 1.0, 2.0, 2.0, 2.0, 2.0], [0] * 6)[0] == 1.0
    assert grid_spacing([0.0, 10.0, 0.0, 1.0, 2.0, 3.0], [1.0] * 6, [0, 0, 1, 1, 1, 1])[0] == 1.0


def test_the_level_spacing_is_the_median_gap_between_levels_and_stands_in_for_a_missing_row_spacing():
    from pipeline.model.stats.structure import grid_spacing

    assert grid_spacing([0.0, 1.0, 2.0, 0.0, 1.0, 2.0], [1.0, 1.0, 1.0, 1.5, 1.5, 1.5], [0] * 6) == \
        pytest.approx((1.0, 0.5))  # two levels
    assert grid_spacing([0.0, 0.0, 0.0], [1.0, 1.5, 2.0], [0] * 3) == pytest.approx((0.5, 0.5))  # no row


def test_every_draw_as_clustered_as_the_data_gives_p_one_exactly():
    # three markers all within one spacing of each other: any two suspects are one neighbouring pair
    x, z = np.array([0.0, 1.0, 0.5]), np.array([1.0, 1.0, 1.0 + math.sqrt(0.75)])
    suspect = np.array([True, True, False])
    clus = check_residuals(x, z, np.zeros(3, int), np.zeros(3), x, np.zeros(3, bool), suspect, np.ones(3),
                           rng=0, n_permutations=99, spacing=(1.0, 1.0)).clustering
    assert (clus.verdict, clus.statistic, clus.p_value) == (PASS, 1.0, 1.0)


def block_cluster(offsets):
    """A 20 x 10 grid; a 2 x 3 block of suspects in its lower left corner with the given offsets."""
    x, z = grid_markers(20, 10)
    n = x.size
    block = [i for i in range(n) if x[i] in (0.0, 1.0) and z[i] in (1.0, 2.0, 3.0)]
    suspect = np.zeros(n, bool)
    suspect[block] = True
    offset = np.full(n, 5.0)
    offset[block] = offsets
    return x, z, suspect, offset, block


@pytest.mark.parametrize("offsets, flank", [([-1, -1, -1, -1, 1, 1], "left"), ([1, 1, 1, 1, -1, -1], "right"),
                                            ([0, 0, -1, -1, 1, 1], "both")])
def test_two_thirds_of_a_clusters_members_on_a_side_make_its_flank(offsets, flank):
    x, z, suspect, offset, block = block_cluster(offsets)
    result = check_residuals(x, z, np.zeros(x.size, int), np.zeros(x.size), offset, np.zeros(x.size, bool), suspect,
                             np.ones(x.size), rng=2, n_permutations=2_000, spacing=(1.0, 1.0), unit="dm")
    (cluster,) = result.clusters
    assert cluster.members == tuple(sorted(block)) and cluster.flank == flank


def test_clusters_are_named_largest_first_and_a_chain_of_common_neighbours_is_no_cluster():
    x, z = grid_markers(20, 10)
    n = x.size
    left = [i for i in range(n) if x[i] in (0.0, 1.0) and z[i] in (1.0, 2.0, 3.0)]  # six, left of the axis
    right = [i for i in range(n) if x[i] in (18.0, 19.0) and z[i] in (9.0, 10.0)]  # four, right of it
    suspect = np.zeros(n, bool)
    suspect[left + right] = True
    offset = x - 9.5
    draws = 2_000
    result = check_residuals(x, z, np.zeros(n, int), np.zeros(n), offset, np.zeros(n, bool), suspect, np.ones(n),
                             rng=6, n_permutations=draws, spacing=(1.0, 1.0), unit="dm")
    clus = result.clustering
    assert [c.members for c in result.clusters] == [tuple(sorted(left)), tuple(sorted(right))]
    assert (clus.name, clus.threshold, clus.statistic) == ("clustering", THRESHOLD, 7.0 + 4.0)
    assert clus.message == (
        f"suspect markers clustered (6 suspects on the left flank at 1-3 dm; 4 suspects on the right flank at "
        f"9-10 dm): a misfit, not record errors (11 neighbouring pairs of 10 suspects, p = {clus.p_value:.2g}, "
        f"{draws} draws among 200 detectable markers (effective number))")
    # two long rows of suspects: far more neighbouring pairs than chance (the family fails), yet
    # each suspect has only the two neighbours that a fifth of the markers being suspect often gives
    rows = np.isin(z, (2.0, 6.0))
    lines = check_residuals(x, z, np.zeros(n, int), np.zeros(n), offset, np.zeros(n, bool), rows, np.ones(n),
                            rng=6, n_permutations=draws, spacing=(1.0, 1.0), unit="dm")
    assert lines.clustering.verdict == FAIL and lines.clusters == () and lines.misfit_markers == ()
    assert lines.clustering.message.startswith(
        "suspect markers clustered (no suspect stands out alone): a misfit, not record errors (38 neighbouring "
        "pairs of 40 suspects")


def test_the_checks_defaults_empty_inputs_and_unusable_weights():
    markers = asymmetric_markers() + trend_markers(1.0)
    offset, z, r = (np.array(v, float) for v in zip(*markers))
    n = z.size
    t = np.zeros(n, int)
    suspect = np.zeros(n, bool)
    suspect[:4] = True
    base = dict(rng=0, n_permutations=99)
    full = check_residuals(offset, z, t, r, offset, np.ones(n, bool), suspect, np.ones(n), **base)
    # the permutations' seed is 0 unless told; the spacing is grid_spacing's unless given
    assert repr(check_residuals(offset, z, t, r, offset, np.ones(n, bool), suspect, np.ones(n),
                                n_permutations=99)) == repr(full)
    from pipeline.model.stats.structure import grid_spacing

    spacing = grid_spacing(offset, z, t)
    assert repr(check_residuals(offset, z, t, r, offset, np.ones(n, bool), suspect, np.ones(n), spacing=spacing,
                                **base)) == repr(full)
    # an empty mask is all False, empty weights all zero
    empty = check_residuals(offset, z, t, r, offset, [], [], [], **base)
    zeros = check_residuals(offset, z, t, r, offset, np.zeros(n, bool), np.zeros(n, bool), np.zeros(n), **base)
    assert repr(empty) == repr(zeros) and zeros.n_detectable == 0
    no_weights = check_residuals(offset, z, t, r, offset, np.ones(n, bool), suspect, [], **base)
    assert repr(no_weights) == repr(check_residuals(offset, z, t, r, offset, np.ones(n, bool), suspect, np.zeros(n),
                                                    **base))
    # negative and infinite weights count as zero
    odd = np.ones(n)
    odd[[5, 6]] = [-1.0, np.inf]
    cleaned = odd.copy()
    cleaned[[5, 6]] = 0.0
    assert repr(check_residuals(offset, z, t, r, offset, np.ones(n, bool), suspect, odd, **base)) == \
        repr(check_residuals(offset, z, t, r, offset, np.ones(n, bool), suspect, cleaned, **base))
    # small weights still count: the effective number of nine weights of 0.1 is nine
    x9, z9 = grid_markers(3, 3)
    assert check_residuals(x9, z9, np.zeros(9, int), np.zeros(9), x9, np.zeros(9, bool), np.zeros(9, bool),
                           np.full(9, 0.1)).n_detectable == 9


def test_the_axis_tolerance_is_a_quarter_of_the_row_spacing_not_of_the_level_spacing():
    # rows 1 apart, levels 4 apart: a marker 0.5 off the axis is on a flank (0.5 > 0.25, < 1)
    offsets = [-3.0, -2.0, -0.5, 0.5, 2.0, 3.0]
    markers = [(o, h, v) for h in (4.0, 8.0) for o, v in zip(offsets, [2.0, 2.5, 3.0, -3.0, -2.5, -2.0])]
    offset, z, r = (np.array(v, float) for v in zip(*markers))
    result = check_residuals(offset, z, np.zeros(z.size, int), r, offset, np.ones(z.size, bool),
                             np.zeros(z.size, bool), np.ones(z.size), spacing=(1.0, 4.0))
    assert [(lv.n_left, lv.n_right) for lv in result.levels] == [(3, 3), (3, 3)]
    found = check_residuals(offset, z, np.zeros(z.size, int), r, offset, np.ones(z.size, bool),
                            np.zeros(z.size, bool), np.ones(z.size))  # the spacing from the markers: (1, 4)
    assert [(lv.n_left, lv.n_right) for lv in found.levels] == [(3, 3), (3, 3)]


def test_failing_families_are_each_named_in_the_checks_message():
    markers = asymmetric_markers()
    steep = [(o, h, v + 3.0 * h) for o, h, v in markers]  # a strong rise with height on top
    result = check(steep)
    assert result.asymmetry.verdict == FAIL and result.trend.verdict == FAIL
    assert result.message == f"{result.asymmetry.message}; {result.trend.message}"


def test_with_few_draws_a_suspect_no_draw_matches_has_local_p_one_in_b_plus_one():
    # 19 draws at a 30 % level: the family fails at p = 1/20 when no draw is as clustered, and
    # each suspect of the square, whose count no draw reaches either, has local p = 1/20 = 5 %:
    # in the cluster (the cut is inclusive)
    x, z = grid_markers(20, 10)
    n = x.size
    square = [i for i in range(n) if x[i] in (0.0, 1.0) and z[i] in (1.0, 2.0)]
    suspect = np.zeros(n, bool)
    suspect[square] = True
    result = check_residuals(x, z, np.zeros(n, int), np.zeros(n), x - 9.5, np.zeros(n, bool), suspect, np.ones(n),
                             rng=1, n_permutations=19, level=0.3, spacing=(1.0, 1.0))
    assert result.clustering.verdict == FAIL and result.clustering.p_value == 1 / 20
    assert [c.members for c in result.clusters] == [tuple(sorted(square))]
