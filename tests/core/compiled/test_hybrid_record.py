"""The hybrid driver's record buffers (blockflow.compiled.kernels.hybrid_record): the list's interface."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from blockflow.compiled.kernels.hybrid_instants import N_CNT, N_REC, _add
from blockflow.compiled.kernels.hybrid_record import Record


@njit(cache=False)
def _make(cap, width):
    return Record(np.zeros((cap, 1)), np.zeros((cap, width)), np.zeros((16, 2)))


@njit(cache=False)
def _fill(record, n, width):
    cnt = np.zeros(N_CNT, dtype=np.int64)
    row = np.empty(width)
    for i in range(n):
        for j in range(width):
            row[j] = 10.0 * i + j
        _add(record, cnt, 0.5 * i, row)
    return cnt[N_REC], len(record)


def test_a_record_reads_like_the_list_it_replaces():
    r = Record(np.arange(3.0).reshape(3, 1), np.ones((3, 2)), np.full((16, 2), 7.0))
    assert len(r) == 3
    np.testing.assert_array_equal(r[0][:, 0], [0.0, 1.0, 2.0])
    assert r[1].shape == (3, 2) and float(r[2][5, 1]) == 7.0
    with pytest.raises(IndexError, match="not 3"):
        r[3]


def test_records_grow_in_compiled_code_and_keep_every_row():
    record = _make(2, 3)
    n, length = _fill(record, 37, 3)
    assert (n, length) == (37, 3)
    ts, rows = record[0], record[1]
    assert ts.shape[0] >= 37 and rows.shape == (ts.shape[0], 3)       # doubled when full
    np.testing.assert_array_equal(ts[:37, 0], 0.5 * np.arange(37))
    np.testing.assert_array_equal(rows[:37], 10.0 * np.arange(37)[:, None] + np.arange(3)[None, :])
