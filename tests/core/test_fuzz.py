"""Property-based tests: random diagrams either compile and simulate, or raise
the right BlockflowError subclass, naming the ports; never another exception.

Diagrams are drawn as specs (blocks with random widths, random wiring that
makes chains, trees and feedback loops with and without a stateful block,
optionally a subsystem); the expected outcome is worked out independently
of blockflow from the spec itself (unwired ports, a cycle of feedthrough
ports), and a compiled diagram's right-hand side is checked against a plain
evaluation of the spec.
"""

import os
import re

import numpy as np
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from toy_blocks import Add, Const, Lag, Mixed, Scale

from blockflow import (
    AlgebraicLoopError,
    Block,
    BlockflowError,
    Diagram,
    DuplicateNameError,
    UnconnectedInputError,
    WidthMismatchError,
    WiringError,
    compile,
    simulate,
)

# Bounded for the suite (about a second each); BLOCKFLOW_FUZZ_EXAMPLES=5000 for a long hunt.
SETTINGS = settings(max_examples=int(os.environ.get("BLOCKFLOW_FUZZ_EXAMPLES", "60")), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


class Stack(Block):
    """y = [u0; u1]."""

    def __init__(self, w0, w1):
        super().__init__()
        self.add_input("u0", w0)
        self.add_input("u1", w1)
        self.add_output("y", w0 + w1)

    def output(self, t, x, u, p):
        return {"y": np.concatenate([u["u0"], u["u1"]], axis=0)}


class Split(Block):
    """y0 = u[:w0], y1 = u[w0:]."""

    def __init__(self, w0, w1):
        super().__init__()
        self.w0 = w0
        self.add_input("u", w0 + w1)
        self.add_output("y0", w0)
        self.add_output("y1", w1)

    def output(self, t, x, u, p):
        return {"y0": u["u"][: self.w0], "y1": u["u"][self.w0:]}


def block_specs(widths):
    """One block: its kind, widths (from the diagram's few widths) and parameter."""
    return st.one_of(
        st.tuples(st.just("const"), widths, st.floats(-2, 2)),
        st.tuples(st.just("lag"), widths, st.floats(0.2, 2.0)),
        st.tuples(st.just("scale"), widths, st.floats(-1.5, 1.5)),
        st.tuples(st.just("add"), widths),
        st.tuples(st.just("mixed")),
        st.tuples(st.just("stack"), widths, widths),
        st.tuples(st.just("split"), widths, st.integers(1, 2)),
    )


def make(spec) -> Block:
    kind = spec[0]
    if kind == "const":
        return Const(spec[2] + np.arange(spec[1]))
    if kind == "lag":
        return Lag(tau=spec[2], width=spec[1], initial=0.1)
    if kind == "scale":
        return Scale(spec[2], width=spec[1])
    if kind == "add":
        return Add(spec[1])
    if kind == "mixed":
        return Mixed()
    if kind == "stack":
        return Stack(spec[1], spec[2])
    w, a = spec[1], min(spec[2], spec[1] - 1)      # split an input of a width the diagram uses
    return Split(a, w - a) if w > 1 else Scale(1.0, width=1)


@st.composite
def diagrams(draw, max_blocks=7):
    """(blocks, wires, group, unfed): wires map (i, input) -> (j, output); group is a
    contiguous range of blocks put into subsystem 'sub' (or None)."""
    palette = draw(st.lists(st.integers(1, 3), min_size=1, max_size=2, unique=True))
    specs = draw(st.lists(block_specs(st.sampled_from(palette)), min_size=1, max_size=max_blocks))
    blocks = [make(s) for s in specs]
    wires = {}
    for i, b in enumerate(blocks):
        for port, ip in b.inputs.items():
            cands = [(j, o) for j, bj in enumerate(blocks) for o, op in bj.outputs.items() if op.width == ip.width]
            # From an earlier block or a state-only output (no loop can close), or, one time
            # in four, from anywhere (feedback, perhaps an algebraic loop); 1 in 30 left unwired.
            safe = [(j, o) for j, o in cands if j < i or not blocks[j].outputs[o].depends_on]
            if cands and draw(st.sampled_from([True] * 29 + [False])):
                pool = safe if safe and draw(st.sampled_from([True, True, True, False])) else cands
                wires[(i, port)] = draw(st.sampled_from(pool))
    group = None
    if len(blocks) >= 2 and draw(st.booleans()):
        a = draw(st.integers(0, len(blocks) - 1))
        group = range(a, draw(st.integers(a + 1, len(blocks))))
    unfed = {(i, p) for i, b in enumerate(blocks) for p in b.inputs
             if (i, p) not in wires and group is not None and i in group and draw(st.booleans())}
    return blocks, wires, group, unfed


def name(i, group):
    return f"sub.b{i}" if group is not None and i in group else f"b{i}"


def build(blocks, wires, group, unfed) -> tuple[Diagram, dict]:
    """The diagram of a spec; also the exposed inputs left unfed (leaf port -> exposed name).

    The subsystem is finished before it is added: adding a diagram adds a copy."""
    top, sub = Diagram(), Diagram()

    def inside(i):
        return group is not None and i in group

    for i, b in enumerate(blocks):
        if inside(i):
            sub.add(f"b{i}", b)
    exposed_out, through, top_wires = {}, {}, []
    for k, ((i, p), (j, o)) in enumerate(sorted(wires.items())):
        if inside(i) and inside(j):
            sub.connect(f"b{j}.{o}", f"b{i}.{p}")
            continue
        src = f"b{j}.{o}"
        if inside(j):
            if (j, o) not in exposed_out:
                exposed_out[(j, o)] = f"o{j}_{o}"
                sub.expose_output(exposed_out[(j, o)], f"b{j}.{o}")
            src = f"sub.{exposed_out[(j, o)]}"
        dst = f"b{i}.{p}"
        if inside(i):
            sub.expose_input(f"i{k}", dst)
            dst = f"sub.i{k}"
        top_wires.append((src, dst))
    for i, p in sorted(unfed):
        sub.expose_input(f"n{i}_{p}", f"b{i}.{p}")
        through[(i, p)] = f"sub.n{i}_{p}"
    for i, b in enumerate(blocks):
        if not inside(i):
            top.add(f"b{i}", b)
        elif i == group.start:
            top.add("sub", sub)
    for src, dst in top_wires:
        top.connect(src, dst)
    return top, through


def port_graph(blocks, wires, group):
    """Feedthrough port graph from the spec, with flat names (independent of blockflow)."""
    edges = set()
    for (i, p), (j, o) in wires.items():
        edges.add((f"{name(j, group)}.{o}", f"{name(i, group)}.{p}"))
    for i, b in enumerate(blocks):
        for o, op in b.outputs.items():
            edges.update((f"{name(i, group)}.{d}", f"{name(i, group)}.{o}") for d in op.depends_on)
    return edges


def has_cycle(edges) -> bool:
    succ = {}
    for a, b in edges:
        succ.setdefault(a, []).append(b)
    state = {}

    def visit(n):
        state[n] = 1
        for m in succ.get(n, []):
            if state.get(m) == 1 or (m not in state and visit(m)):
                return True
        state[n] = 2
        return False

    return any(n not in state and visit(n) for n in list(succ))


def _state_edges(blocks, group):
    """Edges through the blocks' states (input -> every output): loops that a state breaks."""
    return {(f"{name(i, group)}.{p}", f"{name(i, group)}.{o}")
            for i, b in enumerate(blocks) if b.n_states for p in b.inputs for o in b.outputs}


def reference_rhs(blocks, wires, x):
    """dx/dt by evaluating the spec directly: outputs when their inputs are known."""
    offsets = np.cumsum([0] + [b.n_states for b in blocks])
    sig = {}
    for _ in range(sum(len(b.outputs) for b in blocks) + 1):
        for i, b in enumerate(blocks):
            xi = x[offsets[i]:offsets[i + 1]]
            for o, op in b.outputs.items():
                if (i, o) in sig or not all(wires[(i, d)] in sig for d in op.depends_on):
                    continue
                u = {d: sig[wires[(i, d)]] for d in op.depends_on}
                sig[(i, o)] = np.asarray(b.output(0.0, xi, {**{k: np.full(w.width, np.nan) for k, w in b.inputs.items()}, **u},
                                                  b.param_values())[o], dtype=float)
    dx = []
    for i, b in enumerate(blocks):
        if b.n_states:
            u = {p: sig[wires[(i, p)]] for p in b.inputs}
            dx.append(b.deriv(0.0, x[offsets[i]:offsets[i + 1]], u, b.param_values()))
    return np.concatenate(dx) if dx else np.zeros(0)


@SETTINGS
@given(diagrams())
def test_random_diagrams_compile_and_run_or_raise_the_right_error(spec):
    blocks, wires, group, unfed = spec
    d, through = build(blocks, wires, group, unfed)
    unwired = [(i, p) for i, b in enumerate(blocks) for p in b.inputs if (i, p) not in wires]
    edges = port_graph(blocks, wires, group)
    try:
        system = compile(d)
    except UnconnectedInputError as exc:
        event("unconnected input")
        assert unwired, f"unexpected {exc}"
        msg = str(exc)
        for i, p in unwired:
            assert f"'{name(i, group)}.{p}'" in msg
            if (i, p) in through:
                assert f"(through subsystem input '{through[(i, p)]}')" in msg
        return
    except AlgebraicLoopError as exc:
        event("algebraic loop")
        assert not unwired and has_cycle(edges), f"unexpected {exc}"
        chain = re.findall(r"'([\w.]+)'", str(exc).split(";")[0])
        assert chain[0] == chain[-1] and len(chain) >= 3
        for a, b in zip(chain, chain[1:], strict=False):
            assert (a, b) in edges, f"{a} -> {b} is not a feedthrough edge"
        return
    assert not unwired and not has_cycle(edges)
    event("compiled" + (" with a subsystem" if group is not None else "")
          + (", a loop through a state" if has_cycle({e for e in edges} | _state_edges(blocks, group)) else ""))
    n = sum(b.n_states for b in blocks)
    assert system.n_states == n
    for i, b in enumerate(blocks):
        for label in b.state_labels:
            assert f"{name(i, group)}.{label}" in system.state_labels
    x = np.random.default_rng(len(blocks)).normal(size=n)
    np.testing.assert_allclose(system.rhs(0.0, x), reference_rhs(blocks, wires, x), rtol=1e-12, atol=1e-12)
    res = simulate(system, (0.0, 1.0), t_eval=np.linspace(0, 1, 5))
    assert res.status in ("success", "diverged")
    for i, b in enumerate(blocks):
        for o, op in b.outputs.items():
            assert res.signal(f"{name(i, group)}.{o}").shape == (op.width, res.t.size)


@SETTINGS
@given(diagrams(max_blocks=5), st.data())
def test_wiring_mistakes_get_the_right_error_naming_the_port(spec, data):
    blocks, wires, _, _ = spec
    d, _ = build(blocks, wires, None, set())
    before = d.wires
    outs = [(f"b{j}.{o}", op.width) for j, b in enumerate(blocks) for o, op in b.outputs.items()]
    ins = [(f"b{i}.{p}", ip.width) for i, b in enumerate(blocks) for p, ip in b.inputs.items()]
    wired = {f"b{i}.{p}": f"b{j}.{o}" for (i, p), (j, o) in wires.items()}
    mistake = data.draw(st.sampled_from(["width", "port", "block", "twice", "direction", "malformed",
                                         "duplicate", "replace"]))
    if mistake == "width":
        pairs = [(s, ws, t, wt) for s, ws in outs for t, wt in ins if ws != wt and t not in wired]
        assume(pairs)
        s, ws, t, wt = data.draw(st.sampled_from(pairs))
        err, match = WidthMismatchError, f"'{s}' (width {ws}) -> '{t}' (width {wt})"
        op = (d.connect, (s, t))
    elif mistake == "port":
        assume(ins)
        t, _ = data.draw(st.sampled_from(ins))
        b = data.draw(st.sampled_from(sorted({s.split(".")[0] for s, _ in outs})))
        err, match = WiringError, f"{b!r} has no output 'nope'; its outputs are"
        op = (d.connect, (f"{b}.nope", t))
    elif mistake == "block":
        assume(ins)
        t, _ = data.draw(st.sampled_from(ins))
        err, match = WiringError, "no block 'ghost' in this diagram"
        op = (d.connect, ("ghost.y", t))
    elif mistake == "twice":
        pairs = [(s, t) for t, src in wired.items() for s, ws in outs if ws == dict(ins)[t]]
        assume(pairs)
        s, t = data.draw(st.sampled_from(pairs))
        err, match = WiringError, f"input '{t}' is already wired from '{wired[t]}'"
        op = (d.connect, (s, t))
    elif mistake == "direction":
        assume(ins)
        t, _ = data.draw(st.sampled_from(ins))
        s, _ = data.draw(st.sampled_from(outs))
        err, match = WiringError, f"has no output '{t.split('.')[1]}'.*is an input; wires go from an output to an input"
        op = (d.connect, (t, s))
    elif mistake == "malformed":
        t, _ = data.draw(st.sampled_from(ins)) if ins else ("b0.u", 1)
        err, match = WiringError, "is not a port reference; expected 'block.port'"
        op = (d.connect, (outs[0][0].replace(".", ""), t))
    elif mistake == "duplicate":
        i = data.draw(st.integers(0, len(blocks) - 1))
        err, match = DuplicateNameError, f"a block named 'b{i}' already exists"
        op = (d.add, (f"b{i}", Scale()))
    else:
        used = sorted({t for t in wired} | {s for s in wired.values()})
        assume(used)
        ref = data.draw(st.sampled_from(used))
        b, port = ref.split(".")
        old = d.blocks[b]
        width = (old.inputs.get(port) or old.outputs.get(port)).width
        err, match = WidthMismatchError, f"replace: width mismatch at '{ref}': wired with width {width}"
        op = (d.replace, (b, _Wide(old, port, width + 1)))
    try:
        op[0](*op[1])
    except BlockflowError as exc:
        assert isinstance(exc, err), f"{type(exc).__name__}: {exc}"
        assert re.search(match if mistake == "direction" else re.escape(match), str(exc)), str(exc)
    else:
        raise AssertionError(f"{mistake}: no error")
    assert d.wires == before       # a failed call changes nothing


class _Wide(Block):
    """The ports of ``like``, with port ``port`` of width ``width``."""

    def __init__(self, like, port, width):
        super().__init__()
        for p, ip in like.inputs.items():
            self.add_input(p, width if p == port else ip.width)
        for p, op in like.outputs.items():
            self.add_output(p, width if p == port else op.width)

    def output(self, t, x, u, p):
        return {name: np.zeros(port.width) for name, port in self.outputs.items()}
