"""The compiled loops (numba), as ordinary modules.

Each is appended, as text, to every generated module (see
:mod:`blockflow.compiled.module`), where it calls the model's functions as
globals; here each imports them from the stand-in :mod:`._model` on a line
ending in ``# <generated>``, which the generated module leaves out.
"""
