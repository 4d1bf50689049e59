"""Adaptation laws for adaptive control."""

from __future__ import annotations

from typing import Any

from blockflow import Block

from ._util import check_array, check_count, check_initial, fmt


class GradientAdapter(Block):
    """Gradient (MIT-rule) parameter adaptation for MRAC: ``theta' = -gamma e w``.

    ``e`` is the tracking error and ``w`` the regressor; the estimate
    ``theta`` is the state and the output.

    Ports
    -----
    e : input, the error, width 1
    w : input, the regressor, width ``n``
    theta : output, the parameter estimate, width ``n``, ``depends_on=()``

    States
    ------
    theta : ``n`` states, labels ``theta[0] ... theta[n-1]``

    Parameters
    ----------
    n : number of adapted parameters (constructor argument)
    gamma : adaptation gain, scalar >= 0
    initial : initial estimate, scalar or (n,) (constructor argument)
    """

    def __init__(self, n: int, gamma: float, initial: Any = 0.0) -> None:
        super().__init__()
        n = check_count("GradientAdapter", "n", n)
        check_array("GradientAdapter", "gamma", gamma, max_ndim=0)
        self.add_input("e", 1)
        self.add_input("w", n)
        self.add_output("theta", n, depends_on=())
        self.add_state("theta", n, initial=check_initial("GradientAdapter", "initial", initial, n))
        self.add_param("gamma", gamma, nonnegative=True)

    def output(self, t, x, u, p):
        return {"theta": x}

    def deriv(self, t, x, u, p):
        return -p["gamma"] * u["e"] * u["w"]

    def describe(self) -> str:
        return f"theta' = -gamma e w, gamma={fmt(self.param_values()['gamma'])}"
