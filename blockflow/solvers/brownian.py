"""A virtual Brownian tree: W(t) and its time integral as a deterministic
function of (seed, path, t), every path at a time of its own.

The interval ``[t0, t1]`` is bisected recursively. Each node ``[s, u]`` of
length ``h`` holds ``W_s``, ``W_u``, the running integrals ``∫_{t0}^s W dr``,
``∫_{t0}^u W dr`` and the space-time Lévy area

    H_{s,u} = (1/h) ∫_s^u (W_r - W_s - (r - s)/h W_{s,u}) dr  ~  N(0, h/12),

which is independent of ``W_{s,u}``; so ``∫_s^u W dr = h (H_{s,u} + (W_s + W_u)/2)``.
The root draws ``W_{t1} ~ N(0, h)`` and ``H ~ N(0, h/12)``. Splitting a node at
its midpoint ``t`` draws ``Z ~ N(0, h/16)`` and ``D ~ N(0, h/48)`` (Gaussian
conditioning, cf. Foster 2020, Thm 6.1.6):

    W_{s,t} = W_{s,u}/2 + 3/2 H_{s,u} + Z,
    H_{s,t} = H_{s,u}/4 - Z/2 + D,      H_{t,u} = H_{s,u}/4 - Z/2 - D.

Each value at a point of the grid is computed once, by the split that makes
the point (and then inherited by the children), so it is one function of
(seed, path, grid index) whatever the order of queries: a rejected step
re-queries a shorter one and the path stays consistent ("rejection sampling
with memory" for free).

The normals are a counter-based stream: Philox4x32-10 (Salmon et al. 2011),
keyed by the seed, of the counter ``(j, path, node index, node level and
kind)``, turned into two uniforms of 53 bits and, by Box–Muller, into two
independent standard normals. So the normals of path k are a pure function
of (seed, k, node), independent of how many paths a tree holds and of which
it starts from (``first_path``): a chunk of paths is the same slice of the
ensemble, and every path can be at its own node.

Times are on the dyadic grid of ``[t0, t1]`` at level :data:`GRID_LEVEL`.
Every column (path) keeps the chain of ancestors of its last query, level by
level in arrays ``(level, column)`` (``41 * 5 * m`` floats a column); a query
descends from the deepest ancestor that still contains the new point, all
columns at once, each at its own grid index (one descent, :meth:`BrownianTree._descend`:
passes over the columns that need a split, the last few split by split on
Python floats, so a tree of one column costs little more than Python's own
arithmetic). The points of a fixed grid are generated level by level by
:meth:`BrownianTree.sweep`, with the descent's split (:func:`_split`).

Cost: the normals dominate (Philox4x32-10 and Box–Muller in numpy, about
80 ns a node for each path against about 10 ns for numpy's ziggurat), and an
adaptive step of a path makes about four new nodes.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .philox import (  # noqa: F401  (philox4x32, uniforms, standard_normals: the tree's generator, re-exported)
    _SMALL,
    _box_muller,
    _philox_rounds,
    _philox_small,
    _round_key_array,
    _round_keys,
    philox4x32,
    standard_normals,
    uniforms,
)

#: Resolution of the time grid: (t1 - t0) / 2**GRID_LEVEL.
GRID_LEVEL = 40

#: What a counter names: the root's draws, or a split's.
_ROOT, _SPLIT = 0, 1
#: A node's quantities, in the order of the chain's stores: W and ∫W at both ends, the Lévy area.
_W_S, _W_U, _I_S, _I_U, _AREA = range(5)
#: A pass of a descent over at most this many columns is done column by column on Python floats.
_NARROW = 2


def _split(w_s, w_u, i_s, area, big_z, small_d, half):
    """Split a node (floats or arrays alike): ``W`` and ``∫W`` at its midpoint, and the
    children's Lévy areas ``base + D`` (left) and ``base - D`` (right)."""
    w_mid = 0.5 * (w_s + w_u) + 1.5 * area + big_z
    base = 0.25 * area - 0.5 * big_z
    area_left = base + small_d
    # ∫_{t0}^{mid} W = ∫_{t0}^{s} W + (h/2) (H_{s,mid} + (W_s + W_mid)/2)
    i_mid = i_s + half * (area_left + 0.5 * (w_s + w_mid))
    return w_mid, i_mid, base, area_left


def _split_into_child(node: list, big_z: list, small_d: list, half: float, right: bool) -> None:
    """:func:`_split` on Python floats, turning ``node`` ``[w_s, w_u, i_s, i_u, area]`` (lists of
    one float per noise) into its child on the side of ``right``; the same operations as the
    passes over many columns, so the same values."""
    w_s, w_u, i_s, i_u, area = node
    for j, (z, d) in enumerate(zip(big_z, small_d, strict=True)):
        w_mid, i_mid, base, area_left = _split(w_s[j], w_u[j], i_s[j], area[j], z, d, half)
        if right:
            w_s[j], i_s[j], area[j] = w_mid, i_mid, base - d
        else:
            w_u[j], i_u[j], area[j] = w_mid, i_mid, area_left


class BrownianTree:
    """``m`` independent Brownian motions for each of ``n_paths`` paths on ``[t0, t1]``.

    Use :meth:`index` to put a time on the grid, :meth:`time` for the time of
    a grid index, :meth:`at` for ``W`` and ``∫_{t0} W dr`` at a grid index and
    :meth:`increment` for ``(ΔW, I10)`` over a step, where
    ``I10 = ∫_a^b (W_r - W_a) dr``. Arrays are ``(m, n_columns)``; grid
    indices are ints (every column at the same index) or ``(n_columns,)``
    int arrays (one per column).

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
    first_path : int
        The tree's paths are the global paths ``first_path ... first_path + n_paths - 1``
        of the seed's ensemble: a chunk of an ensemble is the slice of it.
    variants : int
        Columns per path: the tree answers for ``variants * n_paths`` columns, column
        ``v * n_paths + k`` being path ``first_path + k`` (each at its own time).

    Attributes
    ----------
    n_columns : int
        ``variants * n_paths``.
    paths : ndarray
        ``(n_columns,)`` the global path of each column.
    """

    def __init__(self, t0: float, t1: float, m: int, n_paths: int, seed: int | None, first_path: int = 0,
                 *, variants: int = 1) -> None:
        if isinstance(first_path, bool) or not isinstance(first_path, (int, np.integer)) or not (
                0 <= first_path and first_path + n_paths <= 2**32):
            raise ParameterError(f"simulate: first_path got {first_path!r}, expected an int >= 0 with "
                                 f"first_path + n_paths <= 2**32", name="first_path", value=first_path)
        first_path = int(first_path)
        self.t0, self.span = float(t0), float(t1) - float(t0)
        self.m, self.n_paths, self.first_path, self.variants = m, n_paths, first_path, variants
        self.n_grid = 2**GRID_LEVEL
        self.n_columns = columns = n_paths * variants
        self.paths = np.tile(np.arange(first_path, first_path + n_paths, dtype=np.int64), variants)
        self._key = tuple(int(w) for w in np.random.SeedSequence(seed).generate_state(2, np.uint32))
        self._round_keys = _round_keys(self._key)
        self._round_key_array = _round_key_array(self._round_keys)
        self._all = np.arange(columns)
        # Per level: sqrt(h/16), sqrt(h/48) and h/2 of a node's length h (exact powers of two of the span).
        h = self.span * np.ldexp(1.0, -np.arange(GRID_LEVEL + 1))
        self._sd_z, self._sd_d, self._half = np.sqrt(h / 16.0), np.sqrt(h / 48.0), 0.5 * h
        # The chain of each column: its node at every level down to _depth, flat by (level, column, noise):
        # the node index, W and ∫W at both ends, and the Lévy area.
        size = (GRID_LEVEL + 1) * columns * m
        self._index = np.zeros((GRID_LEVEL + 1) * columns, dtype=np.int64)
        self._depth = np.zeros(columns, dtype=np.int64)
        self._stores = tuple(np.zeros(size) for _ in range(5))
        self._w_s, self._w_u, self._i_s, self._i_u, self._area = self._stores
        zero = np.zeros(columns, dtype=np.int64)
        z = self._normals(self._all, zero, zero, _ROOT)
        w_u = np.sqrt(self.span) * z[0]
        area = np.sqrt(self.span / 12.0) * z[1]
        root = slice(0, columns * m)
        self._w_u[root], self._area[root] = w_u.ravel(), area.ravel()
        self._i_u[root] = (self.span * (area + 0.5 * w_u)).ravel()     # h (H + (W_s + W_u)/2), W_s = 0

    # -- grid ----------------------------------------------------------------
    @property
    def key(self) -> tuple[int, int]:
        """The two Philox key words of the seed (the compiled backend evaluates the same tree)."""
        return self._key

    def index(self, t):
        """The grid index nearest to time ``t``.

        Parameters
        ----------
        t : float or ndarray
            Times in ``[t0, t1]`` (clipped to it).

        Returns
        -------
        int or ndarray
            An int for a float ``t``, an int64 array for an array.
        """
        if np.ndim(t) == 0:
            k = int(round((t - self.t0) / self.span * self.n_grid))
            return min(max(k, 0), self.n_grid)
        k = np.rint((np.asarray(t, dtype=float) - self.t0) / self.span * self.n_grid)
        return np.clip(k, 0, self.n_grid).astype(np.int64)

    def time(self, k):
        """The time of grid index ``k``.

        Parameters
        ----------
        k : int or ndarray
            Grid indices, 0 to ``n_grid``.

        Returns
        -------
        float or ndarray
        """
        if isinstance(k, int) or np.ndim(k) == 0:
            return self.t0 + self.span * (k / self.n_grid) if k < self.n_grid else self.t0 + self.span
        k = np.asarray(k)
        return np.where(k < self.n_grid, self.t0 + self.span * (k / self.n_grid), self.t0 + self.span)

    # -- values --------------------------------------------------------------
    def at(self, k) -> tuple[np.ndarray, np.ndarray]:
        """``W`` and ``∫_{t0} W dr`` at grid index ``k``.

        Parameters
        ----------
        k : int or ndarray
            A grid index for every column, or ``(n_columns,)`` indices, 0 to ``n_grid``.

        Returns
        -------
        w, integral : ndarray
            ``(m, n_columns)`` each.
        """
        k = self._grid_indices(k)
        level = self._end_level(k)
        self._descend(k, level)
        rows = level * self.n_columns + self._all
        at_start = (k == self._index.take(rows) << (GRID_LEVEL - level))[:, None]
        cells = self._cells(rows)
        w = np.where(at_start, self._w_s.take(cells), self._w_u.take(cells))
        integral = np.where(at_start, self._i_s.take(cells), self._i_u.take(cells))
        return np.ascontiguousarray(w.T), np.ascontiguousarray(integral.T)

    def increment(self, a, b) -> tuple[np.ndarray, np.ndarray]:
        """``(W_b - W_a, ∫_a^b (W_r - W_a) dr)`` between two grid indices.

        Parameters
        ----------
        a, b : int or ndarray
            Grid indices (each an int or ``(n_columns,)``), ``a <= b``.

        Returns
        -------
        dw, i10 : ndarray
            ``(m, n_columns)`` each.
        """
        w_a, i_a = self.at(a)
        w_b, i_b = self.at(b)
        h = self.time(b) - self.time(a)
        return w_b - w_a, i_b - i_a - h * w_a

    # -- internals -------------------------------------------------------------
    def _grid_indices(self, k) -> np.ndarray:
        """``k`` as ``(n_columns,)`` int64, checked against the grid."""
        k = np.asarray(k)
        if k.ndim == 0:
            k = np.full(self.n_columns, int(k), dtype=np.int64)
        elif k.shape != (self.n_columns,):
            raise ValueError(f"BrownianTree: got grid indices of shape {k.shape}, "
                             f"expected () or ({self.n_columns},)")
        else:
            k = k.astype(np.int64, copy=False)
        if k.size and (k.min() < 0 or k.max() > self.n_grid):
            raise ValueError(f"BrownianTree: grid indices must lie in [0, {self.n_grid}]")
        return k

    def _cells(self, rows: np.ndarray) -> np.ndarray:
        """Flat positions ``(len(rows), m)`` of the noises of chain rows ``level * n_columns + column``."""
        return rows[:, None] if self.m == 1 else rows[:, None] * self.m + np.arange(self.m)

    @staticmethod
    def _end_level(k: np.ndarray) -> np.ndarray:
        """The level at which ``k`` is first a node's end point: ``GRID_LEVEL - trailing_zeros(k)``
        (0 for the two ends of the interval)."""
        zeros = np.frexp((k & -k).astype(float))[1] - 1          # k & -k = 2^trailing_zeros, exact as a float
        return np.where((k == 0) | (zeros >= GRID_LEVEL), 0, GRID_LEVEL - zeros).astype(np.int64)

    def _descend(self, k: np.ndarray, level: np.ndarray) -> None:
        """Split nodes until every column's chain holds the node at ``level`` that ends at ``k``.

        Each column descends from the deepest node of its chain that contains ``k``, one
        level per pass; the columns are sorted by the number of splits they need, so the
        columns of each pass are a prefix and every pass works on slices.
        """
        n_columns, depth = self.n_columns, self._depth
        node = self._index.take(np.minimum(level, depth) * n_columns + self._all)
        # Held where the chain's node at `level` starts or ends at k: k >> shift is node or node + 1.
        past = ((k >> (GRID_LEVEL - level)) - node).view(np.uint64)
        need = np.flatnonzero((level > depth) | (past > 1))
        if need.size == 0:
            return
        k_need, d = k[need], depth[need]
        # The deepest node of the chain that contains k: where k and the deepest node's start
        # stop sharing their leading bits, cut at the chain's depth.
        start = self._index.take(d * n_columns + need) << (GRID_LEVEL - d)
        differ = np.frexp((start ^ k_need).astype(float))[1]            # bit length of the xor
        top = np.minimum(d, GRID_LEVEL - differ)
        splits = level[need] - top                                      # >= 1
        order = np.argsort((GRID_LEVEL - splits).astype(np.uint8), kind="stable")   # most splits first
        need, k_need, top, splits = need[order], k_need[order], top[order], splits[order]
        passes = int(splits[0])
        active = np.searchsorted(-splits, -np.arange(passes), side="left")   # columns in each pass
        offset = np.cumsum(active) - active
        # Every split of the descent at once, pass by pass (entry e: pass p, column `pos`).
        total = int(active.sum())
        p = np.repeat(np.arange(passes), active)
        pos = np.arange(total) - offset[p]
        lev, k_e, col = top[pos] + p, k_need[pos], need[pos]
        z = self._normals(col, lev, k_e >> (GRID_LEVEL - lev), _SPLIT)          # (2, total, m)
        big_z = self._sd_z[lev][:, None] * z[0]
        small_d = self._sd_d[lev][:, None] * z[1]
        half = self._half[lev][:, None]
        right = ((k_e >> (GRID_LEVEL - 1 - lev)) & 1).astype(bool)            # k lies in the right half
        # The nodes at `top` (W, ∫W at both ends, area), then their children pass by pass.
        top_cells = self._cells(top * n_columns + need)
        state = np.stack([store.take(top_cells) for store in self._stores])             # (5, A, m)
        kept = np.empty((5, total, self.m))
        signed_d = np.where(right[:, None], -small_d, small_d)                 # base - D right, base + D left
        # The midpoint replaces the start (right child) or the end (left child) of the node.
        end = (~right) * need.size + pos
        flat = state.reshape(-1)
        w_cells, i_cells = self._cells(end), self._cells(end + 2 * need.size)
        wide = int(np.count_nonzero(active > _NARROW))
        for q in range(wide):
            n, s = int(active[q]), slice(int(offset[q]), int(offset[q] + active[q]))
            w_mid, i_mid, base, _ = _split(state[_W_S, :n], state[_W_U, :n], state[_I_S, :n],
                                           state[_AREA, :n], big_z[s], small_d[s], half[s])
            np.add(base, signed_d[s], out=state[_AREA, :n])
            flat[w_cells[s]] = w_mid                      # in W_S or W_U
            flat[i_cells[s]] = i_mid                      # in I_S or I_U
            kept[:, s] = state[:, :n]
        if wide < passes:
            # The last few columns (the deepest descents) split by split on Python floats.
            first = int(offset[wide])
            nodes = state[:, :int(active[wide])].transpose(1, 0, 2).tolist()
            children = []
            entries = zip(pos[first:].tolist(), big_z[first:].tolist(), small_d[first:].tolist(),
                          half[first:, 0].tolist(), right[first:].tolist(), strict=True)
            for at, z_e, d_e, h_e, r_e in entries:
                _split_into_child(nodes[at], z_e, d_e, h_e, r_e)
                children.append([list(v) for v in nodes[at]])
            kept[:, first:] = np.array(children).transpose(1, 0, 2)
        rows = (lev + 1) * n_columns + col
        self._index[rows] = k_e >> (GRID_LEVEL - 1 - lev)
        cells = self._cells(rows)
        for store, values in zip(self._stores, kept, strict=True):
            store[cells] = values
        depth[need] = level[need]

    def sweep(self, level: int, node: int, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """``W`` and ``∫_{t0} W dr`` at the ``2^levels + 1`` points of node ``node`` of level ``level`` on
        the grid of level ``level + levels``, generated level by level: one pass a level, one pair of
        normals a node, instead of a descent per point; every value is the one :meth:`at` gives.

        Parameters
        ----------
        level, node : int
            The subtree's root: node ``node`` (``0 <= node < 2^level``) of ``level``.
        levels : int
            Levels below it (``level + levels <= GRID_LEVEL``).

        Returns
        -------
        w, integral : ndarray
            ``(2^levels + 1, m, n_columns)`` each: point ``q`` is grid index
            ``(node 2^levels + q) 2^(GRID_LEVEL - level - levels)``.
        """
        if not (0 <= level and 0 <= levels and level + levels <= GRID_LEVEL and 0 <= node < 1 << level):
            raise ValueError(f"BrownianTree.sweep: got level {level}, node {node}, levels {levels}; expected "
                             f"0 <= node < 2^level and level + levels <= {GRID_LEVEL}")
        columns, m = self.n_columns, self.m
        width = columns * m
        start = node << (GRID_LEVEL - level)
        if levels == 0:                          # the node's two ends (a node of the finest level included)
            ends = [self.at(start), self.at(start + (1 << (GRID_LEVEL - level)))]
            return np.stack([e[0] for e in ends]), np.stack([e[1] for e in ends])
        # The node's midpoint, an end of its children: the descent leaves the node in every chain.
        mid = np.full(columns, start + (1 << (GRID_LEVEL - level - 1)), dtype=np.int64)
        self._descend(mid, np.full(columns, level + 1, dtype=np.int64))
        root = slice(level * width, (level + 1) * width)
        points = 1 << levels
        w, integral = np.empty((points + 1, columns, m)), np.empty((points + 1, columns, m))
        area = np.empty((points, columns, m))                # the Lévy area of the node starting at each point
        w[0], w[points] = self._w_s[root].reshape(columns, m), self._w_u[root].reshape(columns, m)
        integral[0], integral[points] = self._i_s[root].reshape(columns, m), self._i_u[root].reshape(columns, m)
        area[0] = self._area[root].reshape(columns, m)
        for d in range(levels):
            lev, count, stride = level + d, 1 << d, points >> d
            nodes = (node << d) + np.arange(count, dtype=np.int64)
            z = self._normals(np.tile(self._all, count), np.full(count * columns, lev, dtype=np.int64),
                              np.repeat(nodes, columns), _SPLIT).reshape(2, count, columns, m)
            big_z, small_d = self._sd_z[lev] * z[0], self._sd_d[lev] * z[1]
            s, mid = slice(0, points, stride), slice(stride >> 1, points, stride)
            w_mid, i_mid, base, area_left = _split(w[s], w[stride::stride], integral[s], area[s], big_z, small_d,
                                                   self._half[lev])
            w[mid], integral[mid], area[mid], area[s] = w_mid, i_mid, base - small_d, area_left
        return w.transpose(0, 2, 1), integral.transpose(0, 2, 1)

    def _normals(self, cols: np.ndarray, levels: np.ndarray, indices: np.ndarray, kind: int) -> np.ndarray:
        """Two standard normals ``(2, N, m)`` for each of N nodes (column, level, index):
        counter ``(j, path, index mod 2^32, index div 2^32 | level << 8 | kind << 16)`` for noise j."""
        n, m = cols.size, self.m
        counter = np.empty((4, n, m), dtype=np.uint64)
        if m == 1:
            counter[0] = 0
            counter[1, :, 0] = self.paths.take(cols)
            counter[2, :, 0] = indices & 0xFFFFFFFF
            counter[3, :, 0] = (indices >> 32) | (levels << 8) | (kind << 16)
        else:
            counter[0] = np.arange(m, dtype=np.uint64)
            counter[1] = self.paths[cols][:, None]
            counter[2] = (indices & 0xFFFFFFFF)[:, None]
            counter[3] = ((indices >> 32) | (levels << 8) | (kind << 16))[:, None]
        counter = counter.reshape(4, n * m)
        words = (_philox_small(counter, self._round_keys) if n * m <= _SMALL
                 else _philox_rounds(counter, self._round_key_array))
        return _box_muller(uniforms(words)).reshape(2, n, m)


#: A sweep of :class:`GridPath` holds at most this many values of each of W, ∫W and H (2 MB each).
SWEEP_CELLS = 2**18


class GridPath:
    """The tree's ``W`` and ``∫W`` at the points of the fixed grid of ``2^level`` steps, generated a
    subtree at a time by :meth:`BrownianTree.sweep` (level by level, about one normal a node) instead
    of one descent a step; the same values as :meth:`BrownianTree.at`.

    A subtree holds ``2^levels`` steps, ``levels`` the most with ``2^levels n_columns m <= SWEEP_CELLS``,
    so memory stays bounded whatever the grid. Points off the grid, or before the current subtree
    (a hybrid run's instants), are answered by the tree's descent.

    Parameters
    ----------
    tree : BrownianTree
        The tree.
    level : int
        The grid's level (``2^level`` steps over the tree's interval).
    """

    def __init__(self, tree: BrownianTree, level: int) -> None:
        self.tree, self.level = tree, int(level)
        self._shift = GRID_LEVEL - self.level
        cells = tree.n_columns * max(tree.m, 1)
        self.levels = min(self.level, max(0, (SWEEP_CELLS // cells).bit_length() - 1))
        self._block = -1
        self._w = self._i = None

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``W`` and ``∫_{t0} W dr`` ``(m, n_columns)`` at grid index ``k`` (as :meth:`BrownianTree.at`)."""
        k = int(k)
        if self.tree.m == 0 or k & ((1 << self._shift) - 1) or not 0 <= k <= self.tree.n_grid:
            return self.tree.at(k)
        point, levels = k >> self._shift, self.levels
        block = self._block
        if not (block >= 0 and block << levels <= point <= (block + 1) << levels):
            block = min(point >> levels, (1 << (self.level - levels)) - 1)
            self._w, self._i = self.tree.sweep(self.level - levels, block, levels)
            self._block = block
        q = point - (block << levels)
        return self._w[q].copy(), self._i[q].copy()
