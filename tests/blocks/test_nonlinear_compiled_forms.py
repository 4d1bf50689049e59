"""The compiled backend's forms of the event blocks of blocks/nonlinear.py: ``compiled_form``, ``guard_form``.

Between events a mode is a constant, so each block's output, derivative and guards are one scalar expression
per element. They are checked two ways against the block's own numpy methods:

* ``check_block`` (rules ``compiled_form`` and ``guard_form``) at random points, with base points on and
  beside the switching surfaces and the modes drawn from every value they take;
* bit for bit on grids of inputs on every surface, one float beside it on either side, and away from it, in
  every mode: the forms repeat the methods' float operations in order, so nothing short of equality is right,
  and a guard exactly on its surface must read +/-TINY on the side of the mode (the tie rule ``_sided``),
  which a comparison to a tolerance cannot tell from its opposite.

A deliberately wrong form of each block shows that the checks can fail. No numba is needed: the forms are
evaluated in Python, as ``check_block`` does.
"""

import itertools

import numpy as np
import pytest

from blockflow import ScalarForm
from blockflow.model import forms
from blockflow.testing import BlockCheckError, check_block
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

FORM_RULES = ("compiled_form", "guard_form")
T = 0.7


def check_forms(block, **point):
    """check_block's form rules at a base point (and random points around it)."""
    check_block(block, rules=FORM_RULES, n_points=4, **point)


def beside(v):
    """``v`` and the floats just below and above it."""
    return [v, np.nextafter(v, -np.inf), np.nextafter(v, np.inf)]


# -- evaluating the forms ---------------------------------------------------------------
def form_values(block, x, u, p):
    """``(outputs, derivs, guards)`` of the block's compiled_form and guard_form at one sample, in Python."""
    form = block.compiled_form(p)
    y, dx = forms.scalar_values("b", block, form, T, x, u, p, width=block.n_continuous)
    exprs = block.guard_form(p)
    names = list(block.events)
    g = forms.scalar_values("b", block, forms.ScalarFormLike(outputs={}, derivs=[exprs[n] for n in names]),
                            T, x, u, p, stage="deriv", width=len(names))[1]
    return y, dx, dict(zip(names, g, strict=True))


def assert_exact(block, x, u, p=None):
    """The forms give exactly the numbers of output, deriv and guards at ``(x, u)``; return the guards."""
    p = block.param_values() if p is None else p
    x = np.asarray(x, dtype=float)
    u = {name: np.asarray(v, dtype=float) for name, v in u.items()}
    y, dx, g = form_values(block, x, u, p)
    where = f"at x={x}, u={u}"
    for port, value in block.output(T, x, u, p).items():
        np.testing.assert_array_equal(y[port], value, err_msg=f"output {port!r} {where}")
    if block.n_continuous:
        np.testing.assert_array_equal(dx, block.deriv(T, x, u, p), err_msg=f"deriv {where}")
    want = block.guards(T, x, u, p)
    for name in block.events:
        assert g[name] == float(want[name]), f"guard {name!r} {where}: {g[name]!r}, guards() {want[name]!r}"
    return g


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
def test_band_forms(cls, lo, hi, w):
    block = cls(lo, hi, width=w)
    discrete = {"m": (-1, 0, 1)}
    for value in (lo, hi):                            # base points exactly on each surface, in each mode
        for m in (-1.0, 0.0, 1.0):
            check_forms(block, x=np.full(w, m), u={"u": value}, discrete=discrete)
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
def test_rate_limiter_forms(rising, falling, td, w):
    block = RateLimiter(rising, falling, td=td, width=w)
    y = np.array([0.5, -0.25, 1.0])[:w]
    inputs = rate_inputs(y, rising, -np.asarray(rising) if falling is None else falling, td, w)
    for m in (-1.0, 0.0, 1.0):
        for j in (0, 3):                              # the rate exactly on the rising, then the falling limit
            u = [c[j] for c in inputs["u"]]
            check_forms(block, x=[*y, *np.full(w, m)], u={"u": u}, discrete={"m": (-1, 0, 1)})
    assert sweep(block, (-1.0, 0.0, 1.0), inputs, continuous=y) > 0


RELAYS = [  # on_threshold, off_threshold, on_value, off_value, width
    (1.0, -1.0, 1.0, 0.0, 1),
    (0.5, 0.5, 2.0, -3.0, 1),                         # an ideal relay: one threshold
    (1.0, -1.0, 1.0, 0.0, 3),
    (np.array([1.0, 0.0, 2.0]), np.array([-1.0, 0.0, 0.5]), np.array([1.0, 2.0, 3.0]), -1.0, 3),
]


@pytest.mark.parametrize("on, off, on_value, off_value, w", RELAYS)
def test_relay_forms(on, off, on_value, off_value, w):
    block = Relay(on, off, on_value=on_value, off_value=off_value, width=w)
    for value in (on, off):
        for m in (0.0, 1.0):
            check_block(block, x=np.full(w, m), u={"u": value}, discrete={"m": (0, 1)}, rules=FORM_RULES,
                        n_points=4)
    assert sweep(block, (0.0, 1.0), band_inputs(off, on, w)) > 0


@pytest.mark.parametrize("threshold, w", [(0.2, 1), (0.2, 3), (np.array([0.2, -1.0, 3.0]), 3)])
def test_switch_forms(threshold, w):
    block = Switch(threshold, width=w)
    for m in (0.0, 1.0):
        u = {"u0": 1.5, "u1": threshold, "u2": -2.5}          # the control on the threshold
        check_forms(block, x=np.full(w, m), u=u, discrete={"m": (0, 1)})
    thresholds = np.broadcast_to(threshold, (w,))
    length = 6
    inputs = {"u0": [[1.5 + i + j for j in range(length)] for i in range(w)],
              "u1": [[*beside(c), c - 1.0, c + 1.0, 0.0] for c in thresholds],
              "u2": [[-2.5 - i - j for j in range(length)] for i in range(w)]}
    assert sweep(block, (0.0, 1.0), inputs) > 0


SIGN_INPUTS = [0.0, -0.0, 5e-324, -5e-324, 1.0, -2.5, TINY, -TINY]


@pytest.mark.parametrize("cls, modes", [(Abs, (-1.0, 1.0)), (Sign, (-1.0, 0.0, 1.0))])
@pytest.mark.parametrize("w", [1, 3])
def test_sign_mode_forms(cls, modes, w):
    block = cls(width=w)
    for m in modes:
        check_block(block, x=np.full(w, m), u={"u": 0.0}, discrete={"s": modes}, rules=FORM_RULES, n_points=4)
    assert sweep(block, modes, {"u": [SIGN_INPUTS] * w}) > 0


def test_abs_forms_in_a_mode_it_never_takes():
    # Abs's guard shares Sign's branch for mode 0; the forms agree there too.
    assert sweep(Abs(width=1), (0.0,), {"u": [SIGN_INPUTS]}) >= 0


@pytest.mark.parametrize("kind", ["max", "min"])
@pytest.mark.parametrize("n, w", [(1, 1), (2, 3), (3, 2), (4, 1)])
def test_minmax_forms(kind, n, w):
    block = MinMax(kind, n, width=w)
    modes = tuple(float(j) for j in range(n))
    discrete = {"m": modes} if n > 1 else None
    for m in modes:
        check_forms(block, x=np.full(w, m), u={f"u{j}": 0.5 for j in range(n)}, discrete=discrete)
    # Every pattern of ties, leads and lags between the inputs (values -1, 0, 1, input by input).
    patterns = list(itertools.product((-1.0, 0.0, 1.0), repeat=n))
    inputs = {f"u{j}": [[pat[j] + 0.25 * i for pat in patterns] for i in range(w)] for j in range(n)}
    assert sweep(block, modes, inputs) > 0


@pytest.mark.parametrize("step, w", [(0.5, 1), (0.3, 1), (0.5, 3), (np.array([0.5, 0.3, 2.0]), 3)])
def test_quantizer_forms(step, w):
    block = Quantizer(step, width=w)
    levels = (-2.0, -1.0, 0.0, 1.0, 2.0)
    steps = np.broadcast_to(step, (w,))
    for k in (-1.0, 0.0, 2.0):
        check_forms(block, x=np.full(w, k), u={"u": (k + 0.5) * steps}, discrete={"k": levels})
    # The half-way points of every level the modes take (the surfaces of levels k and k + 1), and beside.
    inputs = {"u": [[v for k in (-2.5, -1.5, -0.5, 0.5, 1.5, 2.5) for v in beside(k * s)] for s in steps]}
    assert sweep(block, levels, inputs) > 0


# -- batched parameters: no form (the compiled backend takes forms per variant) ---------------------------
@pytest.mark.parametrize("block, name, values", [
    (Saturation(-1.0, 2.0), "upper", [2.0, 3.0]),
    (DeadZone(LO3, HI3, width=3), "lower", np.stack([LO3, LO3 - 1.0], axis=-1)),
    (RateLimiter(2.0, td=0.5), "td", [0.5, 0.25]),
    (RateLimiter(2.0, -1.0, width=3), "falling", [-1.0, -2.0]),
    (Relay(1.0, -1.0), "on_value", [1.0, 5.0]),
    (Switch(0.2, width=3), "threshold", [0.2, 0.3]),
    (Quantizer(0.5), "step", [0.5, 0.25]),
], ids=lambda v: type(v).__name__ if hasattr(v, "events") else None)
def test_no_forms_for_batched_parameters(block, name, values):
    p = block.param_values()
    assert block.compiled_form(p) is not None and block.guard_form(p) is not None
    p[name] = np.asarray(values, dtype=float)
    assert block.compiled_form(p) is None
    assert block.guard_form(p) is None


# -- wrong forms are caught -----------------------------------------------------------------------------
BAND_MODES, ON_OFF = {"discrete": {"m": (-1, 0, 1)}}, {"discrete": {"m": (0, 1)}}
WRONG = [  # block, the method replaced, the wrong form, check_block's base point and modes
    (Saturation(-1.0, 2.0), "compiled_form",        # the bounds swapped
     lambda p: ScalarForm(outputs={"y": [
         "({p[lower]} if {x[0]} > 0 else ({p[upper]} if {x[0]} < 0 else {u[0]}))"]}), BAND_MODES),
    (Saturation(-1.0, 2.0), "guard_form",           # the surfaces swapped
     lambda p: {"upper": "{u[0]} - {p[lower]}", "lower": "{u[0]} - {p[upper]}"}, BAND_MODES),
    (DeadZone(-1.0, 2.0), "compiled_form",          # the sign of the offset above
     lambda p: ScalarForm(outputs={"y": [
         "(({u[0]} + {p[upper]}) if {x[0]} > 0 else (({u[0]} - {p[lower]}) if {x[0]} < 0 else 0.0))"]}),
     BAND_MODES),
    (RateLimiter(2.0, -0.5, td=0.25), "compiled_form",   # the lag's rate without td
     lambda p: ScalarForm(outputs={"y": ["{x[0]}"]}, derivs=[
         "({p[rising]} if {x[1]} > 0 else ({p[falling]} if {x[1]} < 0 else ({u[0]} - {x[0]})))"]),
     BAND_MODES),
    (RateLimiter(2.0, -0.5, td=0.25), "guard_form",      # the guards on u - y instead of the rate
     lambda p: {"rising": "{u[0]} - {x[0]} - {p[rising]}", "falling": "{u[0]} - {x[0]} - {p[falling]}"},
     BAND_MODES),
    (Relay(1.0, -1.0, on_value=2.0), "compiled_form",    # on and off values swapped
     lambda p: ScalarForm(outputs={"y": ["({p[off_value]} if {x[0]} > 0.5 else {p[on_value]})"]}), ON_OFF),
    (Relay(1.0, -1.0), "guard_form",                     # the impossible switch not held off
     lambda p: {"on": "{u[0]} - {p[on_threshold]}", "off": "{u[0]} - {p[off_threshold]}"}, ON_OFF),
    (Switch(0.2), "compiled_form",                       # the passed inputs swapped
     lambda p: ScalarForm(outputs={"y": ["({u2[0]} if {x[0]} > 0.5 else {u0[0]})"]}), ON_OFF),
    (Switch(0.2), "guard_form",                          # the guard's sign
     lambda p: {"threshold": "{p[threshold]} - {u1[0]}"}, ON_OFF),
    (Abs(), "compiled_form",                             # |u| from the input, not the mode
     lambda p: ScalarForm(outputs={"y": ["abs({u[0]})"]}), {"discrete": {"s": (-1, 1)}}),
    # Mode 0's guard missing; the base point (mode 0, u = 0.5) tells it (for u < 0, tiny - |u| rounds to u).
    (Sign(), "guard_form", lambda p: {"zero": "{u[0]}"}, {"discrete": {"s": (-1, 0, 1)}, "u": {"u": 0.5}}),
    (MinMax("max", 3), "compiled_form",                  # the mode's input off by one
     lambda p: ScalarForm(outputs={"y": [
         "({u1[0]} if {x[0]} == 0 else ({u2[0]} if {x[0]} == 1 else {u0[0]}))"]}),
     {"discrete": {"m": (0, 1, 2)}}),
    (MinMax("min", 2), "guard_form",                     # the lead of "max"
     lambda p: {"u0": "{u0[0]} - ({u0[0]} if {x[0]} == 0 else {u1[0]})",
                "u1": "{u1[0]} - ({u0[0]} if {x[0]} == 0 else {u1[0]})"}, ON_OFF),
    (Quantizer(0.5), "compiled_form",                    # the input, not the level
     lambda p: ScalarForm(outputs={"y": ["{u[0]}"]}), {"discrete": {"k": (-1, 0, 1)}}),
    (Quantizer(0.5), "guard_form",                       # a whole step instead of a half
     lambda p: {"up": "{u[0]} - ({x[0]} + 1.0) * {p[step]}", "down": "{u[0]} - ({x[0]} - 1.0) * {p[step]}"},
     {"discrete": {"k": (-1, 0, 1)}}),
]


@pytest.mark.parametrize("block, method, wrong, point", WRONG,
                         ids=[f"{type(b).__name__}-{m}" for b, m, _, _ in WRONG])
def test_a_wrong_form_is_caught(block, method, wrong, point):
    check_block(block, rules=FORM_RULES, n_points=8, **point)         # the right forms pass
    setattr(block, method, wrong)
    try:
        with pytest.raises(BlockCheckError, match=f"rule '{method}' broken"):
            check_block(block, rules=FORM_RULES, n_points=8, **point)
    finally:
        delattr(block, method)


@pytest.mark.parametrize("block, x, u", [
    (Saturation(-1.0, 2.0), [1.0], {"u": 2.0}),           # on the upper surface in mode +1: +TINY
    (Switch(0.2), [0.0], {"u0": 0.0, "u1": 0.2, "u2": 0.0}),
    (Quantizer(0.5), [0.0], {"u": -0.25}),
])
def test_a_tie_on_the_wrong_side_is_caught(block, x, u):
    exprs = block.guard_form(block.param_values())
    # The tie read on the other side of the mode: + and -TINY swapped.
    tiny = repr(float(TINY))
    flipped = {name: e.replace(f"-{tiny}", "@").replace(tiny, f"-{tiny}").replace("@", tiny)
               for name, e in exprs.items()}
    assert flipped != exprs
    g = assert_exact(block, x, u)
    assert any(abs(v) == TINY for v in g.values())       # the point is a tie
    block.guard_form = lambda p: flipped
    try:
        with pytest.raises(AssertionError, match="guard"):
            assert_exact(block, x, u)
    finally:
        del block.guard_form
