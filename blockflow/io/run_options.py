"""The options of ``blockflow run`` as :func:`blockflow.simulate` keywords: the file's settings, overridden.

``--set BLOCK.PARAM=VALUE`` values are numbers or lists of numbers, read with
``json.loads`` or ``ast.literal_eval``, never evaluated as code; they go to
``simulate(..., params=)`` over the file's own ``params``. ``--t-end`` and
``--method`` replace the file's span end and method.
"""

from __future__ import annotations

import ast
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import BlockflowError, ParameterError

# The run settings a file may hold (blockflow.io.files); simulate takes them as keywords.
SETTINGS = ("tspan", "method", "rtol", "atol", "t_eval", "params", "keep", "dt", "seed", "n_paths", "x0")
SET_EXAMPLE = "--set feedback_loop.parameter_estimates.gamma=2.5"


def parse_value(text: str, where: str) -> float | np.ndarray:
    """A ``--set`` value: a number or a (nested) list of numbers, as JSON or a Python literal.

    Never evaluated as code: ``json.loads``, then ``ast.literal_eval``.

    Parameters
    ----------
    text : str
        What follows the ``=``: ``2.5``, ``-1e-3``, ``[1, 2, 4]``.
    where : str
        The option as given, for the message.

    Returns
    -------
    float or ndarray

    Raises
    ------
    ParameterError
        If it is not a number or a list of numbers.
    """
    value: Any = None
    try:
        value = json.loads(text)
    except ValueError:
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            value = None
    if not _numeric(value):
        raise ParameterError(f"{where}: the value {text!r} is not a number or a list of numbers; expected "
                             f"e.g. 2.5, 1e-3 or [1, 2, 4] ({SET_EXAMPLE})", name="--set", value=text)
    return float(value) if isinstance(value, (int, float)) else np.asarray(value, dtype=float)


def _numeric(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return True
    return (isinstance(value, (list, tuple)) and bool(value) and all(_numeric(v) for v in value)
            and len({np.shape(v) for v in value}) == 1)


def parse_sets(items: Sequence[str]) -> dict[str, float | np.ndarray]:
    """``["plant.k=2", "r.value=[1,2]"]`` as ``{"plant.k": 2.0, "r.value": array([1., 2.])}``.

    Parameters
    ----------
    items : sequence of str
        The ``--set`` options, ``BLOCK.PARAM=VALUE`` each; a later one wins.

    Returns
    -------
    dict
        For ``simulate(..., params=)``.

    Raises
    ------
    ParameterError
        An item without ``=``, a name without a block part, or a value that
        is not a number or a list of numbers.
    """
    out: dict[str, float | np.ndarray] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        where = f"--set {item!r}"
        if not sep or "." not in name or name.startswith(".") or name.endswith(".") or " " in name:
            raise ParameterError(f"{where}: expected BLOCK.PARAM=VALUE, the parameter's hierarchical name "
                                 f"and a value ({SET_EXAMPLE})", name="--set", value=item)
        out[name] = parse_value(text, where)
    return out


def run_options(settings: Mapping[str, Any], *, t_end: float | None = None, method: str | None = None,
                sets: Mapping[str, Any] | None = None, progress: bool = False) -> dict[str, Any]:
    """The keywords of :func:`blockflow.simulate` for ``blockflow run``: the file's settings, overridden.

    Parameters
    ----------
    settings : mapping
        The diagram's run settings (``diagram.settings``).
    t_end : float, optional
        ``--t-end``: the end of the span (its start stays the file's, or 0).
        An evenly spaced ``t_eval`` of the file goes on at its spacing over
        the new span; another keeps its times inside the span, and the end.
    method : str, optional
        ``--method``, in place of the file's.
    sets : mapping, optional
        ``--set`` values, over the file's ``params``.
    progress : bool
        ``--progress``.

    Returns
    -------
    dict
        ``tspan`` and the other keywords.

    Raises
    ------
    BlockflowError
        A setting blockflow does not know, or no span (no ``tspan`` in the
        file and no ``--t-end``), or a ``--t-end`` not after the start.
    """
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        raise BlockflowError(f"run: the file's settings {unknown} are not run settings; expected keys among "
                             f"{list(SETTINGS)}")
    options = dict(settings)
    tspan = options.pop("tspan", None)
    if t_end is not None:
        t0 = float(tspan[0]) if tspan is not None else 0.0
        if not math.isfinite(t_end) or t_end <= t0:
            raise ParameterError(f"--t-end {t_end!r}: expected a finite time after the span's start {t0:g}",
                                 name="--t-end", value=t_end)
        tspan = (t0, float(t_end))
        if options.get("t_eval") is not None:
            options["t_eval"] = _t_eval_over(np.asarray(options["t_eval"], dtype=float), t0, float(t_end))
    if tspan is None:
        raise BlockflowError("run: the file has no run setting 'tspan' and no --t-end was given; pass --t-end T "
                             "or save the diagram with settings={'tspan': [0, T]}")
    if method is not None:
        options["method"] = method
    if sets:
        options["params"] = {**dict(options.get("params") or {}), **dict(sets)}
    if progress:
        options["progress"] = True
    return {"tspan": tspan, **options}


def _t_eval_over(t_eval: np.ndarray, t0: float, t1: float) -> np.ndarray:
    steps = np.diff(t_eval)
    if t_eval.size > 1 and np.allclose(steps, steps[0], rtol=1e-9, atol=0.0) and steps[0] > 0:
        n = int(np.floor((t1 - t_eval[0]) / steps[0] * (1 + 1e-12)))
        return t_eval[0] + steps[0] * np.arange(n + 1)
    inside = t_eval[(t_eval >= t0) & (t_eval <= t1)]
    return inside if inside.size and inside[-1] == t1 else np.append(inside, t1)
