"""The compiled loops (numba), as ordinary cached modules, compiled once per machine.

They do not depend on the diagram: a kernel receives the model's functions
as their addresses, an int64 array ``fns`` (``fns[0]`` the model's ``rhs``,
``fns[1]`` its ``drift_diffusion``, ``fns[2]`` its ``guards``; one a run
does not call may be 0; see :meth:`blockflow.compiled.CompiledModel.kernel_fns`),
and calls them with :func:`.calls.call4` / :func:`.calls.call5`. So each
kernel has one numba signature for every diagram, and ``cache=True`` caches
it once: a new diagram structure compiles only its own small model module.

:mod:`.rk` one explicit Runge–Kutta step for every method (tableaux as data),
:mod:`.ode` the ODE runs built on it, :mod:`.ode_support` what those runs share
(guard scans, buffers), :mod:`.sde` and :mod:`.brownian` the SDE loops.

They are cached in ``cache_dir()/kernels``, keyed by the text of all the kernel
files together (:mod:`.cache`): a kernel inlines functions of other kernel files,
which numba's own key (the function's file) would not see change.
"""

from .cache import install as _install_cache_locator

_install_cache_locator()
