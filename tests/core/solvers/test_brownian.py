"""The virtual Brownian tree and its counter-based generator: Philox4x32-10
against Random123's known answers, the law of the normals, of the increments
and of the Lévy areas, and the tree as a pure function of (seed, path, grid
index): independent of the order of queries, of the number of paths, of
first_path, and of whether the columns query one index or one each."""

import numpy as np
import pytest
from scipy import stats

from blockflow import ParameterError
from blockflow.solvers import brownian
from blockflow.solvers.brownian import (
    GRID_LEVEL,
    BrownianTree,
    GridPath,
    _philox_small,
    _round_keys,
    philox4x32,
    standard_normals,
    uniforms,
)

# Random123 1.14, tests/kat_vectors: "philox4x32 10" counter[4] key[2] -> output[4].
KNOWN_ANSWERS = [
    ([0, 0, 0, 0], [0, 0], [0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8]),
    ([0xFFFFFFFF] * 4, [0xFFFFFFFF] * 2, [0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD]),
    ([0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344], [0xA4093822, 0x299F31D0],
     [0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1]),
]


# -- the generator ---------------------------------------------------------------------------
@pytest.mark.parametrize(("counter", "key", "expected"), KNOWN_ANSWERS)
def test_philox_matches_the_random123_known_answers(counter, key, expected):
    words = philox4x32(np.array(counter, dtype=np.uint64)[:, None], key)
    assert [int(w) for w in words[:, 0]] == expected
    small = _philox_small(np.array(counter, dtype=np.uint64)[:, None], _round_keys(key))
    assert [int(w) for w in small[:, 0]] == expected


def test_philox_on_python_ints_gives_the_same_words_as_the_vectorised_one():
    counters = np.random.default_rng(0).integers(0, 2**32, (4, 9)).astype(np.uint64)
    key = (123456789, 987654321)
    np.testing.assert_array_equal(_philox_small(counters, _round_keys(key)), philox4x32(counters, key))
    # Every column is its own counter: a column's words do not depend on the others.
    np.testing.assert_array_equal(philox4x32(counters[:, 3:4], key), philox4x32(counters, key)[:, 3:4])


def test_uniforms_carry_53_bits_in_the_unit_interval():
    words = np.array([[0, 0xFFFFFFFF], [0, 0xFFFFFFFF], [0, 1 << 31], [1 << 6, 0]], dtype=np.uint64)
    u = uniforms(words)
    assert u[0, 0] == 0.0 and u[0, 1] == 1.0 - 2.0**-53          # the extremes of [0, 1)
    assert u[1, 0] == 2.0**-53 and u[1, 1] == 0.5                 # the last and the first bit count


def test_normals_have_the_standard_normal_law_and_are_independent():
    n = 200_000
    counter = np.zeros((4, n), dtype=np.uint64)
    counter[1] = np.arange(n)                       # n paths at one node
    z = standard_normals(counter, (2024, 11))       # (2, n)
    se = 1 / np.sqrt(n)
    for sample in z:
        assert abs(sample.mean()) < 4 * se
        assert abs(sample.var() - 1) < 4 * np.sqrt(2) * se
        assert abs(stats.skew(sample)) < 4 * np.sqrt(6) * se
        assert abs(stats.kurtosis(sample)) < 4 * np.sqrt(24) * se
        assert stats.kstest(sample, "norm").pvalue > 1e-3
    # The two normals of a counter, and those of neighbouring counters (paths, node indices), are
    # uncorrelated.
    assert abs(np.corrcoef(z[0], z[1])[0, 1]) < 4 * se
    assert abs(np.corrcoef(z[0, :-1], z[0, 1:])[0, 1]) < 4 * se
    nearby = counter.copy()
    nearby[2] += 1
    assert abs(np.corrcoef(z[0], standard_normals(nearby, (2024, 11))[0])[0, 1]) < 4 * se
    # The pair lies on circles of a uniform angle: the Box–Muller transform was applied as written.
    angle = np.arctan2(z[1], z[0])
    assert stats.kstest(angle, stats.uniform(-np.pi, 2 * np.pi).cdf).pvalue > 1e-3


# -- the law of the tree -------------------------------------------------------------------------
def increments(tree, steps):
    grid = [j * (tree.n_grid // steps) for j in range(steps + 1)]
    pairs = [tree.increment(a, b) for a, b in zip(grid[:-1], grid[1:], strict=True)]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def test_increments_time_integrals_and_levy_areas_have_the_right_law():
    span, n, steps = 2.0, 20000, 16
    tree = BrownianTree(0.0, span, 1, n, seed=11)
    dw, i10 = increments(tree, steps)
    dw, i10 = dw[:, 0], i10[:, 0]       # (steps, n)
    h = span / steps
    # Var ΔW = h, Var I10 = h³/3, Cov(ΔW, I10) = h²/2, each within ~4 standard errors.
    se = np.sqrt(2 / (n * steps))
    assert np.mean(dw**2) / h == pytest.approx(1.0, abs=4 * se)
    assert np.mean(i10**2) / (h**3 / 3) == pytest.approx(1.0, abs=4 * se)
    assert np.mean(dw * i10) / (h**2 / 2) == pytest.approx(1.0, abs=6 * se)
    # The space-time Lévy area H = I10/h - ΔW/2 ~ N(0, h/12), independent of ΔW.
    area = i10 / h - dw / 2
    assert np.mean(area**2) / (h / 12) == pytest.approx(1.0, abs=4 * se)
    assert abs(np.corrcoef(area.ravel(), dw.ravel())[0, 1]) < 4 / np.sqrt(n * steps)
    # Increments of different steps are uncorrelated.
    assert abs(np.corrcoef(dw[3], dw[4])[0, 1]) < 4 / np.sqrt(n)
    assert abs(np.corrcoef(dw[3], i10[9])[0, 1]) < 4 / np.sqrt(n)


def test_every_column_at_its_own_grid_point_has_the_law_of_brownian_motion():
    # Column c asks for W at its own time t_c: Var W(t_c) = t_c, Cov(W(t_c), W(T)) = t_c, E ∫_0^t W = 0,
    # Var ∫_0^t W = t³/3: the same law whatever point each column is at.
    n, span = 30000, 1.0
    tree = BrownianTree(0.0, span, 1, n, seed=4)
    rng = np.random.default_rng(1)
    k = rng.integers(1, tree.n_grid, n)
    k[: n // 2] = np.maximum((k[: n // 2] >> 30) << 30, 1 << 30)      # half of them on a coarse grid
    t = tree.time(k)
    w, integral = tree.at(k)
    w_end = tree.at(tree.n_grid)[0]
    z = w[0] / np.sqrt(t)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert np.mean(w[0] * w_end[0] / t) == pytest.approx(1.0, abs=4 * np.sqrt(3 / n))
    assert stats.kstest(integral[0] / np.sqrt(t**3 / 3), "norm").pvalue > 1e-3


# -- a pure function of (seed, path, grid index) -------------------------------------------------
def test_values_do_not_depend_on_query_order_or_resolution():
    a = BrownianTree(0.0, 1.0, 2, 3, seed=5)
    b = BrownianTree(0.0, 1.0, 2, 3, seed=5)
    k = 123456789
    first = [v.copy() for v in a.at(k)]
    a.at(a.n_grid // 3)
    a.at(7)
    a.at(np.array([5, 2**40, 99]))
    np.testing.assert_array_equal(a.at(k)[0], first[0])
    np.testing.assert_array_equal(a.at(k)[1], first[1])
    # Fine increments add up to coarse ones (Chen's relation for the integral too).
    dw_fine, i_fine = increments(b, 8)
    w_end, ibar_end = b.at(b.n_grid)
    np.testing.assert_allclose(dw_fine.sum(axis=0), w_end, atol=1e-14)
    h = 1.0 / 8
    w_before = np.cumsum(dw_fine, axis=0) - dw_fine
    np.testing.assert_allclose((i_fine + h * w_before).sum(axis=0), ibar_end, atol=1e-14)


@pytest.mark.parametrize("m", [1, 3])
def test_columns_at_points_of_their_own_match_trees_of_one_path(m):
    # A tree of one path (split by split on Python floats) and a tree of many (all columns at
    # once, each at its own point) give the same values bit for bit, in any order of queries.
    # Many columns descend in passes over arrays, a few split by split: both are checked.
    rng = np.random.default_rng(5)
    columns, checked = 40, [0, 3, 17, 39]
    many = BrownianTree(0.0, 5.0, m, columns, seed=77)
    few = BrownianTree(0.0, 5.0, m, 4, seed=77, first_path=17)
    ones = {c: BrownianTree(0.0, 5.0, m, 1, seed=77, first_path=c) for c in checked}
    for sweep in range(150):
        k = rng.integers(0, 2**GRID_LEVEL + 1, columns)
        if sweep % 3 == 0:
            k = (k >> 30) << 30
        elif sweep % 3 == 1:
            k = np.minimum(k, rng.integers(0, 2**GRID_LEVEL + 1)) | 1      # some descents to the bottom
        w, integral = many.at(k)
        w_few, i_few = few.at(k[17:21])
        np.testing.assert_array_equal(w_few, w[:, 17:21])
        np.testing.assert_array_equal(i_few, integral[:, 17:21])
        for c in rng.permutation(checked):
            w_one, i_one = ones[c].at(int(k[c]))
            np.testing.assert_array_equal(w_one[:, 0], w[:, c])
            np.testing.assert_array_equal(i_one[:, 0], integral[:, c])
    fresh = BrownianTree(0.0, 5.0, m, columns, seed=77)
    np.testing.assert_array_equal(fresh.at(k)[0], w)


def test_one_index_for_all_columns_gives_what_an_index_per_column_gives():
    # Queries of one index for every column (an int: fixed steps) against the same indices asked per
    # column, and against one-path trees (the one descent serves all three).
    rng = np.random.default_rng(8)
    together, apart = BrownianTree(0.0, 2.0, 2, 5, seed=3), BrownianTree(0.0, 2.0, 2, 5, seed=3)
    one = BrownianTree(0.0, 2.0, 2, 1, seed=3, first_path=4)
    for k in [*rng.integers(0, 2**GRID_LEVEL, 40), *(j << 33 for j in range(40)), 2**GRID_LEVEL, 0]:
        k = int(k)
        w, integral = together.at(k)
        w_apart, i_apart = apart.at(np.full(5, k))
        np.testing.assert_array_equal(w, w_apart)
        np.testing.assert_array_equal(integral, i_apart)
        np.testing.assert_array_equal(one.at(k)[0][:, 0], w[:, 4])


def test_path_k_does_not_depend_on_the_number_of_paths_or_on_first_path():
    few = BrownianTree(0.0, 3.0, 2, 4, seed=9)
    many = BrownianTree(0.0, 3.0, 2, 50, seed=9)
    chunk = BrownianTree(0.0, 3.0, 2, 5, seed=9, first_path=20)
    variants = BrownianTree(0.0, 3.0, 2, 4, seed=9, variants=3)
    assert variants.n_columns == 12 and list(variants.paths) == [0, 1, 2, 3] * 3
    for k in (few.n_grid // 7, few.n_grid // 2, few.n_grid, 12345):
        for j in (0, 1):
            full = many.at(k)[j]
            np.testing.assert_array_equal(few.at(k)[j], full[:, :4])
            np.testing.assert_array_equal(chunk.at(k)[j], full[:, 20:25])
            np.testing.assert_array_equal(variants.at(k)[j], np.tile(full[:, :4], (1, 3)))


def test_seeds_give_different_paths_and_the_same_seed_the_same():
    w1 = BrownianTree(0.0, 1.0, 1, 10, seed=1).at(1 << 39)[0]
    w1b = BrownianTree(0.0, 1.0, 1, 10, seed=1).at(1 << 39)[0]
    w2 = BrownianTree(0.0, 1.0, 1, 10, seed=2).at(1 << 39)[0]
    np.testing.assert_array_equal(w1, w1b)
    assert not np.allclose(w1, w2)
    assert len(np.unique(w1)) == 10                     # and the paths differ from each other


def test_grid_times():
    tree = BrownianTree(1.0, 3.0, 1, 2, seed=0)
    assert tree.index(1.0) == 0 and tree.index(3.0) == tree.n_grid
    assert tree.time(tree.index(2.0)) == 2.0
    assert isinstance(tree.index(2.0), int) and isinstance(tree.time(5), float)
    np.testing.assert_array_equal(tree.index(np.array([1.0, 2.0, 3.5])), [0, tree.n_grid // 2, tree.n_grid])
    np.testing.assert_array_equal(tree.time(np.array([0, tree.n_grid])), [1.0, 3.0])
    np.testing.assert_array_equal(tree.at(0)[0], np.zeros((1, 2)))


@pytest.mark.parametrize("n_paths", [1, 3])
def test_a_tree_without_noises_answers_empty_arrays(n_paths):
    # A system without noise run with an SDE method: m = 0 Brownian motions.
    tree = BrownianTree(0.0, 1.0, 0, n_paths, seed=0)
    for k in (12345, np.full(n_paths, 2**39 + 7)):
        w, integral = tree.at(k)
        assert w.shape == integral.shape == (0, n_paths)
    assert tree.increment(0, 2**40)[0].shape == (0, n_paths)


def test_bad_first_path_and_grid_indices_are_refused():
    with pytest.raises(ParameterError, match="first_path got -1"):
        BrownianTree(0.0, 1.0, 1, 2, seed=0, first_path=-1)
    with pytest.raises(ParameterError, match="first_path got 4294967295"):
        BrownianTree(0.0, 1.0, 1, 2, seed=0, first_path=2**32 - 1)
    tree = BrownianTree(0.0, 1.0, 1, 2, seed=0)
    with pytest.raises(ValueError, match="grid indices"):
        tree.at(np.array([0, 2**GRID_LEVEL + 1]))
    with pytest.raises(ValueError, match="shape"):
        tree.at(np.array([0, 1, 2]))


# -- the path on a fixed grid, level by level -------------------------------------------------
@pytest.mark.parametrize("seed", [0, 5, 2024])
@pytest.mark.parametrize(("m", "n_paths"), [(1, 1), (2, 1), (1, 3), (3, 4)])
def test_a_sweep_gives_the_tree_s_values_bit_for_bit(seed, m, n_paths):
    for level, node, levels in ((0, 0, 0), (0, 0, 6), (3, 5, 4), (10, 1000, 2), (20, 12345, 3), (39, 7, 1)):
        swept = BrownianTree(0.0, 1.5, m, n_paths, seed, first_path=2)
        w, integral = swept.sweep(level, node, levels)
        tree = BrownianTree(0.0, 1.5, m, n_paths, seed, first_path=2)
        ks = ((node << levels) + np.arange(2**levels + 1)) << (GRID_LEVEL - level - levels)
        for q, k in enumerate(ks.tolist()):
            w_tree, i_tree = tree.at(k)
            np.testing.assert_array_equal(w[q], w_tree)
            np.testing.assert_array_equal(integral[q], i_tree)
        # The chains stay the tree's: a later query anywhere gives a fresh tree's value.
        k = min(int(ks[len(ks) // 2]) + 3, 2**GRID_LEVEL)
        np.testing.assert_array_equal(swept.at(k)[0], BrownianTree(0.0, 1.5, m, n_paths, seed, first_path=2).at(k)[0])


def test_a_sweep_after_columns_went_their_own_ways_gives_the_tree_s_values():
    tree = BrownianTree(0.0, 2.0, 2, 5, 7)
    tree.at(np.arange(5, dtype=np.int64) * 2**30 + 5)             # each column at a point of its own
    w, _ = tree.sweep(4, 3, 5)
    fresh = BrownianTree(0.0, 2.0, 2, 5, 7)
    for q, k in enumerate((((3 << 5) + np.arange(33)) << (GRID_LEVEL - 9)).tolist()):
        np.testing.assert_array_equal(w[q], fresh.at(k)[0])


def test_the_grid_path_answers_every_point_as_the_tree_with_bounded_sweeps():
    level = 12
    tree = BrownianTree(0.0, 3.0, 1, 300, 1)
    path = GridPath(tree, level)
    assert 2**path.levels * 300 <= brownian.SWEEP_CELLS < 2**(path.levels + 1) * 300
    fresh = BrownianTree(0.0, 3.0, 1, 300, 1)
    unit = 2**(GRID_LEVEL - level)
    # The points of the grid in order, a few going back, and points off the grid (hybrid instants).
    for k in [0, unit, 2 * unit, 700 * unit + 3, 701 * unit, 64 * unit, 4095 * unit, 4096 * unit, 12345]:
        w, integral = path.at(k)
        w_tree, i_tree = fresh.at(k)
        np.testing.assert_array_equal(w, w_tree)
        np.testing.assert_array_equal(integral, i_tree)


def test_bad_sweeps_are_refused():
    tree = BrownianTree(0.0, 1.0, 1, 2, 0)
    for level, node, levels in ((2, 4, 1), (39, 0, 2), (-1, 0, 1)):
        with pytest.raises(ValueError, match="BrownianTree.sweep"):
            tree.sweep(level, node, levels)
