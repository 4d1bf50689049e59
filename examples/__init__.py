"""Runnable examples, importable as modules from the repository root.

``from examples import mrac`` gives the founding example's diagrams;
``examples.mrac_reference`` is the same loop written by hand in numpy (the
independent reference of the tests and benchmarks). Each example also runs as
a script: ``python examples/mrac.py --out figures``.
"""
