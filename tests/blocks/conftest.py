"""Shared checks for the block-library tests, offered as fixtures."""

import numpy as np
import pytest

from blockflow.testing import eval_deriv, eval_output


def _feedthrough(block, t=0.0, x=None, **inputs):
    """Check every output's ``depends_on`` numerically.

    Perturbing an input that an output does not declare leaves it bit-for-bit
    unchanged; perturbing one it declares changes it (choose the point so that
    it does). Also call ``output`` with only the declared inputs present, as
    an engine may, so that reading an undeclared input fails.
    """
    base = eval_output(block, t, x, **inputs)
    for name, port in block.inputs.items():
        bumped = dict(inputs)
        bumped[name] = np.asarray(inputs[name], dtype=float) + 0.5 + np.arange(port.width)
        y = eval_output(block, t, x, **bumped)
        for out, oport in block.outputs.items():
            if name in oport.depends_on:
                assert not np.allclose(y[out], base[out]), f"{out} should depend on {name}"
            else:
                np.testing.assert_array_equal(y[out], base[out], err_msg=f"{out} must not read {name}")
    read = {d for port in block.outputs.values() for d in port.depends_on}
    x = block.x0 if x is None else np.asarray(x, dtype=float)
    u = {
        name: np.broadcast_to(np.asarray(inputs[name], dtype=float), (block.inputs[name].width,))
        for name in read
    }
    y = block.output(t, x, u, block.param_values())
    for out in block.outputs:
        np.testing.assert_allclose(np.asarray(y[out], dtype=float), base[out])


def _batch(block, t, x, **inputs):
    """Evaluate with (width, B) arrays (and t scalar or (B,)) and compare each
    column with a single evaluation."""
    x = np.zeros((block.n_states, next(iter(inputs.values())).shape[1])) if x is None else np.asarray(x)
    n_cols = x.shape[1]
    ys = eval_output(block, t, x, **inputs)
    dx = eval_deriv(block, t, x, **inputs)
    for name, port in block.outputs.items():
        assert ys[name].shape == (port.width, n_cols)
    assert dx.shape == (block.n_states, n_cols)
    for j in range(n_cols):
        tj = t[j] if np.ndim(t) else t
        col = {name: v[:, j] for name, v in inputs.items()}
        yj = eval_output(block, tj, x[:, j], **col)
        for name in block.outputs:
            np.testing.assert_allclose(ys[name][:, j], yj[name], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(dx[:, j], eval_deriv(block, tj, x[:, j], **col), rtol=1e-14, atol=1e-14)


@pytest.fixture
def check_feedthrough():
    return _feedthrough


@pytest.fixture
def check_batch():
    return _batch


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
