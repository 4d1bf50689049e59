"""Small blocks written here, independent of the library, for engine tests."""

import numpy as np

from blockflow import Block


class Lag(Block):
    """x' = (u - x)/tau, y = x."""

    def __init__(self, tau=1.0, width=1, initial=0.0):
        super().__init__()
        self.add_input("u", width)
        self.add_output("y", width, depends_on=())
        self.add_state("x", width, initial=initial)
        self.add_param("tau", tau, positive=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return (u["u"] - x) / p["tau"]


class Scale(Block):
    """y = k u (direct feedthrough)."""

    def __init__(self, k=1.0, width=1):
        super().__init__()
        self.add_input("u", width)
        self.add_output("y", width)
        self.add_param("k", k)

    def output(self, t, x, u, p):
        return {"y": p["k"] * u["u"]}


class Add(Block):
    """y = u0 + u1."""

    def __init__(self, width=1):
        super().__init__()
        self.add_input("u0", width)
        self.add_input("u1", width)
        self.add_output("y", width)

    def output(self, t, x, u, p):
        return {"y": u["u0"] + u["u1"]}


class Const(Block):
    def __init__(self, value=1.0):
        super().__init__()
        value = np.atleast_1d(np.asarray(value, dtype=float))
        self.add_output("y", value.size)
        self.add_param("value", value)

    def output(self, t, x, u, p):
        value = p["value"]
        if x.ndim > value.ndim:    # a batch: one value for every column
            value = np.broadcast_to(value[:, None], (value.shape[0], *x.shape[1:]))
        return {"y": value}


class Wave(Block):
    """y = sin(omega t)."""

    def __init__(self, omega=1.0):
        super().__init__()
        self.add_output("y", 1)
        self.add_param("omega", omega)

    def output(self, t, x, u, p):
        return {"y": np.multiply.outer(np.ones(1), np.sin(p["omega"] * t))}


class Mixed(Block):
    """Two outputs: ``direct = u`` (feedthrough) and ``held = x`` (none); x' = u - x."""

    def __init__(self):
        super().__init__()
        self.add_input("u", 1)
        self.add_output("direct", 1, depends_on=("u",))
        self.add_output("held", 1, depends_on=())
        self.add_state("x", 1)

    def output(self, t, x, u, p):
        return {"direct": u["u"], "held": x}

    def deriv(self, t, x, u, p):
        return u["u"] - x

