"""The hybrid driver's record buffers: times, rows and events, indexed as the list they replace.

A run records into three growing arrays (``bufs[0]`` the times ``(cap, 1)``,
``bufs[1]`` the rows ``(cap, n_ext)``, ``bufs[2]`` the events ``(cap, 2)``),
replaced by larger ones when full, so they must live in a mutable container
that the run's state carries between slices. A ``numba.typed.List`` served,
but every ``bufs[i]`` on it is a call into the list's C code (about 0.5 us
on this machine, several per recorded step and per instant: a tenth of a
digital loop's run). :class:`Record` is a numba structref with the same
``bufs[i]`` / ``bufs[i] = a`` interface, each a field load.
"""

from __future__ import annotations

import operator

from numba import njit, types
from numba.core.extending import overload
from numba.experimental import structref

__all__ = ["Record", "RecordType"]


@structref.register
class RecordType(types.StructRef):
    """numba's type of :class:`Record` (three float64 2-D arrays)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class Record(structref.StructRefProxy):
    """The buffers ``(times, rows, events)``; ``record[i]`` is buffer ``i``, in Python as in compiled code."""

    def __new__(cls, ts, rows, evs):
        return structref.StructRefProxy.__new__(cls, ts, rows, evs)

    def __getitem__(self, i: int):
        if not 0 <= i < 3:
            raise IndexError(f"Record has buffers 0, 1 and 2, not {i}")
        return _get(self, i)

    def __len__(self) -> int:
        return 3


structref.define_proxy(Record, RecordType, ["ts", "rows", "evs"])


@njit(cache=True)
def _get(record, i):
    return record[i]


@overload(operator.getitem)
def _getitem(record, i):
    if isinstance(record, RecordType) and isinstance(i, types.Integer):
        def impl(record, i):
            if i == 0:
                return record.ts
            if i == 1:
                return record.rows
            return record.evs
        return impl
    return None


@overload(operator.setitem)
def _setitem(record, i, value):
    if isinstance(record, RecordType) and isinstance(i, types.Integer):
        def impl(record, i, value):
            if i == 0:
                record.ts = value
            elif i == 1:
                record.rows = value
            else:
                record.evs = value
        return impl
    return None


@overload(len)
def _len(record):
    if isinstance(record, RecordType):
        return lambda record: 3
    return None
