"""Where numba caches the kernels, and when a cached kernel is stale.

numba keys a cached function by the text of *its own* file: a kernel that
calls (and inlines) a function of another kernel file keeps its cached
machine code when only that other file changes -- after an upgrade of
blockflow, or an edit, it would run the old code, or crash on a changed
signature. :class:`KernelCacheLocator` keys every kernel by the text of
*all* the kernel files together (:func:`kernels_stamp`), and keeps them in
:func:`kernel_cache_dir` rather than beside the installed package, which
may be read-only. The kernels do not depend on any diagram, so one folder
serves every project and virtual environment of the user: they compile once
per machine (and again only when blockflow's kernels or numba change).

:func:`install` puts the locator first in numba's list; it must run before
any kernel module is imported (``kernels/__init__.py`` does it), since
numba picks a function's locator when it is decorated.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

from numba.core import caching

__all__ = ["KERNELS_DIR", "KernelCacheLocator", "install", "kernel_cache_dir", "kernels_stamp"]

#: The folder of the kernel files.
KERNELS_DIR = Path(__file__).resolve().parent


def stamp_of(folder: Path) -> str:
    """The sha256 of the text of every ``*.py`` file in ``folder``, in name order."""
    digest = hashlib.sha256()
    for path in sorted(Path(folder).glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


@functools.cache
def kernels_stamp() -> str:
    """:func:`stamp_of` the kernel files: a cached kernel is valid for exactly these texts."""
    return stamp_of(KERNELS_DIR)


def kernel_cache_dir() -> Path:
    """Where the kernels are cached: ``$BLOCKFLOW_KERNEL_CACHE_DIR`` when set, else
    ``$XDG_CACHE_HOME/blockflow/kernels`` (``~/.cache/blockflow/kernels``).

    Read when a kernel module is imported. A diagram's own generated code is kept apart,
    in :func:`blockflow.compiled.module.cache_dir` (``$BLOCKFLOW_CACHE_DIR``).
    """
    root = os.environ.get("BLOCKFLOW_KERNEL_CACHE_DIR")
    if root:
        return Path(root)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "blockflow" / "kernels"


class KernelCacheLocator(caching._CacheLocator):
    """numba's cache locator for the functions of :data:`KERNELS_DIR` (None for every other file)."""

    def __init__(self, py_func, py_file: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(kernel_cache_dir())

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> str:
        return kernels_stamp()

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        if not py_file or Path(os.path.abspath(py_file)).parent != KERNELS_DIR:
            return None
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:           # an unusable cache directory: numba's own locators take over
            return None
        return self


def install() -> None:
    """Put :class:`KernelCacheLocator` first among numba's cache locators (once)."""
    classes = caching.CacheImpl._locator_classes
    if KernelCacheLocator not in classes:
        classes.insert(0, KernelCacheLocator)
