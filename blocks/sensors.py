"""Sensor models."""

from __future__ import annotations

import numpy as np

from blockflow import Block

from ._util import check_array, check_count, fmt


class Sensor(Block):
    """First-order sensor lag ``1/(tau s + 1)``, optionally with white noise on its state.

    ``d x = (u - x)/tau dt + sigma dW``,  ``y = x``.

    Without ``noise`` the block is the deterministic lag ``x' = (u - x)/tau``.
    With ``noise=sigma`` each channel's state is driven by its own Wiener
    process of intensity ``sigma`` (additive noise): for a constant input
    ``u`` the state is an Ornstein–Uhlenbeck process with stationary
    standard deviation ``sigma * sqrt(tau / 2)``.

    Ports
    -----
    u : input (the measured quantity), width ``width``
    y : output (the measurement), width ``width``, ``depends_on=()``

    States
    ------
    x : ``width`` states, initially 0 (noisy when ``noise`` is given)

    Parameters
    ----------
    tau : time constant, scalar > 0
    width : number of channels (constructor argument)
    noise : intensity sigma of the white noise on the state, scalar >= 0; a
        parameter only when given (constructor argument otherwise)
    """

    def __init__(self, tau: float, width: int = 1, noise: float | None = None) -> None:
        super().__init__()
        check_array("Sensor", "tau", tau, max_ndim=0)
        width = check_count("Sensor", "width", width)
        self.add_input("u", width)
        self.add_output("y", width, depends_on=())
        self.add_state("x", width)
        self.add_param("tau", tau, positive=True)
        if noise is not None:
            check_array("Sensor", "noise", noise, max_ndim=0)
            self.add_param("noise", noise, nonnegative=True)
            self.add_noise("x", additive=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return (u["u"] - x) / p["tau"]

    def diffusion(self, t, x, u, p):
        return np.broadcast_to(p["noise"], x.shape)

    def describe(self) -> str:
        values = self.param_values()
        text = f"1/(tau s + 1), tau={fmt(values['tau'])}"
        return text + (f", noise sigma={fmt(values['noise'])}" if "noise" in values else "")
