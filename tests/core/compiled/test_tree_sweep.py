"""The Brownian path on a fixed grid, level by level (``kernels.brownian.tree_sweep``), against the
tree's descents (``tree_at``): every value equal bit for bit, for the same seed, path and time."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from blockflow.compiled.kernels import brownian as kernel_tree  # noqa: E402
from blockflow.solvers.brownian import GRID_LEVEL, BrownianTree  # noqa: E402


def _tree(ks, m, path, span, key):
    return kernel_tree.tree_values(np.asarray(ks, dtype=np.int64), m, path, span, *key)


def _grid(level):
    return np.arange(2**level + 1, dtype=np.int64) << (GRID_LEVEL - level)


@pytest.mark.parametrize("seed", [0, 1, 5, 11, 2024, 987654321])
@pytest.mark.parametrize("m", [1, 2, 3])
def test_every_grid_value_is_the_tree_s_bit_for_bit(seed, m):
    key = BrownianTree(0.0, 1.0, m, 1, seed).key
    for path in (0, 1, 6, 4096, 2**32 - 1):
        for level in (0, 1, 2, 5, kernel_tree.SWEEP_LEVELS, kernel_tree.SWEEP_LEVELS + 3):
            w, integral = kernel_tree.grid_values(level, m, path, 2.5, *key)
            w_tree, i_tree = _tree(_grid(level), m, path, 2.5, key)
            np.testing.assert_array_equal(w, w_tree)
            np.testing.assert_array_equal(integral, i_tree)


def test_the_seeds_and_spans_of_the_sde_tests_give_the_tree_s_values():
    # The seeds, spans and grids the SDE tests and evals use (one path each, several paths).
    for seed, span, level in ((1, 2.0, 7), (4, 3.0, 7), (5, 2.0, 8), (7, 30.0, 15), (11, 30.0, 12), (0, 1.0, 16)):
        key = BrownianTree(0.0, span, 1, 1, seed).key
        for path in (0, 3, 999):
            w, integral = kernel_tree.grid_values(level, 1, path, span, *key)
            w_tree, i_tree = _tree(_grid(level), 1, path, span, key)
            np.testing.assert_array_equal(w, w_tree)
            np.testing.assert_array_equal(integral, i_tree)


def test_a_sweep_leaves_the_chain_a_tree_that_answers_any_point():
    # After sweeping a subtree, a descent to points anywhere (inside it, before it, after it) gives the
    # values of a fresh tree: the sweep moves the chain only by the tree's own descent.
    m, path, span = 2, 3, 1.5
    key = BrownianTree(0.0, span, m, 1, 9).key
    index, values = kernel_tree.tree_chain(m)
    kernel_tree.tree_root(index, values, path, span, *key)
    grid = kernel_tree.sweep_buffers(m)
    kernel_tree.tree_sweep(7, 77, 6, index, values, path, span, *key, grid)
    points = np.array([77 << 33, (77 << 33) + 12345, 5, 2**40, 2**39 + 1, 78 << 33], dtype=np.int64)
    w, integral = np.empty(m), np.empty(m)
    expected_w, expected_i = _tree(points, m, path, span, key)
    for q, k in enumerate(points):
        kernel_tree.tree_at(k, index, values, path, span, *key, w, integral)
        np.testing.assert_array_equal(w, expected_w[q])
        np.testing.assert_array_equal(integral, expected_i[q])
    # The sweep's own values: the 2^6 + 1 points of node 77 of level 7.
    ks = (77 << 33) + (np.arange(65, dtype=np.int64) << 27)
    w_tree, i_tree = _tree(ks, m, path, span, key)
    np.testing.assert_array_equal(grid[0, :, :65].T, w_tree)
    np.testing.assert_array_equal(grid[1, :, :65].T, i_tree)


def test_the_increments_of_the_sweep_have_the_law_of_brownian_motion():
    # Independent of the tree: over 2^14 steps of a path, ΔW / sqrt(h) is standard normal and the
    # increments are uncorrelated (a wrong split would correlate neighbours or change the variance).
    level, span = 14, 3.0
    key = BrownianTree(0.0, span, 1, 1, 42).key
    w, _ = kernel_tree.grid_values(level, 1, 0, span, *key)
    z = np.diff(w[:, 0]) / np.sqrt(span / 2**level)
    n = z.size
    assert abs(z.mean()) < 4 / np.sqrt(n)
    assert abs(z.var() - 1.0) < 4 * np.sqrt(2 / n)
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 4 / np.sqrt(n)
