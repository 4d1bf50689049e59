"""A stand-in for the model functions of a generated module (see :mod:`blockflow.compiled.writer`).

Kernels import these names on lines ending in ``# <generated>``; in a
generated module those lines are dropped and the diagram's own functions
stand in their place. This one is a damped oscillator with additive noise
on its velocity, so that a kernel module imports (and runs) on its own::

    x0' = x1,   x1' = -k[0] x0 - k[1] x1 + k[2] dW/dt
"""

from numba import njit

#: The number of states, of noisy state elements and of event guards.
N_STATES = 2
N_NOISE = 1
N_GUARDS = 0


@njit(cache=True)
def rhs(t, x, k, dx):
    """Write the derivative at ``(t, x)`` for parameter values ``k`` into ``dx``."""
    dx[0] = x[1]
    dx[1] = -k[0] * x[0] - k[1] * x[1]


@njit(cache=True)
def drift_diffusion(t, x, k, dx, g):
    """Write the drift into ``dx`` and the noise intensities of the noisy elements into ``g``."""
    rhs(t, x, k, dx)
    g[0] = k[2]


@njit(cache=True)
def guards(t, x, k, g):
    """Write the events' guards into ``g`` (this model has none)."""
