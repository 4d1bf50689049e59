"""A virtual Brownian tree: W(t) and its time integral as a deterministic
function of (seed, path, t).

The interval ``[t0, t1]`` is bisected recursively. Each node ``[s, u]`` of
length ``h`` holds ``W_s``, ``W_u``, the running integral ``∫_{t0}^s W dr`` and
the space-time Lévy area

    H_{s,u} = (1/h) ∫_s^u (W_r - W_s - (r - s)/h W_{s,u}) dr  ~  N(0, h/12),

which is independent of ``W_{s,u}``. Splitting a node at its midpoint ``t``
draws ``Z ~ N(0, h/16)`` and ``D ~ N(0, h/48)`` (Gaussian conditioning, cf.
Foster 2020, Thm 6.1.6):

    W_{s,t} = W_{s,u}/2 + 3/2 H_{s,u} + Z,
    H_{s,t} = H_{s,u}/4 - Z/2 + D,      H_{t,u} = H_{s,u}/4 - Z/2 - D.

The normals of node (level, index) come from a Philox stream keyed by the seed
whose counter names the node, drawn path by path: so the value at any time is
the same whatever the order of queries (a rejected step re-queries a shorter
one, and the path stays consistent: "rejection sampling with memory" for free),
and path k does not depend on the number of paths. Times are on the dyadic
grid of ``[t0, t1]`` at level :data:`GRID_LEVEL`; queries at coarse dyadic times
(fixed steps of ``(t1 - t0)/2^k``, the quantised adaptive steps) need few
bisections, and the stack of the last query's ancestors is reused.
"""

from __future__ import annotations

import numpy as np

#: Resolution of the time grid: (t1 - t0) / 2**GRID_LEVEL.
GRID_LEVEL = 40


class _Node:
    __slots__ = ("level", "index", "w_s", "w_u", "i_s", "h_area")

    def __init__(self, level, index, w_s, w_u, i_s, h_area):
        self.level, self.index = level, index
        self.w_s, self.w_u, self.i_s, self.h_area = w_s, w_u, i_s, h_area


class BrownianTree:
    """``m`` independent Brownian motions for each of ``n_paths`` paths on ``[t0, t1]``.

    Use :meth:`index` to put a time on the grid, :meth:`time` for the time of
    a grid index, and :meth:`increment` for ``(ΔW, I10)`` over a step, where
    ``I10 = ∫_a^b (W_r - W_a) dr``. Arrays are ``(m, n_paths)``.

    Parameters
    ----------
    t0, t1 : float
        The interval.
    m : int
        Brownian motions per path.
    n_paths : int
        Paths.
    seed : int or None
        The seed; the same seed gives the same paths.
    """

    def __init__(self, t0: float, t1: float, m: int, n_paths: int, seed: int | None) -> None:
        self.t0, self.span = float(t0), float(t1) - float(t0)
        self.m, self.n_paths = m, n_paths
        self.n_grid = 2**GRID_LEVEL
        key = np.random.SeedSequence(seed).generate_state(2, np.uint64)
        self._bitgen = np.random.Philox(key=key)
        self._gen = np.random.Generator(self._bitgen)
        self._state = self._bitgen.state
        self._key = key
        z = self._normals(0, 0, kind=0)
        zero = np.zeros((m, n_paths))
        root = _Node(0, 0, zero, np.sqrt(self.span) * z[0], zero, np.sqrt(self.span / 12.0) * z[1])
        self._stack = [root]

    # -- grid ----------------------------------------------------------------
    def index(self, t: float) -> int:
        """The grid index nearest to time ``t``.

        Parameters
        ----------
        t : float
            A time in ``[t0, t1]`` (clipped to it).
        """
        k = int(round((t - self.t0) / self.span * self.n_grid))
        return min(max(k, 0), self.n_grid)

    def time(self, k: int) -> float:
        """The time of grid index ``k``.

        Parameters
        ----------
        k : int
            A grid index, 0 to ``n_grid``.
        """
        return self.t0 + self.span * (k / self.n_grid) if k < self.n_grid else self.t0 + self.span

    # -- values --------------------------------------------------------------
    def at(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``W`` and ``∫_{t0} W dr`` at grid index ``k``.

        Parameters
        ----------
        k : int
            A grid index, 0 to ``n_grid``.
        """
        stack = self._stack
        while True:  # climb to the deepest remembered node that contains k
            node = stack[-1]
            width = self.n_grid >> node.level
            start = node.index * width
            if start <= k <= start + width:
                break
            stack.pop()
        while True:
            width = self.n_grid >> node.level
            start = node.index * width
            h = self.span * width / self.n_grid
            if k == start:
                return node.w_s, node.i_s
            if k == start + width:
                return node.w_u, node.i_s + h * (node.h_area + 0.5 * (node.w_u + node.w_s))
            left, right = self._split(node, h)
            node = left if k < start + width // 2 else right
            stack.append(node)

    def increment(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """``(W_b - W_a, ∫_a^b (W_r - W_a) dr)`` between two grid indices.

        Parameters
        ----------
        a, b : int
            Grid indices, ``a < b``.
        """
        w_a, i_a = self.at(a)
        w_a, i_a = w_a.copy(), i_a.copy()
        w_b, i_b = self.at(b)
        h = self.time(b) - self.time(a)
        return w_b - w_a, i_b - i_a - h * w_a

    # -- internals -------------------------------------------------------------
    def _normals(self, level: int, index: int, kind: int) -> np.ndarray:
        """Two standard normal arrays (m, n_paths) for one node, drawn path by path."""
        state = self._state
        state["state"]["counter"] = np.array([0, kind, index, level], dtype=np.uint64)
        state["state"]["key"] = self._key
        state["buffer_pos"] = 4
        state["has_uint32"] = 0
        self._bitgen.state = state
        z = self._gen.standard_normal((self.n_paths, 2, self.m))
        return z.transpose(1, 2, 0)

    def _split(self, node: _Node, h: float) -> tuple[_Node, _Node]:
        z = self._normals(node.level, node.index, kind=1)
        big_z = np.sqrt(h / 16.0) * z[0]
        small_d = np.sqrt(h / 48.0) * z[1]
        w_mid = 0.5 * (node.w_s + node.w_u) + 1.5 * node.h_area + big_z
        h_left = 0.25 * node.h_area - 0.5 * big_z + small_d
        h_right = 0.25 * node.h_area - 0.5 * big_z - small_d
        # ∫_{t0}^{mid} W = ∫_{t0}^{s} W + (h/2) (H_{s,mid} + (W_s + W_mid)/2)
        i_mid = node.i_s + 0.5 * h * (h_left + 0.5 * (node.w_s + w_mid))
        level = node.level + 1
        left = _Node(level, 2 * node.index, node.w_s, w_mid, node.i_s, h_left)
        right = _Node(level, 2 * node.index + 1, w_mid, node.w_u, i_mid, h_right)
        return left, right
