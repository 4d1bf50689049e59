"""Noise sources that are proper SDE states."""

from __future__ import annotations

import numpy as np

from blockflow import Block

from ._util import check_array, check_count, check_initial, fmt


class Noise(Block):
    """Band-limited noise: an Ornstein–Uhlenbeck process (std, correlation time).

    ``d x = -x/tau dt + std sqrt(2/tau) dW``,  ``y = x``.

    In steady state ``y`` is Gaussian with mean 0, standard deviation ``std``
    and autocorrelation ``std² exp(-|s|/tau)`` (power spectral density
    ``2 std² tau / (1 + (omega tau)²)``): white noise filtered by a first-order
    lag of time constant ``tau``. Its state starts at ``initial`` (0 by
    default), and reaches the stationary spread after a few ``tau``. Being a
    state of the SDE, it is integrated with the rest of the diagram, so its
    statistics do not depend on the solver's step. For deterministic
    "noise" use a ``Source``.

    Ports
    -----
    y : output, width ``width`` (one independent process per channel)

    States
    ------
    x : ``width`` noisy states

    Parameters
    ----------
    std : stationary standard deviation, scalar >= 0
    tau : correlation time, scalar > 0
    width : number of independent channels (constructor argument)
    initial : initial state, scalar or (width,) (constructor argument)
    """

    def __init__(self, std: float = 1.0, tau: float = 1.0, width: int = 1, initial=0.0) -> None:
        super().__init__()
        check_array("Noise", "std", std, max_ndim=0)
        check_array("Noise", "tau", tau, max_ndim=0)
        width = check_count("Noise", "width", width)
        self.add_output("y", width, depends_on=())
        self.add_state("x", width, initial=check_initial("Noise", "initial", initial, width))
        self.add_param("std", std, nonnegative=True)
        self.add_param("tau", tau, positive=True)
        self.add_noise("x", additive=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return -x / p["tau"]

    def diffusion(self, t, x, u, p):
        return np.broadcast_to(p["std"] * np.sqrt(2.0 / p["tau"]), x.shape)

    def describe(self) -> str:
        values = self.param_values()
        return f"Ornstein-Uhlenbeck, std={fmt(values['std'])}, tau={fmt(values['tau'])}"
