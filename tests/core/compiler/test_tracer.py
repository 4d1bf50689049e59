"""The tracer: block methods traced into graphs, what does not trace, the cache, the structure key."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from trace_cases import check_outputs, evaluated, leaf_values

from blockflow import Block
from blockflow.compiler import tracer
from blockflow.compiler.graph import evaluate, leaves
from blockflow.compiler.tracer import (
    BlockTrace,
    Traced,
    TraceError,
    structure_key,
    trace_block,
    traced_inputs,
)

RNG = np.random.default_rng(20)


# -- blocks written for the tests ---------------------------------------------------------------------------
class Gain(Block):
    """y = k u."""

    def __init__(self, k=2.0, width=3):
        super().__init__()
        self.add_input("u", width)
        self.add_output("y", width)
        self.add_param("k", k)

    def output(self, t, x, u, p):
        return {"y": p["k"] * u["u"]}


class Saturation(Block):
    """y = clip(u, lo, hi) twice over: with np.where and with np.clip."""

    def __init__(self, lo=-0.5, hi=0.75):
        super().__init__()
        self.add_input("u", 4)
        self.add_output("y", 4)
        self.add_output("z", 4)
        self.add_param("lo", lo)
        self.add_param("hi", hi)

    def output(self, t, x, u, p):
        v = u["u"]
        y = np.where(v > p["hi"], p["hi"], np.where(v < p["lo"], p["lo"], v))
        return {"y": y, "z": np.clip(v, p["lo"], p["hi"])}


class StateSpace(Block):
    """x' = A x + B u, y = C x + D u."""

    def __init__(self, n=3, m=2, q=2):
        super().__init__()
        self.add_input("u", m)
        self.add_output("y", q)
        self.add_state("x", n)
        self.add_param("A", RNG.standard_normal((n, n)))
        self.add_param("B", RNG.standard_normal((n, m)))
        self.add_param("C", RNG.standard_normal((q, n)))
        self.add_param("D", RNG.standard_normal((q, m)))

    def output(self, t, x, u, p):
        return {"y": p["C"] @ x + p["D"] @ u["u"]}

    def deriv(self, t, x, u, p):
        return p["A"] @ x + p["B"] @ u["u"]


class Routing(Block):
    """concatenate, stack, indexing and item assignment on a copy."""

    def __init__(self):
        super().__init__()
        self.add_input("a", 3)
        self.add_input("b", 2)
        self.add_output("y", 6)
        self.add_output("z", 3)
        self.add_output("w", 4)
        self.add_state("x", 2)

    def output(self, t, x, u, p):
        a, b = u["a"], u["b"]
        z = a.copy()
        z[0] = b[1] * 2.0
        z[1:] += x
        w = np.stack([a[:2], b[::-1]], axis=1).reshape(4, *a.shape[1:])
        return {"y": np.concatenate([a[::-1], b, x[:1]]), "z": z, "w": w}

    def deriv(self, t, x, u, p):
        out = np.zeros_like(x)
        out[0] = -x[1]
        out[1] = x[0] + u["a"][2]
        return out


class Reductions(Block):
    """sum, mean, prod, max, min, cumsum, diff, dot, outer, any/all."""

    def __init__(self, n=10):
        super().__init__()
        self.add_input("u", n)
        self.add_output("y", 9)
        self.add_output("c", n)
        self.add_param("w", np.linspace(0.5, 1.5, n))

    def output(self, t, x, u, p):
        v = u["u"]
        parts = [np.sum(v), np.mean(v), np.prod(v[:4]), np.max(v), v.min(), np.dot(p["w"], v),
                 np.sum(np.outer(v[:3], v[:2])), np.where(np.any(v > 1.0), 1.0, 0.0),
                 np.where((v > -3.0).all(), np.sum(np.diff(v)), -1.0)]
        return {"y": np.stack(parts), "c": np.cumsum(v * p["w"])}


#: Unary ufuncs and an input range where each is defined (NaN outside would make the comparison weak).
UNARY = {"negative": (-2, 2), "positive": (-2, 2), "absolute": (-2, 2), "sign": (-2, 2), "sqrt": (0, 4),
         "square": (-2, 2), "cbrt": (-8, 8), "reciprocal": (0.5, 2), "exp": (-3, 3), "exp2": (-3, 3),
         "expm1": (-1, 1), "log": (0.1, 4), "log2": (0.1, 4), "log10": (0.1, 4), "log1p": (-0.5, 3),
         "sin": (-4, 4), "cos": (-4, 4), "tan": (-1.2, 1.2), "arcsin": (-1, 1), "arccos": (-1, 1),
         "arctan": (-4, 4), "sinh": (-3, 3), "cosh": (-3, 3), "tanh": (-3, 3), "arcsinh": (-4, 4),
         "arccosh": (1, 5), "arctanh": (-0.99, 0.99), "deg2rad": (-360, 360), "rad2deg": (-7, 7),
         "floor": (-3, 3), "ceil": (-3, 3), "trunc": (-3, 3), "rint": (-3, 3), "isnan": (-1, 1),
         "isinf": (-1, 1), "isfinite": (-1, 1), "logical_not": (-1, 1)}
BINARY = ("add", "subtract", "multiply", "divide", "power", "floor_divide", "remainder", "fmod", "maximum",
          "minimum", "fmax", "fmin", "arctan2", "hypot", "copysign", "heaviside", "less", "less_equal",
          "greater", "greater_equal", "equal", "not_equal", "logical_and", "logical_or", "logical_xor")


class Math(Block):
    """Every math ufunc of the graph, each on its own input element."""

    def __init__(self):
        super().__init__()
        self.add_input("u", len(UNARY))
        self.add_input("a", len(BINARY))
        self.add_input("b", len(BINARY))
        self.add_output("y", len(UNARY))
        self.add_output("z", len(BINARY))

    def output(self, t, x, u, p):
        y = np.stack([getattr(np, name)(u["u"][i]) for i, name in enumerate(UNARY)])
        z = np.stack([getattr(np, name)(u["a"][i], u["b"][i]) for i, name in enumerate(BINARY)])
        return {"y": np.where(np.isnan(y), 0.0, y), "z": np.where(np.isnan(z), 0.0, z)}


def _math_inputs(rng, batch=()):
    lo, hi = np.array(list(UNARY.values()), dtype=float).T
    shape = (len(UNARY), *batch)
    uu = lo.reshape(-1, *(1,) * len(batch)) + (hi - lo).reshape(-1, *(1,) * len(batch)) * rng.uniform(size=shape)
    a = rng.uniform(-3, 3, (len(BINARY), *batch))
    b = rng.uniform(-3, 3, (len(BINARY), *batch))
    b[BINARY.index("power")] = np.abs(b[BINARY.index("power")])
    a[BINARY.index("power")] = np.abs(a[BINARY.index("power")]) + 0.1
    return {"u": uu, "a": a, "b": b}


# -- traced graphs equal the numpy methods --------------------------------------------------------------
@pytest.mark.parametrize("make", [Gain, Saturation, Routing, Reductions], ids=lambda f: f.__name__)
def test_graph_equals_the_numpy_method_bit_for_bit(make):
    block = make()
    for _ in range(20):
        values, args = leaf_values(block, RNG)
        check_outputs(block, values, args)


@pytest.mark.parametrize("make", [Gain, Saturation, Routing], ids=lambda f: f.__name__)
def test_graph_on_a_batch_equals_the_method_on_a_batch(make):
    block = make()
    values, args = leaf_values(block, RNG, batch=(7,))
    check_outputs(block, values, args, batch=(7,))


def test_every_math_ufunc_traces_bit_for_bit():
    block = Math()
    for batch in ((), (9,)):
        for _ in range(5):
            u = _math_inputs(RNG, batch)
            values = {("u", port, i): v[i] for port, v in u.items() for i in range(v.shape[0])}
            check_outputs(block, values, (0.0, np.zeros((0, *batch)), u, {}), batch)


def test_matmul_is_the_sum_of_products_in_order():
    block = StateSpace()
    trace = trace_block(block)
    values, (t, x, u, p) = leaf_values(block, RNG)
    got = evaluated(trace.deriv, values)
    # the graph's order, written out: a0*b0 + a1*b1 + ..., left to right
    def product(M, v):
        rows = []
        for i in range(M.shape[0]):
            total = M[i, 0] * v[0]
            for j in range(1, M.shape[1]):
                total = total + M[i, j] * v[j]
            rows.append(total)
        return np.array(rows)

    assert np.array_equal(got, product(p["A"], x) + product(p["B"], u["u"]))
    # numpy's float @ goes through BLAS (fused multiply-adds, its own order): equal to rounding
    terms = np.abs(p["A"]) @ np.abs(x) + np.abs(p["B"]) @ np.abs(u["u"])
    assert np.all(np.abs(got - block.deriv(t, x, u, p)) <= 8 * np.finfo(float).eps * terms)


def test_inputs_are_read_only_leaves():
    block = StateSpace(n=2, m=1, q=1)
    t, x, u, p = traced_inputs(block)
    assert isinstance(t, Traced) and t.shape == () and not t.flags.writeable
    assert [n.value for n in x.view(np.ndarray)] == [("x", 0), ("x", 1)]
    assert [n.value for n in u["u"].view(np.ndarray)] == [("u", "u", 0)]
    assert p["A"].shape == (2, 2) and p["A"].view(np.ndarray)[1, 0].value == ("p", "A", 2)
    assert not any(a.flags.writeable for a in (x, u["u"], p["A"]))


def test_parameters_are_symbols_and_constructor_arguments_static():
    trace = trace_block(Gain(k=5.0, width=2))
    assert leaves(trace.outputs["y"]) == {("p", "k", 0), ("u", "u", 0), ("u", "u", 1)}
    assert trace_block(Gain(k=-1.0, width=2)) is trace
    assert trace_block(Gain(width=3)) is not trace


def test_hooks_that_apply_and_inherited_identity():
    class Hybrid(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 1)
            self.add_output("y", 1)
            self.add_state("c", 1)
            self.add_discrete_state("m", 1)
            self.add_noise("c")
            self.add_event("hit", direction=1)
            self.set_sample_time(0.1)
            self.add_param("g", 0.3)

        def output(self, t, x, u, p):
            return {"y": x[:1] * x[1]}

        def deriv(self, t, x, u, p):
            return -x[:1] + u["u"]

        def diffusion(self, t, x, u, p):
            return p["g"] * np.ones(1)

        def guards(self, t, x, u, p):
            return {"hit": x[0] - 1.0}

        def update(self, t, x, u, p):
            return np.concatenate([x[:1], u["u"]])

        def on_restart(self, t, x, u, p):
            return np.stack([x[0], np.where(u["u"][0] > 0, 1.0, -1.0)])

    trace = trace_block(Hybrid())
    assert trace.hooks() == ("output", "deriv", "diffusion", "guards", "update", "on_event", "on_restart")
    assert all(trace.traced(h) for h in trace.hooks()) and not trace.failures
    assert [str(n) for n in trace.on_event["hit"]] == ["x[0]", "x[1]"]        # Block.on_event: x unchanged
    assert str(trace.guards["hit"]) == "subtract(x[0], 1.0)"
    assert evaluate(trace.diffusion, {("p", "g", 0): 0.5}) == [0.5]
    assert [str(n) for n in trace.update] == ["x[0]", "u['u'][0]"]
    assert str(trace.on_restart[1]) == "where(greater(u['u'][0], 0.0), 1.0, -1.0)"
    assert trace_block(Gain()).hooks() == ("output",) and not trace_block(Gain()).traced("deriv")


def test_a_scalar_output_for_a_one_element_port():
    class One(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 2)
            self.add_output("y", 1)

        def output(self, t, x, u, p):
            return {"y": u["u"][0] * u["u"][1]}

    assert str(trace_block(One()).outputs["y"][0]) == "multiply(u['u'][0], u['u'][1])"


def test_lists_numbers_and_plain_arrays_are_returned_as_nodes():
    class Plain(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1)
            self.add_output("z", 2)
            self.add_state("x", 2)

        def output(self, t, x, u, p):
            return {"y": 1.5, "z": np.zeros(2)}

        def deriv(self, t, x, u, p):
            return [x[1], -x[0]]

    trace = trace_block(Plain())
    assert [str(n) for n in trace.outputs["y"] + trace.outputs["z"]] == ["1.5", "0.0", "0.0"]
    assert [str(n) for n in trace.deriv] == ["x[1]", "negative(x[0])"]


def test_a_deriv_of_the_wrong_length_or_none_is_named():
    class Short(Block):
        def __init__(self, give):
            super().__init__()
            self.give = give
            self.add_output("y", 1)
            self.add_state("x", 3)

        def output(self, t, x, u, p):
            return {"y": x[:1]}

        def deriv(self, t, x, u, p):
            return x[:2] if self.give else None

    assert "deriv() returned shape (2,), expected shape (3,)" in trace_block(Short(True)).failures["deriv"].reason
    assert "deriv() returned None; is a return missing?" in trace_block(Short(False)).failures["deriv"].reason


def test_object_arrays_that_lost_the_subclass_still_trace():
    class Loose(Block):
        def __init__(self):
            super().__init__()
            self.add_input("u", 2)
            self.add_output("y", 2)

        def output(self, t, x, u, p):
            v = np.asarray(u["u"])                   # a plain object array of nodes
            return {"y": np.sin(v) * 2.0 + np.array([v[0], 1.0]) ** 2}

    block = Loose()
    values, args = leaf_values(block, RNG)
    check_outputs(block, values, args)


# -- what does not trace ------------------------------------------------------------------------------
class Bad(Block):
    """One output per non-traceable pattern; ``mode`` picks the pattern (static)."""

    def __init__(self, mode):
        super().__init__()
        self.mode = mode
        self.add_input("u", 2)
        self.add_output("y", 2)
        self.add_state("x", 2)
        self.add_param("k", 1.0)

    def output(self, t, x, u, p):
        v, m = u["u"], self.mode
        if m == "if":
            if v[0] > 0:  # stop
                return {"y": v}
        elif m == "and":
            return {"y": v if (v[0] > 0 and v[1] > 0) else -v}  # stop
        elif m == "float":
            return {"y": v * float(p["k"])}  # stop
        elif m == "int":
            return {"y": v[int(p["k"])] * v}  # stop
        elif m == "math":
            return {"y": math.sin(v[0]) * v}  # stop
        elif m == "cast":
            return {"y": np.asarray(v, dtype=float)}  # stop
        elif m == "zeros":
            y = np.zeros(2)
            y[0] = v[0]  # stop
            return {"y": y}
        elif m == "index":
            return {"y": v[v > 0]}  # stop
        elif m == "write":
            u["u"][0] = 1.0  # stop
        elif m == "iadd":
            x += 1.0  # stop
        elif m == "param":
            p["k"][...] = 0.0  # stop
        elif m == "unknown":
            return {"y": np.sort(v)}  # stop
        elif m == "where1":
            return {"y": np.where(v > 0)}  # stop
        elif m == "raises":
            return {"y": u["w"]}  # stop
        elif m == "width":
            return {"y": np.concatenate([v, v])}
        elif m == "missing":
            return {"z": v}
        return {"y": v}

    def deriv(self, t, x, u, p):
        return -x


def _marked_line(mode: str) -> int:
    lines, start = inspect.getsourcelines(Bad.output)
    hit = next(i for i, line in enumerate(lines) if f'm == "{mode}"' in line)
    return start + next(i for i in range(hit, len(lines)) if "# stop" in lines[i])


REASONS = {"if": "Python bool", "and": "Python bool", "float": "to a float", "int": "int or uses it as an index",
           "math": "to a float", "cast": "drop dtype=float", "zeros": "float array such as np.zeros",
           "index": "traced mask", "write": "writes into its input u['u']", "iadd": "writes into its input x",
           "param": "writes into its input p['k']", "unknown": "np.sort", "where1": "one argument",
           "raises": "raised KeyError: 'w'"}


@pytest.mark.parametrize("mode", list(REASONS))
def test_what_does_not_trace_names_block_method_line_and_reason(mode):
    trace = trace_block(Bad(mode))
    assert trace.traced("deriv") and not trace.traced("output") and trace.outputs is None
    err = trace.failures["output"]
    assert isinstance(err, TraceError)
    assert (err.block, err.method) == ("Bad", "output")
    file, lineno, text = err.line.split(":", 2)
    assert file.endswith("test_tracer.py") and int(lineno) == _marked_line(mode)
    assert text.strip().endswith("# stop")
    assert REASONS[mode] in err.reason
    assert str(err).startswith(f"block Bad: output does not trace: {file}:{lineno}: ")
    assert REASONS[mode] in str(err)


@pytest.mark.parametrize("mode, reason", [("width", "returned shape (4,), expected shape (2,)"),
                                          ("missing", "did not return port(s) ['y']")])
def test_wrong_outputs_are_trace_errors_at_the_method(mode, reason):
    err = trace_block(Bad(mode)).failures["output"]
    assert reason in err.reason
    assert err.line.split(":")[1] == str(inspect.getsourcelines(Bad.output)[1])      # the def line


def test_a_failure_names_the_path_when_given():
    block = Bad("if")
    shared = trace_block(block)
    named = trace_block(block, path="loop.sat")
    err = named.failures["output"]
    assert err.block == "loop.sat" and str(err).startswith("block 'loop.sat' (Bad): output does not trace: ")
    assert named.outputs is shared.outputs and shared.failures["output"].block == "Bad"


def test_events_and_other_hooks_fail_on_their_own():
    class Events(Block):
        def __init__(self):
            super().__init__()
            self.add_output("y", 1)
            self.add_discrete_state("m", 1)
            self.add_event("a")
            self.add_event("b")

        def output(self, t, x, u, p):
            return {"y": x}

        def guards(self, t, x, u, p):
            return {"a": x[0], "c": x[0]}

        def on_event(self, t, x, u, p, name):
            return x + 1.0 if name == "a" else float(x[0])

    trace = trace_block(Events())
    assert trace.traced("output") and trace.on_event is None and trace.guards is None
    assert "expected a dict with exactly its events ['a', 'b']" in trace.failures["guards"].reason
    assert trace.failures["on_event"].method == "on_event (event 'b')"


# -- the cache and the key ---------------------------------------------------------------------------------
def test_same_structure_same_trace_other_config_other_trace():
    a, b = Saturation(-1.0, 1.0), Saturation(-0.2, 0.3)
    assert structure_key(a) == structure_key(b) and hash(structure_key(a)) == hash(structure_key(b))
    assert trace_block(a) is trace_block(b)
    assert isinstance(trace_block(a), BlockTrace) and trace_block(a).key == structure_key(a)
    assert trace_block(Bad("if")) is not trace_block(Bad("float"))       # a static attribute differs
    c, d = Saturation(), Saturation()
    c.table, d.table = np.array([1.0, -1.0, 3.0]), np.array([1.0, -1.0, 4.0])
    assert structure_key(c) != structure_key(d)


def test_structure_key_reads_structure_not_values():
    def key(**changes):
        block = StateSpace()
        for name, value in changes.items():
            setattr(block, name, value)
        return structure_key(block)

    base = structure_key(StateSpace())
    assert key() == base                                            # the parameters' values differ (random)
    assert structure_key(StateSpace(n=4)) != base and structure_key(StateSpace(m=1)) != base
    assert key(gain=2.0) != base and key(gain=2.0) == key(gain=2.0)
    assert key(gain=0.0) != key(gain=-0.0)                          # a static -0.0 traces differently
    assert key(f=np.sin) == key(f=np.sin) and key(f=np.sin) != key(f=np.cos)
    assert key(table=[1, (2.0, "a")]) == key(table=[1, (2.0, "a")]) != key(table=[1, (2.5, "a")])
    assert key(grid=np.arange(3.0)) == key(grid=np.arange(3.0)) != key(grid=np.arange(3))
    thing = object()
    assert key(obj=thing) == key(obj=thing) != key(obj=object())
    lag = Gain()
    lag.add_state("x", 1, initial=3.0)
    other = Gain()
    other.add_state("x", 1, initial=-1.0)
    assert structure_key(lag) == structure_key(other)               # initial states are values


def test_the_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(tracer, "CACHE_SIZE", 3)
    tracer.clear_cache()
    first = trace_block(Gain(width=1))
    for w in range(2, 6):
        trace_block(Gain(width=w))
    assert len(tracer._cache) == 3
    assert trace_block(Gain(width=1)) is not first
    tracer.clear_cache()
