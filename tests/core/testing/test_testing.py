"""The block test harness: check_block catches each kind of broken block;
run_block and step_response."""

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from toy_blocks import Lag, Mixed, Scale

from blockflow import Block, BlockflowError, ParameterError, UnconnectedInputError, WiringError
from blockflow.testing import (
    RULES,
    BlockCheckError,
    check_batch,
    check_block,
    check_feedthrough,
    check_traceable,
    eval_output,
    run_block,
    step_response,
)


class Good(Block):
    """y = k u + x[0] (reads u only), z = x[1] (reads nothing); x' = -x + w."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_input("w", 2)
        self.add_output("y", 1, depends_on=("u",))
        self.add_output("z", 1, depends_on=())
        self.add_state("x", 2, initial=[0.5, -0.5])
        self.add_param("k", 2.0)

    def output(self, t, x, u, p):
        return {"y": p["k"] * u["u"] + x[:1], "z": x[1:]}

    def deriv(self, t, x, u, p):
        return -x + u["w"]


def broken(rule, match, block):
    with pytest.raises(BlockCheckError, match=match) as info:
        check_block(block)
    assert info.value.rule == rule
    assert f"check_block({type(block).__name__}): rule '{rule}' broken" in str(info.value)
    return str(info.value)


def test_good_blocks_pass():
    for block in (Good(), Lag(), Scale(3.0, width=2), Mixed()):
        check_block(block)


def test_failure_is_an_assertion_and_a_blockflow_error():
    class NoDeriv(Good):
        deriv = Block.deriv

    with pytest.raises(AssertionError):
        check_block(NoDeriv())
    with pytest.raises(BlockflowError):
        check_block(NoDeriv())


# -- declarations ----------------------------------------------------------------
def test_declarations_states_without_deriv():
    class NoDeriv(Good):
        deriv = Block.deriv

    msg = broken("declarations", "declares states", NoDeriv())
    assert "does not implement deriv(t, x, u, p)" in msg


def test_declarations_outputs_without_output():
    class Silent(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1)

    broken("declarations", r"declares outputs \['y'\] but does not implement output", Silent())


def test_declarations_tables_edited_by_hand():
    block = Good()
    block._outputs["y"] = type(block._outputs["y"])("y", 1, ("u", "v"))
    broken("declarations", r"output 'y' depends_on \['v'\], which are not inputs", block)


def test_declarations_uninitialised_block():
    class Forgot(Block):
        def __init__(self):
            pass

    broken("declarations", r"must call super\(\).__init__\(\)", Forgot())


# -- shapes ---------------------------------------------------------------------
def test_shapes_wrong_derivative_shape():
    class Short(Good):
        def deriv(self, t, x, u, p):
            return -x[:1]

    msg = broken("shapes", r"deriv\(\): returned shape \(1,\), expected shape \(2,\)", Short())
    assert "Fix:" in msg


def test_shapes_missing_and_undeclared_ports():
    class Missing(Good):
        def output(self, t, x, u, p):
            return {"y": x[:1], "extra": x}

    broken("shapes", r"returned ports \['y', 'extra'\], expected exactly \['y', 'z'\]; missing \['z'\]; "
           r"undeclared \['extra'\]", Missing())


def test_shapes_output_not_a_dict():
    class Bare(Good):
        def output(self, t, x, u, p):
            return x

    broken("shapes", r"returned a ndarray, expected a dict", Bare())


def test_shapes_batched_result_for_one_sample():
    class Column(Good):
        def output(self, t, x, u, p):
            return {"y": np.reshape(u["u"], (1, -1)), "z": x[1:]}

    broken("shapes", r"port 'y'.*returned shape \(1, 1\), expected shape \(1,\)", Column())


# -- depends_on -------------------------------------------------------------------
def test_depends_on_undeclared_read_is_named():
    class Peeks(Good):
        def output(self, t, x, u, p):
            return {"y": u["u"] + u["w"][:1], "z": x[1:]}

    msg = broken("depends_on", r"output\(\) read input 'w', which no output lists in depends_on", Peeks())
    assert "add 'w' to depends_on" in msg


def test_depends_on_numeric_per_output():
    # 'u' is passed to output() (y declares it), but z must not change with it.
    class Leaks(Good):
        def output(self, t, x, u, p):
            return {"y": p["k"] * u["u"] + x[:1], "z": x[1:] + 0.1 * u["u"]}

    msg = broken("depends_on", r"output 'z' changed when input 'u' was perturbed", Leaks())
    assert "is not in its depends_on=()" in msg


def test_depends_on_nan_from_staged_schedule():
    # 0 * u is no dependence for numbers, but NaN (an input not computed yet) leaks through.
    class Zero(Good):
        def output(self, t, x, u, p):
            return {"y": p["k"] * u["u"] + x[:1], "z": x[1:] + 0.0 * u["u"]}

    msg = broken("depends_on", r"output 'z' changed when input 'u' was perturbed", Zero())
    assert "NaN" in msg


def test_check_feedthrough_exact_requires_declared_dependencies():
    class Conservative(Scale):
        def output(self, t, x, u, p):
            return {"y": np.full(1, p["k"][()])}

    check_feedthrough(Conservative(), u=1.0)          # conservative declarations are allowed ...
    with pytest.raises(BlockCheckError, match="declares depends_on 'u' but did not change"):
        check_feedthrough(Conservative(), u=1.0, exact=True)   # ... unless asked to be exact


# -- batch ----------------------------------------------------------------------------
def test_batch_float_cast():
    class Floaty(Good):
        def output(self, t, x, u, p):
            return {"y": np.array([float(x[0]) + float(u["u"][0])]), "z": x[1:]}

    msg = broken("batch", r"output\(\) raised TypeError", Floaty())
    assert "no float() casts" in msg


def test_batch_first_column_only():
    class FirstColumn(Good):
        def deriv(self, t, x, u, p):
            d = -x + u["w"]
            return d[:, 0] if d.ndim == 2 else d

    # One column of a batch of 7: the shape check names it (the engine refuses it too).
    broken("batch", r"deriv\(\) with batch \(7,\): returned shape \(2,\), expected shape \(2, 7\); "
           r"inside a batch of 7 columns", FirstColumn())


def test_batch_reduction_over_the_wrong_axis():
    class Total(Good):
        def output(self, t, x, u, p):
            return {"y": np.atleast_1d(np.sum(x)) + p["k"] * u["u"], "z": x[1:]}

    broken("batch", "column 0 is", Total())


def test_batch_time_vector():
    class TimeScalar(Lag):
        def output(self, t, x, u, p):
            return {"y": x + np.sin(t if np.ndim(t) == 0 else t[0])}

    broken("batch", r"t of shape \(B,\)", TimeScalar())


def test_batch_parameter_sweep():
    class Unswept(Good):
        def output(self, t, x, u, p):
            return {"y": float(p["k"]) * u["u"] + x[:1], "z": x[1:]}

    broken("batch", r"parameters swept", Unswept())


def test_check_batch_on_given_arrays():
    rng = np.random.default_rng(0)
    check_batch(Good(), 0.0, rng.normal(size=(2, 4)), u=rng.normal(size=(1, 4)), w=rng.normal(size=(2, 4)))

    class Mean(Scale):
        def output(self, t, x, u, p):
            return {"y": p["k"] * u["u"].mean(axis=-1, keepdims=True)}

    with pytest.raises(BlockCheckError, match=r"output\(\) with batch \(4,\) port 'y': returned shape \(1, 1\), "
                       r"expected shape \(1, 4\)"):
        check_batch(Mean(), 0.0, None, u=rng.normal(size=(1, 4)))


# -- purity --------------------------------------------------------------------------
def test_purity_state_on_self():
    class Counter(Good):
        def __init__(self):
            super().__init__()
            self.calls = 0

        def output(self, t, x, u, p):
            self.calls += 1
            return super().output(t, x, u, p)

    msg = broken("purity", r"output\(\) changed attribute 'calls' of the block", Counter())
    assert "add_state" in msg


def test_purity_cache_set_while_running():
    class Caching(Good):
        def deriv(self, t, x, u, p):
            self._last = x
            return -x + u["w"]

    broken("purity", r"deriv\(\) (set a new|changed) attribute '_last'", Caching())


def test_purity_random_numbers():
    class Jittery(Good):
        def deriv(self, t, x, u, p):
            return -x + u["w"] + 1e-3 * np.random.default_rng().normal(size=x.shape)

    msg = broken("purity", r"two calls of deriv\(\) with the same arguments gave", Jittery())
    assert "add_noise" in msg


def test_purity_modifies_state_argument():
    class InPlace(Good):
        def deriv(self, t, x, u, p):
            x *= -1.0
            return x + u["w"]

    broken("purity", r"deriv\(\) wrote into x in place", InPlace())


def test_purity_modifies_input():
    class Clips(Good):
        def output(self, t, x, u, p):
            v = u["u"]
            v[v > 0.0] = 0.0
            return {"y": p["k"] * v + x[:1], "z": x[1:]}

    broken("purity", r"output\(\) wrote into an input u\[...\] in place", Clips())


# -- diffusion -----------------------------------------------------------------------
class NoisyLag(Lag):
    """A lag with additive noise sigma on its state."""

    def __init__(self):
        super().__init__()
        self.add_param("sigma", 0.3, nonnegative=True)
        self.add_noise("x", additive=True)

    def diffusion(self, t, x, u, p):
        return np.broadcast_to(p["sigma"], x.shape)


def test_diffusion_good_block_passes():
    check_block(NoisyLag())


def test_diffusion_wrong_shape():
    class TwoIntensities(NoisyLag):
        def diffusion(self, t, x, u, p):
            return np.full(2, 0.3)

    broken("shapes", r"diffusion\(\): returned shape \(2,\), expected shape \(1,\)", TwoIntensities())


def test_diffusion_batch_shape():
    class PerColumn(NoisyLag):
        def diffusion(self, t, x, u, p):
            return np.full(x.shape[-1:], 0.3)      # (B,) instead of (1, B)

    broken("batch", r"diffusion\(\) with batch \(7,\): returned shape \(7,\), expected shape \(1, 7\)", PerColumn())


def test_diffusion_additive_promise():
    class Multiplicative(NoisyLag):
        def diffusion(self, t, x, u, p):
            return p["sigma"] * (1.0 + x**2)

    broken("diffusion", "declared additive, but diffusion\\(\\) changed with x or u", Multiplicative())


def test_unknown_rule_and_subset():
    with pytest.raises(BlockflowError, match="unknown rule"):
        check_block(Good(), rules=("speed",))

    class Counter(Good):
        def output(self, t, x, u, p):
            self.n = getattr(self, "n", 0) + 1
            return super().output(t, x, u, p)

    with pytest.raises(BlockCheckError, match="set a new attribute 'n'"):
        check_block(Counter(), rules=("declarations", "shapes"))   # still caught by the final check


def test_check_block_docstring_lists_every_rule():
    doc = check_block.__doc__
    for rule in RULES:
        assert f"* ``{rule}``" in doc, f"check_block's docstring does not describe rule {rule!r}"
    assert RULES[-1] == "hybrid"        # new rules are added at the end


def test_hybrid_shapes_run_whatever_rules_are_asked():
    class Counter(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1, depends_on=())
            self.add_discrete_state("x", 2)
            self.set_sample_time(0.5)

        def output(self, t, x, u, p):
            return {"y": x[:1]}

        def update(self, t, x, u, p):
            return x[:1] + 1.0          # the whole state vector is (2,)

    with pytest.raises(BlockCheckError, match=r"rule 'hybrid' broken: update\(\): returned shape \(1,\)"):
        check_block(Counter(), rules=("declarations", "shapes"))


def test_base_point_for_a_domain():
    class Divide(Scale):
        def output(self, t, x, u, p):
            return {"y": np.sqrt(u["u"])}

    check_block(Divide(), u={"u": 50.0})      # NaN-free around the point, and the rules hold
    with pytest.raises(BlockflowError, match="no input"):
        check_block(Divide(), u={"v": 1.0})


# -- run_block ---------------------------------------------------------------------
def test_run_block_matches_the_analytic_lag():
    t = np.linspace(0, 3, 31)
    res = run_block(Lag(tau=0.5), (0, 3), inputs={"u": 2.0}, t_eval=t, rtol=1e-10, atol=1e-12)
    assert res.success
    np.testing.assert_allclose(res.signal("block.y")[0], 2.0 * (1 - np.exp(-t / 0.5)), atol=1e-8)
    np.testing.assert_allclose(res.signal("u.y")[0], 2.0)


def test_run_block_functions_of_t_params_and_x0():
    t = np.linspace(0, 2, 21)
    res = run_block(Lag(), (0, 2), {"u": np.sin}, name="lag", params={"tau": 2.0}, x0=[1.0], t_eval=t,
                    rtol=1e-10, atol=1e-12)
    ref = solve_ivp(lambda t, x: (np.sin(t) - x) / 2.0, (0, 2), [1.0], t_eval=t, rtol=1e-11, atol=1e-12).y[0]
    np.testing.assert_allclose(res.signal("lag.y")[0], ref, atol=1e-6)
    np.testing.assert_allclose(res.state("lag")[0, 0], 1.0)


def test_run_block_missing_and_unknown_inputs():
    with pytest.raises(UnconnectedInputError, match=r"'block.u0', 'block.u1'"):
        run_block(_TwoIn(), (0, 1))
    with pytest.raises(UnconnectedInputError, match=r"'block.w'"):
        run_block(Good(), (0, 1), {"u": 1.0})
    with pytest.raises(WiringError, match=r"no input\(s\) \['v'\]; its inputs are \['u'\]"):
        run_block(Lag(), (0, 1), {"u": 1.0, "v": 2.0})
    with pytest.raises(TypeError):
        run_block(Lag(), (0, 1), {"u": 1.0}, rtoll=1e-3)      # typos are not swallowed


class _TwoIn(Block):
    def __init__(self):
        super().__init__()
        self.add_input("u0", 1)
        self.add_input("u1", 1)
        self.add_output("y", 1)

    def output(self, t, x, u, p):
        return {"y": u["u0"] + u["u1"]}


# -- step_response --------------------------------------------------------------------
@pytest.mark.parametrize("sys", [ct.tf([2.0], [1.0, 1.0]), ct.tf([1.0, 3.0], [1.0, 2.0, 5.0]),
                                 ct.tf([0.5, 1.0, 0.0], [1.0, 4.0, 3.0]), ct.tf([1.0], [1.0, 0.0, 100.0])])
def test_step_response_matches_control(sys):
    from blocks import TransferFunction

    t, y = step_response(TransferFunction(sys))
    ref = ct.step_response(sys)
    np.testing.assert_allclose(t, ref.time, rtol=1e-12)
    np.testing.assert_allclose(y, ref.outputs, atol=1e-7 * max(1.0, np.abs(ref.outputs).max()))


def test_step_response_times_and_rejections():
    from blocks import StateSpace, TransferFunction

    sys = ct.tf([3.0], [1.0, 3.0])
    t, y = step_response(TransferFunction(sys), T=4.0)
    ref = ct.step_response(sys, T=4.0)
    np.testing.assert_allclose(t, ref.time)
    np.testing.assert_allclose(y, ref.outputs, atol=1e-8)
    t, y = step_response(TransferFunction(sys), T=np.linspace(0, 1, 11))
    np.testing.assert_allclose(y, 1 - np.exp(-3 * t), atol=1e-8)
    with pytest.raises(ParameterError, match="expected a SISO block"):
        step_response(StateSpace([[-1.0]], [[1.0, 1.0]], [[1.0]]))
    with pytest.raises(ParameterError, match="starting at 0"):
        step_response(TransferFunction(sys), T=[1.0, 2.0])


def test_eval_output_still_checks_names():
    with pytest.raises(BlockflowError, match=r"input\(s\) \['w'\] not given"):
        eval_output(Good(), u=1.0)


# -- traceable ----------------------------------------------------------------------
class CastLag(Lag):
    """x' = (u - x)/tau with the time constant read as a Python float: deriv does not trace."""

    def deriv(self, t, x, u, p):
        return (u["u"] - x) / float(p["tau"])


class BranchingScale(Scale):
    """y = k u where u > 0, else 0, written with a Python if: output does not trace."""

    def output(self, t, x, u, p):
        if u["u"][0] > 0:
            return {"y": p["k"] * u["u"]}
        return {"y": np.zeros(1)}


class TwoFaced(Scale):
    """y = k u on numbers but 2 k u on the tracer's values: its trace disagrees with its numpy method."""

    def output(self, t, x, u, p):
        k = p["k"] * 2.0 if u["u"].dtype == object else p["k"]
        return {"y": k * u["u"]}


def traceable_broken(match, block, **kwargs):
    with pytest.raises(BlockCheckError, match=match) as info:
        check_block(block, rules=("traceable",), **kwargs)
    assert info.value.rule == "traceable"
    with pytest.raises(BlockCheckError, match=match):
        check_traceable(block, **kwargs)
    return str(info.value)


def test_traceable_blocks_pass():
    for block in (Good(), Lag(), Scale(3.0, width=2), Mixed()):
        check_traceable(block, n_points=5)


def test_a_hook_that_does_not_trace_is_named_with_its_line():
    msg = traceable_broken(r"rule 'traceable' broken: 1 hook\(s\) do not trace", CastLag(tau=0.5))
    assert "deriv" in msg and "CastLag" in msg
    assert 'test_testing.py:' in msg and 'float(p["tau"])' in msg      # the line where tracing stopped
    msg = traceable_broken("do not trace", BranchingScale(2.0))
    assert "output" in msg and 'if u["u"][0] > 0:' in msg and "np.where" in msg


def test_a_trace_that_disagrees_with_the_numpy_method_is_caught():
    msg = traceable_broken(r"output\(\) port 'y' gives \[.*\] but its traced graph gives", TwoFaced(1.5),
                           u={"u": 1.0})
    assert "bit for bit" in msg
