"""simulate's options, checked once: one frozen :class:`RunOptions` instead of two dozen keyword arguments.

:meth:`RunOptions.build` checks what a call of :func:`blockflow.simulate` can
be checked on alone (the span, the times, the seed, the flags, the counts, the
step options, the method's name); :meth:`RunOptions.for_system` completes it
for the system that runs (the default method, the tolerances and what an ODE
method does not take), which needs the system's noise and size. The local run,
the distributed run and each of its chunks read the same object (a chunk gets
a :func:`dataclasses.replace` copy with its own paths), so every check and
message lives here once.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..model.checks import real_array
from ..solvers.sde_methods import SDE_METHODS

__all__ = ["BACKENDS", "MAX_PATHS", "RunOptions"]

#: The most SDE paths in one run (they are integrated at once, as one array).
MAX_PATHS = 2**24
#: simulate's ``backend=`` values: "auto" (the default) runs compiled where it can.
BACKENDS = ("auto", "numba", "python")
_PROGRESS = (True, False, "auto")


@dataclass(frozen=True, eq=False)
class RunOptions:
    """Every option of one run, checked (see :func:`blockflow.simulate` for what each means).

    Built by :meth:`build`; ``resolved`` once :meth:`for_system` has filled
    in the method and the tolerances for a system.

    Attributes
    ----------
    t0, t1 : float
        The span, ``t0 < t1``.
    method : str or None
        The method (None until resolved, when none was given).
    rtol, atol : float, ndarray or None
        The tolerances (None until resolved, when none were given).
    max_step : float
        The longest ODE step (``inf``: no limit).
    first_step, dt : float or None
        The first ODE step; the SDE step.
    t_eval : ndarray or None
        Strictly increasing times inside the span, or None.
    tstops : ndarray
        Extra stops strictly inside the span, sorted, unique.
    divergence_bound : float
        The magnitude at which a run (a column) stops as diverged.
    seed : int or None
        The Brownian seed.
    n_paths, first_path : int
        The paths ``first_path .. first_path + n_paths - 1``.
    noise : bool
        False runs the deterministic part of a noisy diagram.
    progress : bool or "auto"
        The progress display.
    keep : str, tuple of str or None
        What the result keeps (checked by :meth:`SimulationResult.select`).
    backend : str
        One of :data:`BACKENDS`.
    resolved : bool
        Whether :meth:`for_system` made this.
    """

    t0: float
    t1: float
    method: str | None = None
    rtol: Any = None
    atol: Any = None
    max_step: float = np.inf
    first_step: float | None = None
    t_eval: np.ndarray | None = None
    tstops: np.ndarray = field(default_factory=lambda: np.zeros(0))
    divergence_bound: float = 1e6
    dt: float | None = None
    seed: int | None = None
    n_paths: int = 1
    first_path: int = 0
    noise: bool = True
    progress: bool | str = False
    keep: str | tuple[str, ...] | None = None
    backend: str = "auto"
    resolved: bool = False

    @classmethod
    def build(cls, tspan, *, method: str | None = None, rtol: float | None = None, atol: Any = None,
              max_step: float = np.inf, first_step: float | None = None, t_eval=None, tstops=None,
              divergence_bound: float = 1e6, dt: float | None = None, seed: int | None = None, n_paths: int = 1,
              first_path: int = 0, noise: bool = True, progress: bool | str = False,
              keep: str | Sequence[str] | None = None, lockstep: bool = False, backend: str = "auto",
              stacklevel: int = 2) -> RunOptions:
        """The options of one ``simulate`` call, each checked (the same messages as ever).

        ``lockstep=True`` is deprecated: it warns (:class:`DeprecationWarning`,
        at ``stacklevel`` above this call) and every column runs on its own
        steps. The other arguments are :func:`blockflow.simulate`'s.

        Raises
        ------
        ParameterError
            An option out of its range, naming it, the value and what it takes.
        """
        t0, t1 = check_tspan(tspan)
        first_path = check_count("first_path", first_path, 0)
        divergence_bound = _positive("divergence_bound", divergence_bound)
        n_paths = check_count("n_paths", n_paths, 1, MAX_PATHS)
        seed = check_seed(seed)
        noise = check_flag("noise", noise)
        if check_flag("lockstep", lockstep):
            warnings.warn("simulate: lockstep=True is deprecated and does nothing: every column of a batch runs "
                          "on its own steps (the result may differ from shared steps by the method's error); "
                          "drop the argument", DeprecationWarning, stacklevel=stacklevel + 1)
        backend = check_flag("backend", backend, BACKENDS)
        progress = check_flag("progress", progress, _PROGRESS)
        return cls(t0, t1, method=_check_method_name(method), rtol=rtol, atol=atol,
                   max_step=_positive("max_step", max_step, finite=False),
                   first_step=None if first_step is None else _positive("first_step", first_step),
                   t_eval=_check_t_eval(t_eval, t0, t1), tstops=_check_tstops(tstops, t0, t1),
                   divergence_bound=divergence_bound, dt=None if dt is None else _positive("dt", dt), seed=seed,
                   n_paths=n_paths, first_path=first_path, noise=noise, progress=progress,
                   keep=tuple(keep) if isinstance(keep, list) else keep, backend=backend)

    @property
    def tspan(self) -> tuple[float, float]:
        """``(t0, t1)``."""
        return self.t0, self.t1

    @property
    def sde(self) -> bool:
        """Whether the (resolved) method is an SDE method."""
        return self.method in SDE_METHODS

    def for_system(self, system) -> RunOptions:
        """These options completed for ``system``: its default method, the tolerances, the ODE checks.

        Parameters
        ----------
        system : System
            What runs (its parameters, and batch, set).

        Returns
        -------
        RunOptions
            ``resolved``; ``dt`` set for a fixed-step SDE method without one.

        Raises
        ------
        ParameterError
            Tolerances out of range or of the wrong shape; an SDE option (``n_paths``,
            ``dt``, ``first_path``) with an ODE method; ``first_step`` with an SDE method.
        """
        method = self.method
        if method is None:
            method = ("SRA1" if system.is_additive else "Milstein") if system.has_noise and self.noise else "RK45"
        sde = method in SDE_METHODS
        rtol = (1e-3 if sde else 1e-6) if self.rtol is None else self.rtol
        atol = (1e-3 if sde else 1e-9) if self.atol is None else self.atol
        rtol, atol = _check_tolerances(rtol, atol, system.n_states, bool(system.param_batch) or sde)
        dt = self.dt
        if sde:
            if self.first_step is not None:
                raise ParameterError(f"simulate: first_step is for ODE methods; {method!r} takes dt= (or is "
                                     "adaptive)", name="first_step", value=self.first_step)
            if dt is None and not SDE_METHODS[method].embedded:   # no error estimate: fixed steps
                dt = (self.t1 - self.t0) / 4096
        else:
            _check_ode_options(method, self.n_paths, dt, self.first_path)
        return replace(self, method=method, rtol=rtol, atol=atol, dt=dt, resolved=True)


def _real(name: str, value, expected: str) -> np.ndarray:
    """A simulate option as a float array (bools, strings and NaN refused)."""
    return real_array(value, owner="simulate", name=name, expected=expected, option=True)


def _positive(name: str, value, *, finite: bool = True) -> float:
    if type(value) is float and value > 0 and (not finite or value < math.inf):
        return value          # what real_array makes of it, ~10x faster (every simulate checks four of these)
    arr = real_array(value, owner="simulate", name=name, expected="a number > 0", finite=finite, option=True)
    if arr.ndim != 0 or not arr > 0:          # NaN fails too
        raise ParameterError(f"simulate: {name} got {value!r}, expected a number > 0", name=name, value=value)
    return float(arr)


def check_tspan(tspan) -> tuple[float, float]:
    """``(t0, t1)`` as floats with ``t0 < t1``, or a :class:`ParameterError`."""
    if type(tspan) in (tuple, list) and len(tspan) == 2 and all(map(_plain_number, tspan)):
        t0, t1 = float(tspan[0]), float(tspan[1])
        if t1 > t0 and math.isfinite(t0) and math.isfinite(t1):
            return t0, t1     # what real_array makes of them; anything else takes the checks below
    arr = _real("tspan", tspan, "(t0, t1), two finite times")
    if arr.shape != (2,) or not arr[1] > arr[0]:
        raise ParameterError(f"simulate: tspan got {tspan!r}, expected (t0, t1) with t0 < t1",
                             name="tspan", value=tspan)
    return float(arr[0]), float(arr[1])


def _plain_number(value) -> bool:
    """A Python float, or an int that a float holds exactly (bools are not: their type is bool)."""
    return type(value) is float or (type(value) is int and -2**53 <= value <= 2**53)


def _check_t_eval(t_eval, t0: float, t1: float):
    if t_eval is None:
        return None
    values = _real("t_eval", t_eval, "a 1-D array of finite times")
    if values.ndim != 1 or values.size == 0:
        raise ParameterError(f"simulate: t_eval got shape {values.shape}, expected a 1-D array of times",
                             name="t_eval", value=t_eval)
    if np.any(np.diff(values) <= 0):
        raise ParameterError("simulate: t_eval must be strictly increasing", name="t_eval", value=t_eval)
    if values[0] < t0 or values[-1] > t1:
        raise ParameterError(
            f"simulate: t_eval spans [{values[0]:g}, {values[-1]:g}], expected times inside tspan [{t0:g}, {t1:g}]",
            name="t_eval", value=t_eval)
    return values


def _check_tstops(tstops, t0: float, t1: float) -> np.ndarray:
    if tstops is None:
        return np.zeros(0)
    values = _real("tstops", tstops, "a 1-D array of finite times")
    if values.ndim > 1:
        raise ParameterError(f"simulate: tstops got shape {values.shape}, expected a 1-D array of times",
                             name="tstops", value=tstops)
    values = np.unique(values.ravel())
    return values[(values > t0) & (values < t1)]


def check_seed(seed):
    """``seed`` as an int >= 0 (or None), or a :class:`ParameterError` saying why a generator is not one."""
    if seed is None:
        return None
    if isinstance(seed, np.random.Generator | np.random.RandomState | np.random.SeedSequence):
        raise ParameterError(
            f"simulate: seed got a {type(seed).__name__}, expected an integer >= 0: each Brownian path is a "
            "function of (seed, path, t), so the seed must be a number (e.g. seed=int(rng.integers(2**32)))",
            name="seed", value=seed)
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ParameterError(f"simulate: seed got {seed!r}, expected None or an integer >= 0", name="seed",
                             value=seed)
    return int(seed)


def check_flag(name: str, value, allowed=(True, False)):
    """``value`` if it is one of ``allowed`` (a numpy bool as a bool), else a :class:`ParameterError`."""
    if isinstance(value, np.bool_):
        value = bool(value)
    if not any(value is a or (isinstance(value, str) and value == a) for a in allowed):
        raise ParameterError(f"simulate: {name} got {value!r}, expected one of {list(allowed)}", name=name,
                             value=value)
    return value


def check_count(name: str, value, lowest: int, highest: int | None = None) -> int:
    """An integer option from ``lowest`` to ``highest`` (bools refused)."""
    if (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lowest
            or (highest is not None and value > highest)):
        expected = f"an integer from {lowest} to {highest:,}" if highest is not None else f"an integer >= {lowest}"
        raise ParameterError(f"simulate: {name} got {value!r}, expected {expected}", name=name, value=value)
    return int(value)


def _check_method_name(method) -> str | None:
    if method is None:
        return None
    from ..solvers.ode import ODE_METHODS  # here: solvers.ode loads scipy.integrate, not needed at import

    if not isinstance(method, str) or (method not in ODE_METHODS and method not in SDE_METHODS):
        raise ParameterError(
            f"simulate: method {method!r} is not known; ODE methods are {list(ODE_METHODS)}, "
            f"SDE methods are {list(SDE_METHODS)}", name="method", value=method
        )
    return method


def _check_tolerances(rtol, atol, n_states: int, batched: bool):
    rtol = _positive("rtol", rtol)
    if type(atol) is float and 0 < atol < math.inf:
        return rtol, atol     # as below, without the array
    atol_arr = _real("atol", atol, "a number > 0, or one per state")
    if atol_arr.ndim == 0 or (atol_arr.shape == (n_states,) and not batched):
        if not np.all(atol_arr > 0):
            raise ParameterError(f"simulate: atol got {atol!r}, expected values > 0", name="atol", value=atol)
        return rtol, (float(atol_arr) if atol_arr.ndim == 0 else atol_arr)
    raise ParameterError(f"simulate: atol got shape {atol_arr.shape}, expected a number"
                         + ("" if batched else f" or shape ({n_states},)"), name="atol", value=atol)


def _check_ode_options(method: str, n_paths: int, dt, first_path: int = 0) -> None:
    if first_path:
        raise ParameterError(f"simulate: first_path={first_path} picks SDE paths; {method!r} runs no paths",
                             name="first_path", value=first_path)
    if n_paths > 1:
        raise ParameterError(
            f"simulate: n_paths={n_paths} needs an SDE method; {method!r} integrates the deterministic part",
            name="n_paths", value=n_paths)
    if dt is not None:
        raise ParameterError(f"simulate: dt is for SDE methods; {method!r} chooses its own steps (see max_step)",
                             name="dt", value=dt)
