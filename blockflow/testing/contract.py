"""The block contract checks behind :func:`blockflow.testing.check_block`.

Each rule (see :func:`blockflow.testing.check_block`) is one method of :class:`_Checker`; a
broken rule raises :class:`BlockCheckError`, an ``AssertionError`` (pytest
reports it as a test failure) whose message names the rule, what was seen
and how to fix it. Purity runs right after the shape checks: an impure block
would confuse every later comparison.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import BlockEvaluationError, BlockflowError
from ..model import forms
from ..model.block import Block
from ..model.forms import FormError
from ..model.shapes import conform

RULES = ("declarations", "shapes", "depends_on", "batch", "purity", "diffusion", "linear_form", "scalar_form")


class BlockCheckError(BlockflowError, AssertionError):
    """A block broke a rule of the block contract (see :func:`check_block`).

    Parameters
    ----------
    rule : str
        The broken rule, kept as the attribute of the same name.
    block : str
        The block's class name, kept as the attribute of the same name.
    message : str
        What is wrong and how to fix it; the error's text is
        ``"check_block(<block>): rule '<rule>' broken: <message>"``.

    Attributes
    ----------
    rule : str
        One of :data:`RULES`.
    block : str
        The block's class name.
    """

    def __init__(self, rule: str, block: str, message: str) -> None:
        super().__init__(f"check_block({block}): rule '{rule}' broken: {message}")
        self.rule = rule
        self.block = block


def _fmt(value) -> str:
    text = np.array2string(np.asarray(value, dtype=float), precision=4, threshold=8, max_line_width=10**6)
    return text.replace("\n", "")


def _snapshot(value, depth: int = 0):
    """A comparable picture of an attribute value (arrays by content,
    callables and deep objects by identity)."""
    if isinstance(value, np.ndarray):
        return ("array", value.shape, value.dtype.str, value.tobytes())
    if isinstance(value, np.generic):
        return ("scalar", value.item())
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return value
    if isinstance(value, Mapping):
        return ("dict", tuple((repr(k), _snapshot(v, depth + 1)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, tuple(_snapshot(v, depth + 1) for v in value))
    if isinstance(value, (set, frozenset)):
        return ("set", tuple(sorted(repr(v) for v in value)))
    if callable(value) or isinstance(value, type) or depth >= 3 or not hasattr(value, "__dict__"):
        return ("ref", id(value))
    return ("obj", id(value), _snapshot(vars(value), depth + 1))


def _same(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def _overrides(cls: type, method: str) -> bool:
    return getattr(cls, method, None) is not getattr(Block, method, None)


class _Checker:
    """Runs the rules on one block; see the module docstring."""

    def __init__(self, block: Block, t, x, u, params, n_points: int, batch: int, seed: int,
                 rtol: float, atol: float) -> None:
        self.block = block
        self.name = type(block).__name__
        self.rng = np.random.default_rng(seed)
        self.rtol, self.atol = rtol, atol
        self.batch = batch
        self.base = (t, x, dict(u or {}), dict(params or {}))
        self.n_points = n_points

    def fail(self, rule: str, message: str):
        raise BlockCheckError(rule, self.name, message)

    # -- rule: declarations ----------------------------------------------------------
    def declarations(self) -> None:
        b, rule = self.block, "declarations"
        if not isinstance(b, Block):
            self.fail(rule, f"got a {type(b).__name__}, expected a blockflow Block")
        if "_inputs" not in b.__dict__:
            self.fail(rule, "the block was not initialised; its __init__ must call super().__init__() first")
        ports = [*b.inputs.items(), *b.outputs.items()]
        for key, port in ports:
            if key != port.name or not isinstance(port.width, int) or port.width < 1:
                self.fail(rule, f"port {key!r} is declared as {port!r}; declare ports with add_input/add_output "
                          "(positive integer widths), never by editing the tables")
        for out in b.outputs.values():
            unknown = [d for d in out.depends_on if d not in b.inputs]
            if unknown:
                self.fail(rule, f"output {out.name!r} depends_on {unknown}, which are not inputs "
                          f"{list(b.inputs)}; declare inputs before the outputs that read them")
        offset = 0
        for state in b.states.values():
            if state.offset != offset or state.initial.shape != (state.size,):
                self.fail(rule, f"state {state.name!r} has offset {state.offset} and initial shape "
                          f"{state.initial.shape}, expected offset {offset} and shape ({state.size},); "
                          "declare states with add_state")
            offset += state.size
        if offset != b.n_states or b.x0.shape != (b.n_states,) or len(b.state_labels) != b.n_states:
            self.fail(rule, f"n_states is {b.n_states} but the states declared add up to {offset}")
        if not np.all(np.isfinite(b.x0)):
            self.fail(rule, f"initial state x0 = {_fmt(b.x0)} is not finite")
        for name in b.params:
            default = b.param_values()[name]
            try:
                b.check_param_value(name, default)
            except BlockflowError as exc:
                self.fail(rule, f"parameter {name!r}: its default does not pass its own check: {exc}")
        cls = type(b)
        if b.outputs and not _overrides(cls, "output"):
            self.fail(rule, f"declares outputs {list(b.outputs)} but does not implement output(t, x, u, p)")
        if b.n_states and not _overrides(cls, "deriv"):
            self.fail(rule, f"declares states {list(b.states)} but does not implement deriv(t, x, u, p)")
        if not isinstance(b.describe(), str):
            self.fail(rule, f"describe() returned {type(b.describe()).__name__}, expected a str")

    # -- points ---------------------------------------------------------------------
    def points(self) -> list[tuple[Any, np.ndarray, dict[str, np.ndarray]]]:
        """The base point and ``n_points`` random ones around it: (t, x, u)."""
        b = self.block
        t0, x0, u0, _ = self.base
        t0 = float(t0)
        xb = b.x0 if x0 is None else np.asarray(x0, dtype=float).reshape(b.n_states)
        ub = {n: np.broadcast_to(np.asarray(u0.get(n, 0.0), dtype=float), (p.width,)).copy()
              for n, p in b.inputs.items()}
        unknown = sorted(set(u0) - set(b.inputs))
        if unknown:
            raise BlockflowError(f"check_block: {self.name} has no input(s) {unknown}; inputs are {list(b.inputs)}")
        pts = [(t0, xb.copy(), ub)]
        for _ in range(self.n_points):
            pts.append((t0 + float(self.rng.uniform(0.0, 5.0)), xb + self.rng.normal(size=xb.shape),
                        {n: v + self.rng.normal(size=v.shape) for n, v in ub.items()}))
        return pts

    def params(self) -> dict[str, np.ndarray]:
        b = self.block
        p = b.param_values()
        for name, value in self.base[3].items():
            if name not in p:
                raise BlockflowError(f"check_block: {self.name} has no parameter {name!r}; parameters are {list(p)}")
            p[name] = b.check_param_value(name, value)
        return p

    @property
    def read(self) -> set[str]:
        """Inputs the engine passes to output(): those some output depends on."""
        return {d for out in self.block.outputs.values() for d in out.depends_on}

    # -- calling the block ----------------------------------------------------------
    def call(self, rule: str, method: str, t, x, u, p, batch: tuple[int, ...] = (), label: str = ""):
        """Call ``method`` and shape its result; any error is reported under ``rule``."""
        b = self.block
        try:
            with np.errstate(all="ignore"):
                value = getattr(b, method)(t, x, u, p)
        except KeyError as exc:
            key = exc.args[0] if exc.args else None
            if method == "output" and key in b.inputs and key not in u:
                self.fail("depends_on", f"output() read input {key!r}, which no output lists in depends_on "
                          f"(declared: {self._deps()}); the engine passes output() only the declared inputs. "
                          f"Fix: add {key!r} to depends_on of the outputs that read it")
            self._raised(rule, method, exc, t, x, u, batch, label)
        except Exception as exc:
            self._raised(rule, method, exc, t, x, u, batch, label)
        what = f"{method}()" + (f" with batch {batch}" if batch else "")
        if method == "output":
            if not isinstance(value, Mapping):
                self.fail(rule, f"{what} returned a {type(value).__name__}, expected a dict {{port: array}}")
            missing = [n for n in b.outputs if n not in value]
            extra = [n for n in value if n not in b.outputs]
            if missing or extra:
                self.fail(rule, f"{what} returned ports {list(value)}, expected exactly {list(b.outputs)}"
                          + (f"; missing {missing}" if missing else "") + (f"; undeclared {extra}" if extra else ""))
            return {n: self.shaped(rule, what + f" port {n!r}", value[n], port.width, batch)
                    for n, port in b.outputs.items()}
        size = b.n_states if method == "deriv" else self.n_noise
        return self.shaped(rule, what, value, size, batch)

    def shaped(self, rule, what, value, width, batch) -> np.ndarray:
        try:
            return np.array(conform(value, width, batch, what))
        except BlockEvaluationError as exc:
            self.fail(rule, f"{exc}. Fix: return one value per element, shape (width,) for one sample and "
                      "(width, B) when the arguments carry the batch axis")

    def _raised(self, rule, method, exc, t, x, u, batch, label=""):
        where = f"t={_fmt(t)}, x={_fmt(x)}" + "".join(f", u[{k!r}]={_fmt(v)}" for k, v in u.items())
        hint = ""
        if batch:
            hint = (f" with batch arguments (x {np.shape(x)}, t {np.shape(t)}{', ' + label if label else ''}). Fix: block math must broadcast "
                    "over a trailing batch axis: no float() casts, no Python if on values (use np.where), "
                    "index x[i] rather than x[i, 0], reduce with axis=0")
            rule = "batch"
        self.fail(rule, f"{method}() raised {type(exc).__name__}: {exc} at {where}{hint}")

    def _deps(self) -> str:
        return ", ".join(f"{n}: {out.depends_on}" for n, out in self.block.outputs.items())

    def u_read(self, u):
        return {n: v for n, v in u.items() if n in self.read}

    @property
    def n_noise(self) -> int:
        b = self.block
        return int(getattr(b, "n_noise", sum(b.states[s].size for s in getattr(b, "noise_states", ()))))

    @property
    def noisy(self) -> bool:
        return bool(getattr(self.block, "noise_states", ()))

    def methods(self) -> list[str]:
        b = self.block
        return ["output"] + (["deriv"] if b.n_states else []) + (["diffusion"] if self.noisy else [])

    def args(self, method, u):
        return self.u_read(u) if method == "output" else u

    # -- rule: shapes ----------------------------------------------------------------
    def shapes(self, pts, p) -> None:
        for t, x, u in pts:
            for method in self.methods():
                self.call("shapes", method, t, x, self.args(method, u), p)

    # -- rule: depends_on ------------------------------------------------------------
    def depends_on(self, pts, p, exact: bool = False) -> None:
        b = self.block
        for t, x, u in pts:
            base = self.call("depends_on", "output", t, x, self.u_read(u), p)
            for name, port in b.inputs.items():
                free = [o for o, out in b.outputs.items() if name not in out.depends_on]
                if name not in self.read and not exact:
                    continue   # output() never sees it
                # A finite bump, then NaN: the engine's placeholder for an input not computed yet
                # (staged schedules), which must not reach an output that does not declare it. An input
                # some output declares may be refused as NaN (a table lookup raises): that is allowed.
                declared = any(name in out.depends_on for out in b.outputs.values())
                bumps = [u[name] + 1.0 + np.abs(self.rng.normal(size=port.width)), np.full(port.width, np.nan)]
                for bump in bumps:
                    nan = not np.all(np.isfinite(bump))
                    try:
                        y = self.call("depends_on", "output", t, x, self.u_read({**u, name: bump}), p) \
                            if name in self.read else base
                    except BlockCheckError:
                        if nan and declared:
                            continue
                        raise
                    for o in free:
                        if not _same(y[o], base[o]):
                            self.fail("depends_on", f"output {o!r} changed when input {name!r} was perturbed "
                                      f"({_fmt(u[name])} -> {_fmt(bump)}: {_fmt(base[o])} -> {_fmt(y[o])}), "
                                      f"but {name!r} is not in its depends_on={b.outputs[o].depends_on}. Fix: add "
                                      f"{name!r} to depends_on of {o!r}, or do not read it there"
                                      + ("" if np.all(np.isfinite(bump)) else " (the engine passes NaN for an input "
                                         "not computed yet when it evaluates a block's outputs in stages)"))
                    if exact and np.all(np.isfinite(bump)):
                        for o, out in b.outputs.items():
                            if name in out.depends_on and _same(y[o], base[o]):
                                self.fail("depends_on", f"output {o!r} declares depends_on {name!r} but did not "
                                          f"change when {name!r} was perturbed ({_fmt(u[name])} -> {_fmt(bump)})")

    # -- rule: batch -----------------------------------------------------------------
    def batched(self, pts, p) -> None:
        b = self.block
        for B in sorted({1, self.batch}):
            cols = [pts[k % len(pts)] for k in range(B)]
            X = np.stack([c[1] for c in cols], axis=1) if b.n_states else np.zeros((0, B))
            U = {n: np.stack([c[2][n] for c in cols], axis=1) for n in b.inputs}
            variants = [("t a float", cols[0][0], [cols[0][0]] * B, p, [p] * B),
                        ("t of shape (B,)", np.array([c[0] for c in cols]), [c[0] for c in cols], p, [p] * B)]
            if p:
                sweep = {n: v[..., None] * (1.0 + 0.01 * self.rng.uniform(size=(*v.shape, B)))
                         for n, v in p.items()}
                variants.append(("parameters swept (trailing batch axis)", cols[0][0], [cols[0][0]] * B,
                                 sweep, [{n: v[..., j] for n, v in sweep.items()} for j in range(B)]))
            for label, T, ts, P, ps in variants:
                self.compare_batch(T, X, U, P, ts, ps, f"B = {B} ({label})")

    def compare_batch(self, T, X, U, P, ts, ps, label: str) -> None:
        """Each column of a batched call equals the call on that column alone."""
        B = X.shape[1]
        for method in self.methods():
            res = self.call("batch", method, T, X, self.args(method, U), P, (B,), label)
            for j in range(B):
                single = self.call("batch", method, ts[j], X[:, j].copy(),
                                   self.args(method, {n: v[:, j].copy() for n, v in U.items()}), ps[j])
                for key, col, one in self._pairs(res, single, j):
                    if not np.allclose(col, one, rtol=self.rtol, atol=self.atol, equal_nan=True):
                        self.fail("batch", f"{method}(){key} with {label}: column {j} is {_fmt(col)}, but one "
                                  f"sample alone gives {_fmt(one)}. Fix: treat the last axis as independent "
                                  "samples (elementwise math, matrix products that keep the last axis, "
                                  "reductions over axis=0)")

    @staticmethod
    def _pairs(res, single, j):
        if isinstance(res, dict):
            return [(f" port {n!r}", res[n][:, j], single[n]) for n in res]
        return [("", res[:, j], single)]

    # -- rule: purity ----------------------------------------------------------------
    def purity(self, pts, p) -> None:
        b = self.block
        for t, x, u in pts:
            for method in self.methods():
                before = {k: _snapshot(v) for k, v in vars(b).items()}
                self.read_only(method, t, x, self.args(method, u), p)
                results = []
                for _ in range(2):
                    xa, ua, pa = x.copy(), {n: v.copy() for n, v in self.args(method, u).items()}, dict(p)
                    results.append(self.call("purity", method, t, xa, ua, pa))
                    if not _same(xa, x):
                        self.fail("purity", f"{method}() modified its argument x in place ({_fmt(x)} -> "
                                  f"{_fmt(xa)}). Fix: compute new arrays (x + dx), never x += ... or x[i] = ...")
                    for n, v in ua.items():
                        if not _same(v, u[n]):
                            self.fail("purity", f"{method}() modified its input u[{n!r}] in place ({_fmt(u[n])} -> "
                                      f"{_fmt(v)}). Fix: compute new arrays, never u[{n!r}] += ... or u[{n!r}][i] = ...")
                    if pa.keys() != p.keys() or any(pa[n] is not p[n] for n in p):
                        self.fail("purity", f"{method}() changed its parameter mapping p. Fix: read parameters, "
                                  "never assign into p")
                    self.unchanged(before, f"{method}()")
                first, second = results
                pairs = ([(f" for port {n!r}", first[n], second[n]) for n in first] if isinstance(first, dict)
                         else [("", first, second)])
                for key, a, c in pairs:
                    if not _same(a, c):
                        self.fail("purity", f"two calls of {method}() with the same arguments gave {_fmt(a)} and "
                                  f"{_fmt(c)}{key}. Fix: a block is a pure function of (t, x, u, p): no random "
                                  "numbers (noise is declared with add_noise), no state kept on self")

    def read_only(self, method, t, x, u, p) -> None:
        """Call with read-only arguments: an in-place write raises, whatever the values."""
        def frozen(v):
            v = np.array(v)
            v.setflags(write=False)
            return v

        for name, (xa, ua) in (("x", (frozen(x), dict(u))), ("u", (x.copy(), {n: frozen(v) for n, v in u.items()}))):
            try:
                with np.errstate(all="ignore"):
                    getattr(self.block, method)(t, xa, ua, p)
            except ValueError as exc:
                if "read-only" in str(exc):
                    which = "x" if name == "x" else "an input u[...]"
                    self.fail("purity", f"{method}() wrote into {which} in place ({exc}). Fix: compute new arrays "
                              f"(y = u['u'] + 1, np.where(...)), never +=, [i] = or out= on x, u or p")
            except Exception:
                pass     # reported by the regular calls

    def unchanged(self, before: dict, what: str) -> None:
        after = {k: _snapshot(v) for k, v in vars(self.block).items()}
        for key in [*before, *(k for k in after if k not in before)]:
            if before.get(key, "<unset>") != after.get(key, "<unset>"):
                change = ("set a new attribute" if key not in before else
                          "deleted attribute" if key not in after else "changed attribute")
                self.fail("purity", f"{what} {change} {key!r} of the block. Fix: a block is a description; "
                          "nothing is written to self while a diagram runs: keep changing values in states "
                          "(add_state) and read them from x, and compute caches in __init__")

    # -- rule: diffusion -------------------------------------------------------------
    def diffusion(self, pts, p) -> None:
        b = self.block
        if not self.noisy or not getattr(b, "noise_additive", False):
            return
        for t, x, u in pts:
            g = self.call("diffusion", "diffusion", t, x, u, p)
            for k, (_, x2, u2) in enumerate(pts):
                g2 = self.call("diffusion", "diffusion", t, x2, u2, p)
                if not _same(g, g2):
                    self.fail("diffusion", f"noise is declared additive, but diffusion() changed with x or u "
                              f"({_fmt(g)} at point 0, {_fmt(g2)} at point {k}). Fix: declare "
                              "add_noise(state, additive=False), or make the intensity depend on t and p only")

    # -- rule: linear_form ----------------------------------------------------------
    def linear_form(self, pts, p) -> None:
        """A block's optional ``linear_form(p)`` gives exactly the numbers of output and deriv."""
        b = self.block
        method = getattr(b, "linear_form", None)
        try:
            form = method(p) if callable(method) else None
        except Exception as exc:
            self.fail("linear_form", f"linear_form(p) raised {type(exc).__name__}: {exc}")
        if form is None:
            return

        n = b.n_states
        for o, k in form.D or {}:
            if o not in b.outputs or k not in b.outputs[o].depends_on:
                self.fail("linear_form", f"linear_form(): D[({o!r}, {k!r})] is given, but {o!r} does not list {k!r} "
                          "in depends_on (or there is no such port)")
        try:
            forms.linear_parts(b, form)
        except FormError as exc:
            self.fail("linear_form", str(exc))
        except (ValueError, KeyError, TypeError) as exc:
            self.fail("linear_form", f"linear_form(): a matrix does not fit the ports ({type(exc).__name__}: {exc})")
        for t, x, u in pts:
            y = self.call("linear_form", "output", t, x, self.u_read(u), p)
            want_y, want_dx = forms.linear_values(b, form, x, u)
            for o in b.outputs:
                want = want_y[o]
                if not np.allclose(y[o], want, rtol=1e-12, atol=1e-12 * (1 + np.abs(want).max())):
                    self.fail("linear_form", f"output {o!r} is {_fmt(y[o])} but linear_form() gives {_fmt(want)}; "
                              "the matrices must be exactly those of output()")
            if n:
                dx = self.call("linear_form", "deriv", t, x, u, p)
                want = want_dx if want_dx is not None else np.zeros(np.shape(x))
                if not np.allclose(dx, want, rtol=1e-12, atol=1e-12 * (1 + np.abs(want).max())):
                    self.fail("linear_form", f"deriv() is {_fmt(dx)} but linear_form() gives {_fmt(want)}; "
                              "the matrices must be exactly those of deriv()")

    # -- rule: scalar_form ----------------------------------------------------------
    def scalar_form(self, pts, p) -> None:
        """A block's optional ``scalar_form(p)`` expressions give the numbers of output and deriv."""
        b = self.block
        try:
            form = b.scalar_form(p) if isinstance(b, Block) else None
        except Exception as exc:
            self.fail("scalar_form", f"scalar_form(p) raised {type(exc).__name__}: {exc}")
        if form is None:
            return
        def values(t, x, u, stage):
            try:
                return forms.scalar_values(self.name, b, form, t, x, u, p, stage=stage)
            except FormError as exc:
                self.fail("scalar_form", f"scalar_form(): {exc}")
            except Exception as exc:
                self.fail("scalar_form", f"scalar_form(): an expression does not evaluate ({type(exc).__name__}: "
                          f"{exc}); fields are {{u0[i]}}, {{x[i]}}, {{t}}, {{p[name]}} and the keys of names")

        for t, x, u in pts:
            if np.ndim(t):
                continue
            y = self.call("scalar_form", "output", t, x, self.u_read(u), p)
            got_y = values(t, x, self.u_read(u), "output")[0]
            for o in b.outputs:
                got = got_y[o]
                if not np.allclose(got, y[o], rtol=1e-12, atol=1e-12 * (1 + np.abs(y[o]).max())):
                    self.fail("scalar_form", f"output {o!r} is {_fmt(y[o])} but scalar_form() gives {_fmt(got)}")
            if b.n_states and form.derivs:
                dx = self.call("scalar_form", "deriv", t, x, u, p)
                got = values(t, x, u, "deriv")[1]
                if not np.allclose(got, dx, rtol=1e-12, atol=1e-12 * (1 + np.abs(dx).max())):
                    self.fail("scalar_form", f"deriv() is {_fmt(dx)} but scalar_form() gives {_fmt(got)}")

    def run(self, rules) -> None:
        before = {k: _snapshot(v) for k, v in vars(self.block).items()} if isinstance(self.block, Block) else {}
        self.declarations()
        pts, p = self.points(), self.params()
        steps = {"shapes": self.shapes, "depends_on": self.depends_on, "batch": self.batched,
                 "purity": self.purity, "diffusion": self.diffusion, "linear_form": self.linear_form,
                 "scalar_form": self.scalar_form}
        # Purity first: an impure block would confuse every later comparison.
        for rule in ("shapes", "purity", "depends_on", "batch", "diffusion", "linear_form", "scalar_form"):
            if rule == "shapes" or rule in rules:
                steps[rule](pts, p)
        self.unchanged(before, "check_block's calls")
