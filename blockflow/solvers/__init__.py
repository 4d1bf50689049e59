"""Integrators.

``ode.py``
    The ODE loop over scipy's solvers (``solve_ivp`` methods stepped one by
    one, and the compiled DOPRI codes).
``ode_batch.py``
    A parameter batch with an explicit Runge–Kutta method on the reference
    path: one scipy run per variant, assembled into one batch result.
``sde.py``
    The one SDE loop; the methods are step classes in ``sde_methods.py``
    (registered in ``SDE_METHODS``), its per-column recording and
    divergence guard in ``sde_columns.py``; the Brownian motion is
    ``brownian.py``.
``solution.py``
    The one :class:`~blockflow.solvers.solution.Solution` both paths return.
``status.py``
    Every status and message a run can end with.
"""
