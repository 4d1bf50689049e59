"""The compiled backend: ``simulate(..., backend="numba")``.

The whole simulation loop runs in machine code: the diagram's right-hand
side, drift and noise intensities are generated as numba functions from
the graphs the blocks' numpy methods trace to (:mod:`.writer`), in a small
module per diagram structure (:mod:`.module`), cached on disk; the
integration loops (:mod:`.kernels`: one explicit Runge–Kutta loop taking the
steps of scipy's RK23, RK45 and DOP853 from their tableaux, Euler–Maruyama,
Milstein and SRA1 on the Brownian tree of the Python backend) are ordinary
cached modules that call the model's functions by address, so they are
compiled once per machine. Parameters are arguments of the compiled
functions: a new value, batch or grid never recompiles.
Batches (variants, paths, grids) run their columns in parallel, each on
its own steps.

How a block takes part: its methods are traced once per structure
(:mod:`blockflow.compiler.tracer`) and the traced graph is written out as
numba code; a block whose methods do not trace is refused, naming the
block, the method and the line where tracing stopped. A user's function
inside ``Source`` and ``Function`` is an opaque call of the graph, which
numba compiles (a function numba cannot compile is refused, naming the
block) to fail as it does in Python (:mod:`.userfunc`, :mod:`.failures`); its cache key covers
everything it reads. A damaged disk cache is compiled anew, an unusable
cache directory refused (:mod:`.module`), and Ctrl-C stops a run
(:mod:`.slices`).

``backend="numba"`` refuses what it cannot run (:class:`NotCompilable`,
naming the block or option and the reason); ``backend="auto"`` (the
default) runs such a diagram on the reference path, silently: the result's
``backend`` and ``backend_reason`` say which ran and why
(:func:`compiled_or_reason`).
numba is a dependency of blockflow; where a broken install cannot import
it, ``backend="numba"`` raises :class:`~blockflow.errors.OptionalDependencyError`
saying so and how to reinstall it.
"""

from __future__ import annotations

import re
import types
from dataclasses import dataclass, replace

import numpy as np

from ..errors import OptionalDependencyError
from .writer import ModelCode, NotCompilable, model_values, write_model

__all__ = ["BACKENDS", "COMPILED_METHODS", "CompiledModel", "NotCompilable", "compile_stats", "compiled_or_reason",
           "prepare"]

#: simulate's ``backend=`` values.
BACKENDS = ("python", "numba", "auto")
#: The methods the compiled loops implement.
#: The explicit Runge–Kutta methods among them (one loop, :mod:`.kernels.rk`).
RK_COMPILED = ("RK23", "RK45", "DOP853")
COMPILED_METHODS = (*RK_COMPILED, "EM", "Milstein", "SRA1")
_EXTRA = "reinstall it (pip install --force-reinstall numba)"


def numba_available() -> bool:
    """Whether numba can be imported (it is a dependency of blockflow; a broken install may still lack it)."""
    return not numba_import_error()


def numba_import_error() -> str:
    """Why numba cannot be imported here ('' when it can): the ImportError's words."""
    try:
        import numba  # noqa: F401
    except ImportError as exc:
        return f"{type(exc).__name__}: {exc}"
    return ""


def _require_numba() -> None:
    if not numba_available():
        why = numba_import_error() or "numba cannot be imported"
        raise OptionalDependencyError(f"backend='numba' needs numba, a dependency of blockflow that cannot be "
                                      f"imported here ({why}): {_EXTRA}; backend='python' runs without it")


@dataclass
class CompiledModel:
    """A system's generated module and the values its compiled functions read.

    Attributes
    ----------
    module : module
        The generated module (the model's functions, see :mod:`.module`).
    k : ndarray
        ``(V, nk)`` parameter values, one row per variant (V = 1 without a batch).
    noise_index : ndarray
        ``(n_noise,)`` int64, the state rows of the noisy elements.
    code : ModelCode
        What :func:`.writer.write_model` wrote.
    """

    module: object
    k: np.ndarray
    noise_index: np.ndarray
    code: ModelCode

    def address(self, name: str) -> int:
        """The address of the model's function ``name`` as a cfunc (compiled, or loaded from numba's
        cache, on the first request), for the kernels' :func:`~.kernels.calls.call4` / ``call5``.

        ``name`` is a key of :attr:`ModelCode.exports` (``"rhs"``, ``"drift_diffusion"``,
        ``"guards"``, an instant's function name).
        """
        made = self.module.__dict__.setdefault("_cfuncs", {})
        found = made.get(name)
        if found is None:
            from numba import cfunc

            from .kernels.calls import SIGNATURE4, SIGNATURE5

            sizes = self.code.exports[name]
            signature = SIGNATURE4 if len(sizes) == 3 else SIGNATURE5
            found = made[name] = cfunc(signature, cache=True, error_model="numpy")(self._wrapper(name))
        return found.address

    def _wrapper(self, name: str):
        """The module's ``{name}_c`` (pointers to arrays, then ``name``), as the cfunc compiles it: with ``name``
        inlined, so that a new structure compiles each exported function once (its cfunc) instead of twice (a
        dispatcher, with Python and C wrappers of its own, then the cfunc calling it), about a third less time.
        A model that calls a user's function keeps its call: its bodies hold ``try``, which numba does not inline.
        The numbers are the same: the same code in one LLVM function (and the cache is of the same text)."""
        wrapper = getattr(self.module, f"{name}_c")
        if self.code.users:
            return wrapper
        from numba import njit

        space = dict(vars(self.module))
        space[name] = njit(inline="always", error_model="numpy")(getattr(self.module, name).py_func)
        inlined = types.FunctionType(wrapper.__code__, space, wrapper.__name__)
        inlined.__qualname__, inlined.__module__ = wrapper.__qualname__, wrapper.__module__
        return inlined

    def addresses(self, *names: str) -> np.ndarray:
        """``(len(names),)`` int64: :meth:`address` of each name, the kernels' ``fns`` argument."""
        return np.array([self.address(name) for name in names], dtype=np.int64)

    def kernel_fns(self, *, sde: bool = False, events: bool = False) -> np.ndarray:
        """The kernels' ``fns``: the addresses of ``rhs``, ``drift_diffusion`` and ``guards``, in that
        order (:mod:`.kernels`); the ones a run does not call are 0 (their cfuncs are not compiled)."""
        made = self.module.__dict__.setdefault("_fns", {})
        key = (sde, events)
        if key not in made:
            made[key] = np.array([self.address("rhs"), self.address("drift_diffusion") if sde else 0,
                                  self.address("guards") if events else 0], dtype=np.int64)
        return made[key]


def compile_stats() -> dict:
    """What numba compiled in this process (see :func:`.module.compile_stats`)."""
    from .module import compile_stats as stats

    return stats()


def _has_formulas(method: str) -> bool:
    """Whether ``method`` is a registered SDE method that states its step as formulas (then the SDE
    kernels compile it, a user's method too)."""
    from ..solvers.sde_methods import SDE_METHODS

    kind = SDE_METHODS.get(method)
    return kind is not None and kind.end_drift is not None and kind.end_noise is not None


def _why_not(system, method: str, *, hybrid: bool) -> str:
    """Why the compiled loops cannot run this (system, method) ('' when they can)."""
    if method not in COMPILED_METHODS and not _has_formulas(method):
        return f"method {method!r} has no compiled loop (compiled methods are {list(COMPILED_METHODS)})"
    return ""


def prepare(system, backend: str, method: str, *, hybrid: bool = False):
    """The :class:`CompiledModel` that runs ``system`` with ``method``, or None for the reference path.

    ``prepare(...)`` is ``compiled_or_reason(...)[0]``: see there.
    """
    return compiled_or_reason(system, backend, method, hybrid=hybrid)[0]


def compiled_or_reason(system, backend: str, method: str, *, hybrid: bool = False):
    """``(model, reason)``: the :class:`CompiledModel` that runs ``system`` with ``method`` and the
    sentence ``"compiled"``, or None and why the reference path runs instead.

    Parameters
    ----------
    system : System
        The compiled system (parameters set).
    backend : str
        ``"python"``, ``"numba"`` or ``"auto"``.
    method : str
        The integration method (a compiled loop's name: "RK45", not "dopri5").
    hybrid : bool
        Whether the run has instants (breakpoints, tstops, sample hits, events).

    Returns
    -------
    model : CompiledModel or None
        None for ``backend="python"``, for a system without states, and for
        ``"auto"`` when the system cannot be compiled (no warning: the reason says why).
    reason : str
        ``"compiled"``, or why the reference path runs: the option, the method,
        the block and line that does not trace, numba missing.

    Raises
    ------
    NotCompilable
        ``backend="numba"`` and the system or method cannot be compiled.
    OptionalDependencyError
        ``backend="numba"`` where numba cannot be imported.
    """
    if backend == "python":
        return None, "backend='python' asked for: the reference path"
    if not numba_available():
        if backend == "numba":
            _require_numba()
        return None, (f"numba cannot be imported ({numba_import_error() or 'a broken install'}): the reference "
                      "path ran; reinstall numba (pip install --force-reinstall numba)")
    if not system.n_states:
        return None, "no states to integrate: the signals are evaluated, on every backend alike"
    why = _why_not(system, method, hybrid=hybrid)
    try:
        if why:
            raise NotCompilable(f"backend='numba' cannot run this: {why}; backend='python' (or 'auto') runs it")
        return _model_of(system), "compiled"
    except NotCompilable as exc:
        if backend == "numba":
            raise
        return None, why or str(exc)


#: Generated models kept per compile, one per pattern (as the system's own structures).
_MODELS_KEPT = 32


def _model_of(system) -> CompiledModel:
    """The generated module of ``system``'s structure, with its names bound and its values
    (kept with the system: a System never changes, and ``with_params`` makes a new one).

    The code depends on the pattern only (the traces, which parameters are batched), so the
    systems derived from one compile (``with_params``, a parameter batch) share the code written
    for their pattern; only ``k`` is written anew (:func:`.writer.model_values`). A loop over
    ``simulate(system, params=...)`` then costs what the loop without ``params=`` costs.
    """
    found = system._structures.get("numba")
    if found is None:
        cache = system._shared.setdefault("numba", {})
        key = system._leaf_values.key()
        made = cache.get(key)
        if made is None:
            if len(cache) >= _MODELS_KEPT:
                cache.pop(next(iter(cache)))
            found = _new_model(system)
            cache[key] = (found, system._p)
        else:
            model, written_for = made
            if model.k.shape[0] == (system.param_batch or 1):
                # A derived system keeps the dicts of the leaves it did not change (System._derive).
                changed = [i for i, (a, b) in enumerate(zip(written_for, system._p, strict=True)) if a is not b]
                k = model_values(model.code, system, base=model.k, leaves=changed)
            else:
                k = model_values(model.code, system)
            found = replace(model, k=k)
        system._structures["numba"] = found
    return found


def _new_model(system) -> CompiledModel:
    from .module import load

    code = write_model(system)
    module = load(code.source)
    _bind_names(module, code)
    model = CompiledModel(module, code.k, np.asarray(system.noise_index, dtype=np.int64), code)
    _probe(model)
    return model


def _probe(model: CompiledModel) -> None:
    """Compile (or load) the model's right-hand side (its cfunc, which the kernels call) now, so that a user's
    function numba cannot compile is refused when the backend is chosen (and ``backend="auto"`` can still run
    on the Python backend)."""
    call(model, model.address, "rhs")


def _bind_names(module, code: ModelCode) -> None:
    """Give the module the Python objects its code calls (compiled by numba where they are plain functions)."""
    from .userfunc import compile_user

    for name, obj in code.names.items():
        if getattr(module, name, None) is not None:
            continue                  # the same text: the same fingerprints, so the same objects
        if name in code.users:
            try:
                obj = compile_user(obj)       # Python's error model and bounds checks (see .userfunc)
            except Exception as exc:
                raise NotCompilable(f"backend='numba': block {code.owners[name]!r}: numba cannot take its function "
                                    f"({type(exc).__name__}: {exc}); backend='python' runs it",
                                    block=code.owners[name]) from None
        # Ufuncs, math's builtins, numbers and arrays are globals numba resolves itself.
        setattr(module, name, obj)


def call(model: CompiledModel, kernel, *args):
    """``kernel(*args)``; numba failing to compile the model (a user's function it cannot type) is a
    :class:`NotCompilable` naming the blocks whose Python functions the model calls, and a damaged cache
    is discarded and compiled anew (:func:`.module.repairing`); a Ctrl-C during the call is raised when
    it returns (:func:`.slices.sigint_deferred`)."""
    from numba.core.errors import NumbaError

    from .module import repairing
    from .slices import sigint_deferred

    try:
        with sigint_deferred():
            return repairing(model.module, kernel, *args)
    except NumbaError as exc:
        owners = sorted(set(model.code.owners.values()))
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        # numba's message: a stage line, then the cause ("Untyped global name 'f'", "No implementation ...").
        first = " ".join(lines[:3])
        hint = (f"; the model calls the Python functions of {owners}: numba must compile them "
                "(numpy and math on floats and arrays, no Python objects)") if owners else ""
        raise NotCompilable(f"backend='numba': numba could not compile this diagram ({type(exc).__name__}: "
                            f"{first}){hint}; backend='python' runs it", block=owners[0] if owners else None) from None
