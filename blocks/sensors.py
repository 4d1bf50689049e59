"""Sensor models."""

from __future__ import annotations

from blockflow import Block

from ._util import check_array, check_count, fmt


class Sensor(Block):
    """First-order sensor lag ``1/(tau s + 1)``: ``x' = (u - x)/tau``, ``y = x``.

    Ports
    -----
    u : input (the measured quantity), width ``width``
    y : output (the measurement), width ``width``, ``depends_on=()``

    States
    ------
    x : ``width`` states, initially 0

    Parameters
    ----------
    tau : time constant, scalar > 0
    width : number of channels (constructor argument)
    """

    def __init__(self, tau: float, width: int = 1) -> None:
        super().__init__()
        check_array("Sensor", "tau", tau, max_ndim=0)
        width = check_count("Sensor", "width", width)
        self.add_input("u", width)
        self.add_output("y", width, depends_on=())
        self.add_state("x", width)
        self.add_param("tau", tau, positive=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return (u["u"] - x) / p["tau"]

    def describe(self) -> str:
        return f"1/(tau s + 1), tau={fmt(self.param_values()['tau'])}"
