"""The traced graphs of the event blocks of blocks/nonlinear.py against their numpy methods, bit for bit.

Between events a mode is a constant, so the compiled backend takes each block's output, derivative,
guards and mode changes from the graph the tracer records from the numpy methods. They are checked two ways:

* ``check_traceable`` (the harness rule ``traceable``) at random points, with base points on and beside the
  switching surfaces and the modes drawn from every value they take;
* bit for bit on grids of inputs on every surface, one float beside it on either side, and away from it, in
  every mode, for every hook (output, deriv, guards, on_event for each event, on_restart): a guard exactly on
  its surface must read +/-TINY on the side of the mode (the tie rule ``_sided``), which a comparison to a
  tolerance cannot tell from its opposite.
"""

import itertools

import numpy as np
import pytest

from blockflow.compiler.graph import evaluate
from blockflow.compiler.tracer import trace_block
from blockflow.testing import check_traceable
from blockflow.testing.traceable import leaf_values, same_bits
from blocks.nonlinear import (
    TINY,
    Abs,
    DeadZone,
    MinMax,
    Quantizer,
    RateLimiter,
    Relay,
    Saturation,
    Sign,
    Switch,
)

T = 0.7


def check_traces(block, **point):
    """The traceable rule at a base point (and random points around it)."""
    check_traceable(block, n_points=4, **point)


def beside(v):
    """``v`` and the floats just below and above it."""
    return [v, np.nextafter(v, -np.inf), np.nextafter(v, np.inf)]


# -- evaluating the graphs ---------------------------------------------------------------
def graph_values(block, x, u, p):
    """``{(hook, key): values}`` of the block's traced graph at one sample."""
    trace = trace_block(block)
    assert not trace.failures, trace.failures
    parts = {("output", port): nodes for port, nodes in trace.outputs.items()}
    parts.update({("guards", name): [node] for name, node in (trace.guards or {}).items()})
    parts.update({("on_event", name): nodes for name, nodes in (trace.on_event or {}).items()})
    if trace.deriv is not None:
        parts["deriv", None] = trace.deriv
    if trace.on_restart is not None:
        parts["on_restart", None] = trace.on_restart
    values = leaf_values(T, x, u, p)
    return {key: np.array(evaluate(list(nodes), values), dtype=float) for key, nodes in parts.items()}


def numpy_values(block, x, u, p):
    """The same, from the numpy methods."""
    out = {("output", port): v for port, v in block.output(T, x, u, p).items()}
    out.update({("guards", name): np.reshape(g, 1) for name, g in block.guards(T, x, u, p).items()})
    out.update({("on_event", name): block.on_event(T, x, u, p, name) for name in block.events})
    if block.n_continuous:
        out["deriv", None] = block.deriv(T, x, u, p)
    if block.has_restart:
        out["on_restart", None] = block.on_restart(T, x, u, p)
    return out


def assert_exact(block, x, u, p=None):
    """The graphs give exactly the numbers of every hook at ``(x, u)``; return the guards."""
    p = block.param_values() if p is None else p
    x = np.asarray(x, dtype=float)
    u = {name: np.asarray(v, dtype=float) for name, v in u.items()}
    with np.errstate(all="ignore"):
        got, want = graph_values(block, x, u, p), numpy_values(block, x, u, p)
    assert set(got) == set(want)
    for key, value in want.items():
        assert same_bits(got[key], value), f"{key} at x={x}, u={u}: graph {got[key]!r}, numpy {value!r}"
    return {name: float(v[0]) for (hook, name), v in want.items() if hook == "guards"}


def sweep(block, modes, inputs, continuous=()):
    """:func:`assert_exact` for every mode vector against every input point; return how many guards tied.

    ``modes`` are the values a mode takes; each element runs through all of them (all combinations for a
    few elements, shifted sequences beyond). ``inputs`` maps each port to one candidate list per element
    (lists of one length L); the points take candidate j of every element, and candidate j + i of element
    i (so that elements do not move together).
    """
    w = block._width
    combos = list(itertools.product(modes, repeat=w))
    if len(combos) > 30:
        combos = [tuple(modes[(k + i) % len(modes)] for i in range(w)) for k in range(len(modes))]
    length = len(next(iter(inputs.values()))[0])
    points = [{port: [c[(j + shift * i) % length] for i, c in enumerate(cands)]
               for port, cands in inputs.items()} for j in range(length) for shift in (0, 1)]
    ties = 0
    for mode in combos:
        for u in points:
            g = assert_exact(block, [*continuous, *mode], u)
            ties += sum(abs(v) == TINY for v in g.values())
    return ties


# -- the cases: each block, widths 1 and 3, scalar and per-element parameters -------------------------------
LO3, HI3 = np.array([-1.0, 0.0, 0.25]), np.array([0.5, 2.0, 3.0])


def band_inputs(lo, hi, w):
    lo, hi = np.broadcast_to(lo, (w,)), np.broadcast_to(hi, (w,))
    return {"u": [[*beside(a), *beside(b), 0.5 * (a + b), a - 1.0, b + 1.0]
                  for a, b in zip(lo, hi, strict=True)]}


BANDS = [(-1.0, 2.0, 1), (-1.0, 2.0, 3), (LO3, HI3, 3)]


@pytest.mark.parametrize("cls", [Saturation, DeadZone])
@pytest.mark.parametrize("lo, hi, w", BANDS)
def test_band_traces(cls, lo, hi, w):
    block = cls(lo, hi, width=w)
    discrete = {"m": (-1, 0, 1)}
    for value in (lo, hi):                            # base points exactly on each surface, in each mode
        for m in (-1.0, 0.0, 1.0):
            check_traces(block, x=np.full(w, m), u={"u": value}, discrete=discrete)
    assert sweep(block, (-1.0, 0.0, 1.0), band_inputs(lo, hi, w)) > 0


def rate_inputs(y, rising, falling, td, w):
    """Inputs putting the tracking rate (u - y)/td on each limit (exactly: powers of two), beside, between."""
    rising, falling, td = (np.broadcast_to(v, (w,)) for v in (rising, falling, td))
    return {"u": [[*beside(yi + r * d), *beside(yi + f * d), yi, yi + 3 * r * d, yi + 3 * f * d]
                  for yi, r, f, d in zip(y, rising, falling, td, strict=True)]}


RATES = [  # rising, falling (None: -rising), td, width
    (2.0, None, 0.5, 1),
    (2.0, -0.5, 0.25, 1),
    (2.0, None, 0.5, 3),
    (np.array([2.0, 4.0, 1.0]), np.array([-1.0, -2.0, -0.5]), np.array([0.5, 0.25, 1.0]), 3),
    (np.array([2.0, 4.0, 1.0]), None, 0.5, 3),
]


@pytest.mark.parametrize("rising, falling, td, w", RATES)
def test_rate_limiter_traces(rising, falling, td, w):
    block = RateLimiter(rising, falling, td=td, width=w)
    y = np.array([0.5, -0.25, 1.0])[:w]
    inputs = rate_inputs(y, rising, -np.asarray(rising) if falling is None else falling, td, w)
    for m in (-1.0, 0.0, 1.0):
        for j in (0, 3):                              # the rate exactly on the rising, then the falling limit
            u = [c[j] for c in inputs["u"]]
            check_traces(block, x=[*y, *np.full(w, m)], u={"u": u}, discrete={"m": (-1, 0, 1)})
    assert sweep(block, (-1.0, 0.0, 1.0), inputs, continuous=y) > 0


RELAYS = [  # on_threshold, off_threshold, on_value, off_value, width
    (1.0, -1.0, 1.0, 0.0, 1),
    (0.5, 0.5, 2.0, -3.0, 1),                         # an ideal relay: one threshold
    (1.0, -1.0, 1.0, 0.0, 3),
    (np.array([1.0, 0.0, 2.0]), np.array([-1.0, 0.0, 0.5]), np.array([1.0, 2.0, 3.0]), -1.0, 3),
]


@pytest.mark.parametrize("on, off, on_value, off_value, w", RELAYS)
def test_relay_traces(on, off, on_value, off_value, w):
    block = Relay(on, off, on_value=on_value, off_value=off_value, width=w)
    for value in (on, off):
        for m in (0.0, 1.0):
            check_traces(block, x=np.full(w, m), u={"u": value}, discrete={"m": (0, 1)})
    assert sweep(block, (0.0, 1.0), band_inputs(off, on, w)) > 0


@pytest.mark.parametrize("threshold, w", [(0.2, 1), (0.2, 3), (np.array([0.2, -1.0, 3.0]), 3)])
def test_switch_traces(threshold, w):
    block = Switch(threshold, width=w)
    for m in (0.0, 1.0):
        u = {"u0": 1.5, "u1": threshold, "u2": -2.5}          # the control on the threshold
        check_traces(block, x=np.full(w, m), u=u, discrete={"m": (0, 1)})
    thresholds = np.broadcast_to(threshold, (w,))
    length = 6
    inputs = {"u0": [[1.5 + i + j for j in range(length)] for i in range(w)],
              "u1": [[*beside(c), c - 1.0, c + 1.0, 0.0] for c in thresholds],
              "u2": [[-2.5 - i - j for j in range(length)] for i in range(w)]}
    assert sweep(block, (0.0, 1.0), inputs) > 0


SIGN_INPUTS = [0.0, -0.0, 5e-324, -5e-324, 1.0, -2.5, TINY, -TINY]


@pytest.mark.parametrize("cls, modes", [(Abs, (-1.0, 1.0)), (Sign, (-1.0, 0.0, 1.0))])
@pytest.mark.parametrize("w", [1, 3])
def test_sign_mode_traces(cls, modes, w):
    block = cls(width=w)
    for m in modes:
        check_traces(block, x=np.full(w, m), u={"u": 0.0}, discrete={"s": modes})
    assert sweep(block, modes, {"u": [SIGN_INPUTS] * w}) > 0


def test_abs_traces_in_a_mode_it_never_takes():
    # Abs's guard shares Sign's branch for mode 0; the graph agrees there too.
    assert sweep(Abs(width=1), (0.0,), {"u": [SIGN_INPUTS]}) >= 0


@pytest.mark.parametrize("kind", ["max", "min"])
@pytest.mark.parametrize("n, w", [(1, 1), (2, 3), (3, 2), (4, 1)])
def test_minmax_traces(kind, n, w):
    block = MinMax(kind, n, width=w)
    modes = tuple(float(j) for j in range(n))
    discrete = {"m": modes} if n > 1 else None
    for m in modes:
        check_traces(block, x=np.full(w, m), u={f"u{j}": 0.5 for j in range(n)}, discrete=discrete)
    # Every pattern of ties, leads and lags between the inputs (values -1, 0, 1, input by input).
    patterns = list(itertools.product((-1.0, 0.0, 1.0), repeat=n))
    inputs = {f"u{j}": [[pat[j] + 0.25 * i for pat in patterns] for i in range(w)] for j in range(n)}
    assert sweep(block, modes, inputs) > 0


@pytest.mark.parametrize("step, w", [(0.5, 1), (0.3, 1), (0.5, 3), (np.array([0.5, 0.3, 2.0]), 3)])
def test_quantizer_traces(step, w):
    block = Quantizer(step, width=w)
    levels = (-2.0, -1.0, 0.0, 1.0, 2.0)
    steps = np.broadcast_to(step, (w,))
    for k in (-1.0, 0.0, 2.0):
        check_traces(block, x=np.full(w, k), u={"u": (k + 0.5) * steps}, discrete={"k": levels})
    # The half-way points of every level the modes take (the surfaces of levels k and k + 1), and beside.
    inputs = {"u": [[v for k in (-2.5, -1.5, -0.5, 0.5, 1.5, 2.5) for v in beside(k * s)] for s in steps]}
    assert sweep(block, levels, inputs) > 0
