"""Tests of blocks.linear: StateSpace, TransferFunction, Integrator."""

import control as ct
import numpy as np
import pytest

from blockflow import ParameterError
from blockflow.testing import eval_deriv, eval_output
from blocks import Integrator, StateSpace, TransferFunction

# A 2-state, 2-input, 3-output system used by several tests.
A2 = [[-1.0, 2.0], [0.0, -3.0]]
B2 = [[1.0, 0.0], [2.0, 1.0]]
C2 = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
D2 = [[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]

S_POINTS = np.array([0.3j, 1.0 + 2.0j, -0.5 + 0.1j, 4.0])


def frequency_response(block, s):
    """C (sI - A)^-1 B + D from the block's own parameter values."""
    prm = block.param_values()
    n, m, p = block.n_states, block.inputs["u"].width, block.outputs["y"].width
    D = prm.get("D", np.zeros((p, m)))
    if n == 0:
        return D.astype(complex)
    return prm["C"] @ np.linalg.solve(s * np.eye(n) - prm["A"], prm["B"]) + D


class TestStateSpace:
    def test_ports(self):
        siso = StateSpace([[0, 1], [-2, -3]], [0, 1], [1, 0])
        assert list(siso.inputs) == ["u"] and siso.inputs["u"].width == 1
        assert list(siso.outputs) == ["y"] and siso.outputs["y"].width == 1
        assert siso.outputs["y"].depends_on == ()
        assert list(siso.params) == ["A", "B", "C"]
        assert siso.state_labels == ["x[0]", "x[1]"]
        mimo = StateSpace(A2, B2, C2, D2)
        assert (mimo.inputs["u"].width, mimo.outputs["y"].width, mimo.n_states) == (2, 3, 2)
        assert mimo.outputs["y"].depends_on == ("u",)
        assert list(mimo.params) == ["A", "B", "C", "D"]

    def test_output(self):
        siso = StateSpace([[0, 1], [-2, -3]], [0, 1], [1, 0])
        np.testing.assert_allclose(eval_output(siso, 0.0, [1.0, 2.0], u=3.0)["y"], [1.0])
        with_d = StateSpace([[0, 1], [-2, -3]], [0, 1], [1, 0], 0.5)
        np.testing.assert_allclose(eval_output(with_d, 0.0, [1.0, 2.0], u=3.0)["y"], [2.5])

    def test_output_mimo(self):
        # C x = [1, -1, 0], D u = [0, 2, 6]
        y = eval_output(StateSpace(A2, B2, C2, D2), 0.0, [1.0, -1.0], u=[2.0, 3.0])["y"]
        np.testing.assert_allclose(y, [1.0, 1.0, 6.0])

    def test_deriv(self):
        siso = StateSpace([[0, 1], [-2, -3]], [0, 1], [1, 0])
        np.testing.assert_allclose(eval_deriv(siso, 0.0, [1.0, 2.0], u=3.0), [2.0, -5.0])
        # A x = [-3, 3], B u = [2, 7]
        dx = eval_deriv(StateSpace(A2, B2, C2, D2), 0.0, [1.0, -1.0], u=[2.0, 3.0])
        np.testing.assert_allclose(dx, [-1.0, 10.0])

    def test_x0(self):
        np.testing.assert_array_equal(StateSpace(A2, B2, C2).x0, [0.0, 0.0])
        np.testing.assert_array_equal(StateSpace(A2, B2, C2, x0=[1.5, -2]).x0, [1.5, -2.0])
        np.testing.assert_array_equal(StateSpace(A2, B2, C2, x0=3).x0, [3.0, 3.0])

    def test_batch(self, check_batch, rng):
        block = StateSpace(A2, B2, C2, D2)
        check_batch(block, 0.0, rng.normal(size=(2, 5)), u=rng.normal(size=(2, 5)))

    def test_batched_matrix_parameter(self, rng):
        # A parameter sweep gives a matrix a trailing batch axis: (n, n, B).
        block = StateSpace(A2, B2, C2, D2)
        x, u = rng.normal(size=(2, 4)), rng.normal(size=(2, 4))
        A = rng.normal(size=(2, 2, 4))
        p = dict(block.param_values(), A=A)
        dx = block.deriv(0.0, x, {"u": u}, p)
        for j in range(4):
            np.testing.assert_allclose(dx[:, j], A[:, :, j] @ x[:, j] + np.array(B2) @ u[:, j])

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(StateSpace(A2, B2, C2), 0.0, [1.0, 2.0], u=[1.0, 1.0])
        check_feedthrough(StateSpace(A2, B2, C2, D2), 0.0, [1.0, 2.0], u=[1.0, 1.0])

    def test_from_control(self):
        sys = ct.ss(A2, B2, C2, D2)
        block = StateSpace(sys)
        for name in "ABCD":
            np.testing.assert_array_equal(block.param_values()[name], getattr(sys, name))
        for s in S_POINTS:
            np.testing.assert_allclose(frequency_response(block, s), sys(s), rtol=1e-12)

    def test_to_control_round_trip(self):
        sys = StateSpace(A2, B2, C2, D2).to_control()
        assert isinstance(sys, ct.StateSpace)
        for name, ref in zip("ABCD", (A2, B2, C2, D2), strict=True):
            np.testing.assert_array_equal(getattr(sys, name), ref)
        zero_d = StateSpace(ct.ss(A2, B2, C2, 0)).to_control()
        np.testing.assert_array_equal(zero_d.D, np.zeros((3, 2)))

    def test_static_gain(self, check_feedthrough):
        block = StateSpace(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[2.0, -1.0]])
        assert block.n_states == 0 and block.states == {}
        assert list(block.params) == ["D"]
        assert block.outputs["y"].depends_on == ("u",)
        np.testing.assert_allclose(eval_output(block, 0.0, u=[3.0, 4.0])["y"], [2.0])
        assert eval_deriv(block, 0.0, u=[3.0, 4.0]).shape == (0,)
        check_feedthrough(block, 0.0, u=[3.0, 4.0])
        gain = StateSpace(ct.ss([], [], [], [[2.5]]))
        np.testing.assert_allclose(eval_output(gain, 0.0, u=2.0)["y"], [5.0])
        np.testing.assert_allclose(
            eval_output(gain, 0.0, np.zeros((0, 3)), u=[[1.0, 2.0, 3.0]])["y"], [[2.5, 5.0, 7.5]]
        )
        assert gain.to_control().nstates == 0

    def test_describe(self):
        assert "n=2, m=2, p=3" in repr(StateSpace(A2, B2, C2, D2))

    @pytest.mark.parametrize(
        ("args", "match"),
        [
            (([[1, 2, 3], [4, 5, 6]], [[1], [1]], [[1, 1]]), r"'A'.*\(2, 3\).*square"),
            ((A2, [[1], [1], [1]], [[1, 1]]), r"'B'.*\(3, 1\).*\(2, m\)"),
            ((A2, [[1], [1]], [[1, 1, 1]]), r"'C'.*\(1, 3\).*\(p, 2\)"),
            ((A2, B2, C2, [[1, 2]]), r"'D'.*\(1, 2\).*\(3, 2\)"),
            (([[np.nan, 0], [0, 1]], B2, C2), r"'A'.*finite"),
            ((A2, None, C2), r"'B'.*required"),
            ((A2, [[1], [1]], "abc"), r"'C'"),
        ],
    )
    def test_rejects_bad_params(self, args, match):
        with pytest.raises(ParameterError, match=match):
            StateSpace(*args)

    def test_rejects_bad_x0_and_systems(self):
        with pytest.raises(ParameterError, match=r"StateSpace parameter 'x0'.*\(3,\)"):
            StateSpace(A2, B2, C2, x0=[1, 2, 3])
        with pytest.raises(ParameterError, match="discrete-time"):
            StateSpace(ct.ss([[0.5]], [[1]], [[1]], 0, dt=0.1))
        with pytest.raises(ParameterError, match="TransferFunction"):
            StateSpace(ct.tf([1], [1, 1]))
        with pytest.raises(ParameterError, match="not both"):
            StateSpace(ct.ss(A2, B2, C2, D2), B2)


class TestTransferFunction:
    TRUTH = ([458.0], [1.0, 31.0, 259.0, 229.0])

    def test_ports(self):
        block = TransferFunction(*self.TRUTH)
        assert list(block.inputs) == ["u"] and block.inputs["u"].width == 1
        assert list(block.outputs) == ["y"] and block.outputs["y"].width == 1
        assert block.outputs["y"].depends_on == ()
        assert block.state_labels == ["x[0]", "x[1]", "x[2]"]
        assert list(block.params) == ["A", "B", "C", "num", "den"]
        proper = TransferFunction([1, 2], [1, 1])
        assert proper.outputs["y"].depends_on == ("u",)
        assert list(proper.params) == ["A", "B", "C", "D", "num", "den"]

    def test_realisation(self):
        # Observable canonical form [[-31, 1, 0], [-259, 0, 1], [-229, 0, 0]], b = [0, 0, 458],
        # scaled by S = diag(1, 16, 64): A[i, j] * s_j / s_i, b[i] / s_i -- exact in binary.
        block = TransferFunction(*self.TRUTH)
        np.testing.assert_array_equal(block.scaling, [1, 16, 64])
        prm = block.param_values()
        np.testing.assert_array_equal(prm["A"], [[-31, 16, 0], [-16.1875, 0, 4], [-3.578125, 0, 0]])
        np.testing.assert_array_equal(prm["B"], [[0], [0], [7.15625]])
        np.testing.assert_array_equal(prm["C"], [[1, 0, 0]])
        # With one state there is nothing to scale: (s + 2)/(s + 1) = 1 + 1/(s + 1).
        proper = TransferFunction([1, 2], [1, 1]).param_values()
        np.testing.assert_array_equal(proper["A"], [[-1]])
        np.testing.assert_array_equal(proper["B"], [[1]])
        np.testing.assert_array_equal(proper["D"], [[1]])

    def test_scaling_is_exact_and_keeps_the_transfer_function(self):
        for num, den in [self.TRUTH, ([2, 0, 1], [1, 4, 1, 7]), ([1e16], [1, 2.6e3, 3.4e6, 2.6e9, 1e12]),
                         ([1e4], [1, 1e4, 0, 0]), ([1], [1, 0, 0])]:
            block = TransferFunction(num, den)
            s = block.scaling
            assert s[0] == 1 and np.all(np.exp2(np.round(np.log2(s))) == s)     # powers of two
            n = len(den) - 1
            A_o = np.eye(n, k=1)
            A_o[:, 0] = -np.asarray(den[1:], float) / den[0]
            np.testing.assert_array_equal(block.param_values()["A"], A_o * s[np.newaxis, :] / s[:, np.newaxis])

    def test_scaling_balances_high_bandwidth(self):
        # 4th-order Butterworth at 1e3 rad/s: observable canonical entries up to 1e12, here all near 1e3.
        w = 1e3
        den = np.poly(w * np.exp(1j * np.pi * (2 * np.arange(1, 5) + 3) / 8)).real
        A = TransferFunction([w**4], den).param_values()["A"]
        nonzero = np.abs(A[A != 0])
        assert nonzero.max() < 4 * w and nonzero.min() > w / 8
        # A pole at the origin (1e4/(s^2 (s + 1e4))): scaled by powers of 1e4 all the same.
        A = TransferFunction([1e4], [1, 1e4, 0, 0]).param_values()["A"]
        assert np.abs(A).max() < 4e4

    def test_output(self):
        block = TransferFunction(*self.TRUTH)
        np.testing.assert_allclose(eval_output(block, 0.0, [1.0, 2.0, 3.0], u=0.5)["y"], [1.0])
        # (s + 2)/(s + 1) = 1 + 1/(s + 1): y = x + u
        proper = TransferFunction([1, 2], [1, 1])
        np.testing.assert_allclose(eval_output(proper, 0.0, [0.5], u=2.0)["y"], [2.5])

    def test_deriv(self):
        block = TransferFunction(*self.TRUTH)
        # x0' = -31*1 + 16*2, x1' = -(259/16)*1 + 4*3, x2' = -(229/64)*1 + (458/64)*0.5
        np.testing.assert_allclose(eval_deriv(block, 0.0, [1.0, 2.0, 3.0], u=0.5), [1.0, -4.1875, 0.0])
        proper = TransferFunction([1, 2], [1, 1])
        np.testing.assert_allclose(eval_deriv(proper, 0.0, [0.5], u=2.0), [1.5])

    def test_first_state_is_output(self, rng):
        for num, den in [self.TRUTH, ([3], [1, 3]), ([1, 0.5], [2, 3, 4]), ([2, 0, 1], [1, 4, 1, 7])]:
            block = TransferFunction(num, den)
            x = rng.normal(size=block.n_states)
            y = eval_output(block, 0.0, x, u=rng.normal())["y"]
            np.testing.assert_array_equal(y, x[:1])

    @pytest.mark.parametrize(
        ("num", "den"),
        [
            ([458], [1, 31, 259, 229]),
            ([3], [1, 3]),
            ([1, 2], [1, 1]),
            ([2, 0, 1], [3, 4, 1, 7]),
            ([-1, 0.5, 2], [2, 1, 5]),
            ([0, 0, 4], [2, 6]),
        ],
    )
    def test_matches_control(self, num, den):
        block = TransferFunction(num, den)
        for s in S_POINTS:
            expected = np.polyval(num, s) / np.polyval(den, s)
            np.testing.assert_allclose(frequency_response(block, s)[0, 0], expected, rtol=1e-12)
        prm = block.param_values()
        sys = ct.ss2tf(prm["A"], prm["B"], prm["C"], prm.get("D", 0.0))
        reference = ct.tf(num, den)
        for s in S_POINTS:
            np.testing.assert_allclose(sys(s), reference(s), rtol=1e-10)

    def test_normalised(self):
        block = TransferFunction([0, 0, 4], [2, 6])
        np.testing.assert_array_equal(block.num, [2.0])
        np.testing.assert_array_equal(block.den, [1.0, 3.0])
        sensor = TransferFunction([1], [0.005, 1])
        np.testing.assert_allclose(sensor.param_values()["A"], [[-200.0]])
        np.testing.assert_allclose(sensor.param_values()["B"], [[200.0]])

    def test_from_control(self):
        s = ct.tf("s")
        block = TransferFunction(2 / (s + 1))
        np.testing.assert_array_equal(block.num, [2.0])
        np.testing.assert_array_equal(block.den, [1.0, 1.0])
        np.testing.assert_allclose(eval_deriv(block, 0.0, [0.5], u=1.0), [1.5])  # -0.5 + 2
        truth = TransferFunction(2 / (s + 1) * 229 / (s**2 + 30 * s + 229))
        np.testing.assert_allclose(truth.num, [458.0])
        np.testing.assert_allclose(truth.den, [1.0, 31.0, 259.0, 229.0])

    def test_to_control_round_trip(self):
        sys = ct.tf([1, 0.5], [1, 3, 4])
        back = TransferFunction(sys).to_control()
        assert isinstance(back, ct.TransferFunction)
        np.testing.assert_allclose(back.num[0][0], [1, 0.5])
        np.testing.assert_allclose(back.den[0][0], [1, 3, 4])

    def test_static_gain(self):
        block = TransferFunction([3], [2])
        assert block.n_states == 0 and list(block.params) == ["D", "num", "den"]
        assert block.outputs["y"].depends_on == ("u",)
        np.testing.assert_allclose(eval_output(block, 0.0, u=2.0)["y"], [3.0])
        zero = TransferFunction([0], [1])
        assert zero.outputs["y"].depends_on == () and list(zero.params) == ["num", "den"]
        np.testing.assert_array_equal(eval_output(zero, 0.0, u=2.0)["y"], [0.0])

    def test_x0(self):
        np.testing.assert_array_equal(TransferFunction(*self.TRUTH).x0, [0.0, 0.0, 0.0])
        np.testing.assert_array_equal(TransferFunction(*self.TRUTH, x0=[1, 2, 3]).x0, [1.0, 2.0, 3.0])

    def test_batch(self, check_batch, rng):
        check_batch(TransferFunction(*self.TRUTH), 0.0, rng.normal(size=(3, 4)), u=rng.normal(size=(1, 4)))
        check_batch(TransferFunction([1, 2], [1, 1]), 0.0, rng.normal(size=(1, 4)), u=rng.normal(size=(1, 4)))

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(TransferFunction(*self.TRUTH), 0.0, [1.0, 2.0, 3.0], u=0.5)
        check_feedthrough(TransferFunction([1, 2], [1, 1]), 0.0, [0.5], u=0.5)

    def test_describe(self):
        assert TransferFunction(*self.TRUTH).describe() == "458/(s^3 + 31 s^2 + 259 s + 229)"
        assert TransferFunction([1, 2], [1, 1]).describe() == "(s + 2)/(s + 1)"
        assert TransferFunction([-1, 0, -2.5], [1, 0, 0]).describe() == "(-s^2 - 2.5)/s^2"
        assert TransferFunction([2], [1, 0]).describe() == "2/s"
        assert TransferFunction([3], [2]).describe() == "1.5"
        assert repr(TransferFunction([2], [1, 1])).startswith("TransferFunction(2/(s + 1);")

    @pytest.mark.parametrize(
        ("args", "match"),
        [
            (([1], [0, 1, 1]), r"'den'.*den\[0\]"),
            (([1, 0, 0], [1, 1]), r"'num'.*degree 2.*proper"),
            (([], [1, 1]), r"'num'.*non-empty"),
            (([1], []), r"'den'.*non-empty"),
            (([np.nan], [1, 1]), r"'num'.*finite"),
            (([1], [1, np.inf]), r"'den'.*finite"),
            (([1],), r"'den'.*required"),
            (([[1, 2]], [1, 1]), r"'num'.*1-D"),
        ],
    )
    def test_rejects_bad_params(self, args, match):
        with pytest.raises(ParameterError, match=match):
            TransferFunction(*args)

    def test_rejects_bad_systems(self):
        mimo = ct.tf([[[1], [1]]], [[[1, 1], [1, 2]]])
        with pytest.raises(ParameterError, match="MIMO.*StateSpace"):
            TransferFunction(mimo)
        with pytest.raises(ParameterError, match="discrete-time"):
            TransferFunction(ct.tf([1], [1, 0.5], 0.1))
        with pytest.raises(ParameterError, match="StateSpace block"):
            TransferFunction(ct.ss([[-1]], [[1]], [[1]], 0))
        with pytest.raises(ParameterError, match=r"TransferFunction parameter 'x0'"):
            TransferFunction([1], [1, 1], x0=[1, 2])


class TestIntegrator:
    def test_ports(self):
        block = Integrator(3)
        assert block.inputs["u"].width == 3 and block.outputs["y"].width == 3
        assert block.outputs["y"].depends_on == ()
        assert block.state_labels == ["x[0]", "x[1]", "x[2]"]

    def test_output(self):
        np.testing.assert_array_equal(
            eval_output(Integrator(2), 1.0, [4.0, -1.0], u=[7.0, 8.0])["y"], [4.0, -1.0]
        )

    def test_deriv(self):
        np.testing.assert_array_equal(eval_deriv(Integrator(2), 1.0, [4.0, -1.0], u=[7.0, 8.0]), [7.0, 8.0])

    def test_x0(self):
        np.testing.assert_array_equal(Integrator().x0, [0.0])
        np.testing.assert_array_equal(Integrator(2, initial=[1, 2]).x0, [1.0, 2.0])
        np.testing.assert_array_equal(Integrator(2, initial=5).x0, [5.0, 5.0])

    def test_batch(self, check_batch, rng):
        check_batch(Integrator(2), 0.0, rng.normal(size=(2, 3)), u=rng.normal(size=(2, 3)))

    def test_feedthrough(self, check_feedthrough):
        check_feedthrough(Integrator(2), 0.0, [1.0, 2.0], u=[3.0, 4.0])

    def test_rejects_bad_params(self):
        for width in (0, 1.5, True):
            with pytest.raises(ParameterError, match=r"Integrator parameter 'width'"):
                Integrator(width)
        with pytest.raises(ParameterError, match=r"'initial'.*\(3,\).*\(2,\)"):
            Integrator(2, initial=[1, 2, 3])
        with pytest.raises(ParameterError, match=r"'initial'.*finite"):
            Integrator(1, initial=np.nan)
