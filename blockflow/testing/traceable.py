"""The ``traceable`` rule of :func:`blockflow.testing.check_block`: a block's numpy methods trace.

The compiler runs each hook of a block (``output``, ``deriv``, ``diffusion``,
``guards``, ``update``, ``on_event`` for every event, ``on_restart``) once on
symbolic values and keeps the expression graph it records
(:func:`blockflow.compiler.tracer.trace_block`); the compiled backend, the
affine structure and the Jacobians come from that graph. The rule checks
both halves of that promise:

* every hook that applies to the block traces; one that does not is
  reported with the tracer's own text (the block, the method, the line of
  the block's source where tracing stopped and why);
* the graph, evaluated with numpy (:func:`blockflow.compiler.graph.evaluate`)
  at the harness's points, gives the numbers of the numpy method bit for
  bit (NaN where it gives NaN, the sign of a zero included). A difference
  is a bug in the tracer or in the block: a value that reaches the result
  by a path the tracer does not see.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..compiler.graph import evaluate
from ..compiler.tracer import trace_block

_FIX = ("Fix: keep the batch rule, which is what makes a method traceable: np.where(...) for a choice on a "
        "value (no Python if/and/or on values), no float()/int()/bool() of a value, no "
        "np.asarray(v, dtype=float) of an input or parameter (they are float arrays already), a copy before "
        "an item assignment (x = x.copy()); a call the tracer cannot follow (a user function, a table "
        "lookup) goes through blockflow.compiler.tracer.opaque(func, *args, size=..., label=...)")


def leaf_values(t, x: np.ndarray, u: Mapping[str, Any], p: Mapping[str, Any]):
    """The value of each leaf of a block's trace at one point: a function of the leaf's name.

    ``("t",)`` is ``t``, ``("x", i)`` the block's state ``i``, ``("u", port, i)``
    element ``i`` of input ``port``, ``("p", name, i)`` element ``i`` of
    parameter ``name`` flattened in C order.

    Parameters
    ----------
    t : float
        Time.
    x : ndarray
        The block's states, ``(n_states,)``.
    u : mapping of str to array_like
        Input port -> ``(width,)``.
    p : mapping of str to array_like
        Parameter name -> value of its declared shape.

    Returns
    -------
    callable
        ``name -> float64``, as :func:`~blockflow.compiler.graph.evaluate` takes it.
    """
    flat = {"u": {n: np.asarray(v, dtype=float).reshape(-1) for n, v in u.items()},
            "p": {n: np.asarray(v, dtype=float).reshape(-1) for n, v in p.items()}}
    xs = np.asarray(x, dtype=float).reshape(-1)

    def value(name: tuple) -> np.float64:
        kind = name[0]
        if kind == "t":
            return np.float64(t)
        if kind == "x":
            return xs[name[1]]
        return flat[kind][name[1]][name[2]]
    return value


def same_bits(a, b) -> bool:
    """Whether two float arrays are equal bit for bit up to NaN payloads (a NaN matches a NaN)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return False
    nan = np.isnan(a)
    return bool(np.array_equal(a, b, equal_nan=True) and np.all(nan | (np.signbit(a) == np.signbit(b))))


def _graphs(trace) -> list[tuple[str, str | None, str | None, list]]:
    """``(method, event, port or guard name, nodes)`` for every traced hook of ``trace``."""
    parts: list[tuple[str, str | None, str | None, list]] = []
    for port, nodes in (trace.outputs or {}).items():
        parts.append(("output", None, port, list(nodes)))
    for method in ("deriv", "diffusion", "update", "on_restart"):
        nodes = getattr(trace, method)
        if nodes is not None:
            parts.append((method, None, None, list(nodes)))
    for name, node in (trace.guards or {}).items():
        parts.append(("guards", None, name, [node]))
    for name, nodes in (trace.on_event or {}).items():
        parts.append(("on_event", name, None, list(nodes)))
    return parts


def traceable_rule(checker, pts, p) -> None:
    """The rule, run by the harness's checker (``blockflow.testing.contract._Checker``) on its points.

    Parameters
    ----------
    checker : _Checker
        Gives the block, ``call`` (the numpy method, shaped as the engine
        reads it) and ``fail``.
    pts : list of (t, x, u)
        The harness's points (one sample each).
    p : mapping of str to ndarray
        The block's parameters.
    """
    block = checker.block
    try:
        trace = trace_block(block)
    except Exception as exc:     # noqa: BLE001 -- a tracer that raises is the finding
        checker.fail("traceable", f"tracing the block raised {type(exc).__name__}: {exc}")
    if trace.failures:
        texts = "; ".join(f"{hook}: {exc}" for hook, exc in trace.failures.items())
        checker.fail("traceable", f"{len(trace.failures)} hook(s) do not trace ({texts}). {_FIX}")
    parts = _graphs(trace)
    nodes = [n for *_, group in parts for n in group]
    for t, x, u in pts:
        if np.ndim(t):
            continue
        got = evaluate(nodes, leaf_values(t, x, u, p))
        numpy_values = _numpy_values(checker, parts, t, x, u, p)
        k = 0
        for (method, event, key, group), want in zip(parts, numpy_values, strict=True):
            graph = np.array([np.asarray(v, dtype=float) for v in got[k:k + len(group)]], dtype=float)
            k += len(group)
            if not same_bits(graph, want):
                what = f"on_event(t, x, u, p, {event!r})" if method == "on_event" else f"{method}()"
                what += f" {'guard' if method == 'guards' else 'port'} {key!r}" if key is not None else ""
                where = f"t={t!r}, x={_text(x)}" + "".join(f", u[{n!r}]={_text(v)}" for n, v in u.items())
                checker.fail("traceable", f"{what} gives {_text(want)} but its traced graph gives {_text(graph)} "
                             f"at {where}: a method and its trace must agree bit for bit; a difference is a bug "
                             "in the tracer, or a value the block reaches by a path the tracer does not see "
                             "(state kept on self, a global, a cast)")


def _numpy_values(checker, parts, t, x, u, p) -> list[np.ndarray]:
    """The numpy method's result for each part of :func:`_graphs`, flattened."""
    cache: dict[tuple[str, str | None], Any] = {}
    out = []
    for method, event, key, _ in parts:
        if (method, event) not in cache:
            args = checker.u_read(u) if method == "output" else u
            cache[method, event] = checker.call("traceable", method, t, x, args, p, event=event)
        value = cache[method, event]
        out.append(np.asarray(value[key] if key is not None else value, dtype=float).reshape(-1))
    return out


def _text(value) -> str:
    return np.array2string(np.asarray(value, dtype=float), precision=17, threshold=8,
                           max_line_width=10**6).replace("\n", "")
