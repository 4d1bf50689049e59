"""The virtual Brownian tree of :mod:`blockflow.solvers.brownian`, one column at a time, compiled.

The same normals and the same values at every grid point as the numpy tree,
for the same (seed, path, node): Philox4x32-10 of the counter
``(j, path, index mod 2^32, index div 2^32 | level << 8 | kind << 16)``
keyed by the seed's two words, two uniforms of 53 bits, Box–Muller

    z_1 = r cos(2π u_2),   z_2 = r sin(2π u_2),   r = sqrt(-2 log(1 - u_1)),

and the splits (midpoint ``t`` of a node ``[s, u]`` of length ``h``,
``Z ~ N(0, h/16)``, ``D ~ N(0, h/48)``)

    W_t = (W_s + W_u)/2 + 3/2 H + Z,     H_left = H/4 - Z/2 + D,   H_right = H/4 - Z/2 - D,
    ∫_{t0}^t W = ∫_{t0}^s W + (h/2) (H_left + (W_s + W_t)/2),

in the same operations and order. Integer arithmetic is on uint64 (the
32 x 32 -> 64 bit products are exact). ``log`` is the C library's; numpy's
own (AVX-512) ``log`` may differ from it in the last bit, so a normal may
differ from the numpy tree's by one unit in the last place (see the tests).

The helpers that allocate nothing are compiled with ``_nrt=False`` (numba's option that leaves
out reference counting): else every call counts each array argument up and down atomically,
which took about half the time of a tree query.

A column's tree is its chain of ancestors (:func:`tree_chain`): the node
index at every level (and, last, the depth of the chain) and the node's five
quantities ``W_s, W_u, ∫W_s, ∫W_u, H`` per noise. A query descends from the
deepest ancestor that contains the new point, as the one-column tree does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Resolution of the time grid: (t1 - t0) / 2**GRID_LEVEL (blockflow.solvers.brownian.GRID_LEVEL).
GRID_LEVEL = 40
#: Where a chain's index array keeps the chain's depth (after the node index of every level).
DEPTH = GRID_LEVEL + 1
#: A node's quantities, in the order of the chain's rows: W and ∫W at both ends, the Lévy area.
W_S, W_U, I_S, I_U, AREA = 0, 1, 2, 3, 4
#: What a counter names: the root's draws, or a split's.
ROOT, SPLIT = 0, 1

_M0, _M1 = 0xD2511F53, 0xCD9E8D57          # the Philox multipliers
_W0, _W1 = 0x9E3779B9, 0xBB67AE85          # the Weyl constants that bump the key
_LOW32 = 0xFFFFFFFF
_TWO_PI = 2.0 * math.pi                    # the same double as numpy's 2.0 * np.pi


@njit(cache=True, _nrt=False)
def philox4x32_10(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 of one counter ``(c0, c1, c2, c3)`` with key ``(k0, k1)`` (32-bit words as ints).

    Each round: ``(c0, c1, c2, c3) <- (hi(M1 c2) ^ c1 ^ k0, lo(M1 c2), hi(M0 c0) ^ c3 ^ k1, lo(M0 c0))``,
    then the key is bumped by the Weyl constants (mod 2^32).

    Returns
    -------
    tuple of 4 uint64
        The output words.
    """
    low = np.uint64(_LOW32)
    shift = np.uint64(32)
    m0, m1 = np.uint64(_M0), np.uint64(_M1)
    w0, w1 = np.uint64(_W0), np.uint64(_W1)
    a, b, c, d = np.uint64(c0), np.uint64(c1), np.uint64(c2), np.uint64(c3)
    key0, key1 = np.uint64(k0), np.uint64(k1)
    for _ in range(10):
        p0 = m0 * a
        p1 = m1 * c
        a, b, c, d = (p1 >> shift) ^ b ^ key0, p1 & low, (p0 >> shift) ^ d ^ key1, p0 & low
        key0 = (key0 + w0) & low
        key1 = (key1 + w1) & low
    return a, b, c, d


@njit(cache=True, _nrt=False)
def uniform_pair(w0, w1, w2, w3):
    """Two uniforms on ``[0, 1)`` with 53 bits each: ``(2^26 (w0 >> 5) + (w1 >> 6)) 2^-53``, likewise ``w2, w3``."""
    five, six, high = np.uint64(5), np.uint64(6), np.uint64(26)
    u1 = float(((w0 >> five) << high) | (w1 >> six)) * 2.0**-53
    u2 = float(((w2 >> five) << high) | (w3 >> six)) * 2.0**-53
    return u1, u2


@njit(cache=True, _nrt=False)
def box_muller(w0, w1, w2, w3):
    """The two standard normals of Philox's four output words: :func:`uniform_pair`, then Box–Muller."""
    u1, u2 = uniform_pair(w0, w1, w2, w3)
    radius = math.sqrt(-2.0 * math.log(1.0 - u1))
    angle = _TWO_PI * u2
    return radius * math.cos(angle), radius * math.sin(angle)


@njit(cache=True, _nrt=False)
def normal_pair(c0, c1, c2, c3, k0, k1):
    """The two standard normals of a counter: Philox4x32-10, :func:`uniform_pair`, Box–Muller."""
    w0, w1, w2, w3 = philox4x32_10(c0, c1, c2, c3, k0, k1)
    return box_muller(w0, w1, w2, w3)


#: How many counters :func:`philox_lanes` takes at once (a sweep's nodes of one level, in runs of this many).
LANES = 64


@njit(cache=True, _nrt=False)
def philox_lanes(j, path, first, count, level, kind, k0, k1, words):
    """Philox4x32-10 (:func:`philox4x32_10`'s rounds) of the counters of the nodes ``first`` to
    ``first + count - 1`` (``count <= LANES``) of ``level`` for noise ``j`` (as :func:`node_normals`
    makes them) into ``words[:, :count]`` ``(4, >= count)`` uint64.

    The same integer operations as one counter at a time, round by round over the lanes: the
    lanes are independent, so the compiler runs several in one vector instruction (a sweep spent
    a third of its time in Philox, one counter at a time).
    """
    low = np.uint64(_LOW32)
    shift = np.uint64(32)
    m0, m1 = np.uint64(_M0), np.uint64(_M1)
    w0, w1 = np.uint64(_W0), np.uint64(_W1)
    for q in range(count):
        index = first + q
        words[0, q], words[1, q] = np.uint64(j), np.uint64(path)
        words[2, q] = np.uint64(index & _LOW32)
        words[3, q] = np.uint64((index >> 32) | (level << 8) | (kind << 16))
    key0, key1 = np.uint64(k0), np.uint64(k1)
    for _ in range(10):
        for q in range(count):
            p0 = m0 * words[0, q]
            p1 = m1 * words[2, q]
            b, d = words[1, q], words[3, q]
            words[0, q], words[1, q] = (p1 >> shift) ^ b ^ key0, p1 & low
            words[2, q], words[3, q] = (p0 >> shift) ^ d ^ key1, p0 & low
        key0 = (key0 + w0) & low
        key1 = (key1 + w1) & low


@njit(cache=True, _nrt=False)
def node_normals(j, path, level, index, kind, k0, k1):
    """The normals of noise ``j`` of a node: counter ``(j, path, index mod 2^32, index div 2^32 | level << 8 | kind << 16)``."""
    return normal_pair(j, path, index & _LOW32, (index >> 32) | (level << 8) | (kind << 16), k0, k1)


@njit(cache=True)
def tree_chain(m):
    """An empty chain for ``m`` noises: ``(index (GRID_LEVEL + 2,) int64, values (5, GRID_LEVEL + 1, m))``."""
    return np.zeros(GRID_LEVEL + 2, dtype=np.int64), np.zeros((5, GRID_LEVEL + 1, m))


@njit(cache=True, _nrt=False)
def tree_root(index, values, path, span, k0, k1):
    """Reset a chain to the root of path ``path``: ``W_{t1} ~ N(0, h)``, ``H ~ N(0, h/12)``, ``h = span``."""
    for lev in range(index.size):
        index[lev] = 0
    for q in range(5):
        for lev in range(values.shape[1]):
            for j in range(values.shape[2]):
                values[q, lev, j] = 0.0
    root_h, root_area = math.sqrt(span), math.sqrt(span / 12.0)
    for j in range(values.shape[2]):
        # np.int64(): plain ints, not literals (each literal would compile node_normals anew).
        z1, z2 = node_normals(j, path, np.int64(0), np.int64(0), np.int64(ROOT), k0, k1)
        w_u = root_h * z1
        area = root_area * z2
        values[W_U, 0, j] = w_u
        values[AREA, 0, j] = area
        values[I_U, 0, j] = span * (area + 0.5 * w_u)       # h (H + (W_s + W_u)/2), W_s = 0


@njit(cache=True, _nrt=False)
def bit_length(v):
    """``int.bit_length`` of ``0 <= v < 2^53``: the exponent of frexp (exact for such ints; no loop over bits)."""
    return math.frexp(float(v))[1]


@njit(cache=True, _nrt=False)
def end_level(k):
    """The level at which grid index ``k`` is first a node's end: ``GRID_LEVEL - trailing_zeros(k)`` (0 at the ends)."""
    if k == 0 or k == 1 << GRID_LEVEL:
        return 0
    return GRID_LEVEL + 1 - bit_length(k & -k)


@njit(cache=True, _nrt=False)
def split(w_s, w_u, i_s, area, big_z, small_d, half):
    """The tree's one split formula: a node ``[s, u]`` (``W_s``, ``W_u``, ``∫W`` at ``s``, Lévy area ``H``)
    with its draws ``Z``, ``D`` and half length.

    Returns
    -------
    w_mid, i_mid, area_left, area_right : float
        ``W`` and ``∫_{t0} W`` at the midpoint and the children's Lévy areas.
    """
    w_mid = 0.5 * (w_s + w_u) + 1.5 * area + big_z
    base = 0.25 * area - 0.5 * big_z
    area_left = base + small_d
    i_mid = i_s + half * (area_left + 0.5 * (w_s + w_mid))
    return w_mid, i_mid, area_left, base - small_d


@njit(cache=True, _nrt=False)
def split_scales(span, lev):
    """``sqrt(h/16)``, ``sqrt(h/48)`` and ``h/2`` of a node of level ``lev`` (``h = span 2^-lev``)."""
    h = span * math.ldexp(1.0, -lev)
    return math.sqrt(h / 16.0), math.sqrt(h / 48.0), 0.5 * h


@njit(cache=True, _nrt=False)
def tree_descend(k, level, index, values, path, span, k0, k1):
    """Split the chain's nodes from its deepest ancestor that contains grid index ``k`` down to
    ``level``: then ``index[level]`` is ``k >> (GRID_LEVEL - level)``, the node of that level
    holding ``k`` (the one starting at ``k`` if ``k`` is a node end). The tree's one descent: every
    node is one function of its parent, so the values do not depend on the order of queries."""
    depth = index[DEPTH]
    start = index[depth] << (GRID_LEVEL - depth)
    top = min(depth, GRID_LEVEL - bit_length(start ^ k))
    for lev in range(top, level):
        sd_z, sd_d, half = split_scales(span, lev)
        parent = k >> (GRID_LEVEL - lev)
        right = (k >> (GRID_LEVEL - 1 - lev)) & 1
        for j in range(values.shape[2]):
            z1, z2 = node_normals(j, path, lev, parent, np.int64(SPLIT), k0, k1)
            w_s, w_u = values[W_S, lev, j], values[W_U, lev, j]
            i_s, i_u, area = values[I_S, lev, j], values[I_U, lev, j], values[AREA, lev, j]
            w_mid, i_mid, area_left, area_right = split(w_s, w_u, i_s, area, sd_z * z1, sd_d * z2, half)
            if right:
                w_s, i_s, area = w_mid, i_mid, area_right
            else:
                w_u, i_u, area = w_mid, i_mid, area_left
            values[W_S, lev + 1, j], values[W_U, lev + 1, j] = w_s, w_u
            values[I_S, lev + 1, j], values[I_U, lev + 1, j] = i_s, i_u
            values[AREA, lev + 1, j] = area
        index[lev + 1] = k >> (GRID_LEVEL - 1 - lev)
    index[DEPTH] = level


@njit(cache=True, _nrt=False)
def tree_at(k, index, values, path, span, k0, k1, w, integral):
    """``W`` and ``∫_{t0} W dr`` at grid index ``k`` (0 to ``2^GRID_LEVEL``) into ``w``, ``integral`` ``(m,)``.

    Descends (:func:`tree_descend`) to the level where ``k`` is a node's end, unless the chain
    already holds a node of that level starting or ending at ``k``.
    """
    level = end_level(k)
    depth = index[DEPTH]
    shift = GRID_LEVEL - level
    node = index[min(level, depth)]
    if not (level <= depth and (k == node << shift or k == (node + 1) << shift)):
        tree_descend(k, level, index, values, path, span, k0, k1)
        node = index[level]
    at_start = node << shift == k
    for j in range(values.shape[2]):
        w[j] = values[W_S if at_start else W_U, level, j]
        integral[j] = values[I_S if at_start else I_U, level, j]


#: A sweep covers a subtree of at most 2^SWEEP_LEVELS grid steps at a time (memory per column and
#: noise: 3 (2^SWEEP_LEVELS + 1) floats, 24.6 kB).
SWEEP_LEVELS = 10


@njit(cache=True)
def sweep_buffers(m):
    """The buffers of :func:`tree_sweep` for ``m`` noises: ``(3, m, 2^SWEEP_LEVELS + 1)`` (W, ∫W, H)."""
    return np.zeros((3, m, (1 << SWEEP_LEVELS) + 1))


@njit(cache=True)
def tree_sweep(level, node, levels, index, values, path, span, k0, k1, grid):
    """:func:`tree_sweep_into` with buffers of its own for Philox's words and the normals."""
    tree_sweep_into(level, node, levels, index, values, path, span, k0, k1, grid, sweep_words(), sweep_normals())


@njit(cache=True)
def sweep_words():
    """The buffer of Philox's words of :func:`tree_sweep_into`: ``(4, LANES)`` uint64."""
    return np.empty((4, LANES), dtype=np.uint64)


@njit(cache=True)
def sweep_normals():
    """The buffer of the normals of :func:`tree_sweep_into`: ``(2, LANES)`` (radius and angle, then the pair)."""
    return np.empty((2, LANES))


@njit(cache=True, _nrt=False)
def lane_normals(words, count, normals):
    """:func:`box_muller` of the words of the first ``count`` lanes into ``normals[:, :count]``: the same
    operations, in two passes over the lanes (the logarithm and root of every lane, then the sine and
    cosine of every lane): the library calls of one lane then do not wait on each other's results
    (about 4 ns of the 38 ns of a node of the sweep)."""
    for q in range(count):
        u1, u2 = uniform_pair(words[0, q], words[1, q], words[2, q], words[3, q])
        normals[0, q] = math.sqrt(-2.0 * math.log(1.0 - u1))
        normals[1, q] = _TWO_PI * u2
    for q in range(count):
        radius, angle = normals[0, q], normals[1, q]
        normals[0, q], normals[1, q] = radius * math.cos(angle), radius * math.sin(angle)


@njit(cache=True, _nrt=False)
def tree_sweep_into(level, node, levels, index, values, path, span, k0, k1, grid, words, normals):
    """``W`` and ``∫W`` at the ``2^levels + 1`` points of node ``node`` of level ``level`` on the grid
    of level ``level + levels``, level by level (one sweep a level, one pair of normals a node and
    noise) into ``grid[0]`` (W) and ``grid[1]`` (∫W), ``(m, >= 2^levels + 1)``; ``grid[2]`` holds the
    Lévy area of the node starting at each point. The chain descends to the node first; the splits
    are :func:`split`'s, so every value equals the tree's (:func:`tree_at`) bit for bit. The counters
    of a level go through Philox :data:`LANES` at a time (:func:`philox_lanes`, into ``words``,
    :func:`sweep_words`), then Box–Muller (:func:`lane_normals`, into ``normals``, :func:`sweep_normals`)."""
    k = node << (GRID_LEVEL - level)
    if not (level <= index[DEPTH] and index[level] == node):
        tree_descend(k, level, index, values, path, span, k0, k1)
    width = 1 << levels
    for j in range(values.shape[2]):
        grid[0, j, 0], grid[0, j, width] = values[W_S, level, j], values[W_U, level, j]
        grid[1, j, 0], grid[1, j, width] = values[I_S, level, j], values[I_U, level, j]
        grid[2, j, 0] = values[AREA, level, j]
    for d in range(levels):
        lev = level + d
        sd_z, sd_d, half = split_scales(span, lev)
        stride = width >> d
        for j in range(values.shape[2]):
            for first in range(0, 1 << d, LANES):
                count = min(LANES, (1 << d) - first)
                philox_lanes(j, path, (node << d) + first, count, lev, np.int64(SPLIT), k0, k1, words)
                lane_normals(words, count, normals)
                for q in range(count):
                    s = (first + q) * stride
                    u, mid = s + stride, s + (stride >> 1)
                    w_mid, i_mid, area_left, area_right = split(grid[0, j, s], grid[0, j, u], grid[1, j, s],
                                                                grid[2, j, s], sd_z * normals[0, q],
                                                                sd_d * normals[1, q], half)
                    grid[0, j, mid], grid[1, j, mid] = w_mid, i_mid
                    grid[2, j, s], grid[2, j, mid] = area_left, area_right


@njit(cache=True, _nrt=False)
def grid_time(k, t0, span):
    """The time of grid index ``k``: ``t0 + span (k / 2^GRID_LEVEL)``, and ``t0 + span`` at the end."""
    n_grid = 1 << GRID_LEVEL
    return t0 + span * (k / n_grid) if k < n_grid else t0 + span


@njit(cache=True)
def normals_of_counters(counters, k0, k1):
    """The two normals of each counter of ``counters`` ``(4, N)`` (for tests): ``(2, N)``."""
    out = np.empty((2, counters.shape[1]))
    for i in range(counters.shape[1]):
        out[0, i], out[1, i] = normal_pair(counters[0, i], counters[1, i], counters[2, i], counters[3, i], k0, k1)
    return out


@njit(cache=True)
def words_of_counters(counters, k0, k1):
    """Philox4x32-10 of each counter of ``counters`` ``(4, N)`` (for tests): ``(4, N)`` uint64."""
    out = np.empty((4, counters.shape[1]), dtype=np.uint64)
    for i in range(counters.shape[1]):
        out[0, i], out[1, i], out[2, i], out[3, i] = philox4x32_10(
            counters[0, i], counters[1, i], counters[2, i], counters[3, i], k0, k1)
    return out


@njit(cache=True)
def tree_values(ks, m, path, span, k0, k1):
    """``W`` and ``∫W`` of path ``path`` at the grid indices ``ks`` (queried in that order; for tests):
    two ``(len(ks), m)`` arrays."""
    index, values = tree_chain(m)
    tree_root(index, values, path, span, k0, k1)
    w_out, i_out = np.empty((ks.size, m)), np.empty((ks.size, m))
    w, integral = np.empty(m), np.empty(m)
    for q in range(ks.size):
        tree_at(ks[q], index, values, path, span, k0, k1, w, integral)
        for j in range(m):
            w_out[q, j], i_out[q, j] = w[j], integral[j]
    return w_out, i_out


@njit(cache=True)
def grid_values(level, m, path, span, k0, k1):
    """``W`` and ``∫W`` of path ``path`` at every point of the grid of level ``level`` (``2^level`` steps),
    subtree by subtree with :func:`tree_sweep` (for tests): two ``(2^level + 1, m)`` arrays."""
    index, values = tree_chain(m)
    tree_root(index, values, path, span, k0, k1)
    grid = sweep_buffers(m)
    levels = min(level, SWEEP_LEVELS)
    width = 1 << levels
    n = 1 << level
    w_out, i_out = np.empty((n + 1, m)), np.empty((n + 1, m))
    for r in range(n >> levels):
        tree_sweep(level - levels, r, levels, index, values, path, span, k0, k1, grid)
        for q in range(width + 1):
            for j in range(m):
                w_out[r * width + q, j], i_out[r * width + q, j] = grid[0, j, q], grid[1, j, q]
    return w_out, i_out
