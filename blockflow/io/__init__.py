"""Diagrams as files: the file format, the block registry, expressions, conversion to Python.

* :mod:`blockflow.io.files` -- :func:`~blockflow.io.files.save` and
  :func:`~blockflow.io.files.load` (JSON, YAML), the dict of a diagram;
* :mod:`blockflow.io.registry` -- type names of blocks and names of functions a file may use;
* :mod:`blockflow.io.expressions` -- the small language of functions in files;
* :mod:`blockflow.io.convert` -- :func:`~blockflow.io.convert.to_python`.

This package's ``__init__`` imports nothing, so that the model (which
turns expression strings into :class:`~blockflow.io.expressions.Expression`
objects) can import its modules without a cycle.
"""
