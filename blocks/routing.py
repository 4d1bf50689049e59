"""Signal routing: Mux (stack signals) and Demux (split a signal)."""

from __future__ import annotations

import numpy as np

from blockflow import Block

from ._util import check_widths


class Mux(Block):
    """Stack inputs into one signal: ``y = [u0; u1; ...]``.

    Ports
    -----
    u0 ... u{k-1} : inputs, width 1 each (``inputs`` an int k) or the widths in
        the tuple ``inputs``
    y : output, width the sum of the input widths; depends on every input

    Parameters
    ----------
    inputs : int k, or tuple of input widths such as ``(1, 2)``
    """

    def __init__(self, inputs: int | tuple[int, ...] = 2) -> None:
        super().__init__()
        self.widths = check_widths("Mux", "inputs", inputs)
        self._names = tuple(f"u{i}" for i in range(len(self.widths)))
        for name, w in zip(self._names, self.widths, strict=True):
            self.add_input(name, w)
        self.add_output("y", sum(self.widths))

    def output(self, t, x, u, p):
        return {"y": np.concatenate([u[name] for name in self._names], axis=0)}

    def describe(self) -> str:
        return f"widths {self.widths}"


class Demux(Block):
    """Split one signal into consecutive pieces: ``y0 = u[0:w0]``, ``y1 = u[w0:w0+w1]``, ...

    Ports
    -----
    u : input, width the sum of the output widths
    y0 ... y{k-1} : outputs, width 1 each (``outputs`` an int k) or the widths
        in the tuple ``outputs``; each depends on ``u``

    Parameters
    ----------
    outputs : int k, or tuple of output widths such as ``(1, 2)``
    """

    def __init__(self, outputs: int | tuple[int, ...] = 2) -> None:
        super().__init__()
        self.widths = check_widths("Demux", "outputs", outputs)
        self.add_input("u", sum(self.widths))
        edges = np.cumsum((0, *self.widths))
        self._slices = {
            f"y{i}": slice(int(a), int(b)) for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True))
        }
        for name, w in zip(self._slices, self.widths, strict=True):
            self.add_output(name, w)

    def output(self, t, x, u, p):
        return {name: u["u"][sl] for name, sl in self._slices.items()}

    def describe(self) -> str:
        return f"widths {self.widths}"
