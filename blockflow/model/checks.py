"""Argument checks shared by the engine and block constructors.

Block authors use :func:`real_array` to turn what a user passed for a
parameter into a float array, with the same rules and messages everywhere:
numbers and (nested) sequences of numbers are accepted; bools, strings,
complex values, ``None`` and objects are refused with a
:class:`~blockflow.errors.ParameterError` naming the owner, the parameter,
the value given and what was expected.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ParameterError

#: The largest width of one port or state (elements), far above any block
#: diagram's, so that a mistyped width fails at once rather than in an allocation.
MAX_WIDTH = 10**7


def _kind_of(value: Any) -> str | None:
    """Why ``value`` is not a real number (array), or None if it is one."""
    if value is None:
        return "None:"
    if isinstance(value, (bool, np.bool_)):
        return "a bool"
    if isinstance(value, (str, bytes)):
        return f"a {type(value).__name__}"
    try:
        raw = np.asarray(value)
    except Exception:       # ragged nesting and the like
        return f"{_article(type(value).__name__)} that is not an array of numbers"
    kind = raw.dtype.kind
    if kind in "iuf":
        return None
    if kind == "c":
        if np.all(np.imag(raw) == 0):
            return None
        return "complex"
    if kind == "b":
        return "bools"
    if kind in "US":
        return "strings"
    if kind == "O":
        return f"{_article(type(value).__name__)} that is not an array of numbers"
    return f"values of dtype {raw.dtype}"


def _article(noun: str) -> str:
    return ("an " if noun[:1].lower() in "aeiou" else "a ") + noun


def real_array(value: Any, *, owner: str, name: str, expected: str = "a real number or array",
               finite: bool = True, option: bool = False) -> np.ndarray:
    """``value`` as a new float array, or raise :class:`ParameterError`.

    Parameters
    ----------
    value : object
        What the user passed.
    owner : str
        Who takes it, for the message (``"Gain"``, ``"simulate"``).
    name : str
        The parameter's name (``"k"``, ``"atol"``).
    expected : str
        What is accepted, in words, for the message.
    finite : bool
        Also refuse NaN and infinities.
    option : bool
        ``name`` is an option of ``owner`` (a function such as ``simulate``),
        not a block parameter: messages read ``"simulate: atol got ..."`` and
        the error's ``block`` is None.

    Returns
    -------
    ndarray
        A float array (a copy; the caller may make it read-only).
    """
    where = f"{owner}: {name}" if option else f"{owner} parameter {name!r}:"
    block = None if option else owner
    why = _kind_of(value)
    if why is not None:
        got = "None" if value is None else f"{why} {value!r}"
        raise ParameterError(f"{where} got {got}, expected {expected}", name=name, value=value, block=block)
    arr = np.array(np.real(value) if np.iscomplexobj(value) else value, dtype=float)
    if finite and not np.all(np.isfinite(arr)):
        raise ParameterError(f"{where} got {value!r}, expected finite values", name=name, value=value, block=block)
    return arr


def is_number(value: Any) -> bool:
    """Whether ``value`` is a real scalar number (a bool is not)."""
    return _kind_of(value) is None and np.ndim(value) == 0


__all__ = ["MAX_WIDTH", "is_number", "real_array"]
