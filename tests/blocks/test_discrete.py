"""Tests of blocks.discrete: ZeroOrderHold, UnitDelay, DiscreteStateSpace,
DiscreteTransferFunction, DiscreteIntegrator, DiscretePID.

Two parts. First each block's functions on their own (``output`` and
``update`` on scalar and batched arrays, ports, parameters, refusals), and
the sequences they generate when iterated as the engine does at the sample
hits (``y[k] = output(t_k, x[k], u[k])``, then ``x[k+1] = update(...)``),
against python-control and hand-written recurrences. Then, in the section
"simulation", whole diagrams run by ``blockflow.simulate``: sampled outputs
compared sample for sample with ``control.forced_response`` and with the
exact ZOH discretisation ``control.sample_system`` of a continuous plant.
At a hit the result holds the values just after it (held outputs ``y[k]``,
discrete states ``x[k+1]``).

Examples are of realistic size: period 0.1, 100 samples.
"""

import control as ct
import numpy as np
import pytest

from blockflow import Diagram, ParameterError, simulate
from blockflow.testing import check_block, eval_output
from blocks import Mux, Source, Step, Sum, TransferFunction
from blocks.discrete import (
    DiscreteIntegrator,
    DiscretePID,
    DiscreteStateSpace,
    DiscreteTransferFunction,
    UnitDelay,
    ZeroOrderHold,
)

T = 0.1                      # the sample period of the examples
N = 100                      # samples
TK = np.arange(N) * T        # the hits t_k = k T, as the engine computes them (from the integer k)

# A stable 2-state, 2-input, 2-output discrete system (poles 0.9 +- 0.2j and ...).
AD = [[0.9, 0.2], [-0.2, 0.9]]
BD = [[0.1, 0.0], [0.05, 0.1]]
CD = [[1.0, 0.0], [0.5, 1.0]]
DD = [[0.0, 0.2], [0.0, 0.0]]


def port_widths(block):
    return ({n: p.width for n, p in block.inputs.items()}, {n: p.width for n, p in block.outputs.items()})


def eval_update(block, t=0.0, x=None, params=None, **u):
    """``block.update`` at ``t``, state ``x`` (default x0) and inputs ``u`` (arrays as given)."""
    x = block.x0 if x is None else np.asarray(x, dtype=float)
    p = block.param_values()
    p.update({name: np.asarray(v, dtype=float) for name, v in (params or {}).items()})
    return np.asarray(block.update(t, x, {name: np.asarray(v, dtype=float) for name, v in u.items()}, p))


def iterate(block, U, x0=None, params=None, port="u"):
    """Run ``block`` over the hits as the engine does; ``U`` is ``(m, N)``.

    Returns ``(y, x)``: ``y[:, k] = y[k]`` and ``x[:, k] = x[k+1]`` (the state
    just after hit k, as the simulation result holds it)."""
    U = np.atleast_2d(np.asarray(U, dtype=float))
    x = block.x0 if x0 is None else np.asarray(x0, dtype=float)
    p = block.param_values()
    p.update(params or {})
    ys, xs = [], []
    for k in range(U.shape[1]):
        t, u = k * block.sample_time.period, {port: U[:, k]}
        ys.append(block.output(t, x, u, p)["y"])
        x = block.update(t, x, u, p)
        xs.append(x)
    return np.array(ys).T, np.array(xs).T


def assert_columns(block, X, U, params=None, t=0.0, rtol=1e-12, atol=1e-14):
    """A batched call of output and update equals the single-sample calls, column by column.

    ``X`` is ``(n, B)``, ``U`` maps inputs to ``(w, B)``; ``params`` may carry a trailing batch axis."""
    X = np.asarray(X, dtype=float)
    B = X.shape[1]
    p = block.param_values()
    batched = {name: np.asarray(v, dtype=float) for name, v in (params or {}).items()}
    p.update(batched)
    y = block.output(t, X, U, p)
    xn = block.update(t, X, U, p)
    assert xn.shape == X.shape
    for j in range(B):
        tj = t[j] if np.ndim(t) else t
        pj = {name: (v[..., j] if name in batched else v) for name, v in p.items()}
        uj = {name: v[:, j] for name, v in U.items()}
        yj = block.output(tj, X[:, j], uj, pj)
        for port in y:
            assert y[port].shape == (block.outputs[port].width, B)
            np.testing.assert_allclose(y[port][:, j], yj[port], rtol=rtol, atol=atol)
        np.testing.assert_allclose(xn[:, j], block.update(tj, X[:, j], uj, pj), rtol=rtol, atol=atol)


def assert_feedthrough(block, x, u):
    """``depends_on`` is exact: an output without feedthrough is computed without its input (the
    engine does not pass it), and one with feedthrough changes when the input does."""
    p = block.param_values()
    u = {"u": np.asarray(u, dtype=float)}
    y = block.output(0.0, np.asarray(x, dtype=float), u if block.outputs["y"].depends_on else {}, p)["y"]
    if block.outputs["y"].depends_on:
        y2 = block.output(0.0, np.asarray(x, dtype=float), {"u": u["u"] + 1.0}, p)["y"]
        assert not np.allclose(y, y2), "an output that declares its input must read it"
    else:
        assert np.all(np.isfinite(y))


@pytest.fixture
def rng():
    return np.random.default_rng(20261215)


# ================================================================================================
# ZeroOrderHold
# ================================================================================================
class TestZeroOrderHold:
    def test_ports(self):
        zoh = ZeroOrderHold(T)
        assert port_widths(zoh) == ({"u": 1}, {"y": 1})
        assert zoh.outputs["y"].depends_on == ("u",)
        assert zoh.n_states == 0 and zoh.params == {}
        assert zoh.sample_time.period == T and zoh.sample_time.offset == 0.0
        wide = ZeroOrderHold(0.5, offset=0.2, width=3)
        assert port_widths(wide) == ({"u": 3}, {"y": 3})
        assert (wide.sample_time.period, wide.sample_time.offset) == (0.5, 0.2)

    def test_output(self, rng):
        np.testing.assert_array_equal(eval_output(ZeroOrderHold(T, width=3), u=[1.0, -2.0, 3.0])["y"],
                                      [1.0, -2.0, 3.0])
        u = rng.normal(size=(3, 5))
        y = ZeroOrderHold(T, width=3).output(np.arange(5.0), np.zeros((0, 5)), {"u": u}, {})["y"]
        np.testing.assert_array_equal(y, u)

    def test_contract(self):
        check_block(ZeroOrderHold(T, width=2))

    def test_describe(self):
        assert ZeroOrderHold(T).describe() == "ZOH, T=0.1"
        assert "offset=0.05" in repr(ZeroOrderHold(T, offset=0.05))

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"period": 0.0}, r"period.*> 0"),
            ({"period": -0.1}, r"period.*> 0"),
            ({"period": np.nan}, r"period"),
            ({"period": "0.1"}, r"period"),
            ({"period": T, "offset": T}, r"offset.*< period"),
            ({"period": T, "offset": -0.01}, r"offset"),
            ({"period": T, "width": 0}, r"ZeroOrderHold parameter 'width'"),
        ],
    )
    def test_rejects_bad_arguments(self, kwargs, match):
        with pytest.raises(ParameterError, match=f"(?s){match}"):
            ZeroOrderHold(**kwargs)


# ================================================================================================
# UnitDelay
# ================================================================================================
class TestUnitDelay:
    def test_ports(self):
        d = UnitDelay(T)
        assert port_widths(d) == ({"u": 1}, {"y": 1})
        assert d.outputs["y"].depends_on == ()
        assert list(d.states) == ["x"] and d.states["x"].discrete
        assert d.params == {}
        np.testing.assert_array_equal(UnitDelay(T, initial=[1.0, 2.0], width=2).x0, [1.0, 2.0])
        np.testing.assert_array_equal(UnitDelay(T, initial=3.0, width=2).x0, [3.0, 3.0])
        assert UnitDelay(T, offset=0.03).sample_time.offset == 0.03

    def test_output_and_update(self):
        d = UnitDelay(T, width=2)
        np.testing.assert_array_equal(eval_output(d, x=[4.0, 5.0], u=[1.0, 2.0])["y"], [4.0, 5.0])
        np.testing.assert_array_equal(eval_update(d, x=[4.0, 5.0], u=[1.0, 2.0]), [1.0, 2.0])

    def test_batch(self, rng):
        assert_columns(UnitDelay(T, width=2), rng.normal(size=(2, 4)), {"u": rng.normal(size=(2, 4))})

    def test_feedthrough(self):
        assert_feedthrough(UnitDelay(T), [1.0], [2.0])

    def test_contract(self):
        check_block(UnitDelay(T, initial=[1.0, -1.0], width=2))

    def test_sequence(self):
        # y[k] = u[k-1], y[0] = initial
        u = np.sin(2 * TK)
        y, x = iterate(UnitDelay(T, initial=0.7), u)
        np.testing.assert_array_equal(y[0], np.concatenate([[0.7], u[:-1]]))
        np.testing.assert_array_equal(x[0], u)

    def test_describe(self):
        assert UnitDelay(T).describe() == "1/z, T=0.1"
        assert "states x[1]" in repr(UnitDelay(T))

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"period": 0.0}, r"period"),
            ({"period": T, "initial": [1.0, 2.0]}, r"UnitDelay parameter 'initial'"),
            ({"period": T, "initial": np.nan}, r"UnitDelay parameter 'initial'"),
            ({"period": T, "width": 1.5}, r"UnitDelay parameter 'width'"),
            ({"period": T, "offset": 0.2}, r"offset"),
        ],
    )
    def test_rejects_bad_arguments(self, kwargs, match):
        with pytest.raises(ParameterError, match=f"(?s){match}"):
            UnitDelay(**kwargs)


# ================================================================================================
# DiscreteStateSpace
# ================================================================================================
class TestDiscreteStateSpace:
    def test_ports(self):
        siso = DiscreteStateSpace([[0.5, 0.1], [0.0, 0.8]], [0, 1], [1, 0], None, T)
        assert port_widths(siso) == ({"u": 1}, {"y": 1})
        assert siso.outputs["y"].depends_on == ()
        assert list(siso.params) == ["A", "B", "C"]
        assert siso.state_labels == ["x[0]", "x[1]"] and siso.states["x"].discrete
        mimo = DiscreteStateSpace(AD, BD, CD, DD, T)
        assert port_widths(mimo) == ({"u": 2}, {"y": 2})
        assert mimo.outputs["y"].depends_on == ("u",)
        assert list(mimo.params) == ["A", "B", "C", "D"]
        assert mimo.sample_time.period == T

    def test_output_and_update(self):
        block = DiscreteStateSpace(AD, BD, CD, DD, T)
        x, u = np.array([1.0, -1.0]), np.array([2.0, 3.0])
        np.testing.assert_allclose(eval_output(block, x=x, u=u)["y"], np.array(CD) @ x + np.array(DD) @ u)
        np.testing.assert_allclose(eval_update(block, x=x, u=u), np.array(AD) @ x + np.array(BD) @ u)
        # overridden matrices are used
        A2 = [[0.1, 0.0], [0.0, 0.2]]
        np.testing.assert_allclose(eval_update(block, x=x, u=u, params={"A": A2}),
                                   np.array(A2) @ x + np.array(BD) @ u)

    def test_x0(self):
        np.testing.assert_array_equal(DiscreteStateSpace(AD, BD, CD, None, T).x0, [0.0, 0.0])
        np.testing.assert_array_equal(DiscreteStateSpace(AD, BD, CD, None, T, x0=[1, -2]).x0, [1.0, -2.0])

    def test_batch(self, rng):
        block = DiscreteStateSpace(AD, BD, CD, DD, T)
        X, U = rng.normal(size=(2, 5)), {"u": rng.normal(size=(2, 5))}
        assert_columns(block, X, U)
        assert_columns(block, X, U, t=np.arange(5.0) * T)
        # a parameter sweep gives the matrices a trailing batch axis: (n, n, B)
        assert_columns(block, X, U, params={"A": rng.normal(size=(2, 2, 5)), "D": rng.normal(size=(2, 2, 5))})

    def test_feedthrough(self):
        assert_feedthrough(DiscreteStateSpace(AD, BD, CD, DD, T), [1.0, 2.0], [1.0, -1.0])
        assert_feedthrough(DiscreteStateSpace(AD, BD, CD, None, T), [1.0, 2.0], [1.0, -1.0])

    def test_contract(self):
        check_block(DiscreteStateSpace(AD, BD, CD, DD, T))
        check_block(DiscreteStateSpace(AD, BD, CD, None, T))

    def test_static_gain(self):
        gain = DiscreteStateSpace(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[2.0, -1.0]], T)
        assert gain.n_states == 0 and list(gain.params) == ["D"]
        np.testing.assert_allclose(eval_output(gain, u=[1.0, 3.0])["y"], [-1.0])

    def test_sequence_matches_forced_response(self):
        # the block's own recurrence, iterated at the hits, is python-control's discrete simulation
        U = np.vstack([np.ones(N), np.sin(2 * TK)])
        x0 = [0.5, -1.0]
        y, x = iterate(DiscreteStateSpace(AD, BD, CD, DD, T, x0=x0), U)
        ref = ct.forced_response(ct.ss(AD, BD, CD, DD, T), TK, U, X0=x0, return_x=True)
        np.testing.assert_allclose(y, ref.outputs, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(x[:, :-1], ref.states[:, 1:], rtol=1e-13, atol=1e-14)

    def test_from_control(self):
        sys = ct.ss(AD, BD, CD, DD, 0.25)
        block = DiscreteStateSpace(sys, x0=[1.0, 2.0])
        assert block.sample_time.period == 0.25
        for name in "ABCD":
            np.testing.assert_array_equal(block.param_values()[name], getattr(sys, name))
        np.testing.assert_array_equal(block.x0, [1.0, 2.0])
        # dt=True (discrete, period unspecified) takes period=
        unspecified = ct.ss(AD, BD, CD, DD, True)
        assert DiscreteStateSpace(unspecified, period=0.2).sample_time.period == 0.2
        # the same period as dt may be repeated
        assert DiscreteStateSpace(sys, period=0.25).sample_time.period == 0.25

    def test_to_control(self):
        sys = DiscreteStateSpace(AD, BD, CD, DD, T).to_control()
        assert isinstance(sys, ct.StateSpace) and sys.dt == T
        np.testing.assert_array_equal(sys.A, AD)
        np.testing.assert_array_equal(sys.D, DD)

    def test_describe(self):
        assert DiscreteStateSpace(AD, BD, CD, DD, T).describe() == \
            "x[k+1] = Ax + Bu, y = Cx + Du (n=2, m=2, p=2), T=0.1"
        assert "y = Cx (n=2" in repr(DiscreteStateSpace(AD, BD, CD, None, 0.5, offset=0.1))
        assert "offset=0.1" in repr(DiscreteStateSpace(AD, BD, CD, None, 0.5, offset=0.1))

    def test_refuses_continuous_control_system(self):
        with pytest.raises(ParameterError, match=r"continuous-time control.StateSpace.*sample_system"):
            DiscreteStateSpace(ct.ss(AD, BD, CD, DD))

    def test_refuses_unspecified_period(self):
        with pytest.raises(ParameterError, match=r"dt=True.*period="):
            DiscreteStateSpace(ct.ss(AD, BD, CD, DD, True))

    @pytest.mark.parametrize(
        ("args", "kwargs", "match"),
        [
            ((AD, BD, CD, DD), {}, r"'period': is required"),
            ((AD, BD, CD, DD, 0.0), {}, r"period"),
            ((AD, BD, CD, DD, -T), {}, r"period"),
            ((AD, BD, CD, DD, T), {"offset": T}, r"offset"),
            ((AD, BD, CD, DD, T), {"x0": [1.0, 2.0, 3.0]}, r"'x0'"),
            (([[1.0, 2.0]], BD, CD, None, T), {}, r"'A'.*square"),
            ((AD, [[1.0], [2.0], [3.0]], CD, None, T), {}, r"'B'"),
            ((AD, BD, [[1.0, 2.0, 3.0]], None, T), {}, r"'C'"),
            ((AD, BD, CD, [[1.0]], T), {}, r"'D'"),
            ((AD, None, CD, None, T), {}, r"'B'.*required"),
            ((np.full((2, 2), np.nan), BD, CD, None, T), {}, r"'A'.*finite"),
            ((ct.ss(AD, BD, CD, DD, T), None, None, None, 0.2), {}, r"'period'.*dt=0.1"),
            ((ct.ss(AD, BD, CD, DD, T), BD), {}, r"not both.*period="),
            ((ct.tf([1], [1, -0.5], T),), {}, r"DiscreteTransferFunction"),
        ],
    )
    def test_rejects_bad_arguments(self, args, kwargs, match):
        with pytest.raises(ParameterError, match=f"(?s){match}"):
            DiscreteStateSpace(*args, **kwargs)


# ================================================================================================
# DiscreteTransferFunction
# ================================================================================================
# (0.1 z + 0.05)/(z^2 - 1.5 z + 0.7), strictly proper, poles 0.75 +- 0.37j
NUM_SP, DEN = [0.1, 0.05], [1.0, -1.5, 0.7]
# (2 z^2 - 1.8 z + 0.3)/(z^2 - 1.5 z + 0.7), biproper (feedthrough d = 2)
NUM_BP = [2.0, -1.8, 0.3]


class TestDiscreteTransferFunction:
    def test_ports(self):
        sp = DiscreteTransferFunction(NUM_SP, DEN, T)
        assert port_widths(sp) == ({"u": 1}, {"y": 1})
        assert sp.outputs["y"].depends_on == ()
        assert sp.n_states == 2 and sp.states["x"].discrete
        assert list(sp.params) == ["A", "B", "C"]
        bp = DiscreteTransferFunction(NUM_BP, DEN, T)
        assert bp.outputs["y"].depends_on == ("u",)
        assert list(bp.params) == ["A", "B", "C", "D"]
        np.testing.assert_array_equal(bp.param_values()["D"], [[2.0]])

    def test_normalised(self):
        g = DiscreteTransferFunction([0.0, 2.0, 1.0], [2.0, -3.0, 1.4], T)
        np.testing.assert_array_equal(g.num, [1.0, 0.5])
        np.testing.assert_array_equal(g.den, [1.0, -1.5, 0.7])

    @pytest.mark.parametrize("num", [NUM_SP, NUM_BP, [1.0]])
    def test_sequence_matches_forced_response(self, num):
        u = np.where(TK >= 0.25, 1.0, 0.0) + 0.5 * np.sin(3 * TK)
        y, _ = iterate(DiscreteTransferFunction(num, DEN, T), u)
        ref = ct.forced_response(ct.tf(num, DEN, T), TK, u)
        np.testing.assert_allclose(y[0], ref.outputs, rtol=1e-12, atol=1e-13)

    def test_transfer_function_of_the_realisation(self):
        g = DiscreteTransferFunction(NUM_BP, DEN, T)
        prm = g.param_values()
        for z in (0.3j, 1.0 + 0.5j, -0.7, 2.0):
            H = prm["C"] @ np.linalg.solve(z * np.eye(2) - prm["A"], prm["B"]) + prm["D"]
            np.testing.assert_allclose(H[0, 0], np.polyval(NUM_BP, z) / np.polyval(DEN, z), rtol=1e-13)

    def test_from_control(self):
        sys = ct.tf(NUM_SP, DEN, 0.05)
        g = DiscreteTransferFunction(sys)
        assert g.sample_time.period == 0.05
        np.testing.assert_array_equal(g.num, NUM_SP)
        back = g.to_control()
        assert back.dt == 0.05
        np.testing.assert_allclose(back.num[0][0], NUM_SP)
        assert DiscreteTransferFunction(ct.tf(NUM_SP, DEN, True), period=0.3).sample_time.period == 0.3

    def test_static_gain(self):
        g = DiscreteTransferFunction([3.0], [2.0], T)
        assert g.n_states == 0 and g.outputs["y"].depends_on == ("u",)
        np.testing.assert_allclose(eval_output(g, u=4.0)["y"], [6.0])
        assert g.describe() == "1.5, T=0.1"

    def test_batch(self, rng):
        g = DiscreteTransferFunction(NUM_BP, DEN, T)
        assert_columns(g, rng.normal(size=(2, 6)), {"u": rng.normal(size=(1, 6))})

    def test_contract(self):
        check_block(DiscreteTransferFunction(NUM_BP, DEN, T))
        check_block(DiscreteTransferFunction(NUM_SP, DEN, T))

    def test_describe(self):
        assert DiscreteTransferFunction(NUM_SP, DEN, T).describe() == "(0.1 z + 0.05)/(z^2 - 1.5 z + 0.7), T=0.1"
        assert DiscreteTransferFunction([1], [1, -0.5], 0.2).describe() == "1/(z - 0.5), T=0.2"

    def test_refuses_continuous(self):
        with pytest.raises(ParameterError, match=r"continuous-time control.TransferFunction.*sample_system"):
            DiscreteTransferFunction(ct.tf([1], [1, 1]))

    def test_refuses_unspecified_period(self):
        with pytest.raises(ParameterError, match=r"dt=True.*period="):
            DiscreteTransferFunction(ct.tf([1], [1, -0.5], True))

    @pytest.mark.parametrize(
        ("args", "kwargs", "match"),
        [
            ((NUM_SP, DEN), {}, r"'period': is required"),
            ((NUM_SP, None, T), {}, r"'den'"),
            (([1, 2, 3], [1, 0.5], T), {}, r"proper"),
            ((NUM_SP, [0.0, 1.0, 0.5], T), {}, r"leading coefficient"),
            (("z+1", DEN, T), {}, r"'num'"),
            ((NUM_SP, DEN, 0.0), {}, r"period"),
            ((NUM_SP, DEN, T), {"x0": [1.0, 2.0, 3.0]}, r"'x0'"),
            ((ct.tf(NUM_SP, DEN, T), DEN), {}, r"not both"),
            ((ct.tf(NUM_SP, DEN, T), None, 0.2), {}, r"'period'.*dt=0.1"),
            ((ct.tf([[[1], [1]]], [[[1, -0.5], [1, -0.2]]], T),), {}, r"MIMO"),
            ((ct.ss(AD, BD, CD, DD, T),), {}, r"DiscreteStateSpace"),
        ],
    )
    def test_rejects_bad_arguments(self, args, kwargs, match):
        with pytest.raises(ParameterError, match=f"(?s){match}"):
            DiscreteTransferFunction(*args, **kwargs)


# ================================================================================================
# DiscreteIntegrator
# ================================================================================================
class TestDiscreteIntegrator:
    def test_ports(self):
        fwd = DiscreteIntegrator(T)
        assert port_widths(fwd) == ({"u": 1}, {"y": 1})
        assert fwd.outputs["y"].depends_on == ()
        assert list(fwd.params) == ["gain"] and fwd.states["x"].discrete
        assert DiscreteIntegrator(T, method="backward").outputs["y"].depends_on == ("u",)
        assert DiscreteIntegrator(T, method="trapezoidal").outputs["y"].depends_on == ("u",)
        wide = DiscreteIntegrator(T, gain=[1.0, 2.0], initial=[3.0, 4.0], width=2)
        assert port_widths(wide) == ({"u": 2}, {"y": 2})
        np.testing.assert_array_equal(wide.x0, [3.0, 4.0])

    @pytest.mark.parametrize(("method", "weight"), [("forward", 0.0), ("backward", 1.0), ("trapezoidal", 0.5)])
    def test_output_and_update(self, method, weight):
        block = DiscreteIntegrator(T, gain=2.0, method=method)
        np.testing.assert_allclose(eval_output(block, x=[1.0], u=3.0)["y"], [1.0 + weight * 2.0 * T * 3.0])
        np.testing.assert_allclose(eval_update(block, x=[1.0], u=[3.0]), [1.0 + 2.0 * T * 3.0])

    def test_sequences_by_hand(self):
        u = np.cos(TK) + 0.3
        K, x0 = 2.5, 1.0
        for method in ("forward", "backward", "trapezoidal"):
            y, x = iterate(DiscreteIntegrator(T, gain=K, initial=x0, method=method), u)
            want_y, acc, prev = [], x0, None
            for k in range(N):      # the textbook recurrences
                if method == "forward":
                    want_y.append(acc)
                    acc += K * T * u[k]
                elif method == "backward":
                    acc += K * T * u[k]
                    want_y.append(acc)
                else:
                    prev = x0 + K * T * u[0] / 2 if prev is None else prev + K * T * (u[k] + u[k - 1]) / 2
                    want_y.append(prev)
            np.testing.assert_allclose(y[0], want_y, rtol=1e-13, atol=1e-13, err_msg=method)

    @pytest.mark.parametrize(
        ("method", "num", "den"),
        [("forward", [1.0], [1.0, -1.0]), ("backward", [1.0, 0.0], [1.0, -1.0]),
         ("trapezoidal", [0.5, 0.5], [1.0, -1.0])],
    )
    def test_transfer_functions(self, method, num, den):
        # K T/(z - 1), K T z/(z - 1), K T (z + 1)/(2 (z - 1)) from rest
        K = 0.8
        u = np.sin(TK) + 1.0
        y, _ = iterate(DiscreteIntegrator(T, gain=K, method=method), u)
        ref = ct.forced_response(K * T * ct.tf(num, den, T), TK, u)
        np.testing.assert_allclose(y[0], ref.outputs, rtol=1e-12, atol=1e-13)

    def test_vector_gain_and_batch(self, rng):
        block = DiscreteIntegrator(T, gain=[1.0, -2.0], width=2, method="trapezoidal")
        np.testing.assert_allclose(eval_update(block, x=[0.0, 0.0], u=[1.0, 1.0]), [T, -2 * T])
        X, U = rng.normal(size=(2, 4)), {"u": rng.normal(size=(2, 4))}
        assert_columns(block, X, U)
        assert_columns(block, X, U, params={"gain": rng.normal(size=(2, 4))})
        scalar = DiscreteIntegrator(T, gain=1.5, width=2, method="backward")
        assert_columns(scalar, X, U, params={"gain": rng.normal(size=4)})

    def test_feedthrough(self):
        for method in ("forward", "backward", "trapezoidal"):
            assert_feedthrough(DiscreteIntegrator(T, method=method), [1.0], [2.0])

    def test_contract(self):
        for method in ("forward", "backward", "trapezoidal"):
            check_block(DiscreteIntegrator(T, gain=[1.0, 2.0], width=2, method=method))

    def test_describe(self):
        assert DiscreteIntegrator(T, gain=2.0).describe() == "K T/(z - 1), K=2, T=0.1"
        assert "K T z/(z - 1)" in repr(DiscreteIntegrator(T, method="backward"))

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"method": "euler"}, r"'method'.*'forward', 'backward', 'trapezoidal'"),
            ({"method": None}, r"'method'"),
            ({"gain": [1.0, 2.0, 3.0], "width": 2}, r"'gain'.*\(3,\).*\(2,\)"),
            ({"gain": np.inf}, r"'gain'.*finite"),
            ({"gain": [[1.0]]}, r"'gain'"),
            ({"initial": [1.0, 2.0]}, r"'initial'"),
            ({"width": 0}, r"'width'"),
            ({"offset": 1.0}, r"offset"),
        ],
    )
    def test_rejects_bad_arguments(self, kwargs, match):
        with pytest.raises(ParameterError, match=f"(?s){match}"):
            DiscreteIntegrator(T, **kwargs)

    def test_rejects_bad_period(self):
        with pytest.raises(ParameterError, match=r"period"):
            DiscreteIntegrator(-1.0)


# ================================================================================================
# DiscretePID
# ================================================================================================
KP, KI, KD = 2.0, 1.5, 0.05


def pid_by_hand(e_seq, kp, ki, kd, period, lo=-np.inf, hi=np.inf):
    """The PID written out as a scalar loop: output sequence and integrator after each hit."""
    integral, e_prev, out, ints = 0.0, 0.0, [], []
    for e in e_seq:
        v = kp * e + integral + kd * (e - e_prev) / period
        out.append(min(max(v, lo), hi))
        step = ki * period * e
        if not ((v > hi and step > 0) or (v < lo and step < 0)):
            integral += step
        e_prev = e
        ints.append(integral)
    return np.array(out), np.array(ints)


class TestDiscretePID:
    def test_ports(self):
        pid = DiscretePID(KP, KI, KD, T)
        assert port_widths(pid) == ({"u": 1}, {"y": 1})
        assert pid.outputs["y"].depends_on == ("u",)
        assert list(pid.states) == ["integral", "e_prev"]
        assert all(s.discrete for s in pid.states.values())
        assert list(pid.params) == ["kp", "ki", "kd"]
        assert list(DiscretePID(KP, KI, KD, T, limits=(-1, 1)).params) == ["kp", "ki", "kd", "lower", "upper"]
        assert list(DiscretePID(KP, KI, KD, T, limits=(-np.inf, 1)).params) == ["kp", "ki", "kd", "upper"]
        assert list(DiscretePID(KP, KI, KD, T, limits=(-np.inf, np.inf)).params) == ["kp", "ki", "kd"]
        assert port_widths(DiscretePID(KP, KI, KD, T, width=3)) == ({"u": 3}, {"y": 3})
        np.testing.assert_array_equal(DiscretePID(KP, KI, KD, T).x0, [0.0, 0.0])

    def test_output_and_update(self):
        pid = DiscretePID(KP, KI, KD, T)
        # x = [integral, e_prev] = [0.3, 0.5], e = 1: 2 + 0.3 + 0.05 (0.5)/0.1
        np.testing.assert_allclose(eval_output(pid, x=[0.3, 0.5], u=1.0)["y"], [2.0 + 0.3 + 0.25])
        np.testing.assert_allclose(eval_update(pid, x=[0.3, 0.5], u=[1.0]), [0.3 + KI * T, 1.0])

    def test_first_sample_starts_from_rest(self):
        # e[-1] = 0: the derivative kick kd e[0] / T on the first sample
        pid = DiscretePID(KP, KI, KD, T)
        np.testing.assert_allclose(eval_output(pid, u=1.0)["y"], [KP + KD / T])

    def test_linear_part_matches_forced_response(self):
        e = np.sin(TK) + np.where(TK >= 0.25, 1.0, 0.0)
        pid = DiscretePID(KP, KI, KD, T)
        y, _ = iterate(pid, e)
        ref = ct.forced_response(pid.to_control(), TK, e)
        np.testing.assert_allclose(y[0], ref.outputs, rtol=1e-12, atol=1e-12)
        no_d = DiscretePID(KP, KI, 0.0, T)
        np.testing.assert_allclose(iterate(no_d, e)[0][0], ct.forced_response(no_d.to_control(), TK, e).outputs,
                                   rtol=1e-12, atol=1e-12)

    def test_limits_clip(self):
        pid = DiscretePID(KP, KI, KD, T, limits=(-1.0, 1.5))
        np.testing.assert_allclose(eval_output(pid, x=[0.0, 0.0], u=10.0)["y"], [1.5])
        np.testing.assert_allclose(eval_output(pid, x=[0.0, 0.0], u=-10.0)["y"], [-1.0])
        np.testing.assert_allclose(eval_output(pid, x=[0.1, 0.2], u=0.2)["y"], [2 * 0.2 + 0.1])
        upper_only = DiscretePID(KP, KI, KD, T, limits=(-np.inf, 1.5))
        np.testing.assert_allclose(eval_output(upper_only, x=[0.0, 0.0], u=-10.0)["y"], [KP * -10 + KD * -100])

    @pytest.mark.parametrize(
        ("x", "e", "integrates"),
        [
            ([5.0, 1.0], 1.0, False),    # above the upper limit, a positive error would deepen it: held
            ([5.0, 1.0], -0.1, True),    # above, but the error unwinds it: integrates
            ([-5.0, -1.0], -1.0, False),  # below the lower limit, negative error: held
            ([-5.0, -1.0], 0.1, True),   # below, unwinding
            ([0.0, 0.0], 0.1, True),     # inside the limits
            ([0.5, 0.25], 0.25, True),   # v = 2 (0.25) + 0.5 + 0 = 1.0, exactly at the upper limit: integrates
        ],
    )
    def test_anti_windup_rule(self, x, e, integrates):
        pid = DiscretePID(KP, KI, KD, T, limits=(-1.0, 1.0))
        new = eval_update(pid, x=x, u=[e])
        want = x[0] + KI * T * e if integrates else x[0]
        np.testing.assert_allclose(new, [want, e])

    def test_anti_windup_with_negative_ki(self):
        # the rule follows the integrator's increment ki T e, not the error's sign
        pid = DiscretePID(-1.0, -1.0, 0.0, T, limits=(-1.0, 1.0))
        np.testing.assert_allclose(eval_update(pid, x=[2.0, 0.0], u=[-1.0]), [2.0, -1.0])   # v = 3 > 1, step > 0
        np.testing.assert_allclose(eval_update(pid, x=[2.0, 0.0], u=[1.0]), [2.0 - T, 1.0])

    def test_sequence_with_limits_by_hand(self):
        e = 3.0 * np.cos(0.7 * TK)
        pid = DiscretePID(KP, KI, KD, T, limits=(-2.0, 2.5))
        y, x = iterate(pid, e)
        want_y, want_i = pid_by_hand(e, KP, KI, KD, T, -2.0, 2.5)
        np.testing.assert_allclose(y[0], want_y, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(x[0], want_i, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(x[1], e)
        # the limits were active and the clamp acted
        assert np.any(y[0] == 2.5) and np.any(y[0] == -2.0)
        assert not np.allclose(want_i, np.cumsum(KI * T * e))

    def test_batch(self, rng):
        pid = DiscretePID(KP, KI, KD, T, limits=(-1.0, 1.0), width=2)
        X, U = rng.normal(size=(4, 6)) * 2, {"u": rng.normal(size=(2, 6)) * 2}
        assert_columns(pid, X, U)
        assert_columns(pid, X, U, params={"kp": rng.uniform(0, 3, 6), "upper": rng.uniform(0.5, 2, 6)})

    def test_feedthrough(self):
        assert_feedthrough(DiscretePID(KP, KI, KD, T), [0.0, 0.0], [1.0])

    def test_contract(self):
        check_block(DiscretePID(KP, KI, KD, T))
        check_block(DiscretePID(KP, KI, KD, T, limits=(-1.0, 1.0), width=2))

    def test_describe(self):
        assert DiscretePID(KP, KI, KD, T).describe() == "kp=2, ki=1.5, kd=0.05, T=0.1"
        assert "limits [-inf, 1]" in repr(DiscretePID(KP, KI, KD, T, limits=(-np.inf, 1.0)))
        assert "states integral[1], e_prev[1]" in repr(DiscretePID(KP, KI, KD, T))

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"limits": (1.0, -1.0)}, r"DiscretePID: got lower=1 and upper=-1, expected lower < upper"),
            ({"limits": (1.0, 1.0)}, r"DiscretePID: got lower=1 and upper=1, expected lower < upper"),
            ({"limits": (1.0,)}, r"'limits'.*pair"),
            ({"limits": (None, None)}, r"'limits'"),
            ({"limits": "ab"}, r"'limits'"),
            ({"limits": 1.0}, r"'limits'"),
            ({"limits": (np.nan, 1.0)}, r"'limits'.*pair"),
            ({"limits": (np.inf, np.inf)}, r"'limits'.*lower < upper"),
            ({"limits": (1.0, None)}, r"'limits'"),
            ({"limits": (1.0, 2.0, 3.0)}, r"'limits'.*pair"),
            ({"limits": ([0, 1], 2.0)}, r"'limits'"),
            ({"width": 0}, r"'width'"),
            ({"offset": -1.0}, r"offset"),
        ],
    )
    def test_rejects_bad_arguments(self, kwargs, match):
        with pytest.raises(ParameterError, match=f"(?s){match}"):
            DiscretePID(KP, KI, KD, T, **kwargs)

    @pytest.mark.parametrize(
        ("args", "match"),
        [
            (([1.0, 2.0], KI, KD, T), r"'kp'"),
            ((KP, "1", KD, T), r"'ki'"),
            ((KP, KI, np.nan, T), r"'kd'"),
            ((KP, KI, KD, 0.0), r"period"),
        ],
    )
    def test_rejects_bad_gains(self, args, match):
        with pytest.raises(ParameterError, match=f"(?s){match}"):
            DiscretePID(*args)


# ================================================================================================
# Simulation: whole diagrams through blockflow.simulate, against python-control
# ================================================================================================
TSPAN = (0.0, N * T)            # hits k = 0 .. N - 1 inside; the hit at N T is past the compared samples
TIGHT = {"rtol": 1e-10, "atol": 1e-12}


def _run(d, **options):
    res = simulate(d, TSPAN, t_eval=TK, **{**TIGHT, **options})
    assert res.success, res.message
    return res


def test_sim_discrete_state_space_matches_forced_response():
    """A MIMO DiscreteStateSpace driven by a Step and a Source, sample for sample with
    control.forced_response: held outputs y[k] and, just after each hit, x[k+1]."""
    x0 = [0.5, -1.0]
    d = Diagram()
    d.add("step", Step(time=0.25))                  # between hits 0.2 and 0.3: u[k] = 1 from k = 3
    d.add("sine", Source(lambda t: np.sin(2 * t)))
    d.add("mux", Mux(2))
    d.add("dss", DiscreteStateSpace(AD, BD, CD, DD, T, x0=x0))
    d.connect("step.y", "mux.u0")
    d.connect("sine.y", "mux.u1")
    d.connect("mux.y", "dss.u")
    res = _run(d)
    U = np.vstack([np.where(TK >= 0.25, 1.0, 0.0), np.sin(2 * TK)])
    ref = ct.forced_response(ct.ss(AD, BD, CD, DD, T), TK, U, X0=x0, return_x=True)
    np.testing.assert_allclose(res.signal("dss.y"), ref.outputs, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.state("dss")[:, :-1], ref.states[:, 1:], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("num", [NUM_SP, NUM_BP])
def test_sim_discrete_transfer_function_matches_forced_response(num):
    d = Diagram()
    d.add("u", Source(lambda t: 0.5 * np.sin(3 * t) + 1.0))
    d.add("g", DiscreteTransferFunction(ct.tf(num, DEN, T)))
    d.connect("u.y", "g.u")
    res = _run(d)
    ref = ct.forced_response(ct.tf(num, DEN, T), TK, 0.5 * np.sin(3 * TK) + 1.0)
    np.testing.assert_allclose(res.signal("g.y")[0], ref.outputs, rtol=1e-12, atol=1e-12)


#: The continuous plant 1/((s + 1)(s + 0.5)) and two discrete controllers: a PI, biproper
#: (2 z - 1.6)/(z - 1), and a strictly proper lag 0.4/(z - 0.6).
PLANT = ([1.0], [1.0, 1.5, 0.5])
CONTROLLERS = {"pi": ([2.0, -1.6], [1.0, -1.0]), "lag": ([0.4], [1.0, -0.6])}


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_sim_sampled_loop_matches_zoh_discretisation(controller):
    """r -> (r - y) -> discrete controller -> ZeroOrderHold -> continuous plant -> y.

    At the hits the plant's output is that of its exact ZOH discretisation
    (control.sample_system) closed with the controller in python-control."""
    num, den = CONTROLLERS[controller]
    d = Diagram()
    d.add("r", Step(time=0.0))
    d.add("err", Sum("+-"))
    d.add("ctrl", DiscreteTransferFunction(num, den, T))
    d.add("zoh", ZeroOrderHold(T))
    d.add("plant", TransferFunction(*PLANT))
    d.connect("r.y", "err.u0")
    d.connect("plant.y", "err.u1")
    d.connect("err.y", "ctrl.u")
    d.connect("ctrl.y", "zoh.u")
    d.connect("zoh.y", "plant.u")
    res = _run(d, method="DOP853")
    Pd = ct.sample_system(ct.tf(*PLANT), T, "zoh")
    Cd = ct.tf(num, den, T)
    y_ref = ct.forced_response(ct.feedback(Cd * Pd, 1), TK, np.ones(N)).outputs
    u_ref = ct.forced_response(ct.feedback(Cd, Pd), TK, np.ones(N)).outputs
    np.testing.assert_allclose(res.signal("plant.y")[0], y_ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(res.signal("zoh.y")[0], u_ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(res.signal("ctrl.y")[0], u_ref, rtol=1e-8, atol=1e-9)


def test_sim_zero_order_hold_holds_between_hits():
    """With an offset: held at the start value before the first hit, then u(t_k) until the next."""
    d = Diagram()
    d.add("u", Source(lambda t: 1.0 + t))
    d.add("zoh", ZeroOrderHold(T, offset=0.05))
    d.connect("u.y", "zoh.u")
    hits = 0.05 + np.arange(N) * T
    t_eval = np.sort(np.concatenate([[0.0, 0.02], hits, hits + 0.03]))
    t_eval = t_eval[t_eval <= TSPAN[1]]
    res = simulate(d, TSPAN, t_eval=t_eval)
    assert res.success, res.message
    k = np.floor((t_eval - 0.05) / T + 1e-9)
    want = np.where(k < 0, 1.0, 1.0 + 0.05 + k * T)
    np.testing.assert_allclose(res.signal("zoh.y")[0], want, rtol=1e-12, atol=1e-12)


def test_sim_unit_delay_and_integrators_by_hand():
    """UnitDelay and the three DiscreteIntegrator methods on one input, against hand sequences."""
    K, x0 = 2.0, 0.5
    d = Diagram()
    d.add("u", Source(lambda t: np.cos(t) + 0.3))
    d.add("delay", UnitDelay(T, initial=-1.0))
    d.connect("u.y", "delay.u")
    for method in ("forward", "backward", "trapezoidal"):
        d.add(method, DiscreteIntegrator(T, gain=K, initial=x0, method=method))
        d.connect("u.y", f"{method}.u")
    res = _run(d)
    u = np.cos(TK) + 0.3
    np.testing.assert_allclose(res.signal("delay.y")[0], np.concatenate([[-1.0], u[:-1]]), rtol=1e-13, atol=1e-14)
    sums = x0 + K * T * np.concatenate([[0.0], np.cumsum(u)[:-1]])      # x[k] = x0 + K T (u[0] + ... + u[k-1])
    np.testing.assert_allclose(res.signal("forward.y")[0], sums, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.signal("backward.y")[0], sums + K * T * u, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.signal("trapezoidal.y")[0], sums + K * T * u / 2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.state("forward")[0], sums + K * T * u, rtol=1e-12, atol=1e-12)


def pid_loop_by_hand(Pd, r, kp, ki, kd, lo, hi, e_prev=0.0):
    """A DiscretePID around the discrete plant ``Pd`` (state space, D = 0), as a scalar loop."""
    A, B, C = Pd.A, Pd.B[:, 0], Pd.C[0]
    x, integral = np.zeros(A.shape[0]), 0.0
    want_u, want_y = [], []
    for _ in range(N):
        y = float(C @ x)
        e = r - y
        v = kp * e + integral + kd * (e - e_prev) / T
        u = min(max(v, lo), hi)
        if not ((v > hi and ki * T * e > 0) or (v < lo and ki * T * e < 0)):
            integral += ki * T * e
        e_prev = e
        x = A @ x + B * u
        want_u.append(u)
        want_y.append(y)
    return np.array(want_u), np.array(want_y)


def _pid_loop(lo, hi):
    Pd = ct.sample_system(ct.ss(ct.tf(*PLANT)), T, "zoh")
    d = Diagram()
    d.add("r", Step(time=0.0, final=2.0))
    d.add("err", Sum("+-"))
    d.add("pid", DiscretePID(KP, KI, KD, T, limits=(lo, hi)))
    d.add("plant", DiscreteStateSpace(Pd))
    d.connect("r.y", "err.u0")
    d.connect("plant.y", "err.u1")
    d.connect("err.y", "pid.u")
    d.connect("pid.y", "plant.u")
    return d, Pd


def test_sim_pid_loop_matches_hand_loop():
    """DiscretePID with limits around a discrete plant, against the loop written out by hand."""
    lo, hi = -1.0, 1.2
    d, Pd = _pid_loop(lo, hi)
    res = _run(d)
    want_u, want_y = pid_loop_by_hand(Pd, 2.0, KP, KI, KD, lo, hi)
    assert np.any(want_u == hi)          # the limit is reached: anti-windup matters
    np.testing.assert_allclose(res.signal("pid.y")[0], want_u, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.signal("plant.y")[0], want_y, rtol=1e-12, atol=1e-12)
    # no derivative kick: start the previous error at e[0] = 2 (x0 of the state e_prev)
    res = _run(d, x0={"pid.e_prev": [2.0]})
    want_u, _ = pid_loop_by_hand(Pd, 2.0, KP, KI, KD, lo, hi, e_prev=2.0)
    np.testing.assert_allclose(res.signal("pid.y")[0], want_u, rtol=1e-12, atol=1e-12)


def test_sim_pid_gain_sweep_equals_separate_loops():
    """A batch over kp and the upper limit: each variant is its own hand-written loop."""
    lo, hi = -1.0, 1.2
    d, Pd = _pid_loop(lo, hi)
    kps, his = np.array([0.5, 2.0, 4.0]), np.array([1.0, 1.2, 3.0])
    res = _run(d, params={"pid.kp": kps, "pid.upper": his})
    y = res.signal("pid.y")
    assert y.shape == (1, N, 3)
    for j in range(3):
        want_u, _ = pid_loop_by_hand(Pd, 2.0, kps[j], KI, KD, lo, his[j])
        np.testing.assert_allclose(y[0, :, j], want_u, rtol=1e-12, atol=1e-12, err_msg=f"variant {j}")
