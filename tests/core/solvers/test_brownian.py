"""The virtual Brownian tree: distribution, consistency, independence of N."""

import numpy as np
import pytest

from blockflow.solvers.brownian import BrownianTree


def increments(tree, steps):
    grid = [j * (tree.n_grid // steps) for j in range(steps + 1)]
    pairs = [tree.increment(a, b) for a, b in zip(grid[:-1], grid[1:], strict=True)]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def test_increments_and_time_integrals_have_the_right_law():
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
    # Increments of different steps are uncorrelated.
    assert abs(np.corrcoef(dw[3], dw[4])[0, 1]) < 4 / np.sqrt(n)
    assert abs(np.corrcoef(dw[3], i10[9])[0, 1]) < 4 / np.sqrt(n)


def test_values_do_not_depend_on_query_order_or_resolution():
    a = BrownianTree(0.0, 1.0, 2, 3, seed=5)
    b = BrownianTree(0.0, 1.0, 2, 3, seed=5)
    k = 123456789
    first = a.at(k)[0].copy()
    a.at(a.n_grid // 3)
    a.at(7)
    np.testing.assert_array_equal(a.at(k)[0], first)
    # Fine increments add up to coarse ones (Chen's relation for the integral too).
    dw_fine, i_fine = increments(b, 8)
    w_end, ibar_end = b.at(b.n_grid)
    np.testing.assert_allclose(dw_fine.sum(axis=0), w_end, atol=1e-14)
    h = 1.0 / 8
    w_before = np.cumsum(dw_fine, axis=0) - dw_fine
    np.testing.assert_allclose((i_fine + h * w_before).sum(axis=0), ibar_end, atol=1e-14)


def test_path_k_does_not_depend_on_the_number_of_paths():
    few = BrownianTree(0.0, 3.0, 2, 4, seed=9)
    many = BrownianTree(0.0, 3.0, 2, 50, seed=9)
    for k in (few.n_grid // 7, few.n_grid // 2, few.n_grid):
        np.testing.assert_array_equal(few.at(k)[0], many.at(k)[0][:, :4])
        np.testing.assert_array_equal(few.at(k)[1], many.at(k)[1][:, :4])


def test_seeds_give_different_paths_and_the_same_seed_the_same():
    w1 = BrownianTree(0.0, 1.0, 1, 10, seed=1).at(1 << 39)[0]
    w1b = BrownianTree(0.0, 1.0, 1, 10, seed=1).at(1 << 39)[0]
    w2 = BrownianTree(0.0, 1.0, 1, 10, seed=2).at(1 << 39)[0]
    np.testing.assert_array_equal(w1, w1b)
    assert not np.allclose(w1, w2)


def test_grid_times():
    tree = BrownianTree(1.0, 3.0, 1, 1, seed=0)
    assert tree.index(1.0) == 0 and tree.index(3.0) == tree.n_grid
    assert tree.time(tree.index(2.0)) == 2.0
