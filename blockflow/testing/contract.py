"""The block contract checks behind :func:`blockflow.testing.check_block`.

Each rule (see :func:`blockflow.testing.check_block`) is one method of :class:`_Checker`; a
broken rule raises :class:`BlockCheckError`, an ``AssertionError`` (pytest
reports it as a test failure) whose message names the rule, what was seen
and how to fix it. Purity runs right after the shape checks: an impure block
would confuse every later comparison.

The hybrid contract (``update``, ``guards``, ``on_event``, ``on_restart``,
``breakpoints``; see the "Hybrid systems" chapter of the docs, ``docs/hybrid.md``) is checked by the same rules: its
declarations by ``declarations``, its shapes by ``hybrid`` (which, like
``shapes``, always runs), and ``purity`` and ``batch`` cover the new methods
as they cover ``output`` and ``deriv``.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import BlockEvaluationError, BlockflowError
from ..model.block import Block
from ..model.shapes import conform
from .traceable import traceable_rule

RULES = ("declarations", "shapes", "depends_on", "batch", "purity", "diffusion", "traceable", "hybrid")

#: The methods that return the block's whole new state vector.
STATE_METHODS = ("update", "on_event", "on_restart")
_STATE_FIX = ("return the block's whole new state vector (every state, continuous and discrete, unchanged ones "
              "as they were), shape (n_states,) for one sample and (n_states, B) when the arguments carry the "
              "batch axis")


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


def _what(method: str, event: str | None = None) -> str:
    return f"on_event(t, x, u, p, {event!r})" if method == "on_event" else f"{method}()"


def _guard_value(g, batch: tuple[int, ...], what: str) -> np.ndarray:
    """One guard as the engine reads it: shape ``()``, or ``(B,)`` in a batch; else raise.

    Accepted: a scalar or ``(1,)`` for one sample; ``(B,)`` or ``(1, B)`` in
    a batch of B columns (and a scalar or ``(1,)`` in a batch of one).

    Parameters
    ----------
    g : array_like
        What ``guards`` returned for one event.
    batch : tuple of int
        ``()`` for one sample, ``(B,)`` for a batch.
    what : str
        Who returned it, for the message.

    Returns
    -------
    ndarray
        ``batch``-shaped float array.

    Raises
    ------
    BlockEvaluationError
        A boolean, complex or non-numeric guard, or another shape.
    """
    arr = np.asarray(g)
    if arr.dtype == bool:
        raise BlockEvaluationError(f"{what}: returned a boolean; a guard is a number whose sign changes at the "
                                   "event (g = x[0] - level), not a condition")
    if np.iscomplexobj(arr) or arr.dtype == object:
        raise BlockEvaluationError(f"{what}: returned {type(g).__name__} {g!r}, expected a real number")
    try:
        arr = np.asarray(arr, dtype=float)
    except (TypeError, ValueError):
        raise BlockEvaluationError(f"{what}: returned {type(g).__name__} {g!r}, expected a real number") from None
    ok = {(), (1,)} if batch in ((), (1,)) else set()
    if batch:
        ok |= {batch, (1, *batch)}
    if arr.shape not in ok:
        expected = (f"shape ({batch[0]},) (or (1, {batch[0]})) inside a batch of {batch[0]} columns" if batch
                    else "a scalar (shape () or (1,))")
        raise BlockEvaluationError(f"{what}: returned shape {arr.shape}, expected {expected}")
    return arr.reshape(batch)


def _gap(values: dict, a: str, c: str) -> float:
    return float(np.max(np.abs(values[a] - values[c]), initial=0.0))


def _missing_times(a: np.ndarray, b: np.ndarray, rtol: float) -> np.ndarray:
    """The times of ``a`` that no time of ``b`` matches (to ``rtol``, relative to max(1, |t|))."""
    if a.size == 0 or b.size == 0:
        return a
    b = np.sort(b)
    i = np.searchsorted(b, a)
    near = np.minimum(np.abs(a - b[np.clip(i - 1, 0, b.size - 1)]), np.abs(a - b[np.clip(i, 0, b.size - 1)]))
    return a[near > rtol * np.maximum(1.0, np.abs(a))]


class _Checker:
    """Runs the rules on one block; see the module docstring."""

    def __init__(self, block: Block, t, x, u, params, n_points: int, batch: int, seed: int,
                 rtol: float, atol: float, discrete: Mapping[str, Any] | None = None) -> None:
        self.block = block
        self.discrete = dict(discrete or {})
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
        self.param_rules(rule)
        cls = type(b)
        if b.outputs and not _overrides(cls, "output"):
            self.fail(rule, f"declares outputs {list(b.outputs)} but does not implement output(t, x, u, p)")
        continuous = [s.name for s in b.states.values() if not s.discrete]
        if b.n_continuous and not _overrides(cls, "deriv"):
            self.fail(rule, f"declares states {continuous} but does not implement deriv(t, x, u, p)")
        self.hybrid_declarations(continuous)
        if not isinstance(b.describe(), str):
            self.fail(rule, f"describe() returned {type(b.describe()).__name__}, expected a str")

    def param_rules(self, rule: str) -> None:
        """``check_params`` accepts the block's defaults, alone and as a batch of two variants."""
        b = self.block
        defaults = b.param_values()
        batch = {name: np.stack([v, v], axis=-1) for name, v in defaults.items()}
        for p, what in ((defaults, "its default parameters"), (batch, "its defaults as a batch of 2 variants")):
            try:
                b.check_params(p)
            except Exception as exc:     # noqa: BLE001 -- any failure of the hook is the finding
                self.fail(rule, f"check_params refuses {what}: {type(exc).__name__}: {exc}; its rules must "
                          "accept the values the constructor accepted, with or without a trailing batch axis")

    def hybrid_declarations(self, continuous: list[str]) -> None:
        """Sample time, discrete states and events fit together (the hybrid contract)."""
        b, rule, cls = self.block, "declarations", type(self.block)
        discrete = [s.name for s in b.states.values() if s.discrete]
        for key, ev in b.events.items():
            if key != ev.name or ev.direction not in (-1, 0, 1) or not isinstance(ev.terminal, bool):
                self.fail(rule, f"event {key!r} is declared as {ev!r}; declare events with add_event "
                          "(direction -1, 0 or +1, terminal True or False), never by editing the tables")
        st = b.sample_time
        if st is not None:
            if not (np.isfinite(st.period) and st.period > 0 and 0 <= st.offset < st.period):
                self.fail(rule, f"sample time {st!r} is not a period > 0 with 0 <= offset < period; declare it "
                          "with set_sample_time(period, offset)")
            if continuous:
                self.fail(rule, f"declares a sample time (period {st.period:g}) and continuous state(s) "
                          f"{continuous}: a discrete block has discrete states only. Fix: declare them with "
                          "add_discrete_state (updated by update() at every hit), or put the continuous part "
                          "in a block of its own")
            if discrete and not _overrides(cls, "update"):
                self.fail(rule, f"declares a sample time and discrete states {discrete} but does not implement "
                          "update(t, x, u, p), which gives x[k+1] at every hit")
        if b.events and not _overrides(cls, "guards"):
            self.fail(rule, f"declares events {list(b.events)} but does not implement guards(t, x, u, p)")
        if discrete and st is None and not b.has_restart:
            if not b.events:
                self.fail(rule, f"discrete state {discrete[0]!r} never changes: declare set_sample_time or "
                          "add_event (a discrete state changes only at sample hits, events and restarts), or "
                          "make it a parameter")
            if not _overrides(cls, "on_event"):
                self.fail(rule, f"discrete state {discrete[0]!r} never changes: events {list(b.events)} are "
                          "declared but on_event(t, x, u, p, name) is not implemented (nor on_restart)")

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
        # Discrete states (modes, counters) keep their base value at the random points, unless the
        # caller gives the values to draw from (a mode's -1, 0, +1): a mode of 0.37 means nothing.
        drawn = {}
        for name, values in self.discrete.items():
            state = b.states.get(name)
            if state is None or not state.discrete:
                raise BlockflowError(f"check_block: {self.name} has no discrete state {name!r}; discrete states "
                                     f"are {[s.name for s in b.states.values() if s.discrete]}")
            vals = np.asarray(values, dtype=float).ravel()
            if not vals.size or not np.all(np.isfinite(vals)):
                raise BlockflowError(f"check_block: discrete={{{name!r}: ...}} must give finite values to draw "
                                     f"from, got {values!r}")
            drawn[name] = (state.slice, vals)
        frozen = np.zeros(b.n_states, dtype=bool)
        for s in b.states.values():
            frozen[s.slice] = s.discrete
        pts = [(t0, xb.copy(), ub)]
        for _ in range(self.n_points):
            t, dx = t0 + float(self.rng.uniform(0.0, 5.0)), self.rng.normal(size=xb.shape)
            us = {n: v + self.rng.normal(size=v.shape) for n, v in ub.items()}
            pts.append((t, xb + np.where(frozen, 0.0, dx), us))
            for sl, vals in drawn.values():
                pts[-1][1][sl] = self.rng.choice(vals, size=sl.stop - sl.start)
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
    def invoke(self, method: str, t, x, u, p, event: str | None = None):
        fn = getattr(self.block, method)
        return fn(t, x, u, p, event) if method == "on_event" else fn(t, x, u, p)

    def call(self, rule: str, method: str, t, x, u, p, batch: tuple[int, ...] = (), label: str = "",
             event: str | None = None):
        """Call ``method`` (``on_event`` with ``event``) and shape its result; errors are reported under ``rule``."""
        b = self.block
        try:
            with np.errstate(all="ignore"):
                value = self.invoke(method, t, x, u, p, event)
        except KeyError as exc:
            key = exc.args[0] if exc.args else None
            if method == "output" and key in b.inputs and key not in u:
                self.fail("depends_on", f"output() read input {key!r}, which no output lists in depends_on "
                          f"(declared: {self._deps()}); the engine passes output() only the declared inputs. "
                          f"Fix: add {key!r} to depends_on of the outputs that read it")
            self._raised(rule, _what(method, event), exc, t, x, u, batch, label)
        except Exception as exc:
            self._raised(rule, _what(method, event), exc, t, x, u, batch, label)
        what = _what(method, event) + (f" with batch {batch}" if batch else "")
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
        if method == "guards":
            return self.guarded(rule, what, value, batch)
        if method in STATE_METHODS:
            return self.shaped(rule, what, value, b.n_states, batch, _STATE_FIX)
        size = b.n_continuous if method == "deriv" else self.n_noise
        return self.shaped(rule, what, value, size, batch)

    def shaped(self, rule, what, value, width, batch, fix: str | None = None) -> np.ndarray:
        try:
            return np.array(conform(value, width, batch, what))
        except BlockEvaluationError as exc:
            self.fail(rule, f"{exc}. Fix: " + (fix or "return one value per element, shape (width,) for one "
                      "sample and (width, B) when the arguments carry the batch axis"))

    def guarded(self, rule, what, value, batch) -> dict[str, np.ndarray]:
        events = list(self.block.events)
        if not isinstance(value, Mapping):
            self.fail(rule, f"{what} returned a {type(value).__name__}, expected a dict {{event name: guard}}")
        missing = [n for n in events if n not in value]
        extra = [n for n in value if n not in events]
        if missing or extra:
            self.fail(rule, f"{what} returned guards {list(value)}, expected exactly the declared events {events}"
                      + (f"; missing {missing}" if missing else "") + (f"; undeclared {extra}" if extra else "")
                      + ". Fix: one guard per event declared with add_event, by its name")
        out = {}
        for name in events:
            try:
                out[name] = np.array(_guard_value(value[name], batch, f"{what} guard {name!r}"))
            except BlockEvaluationError as exc:
                self.fail(rule, f"{exc}. Fix: a guard is one number per sample: index a width-1 signal, "
                          "g = x[0] or u['u'][0] (a scalar for one sample, (B,) in a batch)")
        return out

    def _raised(self, rule, method, exc, t, x, u, batch, label=""):
        where = f"t={_fmt(t)}, x={_fmt(x)}" + "".join(f", u[{k!r}]={_fmt(v)}" for k, v in u.items())
        hint = ""
        if batch:
            hint = (f" with batch arguments (x {np.shape(x)}, t {np.shape(t)}{', ' + label if label else ''}). Fix: block math must broadcast "
                    "over a trailing batch axis: no float() casts, no Python if on values (use np.where), "
                    "index x[i] rather than x[i, 0], reduce with axis=0")
            rule = "batch"
        self.fail(rule, f"{method} raised {type(exc).__name__}: {exc} at {where}{hint}")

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
        return ["output"] + (["deriv"] if b.n_continuous else []) + (["diffusion"] if self.noisy else [])

    def hybrid_methods(self) -> list[tuple[str, str | None]]:
        """(method, event) of the hybrid contract the engine calls on this block."""
        b = self.block
        calls: list[tuple[str, str | None]] = [("update", None)] if b.sample_time is not None else []
        if b.events or _overrides(type(b), "guards"):
            calls.append(("guards", None))
        calls += [("on_event", name) for name in b.events]
        return calls + ([("on_restart", None)] if b.has_restart else [])

    def calls(self) -> list[tuple[str, str | None]]:
        return [(m, None) for m in self.methods()] + self.hybrid_methods()

    def args(self, method, u):
        return self.u_read(u) if method == "output" else u

    # -- rule: shapes ----------------------------------------------------------------
    def shapes(self, pts, p) -> None:
        for t, x, u in pts:
            for method in self.methods():
                self.call("shapes", method, t, x, self.args(method, u), p)

    # -- rule: hybrid ----------------------------------------------------------------
    @property
    def span(self) -> tuple[float, float]:
        """The span breakpoints() is asked about: (t - 5, t + 10] around the base time."""
        t = float(self.base[0])
        return t - 5.0, t + 10.0

    @property
    def tol(self) -> float:
        return max(self.rtol, 1e-12)

    def hybrid(self, pts, p) -> None:
        """update, on_event (every event) and on_restart give whole state vectors; guards one finite
        number per declared event; on_restart keeps continuous states and is idempotent; breakpoints."""
        b = self.block
        cont = b.continuous_index()
        for t, x, u in pts:
            for method, event in self.hybrid_methods():
                value = self.call("hybrid", method, t, x, u, p, event=event)
                if method == "guards":
                    for name, g in value.items():
                        if not np.all(np.isfinite(g)):
                            self.fail("hybrid", f"guard {name!r} is {_fmt(g)} at t={_fmt(t)}, x={_fmt(x)}"
                                      + "".join(f", u[{k!r}]={_fmt(v)}" for k, v in u.items())
                                      + ": the engine finds a crossing by the sign of a finite guard. Fix: keep "
                                      "guards finite (np.where(mode == m, g_m, 1.0) for a guard without a "
                                      "crossing in some mode)")
                elif method == "on_restart":
                    if not _same(value[cont], x[cont]):
                        self.fail("hybrid", f"on_restart() changed the continuous states ({_fmt(x[cont])} -> "
                                  f"{_fmt(value[cont])}). Fix: on_restart sets modes (discrete states) from the "
                                  "inputs and returns continuous states unchanged; a jump of a continuous state "
                                  "belongs in on_event")
                    again = self.call("hybrid", "on_restart", t, value, u, p)
                    if not np.allclose(again, value, rtol=self.rtol, atol=self.atol, equal_nan=True):
                        self.fail("hybrid", f"on_restart() is not idempotent: at x={_fmt(x)} it gave "
                                  f"{_fmt(value)}, and on that {_fmt(again)} (the engine may restart more than "
                                  "once at one instant). Fix: set a mode from the inputs where they are strictly "
                                  "beyond a switching surface (keep it on a tie), never advance it from the "
                                  "current mode: that is on_event's job")
        if b.has_breakpoints:
            self.hybrid_breakpoints(pts[0], p)

    def breaks(self, rule: str, t0: float, t1: float, p, label: str = "") -> np.ndarray:
        """Call breakpoints(t0, t1, p): a 1-D array of finite times inside (t0, t1], or fail."""
        what = f"breakpoints({t0!r}, {t1!r}, p){label}"
        try:
            with np.errstate(all="ignore"):
                value = self.block.breakpoints(t0, t1, p)
        except Exception as exc:
            self.fail(rule, f"{what} raised {type(exc).__name__}: {exc}")
        arr = np.asarray(value) if not isinstance(value, (str, bytes, Mapping)) else np.asarray(None)
        if np.iscomplexobj(arr) or arr.dtype.kind not in "iuf":
            self.fail(rule, f"{what} returned {type(value).__name__} {value!r}, expected a 1-D array of times")
        arr = arr.astype(float)
        if arr.ndim != 1:
            self.fail(rule, f"{what} returned shape {arr.shape}, expected a 1-D array of times (with swept "
                      "parameters: the times of every variant in one flat array)")
        if not np.all(np.isfinite(arr)):
            self.fail(rule, f"{what} returned {_fmt(arr)}: the times must be finite")
        outside = arr[(arr <= t0) | (arr > t1)]
        if outside.size:
            self.fail(rule, f"{what} returned {_fmt(outside)}, outside the span (t0, t1]. Fix: return only the "
                      "times t0 < t_b <= t1 (open at t0: a jump at t0 is already behind the solver)")
        return arr

    def hybrid_breakpoints(self, point, p) -> None:
        """Sub-spans give the same times, and output() jumps at a breakpoint, not beside it."""
        t0, t1 = self.span
        bs = np.unique(self.breaks("hybrid", t0, t1, p))
        if not bs.size:
            return
        for a, c in ((t0, float(bs[0])), (float(bs[0]), t1)):
            sub = self.breaks("hybrid", a, c, p)
            want = bs[(bs > a) & (bs <= c)]
            if _missing_times(want, sub, self.tol).size or _missing_times(sub, want, self.tol).size:
                self.fail("hybrid", f"breakpoints({a!r}, {c!r}, p) gave {_fmt(np.unique(sub))}, but "
                          f"breakpoints({t0!r}, {t1!r}, p) has {_fmt(want)} in that span. Fix: the span is "
                          "(t0, t1], open at t0 and closed at t1; compute the times from integer counters "
                          "(k from ceil/floor of (t - offset) / period) so that every span gives the same times")
        _, x, u = point
        for tb in bs[:5]:
            self.jump_at(float(tb), bs, x, u, p)

    def jump_at(self, tb: float, bs: np.ndarray, x, u, p) -> None:
        """output(t) is the pre-jump value for t < tb (down to nextafter(tb, -inf)), the post-jump one at tb."""
        d = 1e-9 * max(1.0, abs(tb))
        if np.any((np.abs(bs - tb) <= 3 * d) & (bs != tb)):
            return      # another breakpoint too close to tell the two apart
        times = {"-2d": tb - 2 * d, "-d": tb - d, "prev": float(np.nextafter(tb, -np.inf)), "tb": tb,
                 "+d": tb + d, "+2d": tb + 2 * d}
        ys = {k: self.call("hybrid", "output", s, x, self.u_read(u), p) for k, s in times.items()}
        for port in self.block.outputs:
            v = {k: y[port] for k, y in ys.items()}
            if not all(np.all(np.isfinite(a)) for a in v.values()):
                continue
            gap = functools.partial(_gap, v)
            size = max(float(np.max(np.abs(a), initial=0.0)) for a in v.values())
            slack = 10.0 * max(gap("-2d", "-d"), gap("+d", "+2d")) + 1e-12 * (1.0 + size)
            where = None
            if gap("-d", "prev") > slack:
                where = (f"before it (between t_b - {d:.0e} and the float just below t_b, where the engine "
                         "evaluates the end of the segment and expects the value before the jump)")
            elif gap("tb", "+d") > slack:
                where = (f"just after it (between t_b and t_b + {d:.0e}; at t_b itself the engine expects the "
                         "value after the jump)")
            if where:
                self.fail("hybrid", f"output {port!r} jumps near the breakpoint t_b = {tb!r}, but {where}: "
                          f"{_fmt(v['prev'])} at nextafter(t_b, -inf), {_fmt(v['tb'])} at t_b, {_fmt(v['+d'])} "
                          "at t_b + d. Fix: compute the edges in output() exactly as breakpoints() does "
                          "(y = np.where(t >= t_b, after, before), periodic edges from integer counters)")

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
            if p and b.has_breakpoints:
                self.batch_breakpoints(variants[-1][3], variants[-1][4], f"B = {B} (parameters swept)")

    def batch_breakpoints(self, P, ps, label: str) -> None:
        """With swept parameters, breakpoints() gives the times of every variant: their union."""
        t0, t1 = self.span
        got = self.breaks("batch", t0, t1, P, f" with {label}")
        want = np.concatenate([self.breaks("batch", t0, t1, pj) for pj in ps])
        missing, extra = _missing_times(want, got, self.tol), _missing_times(got, want, self.tol)
        if missing.size or extra.size:
            self.fail("batch", f"breakpoints({t0!r}, {t1!r}, p) with {label} gave {_fmt(np.sort(got))}, but the "
                      f"variants one by one give {_fmt(np.unique(want))}" + (f"; missing {_fmt(missing)}" if
                      missing.size else "") + (f"; not a variant's {_fmt(extra)}" if extra.size else "")
                      + ". Fix: with a trailing batch axis on p, return the times of every variant in one "
                      "flat array (np.unique of them all)")

    def compare_batch(self, T, X, U, P, ts, ps, label: str) -> None:
        """Each column of a batched call equals the call on that column alone."""
        B = X.shape[1]
        for method, event in self.calls():
            res = self.call("batch", method, T, X, self.args(method, U), P, (B,), label, event=event)
            for j in range(B):
                single = self.call("batch", method, ts[j], X[:, j].copy(),
                                   self.args(method, {n: v[:, j].copy() for n, v in U.items()}), ps[j], event=event)
                for key, col, one in self._pairs(method, res, single, j):
                    if not np.allclose(col, one, rtol=self.rtol, atol=self.atol, equal_nan=True):
                        what = _what(method, event)
                        self.fail("batch", f"{what}{key} with {label}: column {j} is {_fmt(col)}, but one "
                                  f"sample alone gives {_fmt(one)}. Fix: treat the last axis as independent "
                                  "samples (elementwise math, matrix products that keep the last axis, "
                                  "reductions over axis=0)")

    @staticmethod
    def _pairs(method, res, single, j):
        if method == "guards":
            return [(f" guard {n!r}", res[n][j], single[n]) for n in res]
        if isinstance(res, dict):
            return [(f" port {n!r}", res[n][:, j], single[n]) for n in res]
        return [("", res[:, j], single)]

    # -- rule: purity ----------------------------------------------------------------
    def purity(self, pts, p) -> None:
        b = self.block
        for t, x, u in pts:
            for method, event in self.calls():
                what = _what(method, event)
                before = {k: _snapshot(v) for k, v in vars(b).items()}
                self.read_only(method, t, x, self.args(method, u), p, event)
                results = []
                for _ in range(2):
                    xa, ua, pa = x.copy(), {n: v.copy() for n, v in self.args(method, u).items()}, dict(p)
                    results.append(self.call("purity", method, t, xa, ua, pa, event=event))
                    if not _same(xa, x):
                        self.fail("purity", f"{what} modified its argument x in place ({_fmt(x)} -> "
                                  f"{_fmt(xa)}). Fix: compute new arrays (x + dx), never x += ... or x[i] = ...")
                    for n, v in ua.items():
                        if not _same(v, u[n]):
                            self.fail("purity", f"{what} modified its input u[{n!r}] in place ({_fmt(u[n])} -> "
                                      f"{_fmt(v)}). Fix: compute new arrays, never u[{n!r}] += ... or u[{n!r}][i] = ...")
                    self.same_params(what, pa, p)
                    self.unchanged(before, what)
                first, second = results
                word = "guard" if method == "guards" else "port"
                pairs = ([(f" for {word} {n!r}", first[n], second[n]) for n in first] if isinstance(first, dict)
                         else [("", first, second)])
                for key, a, c in pairs:
                    if not _same(a, c):
                        self.fail("purity", f"two calls of {what} with the same arguments gave {_fmt(a)} and "
                                  f"{_fmt(c)}{key}. Fix: a block is a pure function of (t, x, u, p): no random "
                                  "numbers (noise is declared with add_noise), no state kept on self")
        if b.has_breakpoints:
            t0, t1 = self.span
            before = {k: _snapshot(v) for k, v in vars(b).items()}
            pa = dict(p)
            first, second = self.breaks("purity", t0, t1, pa), self.breaks("purity", t0, t1, pa)
            self.same_params("breakpoints()", pa, p)
            self.unchanged(before, "breakpoints()")
            if not _same(first, second):
                self.fail("purity", f"two calls of breakpoints({t0!r}, {t1!r}, p) gave {_fmt(first)} and "
                          f"{_fmt(second)}. Fix: the times are a pure function of (t0, t1, p)")

    def same_params(self, what: str, pa: dict, p: dict) -> None:
        if pa.keys() != p.keys() or any(pa[n] is not p[n] for n in p):
            self.fail("purity", f"{what} changed its parameter mapping p. Fix: read parameters, never assign into p")

    def read_only(self, method, t, x, u, p, event: str | None = None) -> None:
        """Call with read-only arguments: an in-place write raises, whatever the values."""
        def frozen(v):
            v = np.array(v)
            v.setflags(write=False)
            return v

        for name, (xa, ua) in (("x", (frozen(x), dict(u))), ("u", (x.copy(), {n: frozen(v) for n, v in u.items()}))):
            try:
                with np.errstate(all="ignore"):
                    self.invoke(method, t, xa, ua, p, event)
            except ValueError as exc:
                if "read-only" in str(exc):
                    which = "x" if name == "x" else "an input u[...]"
                    what = _what(method, event)
                    self.fail("purity", f"{what} wrote into {which} in place ({exc}). Fix: compute new arrays "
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

    # -- rule: traceable --------------------------------------------------------------
    def traceable(self, pts, p) -> None:
        """Every hook traces, and its graph gives the numbers of the numpy method (see :mod:`.traceable`)."""
        traceable_rule(self, pts, p)

    def run(self, rules) -> None:
        before = {k: _snapshot(v) for k, v in vars(self.block).items()} if isinstance(self.block, Block) else {}
        self.declarations()
        pts, p = self.points(), self.params()
        steps = {"shapes": self.shapes, "hybrid": self.hybrid, "depends_on": self.depends_on,
                 "batch": self.batched, "purity": self.purity, "diffusion": self.diffusion,
                 "traceable": self.traceable}
        # The shape rules always run (the others rely on them); purity next: an impure block would
        # confuse every later comparison.
        for rule in ("shapes", "hybrid", "purity", "depends_on", "batch", "diffusion", "traceable"):
            if rule in ("shapes", "hybrid") or rule in rules:
                steps[rule](pts, p)
        self.unchanged(before, "check_block's calls")
