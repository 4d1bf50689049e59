"""The stepping-loop rule of benchmarks/loc.py on small sources: what counts, what is inside, what is not one."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "loc.py"


@pytest.fixture(scope="module")
def loc():
    spec = importlib.util.spec_from_file_location("blockflow_bench_loc", _PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


KERNEL = '''
from .rk import rk_advance

def _try(st):
    for r in range(3):
        st[r] += 1

def drive(st, budget):
    while st[0] < 10:
        if st[1] >= budget:
            return
        _try(st)

def steps(y, t1):
    t = 0.0
    while t < t1:
        t_new = rk_advance(y, t)
        t = t_new

def segment(y, t, t_b):
    while t < t_b:
        t_new = rk_advance(y, t)
        t = t_new

def driver(y, stops):
    t = 0.0
    for t_b in stops:
        segment(y, t, t_b)
        t = t_b
'''
RK = '''
def rk_advance(y, t):
    h = 0.1
    while True:
        t_new = t + h
        if t_new > 0:
            return t_new
        h = h / 2
'''
SLICES = '''
def run_in_slices(advance, budget=1):
    while True:
        if advance(budget) is None:
            return
'''


def at(text: str, line: str) -> int:
    """The line number of ``line`` in ``text``."""
    return text.splitlines().index(line) + 1


def test_what_counts_what_is_inside_and_what_is_not_a_stepping_loop(loc):
    files = {"k/kernel.py": KERNEL, "k/rk.py": RK, "k/slices.py": SLICES}
    counted = loc.loops_in(files)
    inside = loc.loops_in(files, nested=True)
    # One try of a step (_try) makes drive a stepping loop; steps and the segments' driver are loops of their own.
    drive, steps = at(KERNEL, "    while st[0] < 10:"), at(KERNEL, "    while t < t1:")
    segment, driver = at(KERNEL, "    while t < t_b:"), at(KERNEL, "    for t_b in stops:")
    assert counted == [f"k/kernel.py:{drive} drive", f"k/kernel.py:{steps} steps", f"k/kernel.py:{driver} driver"]
    # rk_advance's loop is the attempts of one step, the segment's loop runs inside the driver's: both inside.
    attempts = at(RK, "    while True:")
    assert inside == [f"k/kernel.py:{segment} segment (in k/kernel.py:{driver} driver)",
                      f"k/rk.py:{attempts} rk_advance (in k/kernel.py:{steps} steps, k/kernel.py:{segment} segment, "
                      f"k/kernel.py:{driver} driver)"]
    # A call that passes a budget is a slice of a kernel: run_in_slices is not a stepping loop.
    assert not any("run_in_slices" in e for e in counted + inside)


def test_a_name_that_does_not_resolve_is_not_followed(loc):
    files = {"k/kernel.py": KERNEL.replace("from .rk import rk_advance\n", ""), "k/rk.py": RK}
    assert f"k/rk.py:{at(RK, '    while True:')} rk_advance" in loc.loops_in(files)        # not imported: no call reaches it
