"""Shared checks for the block-library tests, offered as fixtures.

They are the public harness in :mod:`blockflow.testing` (usable on anyone's
blocks): ``check_feedthrough`` is the ``depends_on`` rule at a chosen point,
here strict (an output must also react to each input it declares), and
``check_batch`` compares batched evaluations column by column with single ones.
"""

import functools

import numpy as np
import pytest

from blockflow import testing


@pytest.fixture
def check_feedthrough():
    return functools.partial(testing.check_feedthrough, exact=True)


@pytest.fixture
def check_batch():
    return testing.check_batch


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
