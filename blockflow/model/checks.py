"""Argument checks shared by the engine and block constructors.

Block authors use :func:`real_array` (and :func:`finite_array`,
:func:`check_array`, :func:`check_count`, :func:`check_initial`, built on
it) to turn what a user passed for a parameter into a float array, with the same rules and messages everywhere:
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
    """Whether ``value`` is a real scalar number (a bool is not).

    Parameters
    ----------
    value : object
        Anything.

    Returns
    -------
    bool
    """
    return _kind_of(value) is None and np.ndim(value) == 0


def fmt(value: Any) -> str:
    """A short text for a number or array, for ``describe()``.

    Parameters
    ----------
    value : float or array_like
        A real number or array: ``2.5`` reads ``"2.5"``, ``[1, 2]`` ``"[1, 2]"``.

    Returns
    -------
    str
    """
    arr = np.asarray(value)
    if arr.ndim == 0:
        return f"{float(arr):g}"
    return "[" + ", ".join(f"{float(v):g}" for v in arr.ravel()) + "]"


def is_int(value: Any) -> bool:
    """Whether ``value`` is a Python or numpy integer (a bool is not).

    Parameters
    ----------
    value : object
        Anything.

    Returns
    -------
    bool
    """
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_count(owner: str, name: str, value: Any, minimum: int = 1, maximum: int = MAX_WIDTH) -> int:
    """Return ``value`` as an int if it is an integer from ``minimum`` to ``maximum``, else raise.

    Parameters
    ----------
    owner : str
        Who takes it, for the message (``"Gain"``).
    name : str
        The parameter's name (``"k"``).
    value : object
        What the user passed.
    minimum : int
        The smallest value accepted.
    maximum : int
        The largest value accepted, by default :data:`MAX_WIDTH` (the most
        elements of a port).

    Returns
    -------
    int

    Raises
    ------
    ParameterError
        If ``value`` is not an integer (a bool is not) in that range.
    """
    if not is_int(value) or value < minimum or value > maximum:
        bound = f">= {minimum}" if maximum == MAX_WIDTH else f"from {minimum} to {maximum}"
        raise ParameterError(f"{owner} parameter {name!r}: got {value!r}, expected an integer {bound}",
                             name=name, value=value, block=owner)
    return int(value)


def finite_array(owner: str, name: str, value: Any, expected: str = "a real number or array") -> np.ndarray:
    """``value`` as a float array of finite values, else raise naming the parameter.

    The rule is :func:`real_array`'s: numbers and (nested)
    sequences of numbers; bools, strings, complex values with a nonzero
    imaginary part, None and other objects are refused.

    Parameters
    ----------
    owner : str
        Who takes it, for the message (``"Gain"``).
    name : str
        The parameter's name (``"k"``).
    value : object
        What the user passed.
    expected : str
        What is accepted, in words, for the message.

    Returns
    -------
    ndarray
        A new float array.

    Raises
    ------
    ParameterError
        If ``value`` is not real or not finite.
    """
    return real_array(value, owner=owner, name=name, expected=expected, finite=True)


def check_array(owner: str, name: str, value: Any, max_ndim: int) -> np.ndarray:
    """``value`` as a finite, non-empty float array of at most ``max_ndim`` dimensions.

    Parameters
    ----------
    owner : str
        Who takes it, for the message (``"Gain"``).
    name : str
        The parameter's name (``"k"``).
    value : object
        What the user passed.
    max_ndim : int
        0 (a scalar), 1 (a scalar or a vector) or 2 (up to a matrix).

    Returns
    -------
    ndarray
        A new float array.

    Raises
    ------
    ParameterError
        If ``value`` is not real and finite, is empty or has too many dimensions.
    """
    arr = finite_array(owner, name, value)
    if arr.ndim > max_ndim or arr.size == 0:
        kinds = {0: "a scalar", 1: "a scalar or a non-empty 1-D array", 2: "a scalar, vector or matrix"}
        raise ParameterError(f"{owner} parameter {name!r}: got shape {arr.shape}, expected {kinds[max_ndim]}",
                             name=name, value=value, block=owner)
    return arr


def check_initial(owner: str, name: str, value: Any, size: int) -> np.ndarray:
    """An initial state: a scalar (broadcast) or ``size`` finite values.

    Parameters
    ----------
    owner : str
        Who takes it, for the message (``"Gain"``).
    name : str
        The parameter's name (``"k"``).
    value : object
        What the user passed.
    size : int
        The number of state elements.

    Returns
    -------
    ndarray
        ``(size,)``, a new float array.

    Raises
    ------
    ParameterError
        If ``value`` is not real and finite or has another shape.
    """
    arr = finite_array(owner, name, value)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise ParameterError(
            f"{owner} parameter {name!r}: got shape {arr.shape}, expected a scalar or shape ({size},)",
            name=name, value=value, block=owner,
        )
    return arr


__all__ = ["MAX_WIDTH", "check_array", "check_count", "check_initial", "finite_array", "fmt", "is_int", "is_number",
           "real_array"]
