"""The counter-based normals of the Brownian tree (:mod:`.brownian`): Philox4x32-10
(Salmon et al. 2011), vectorised in numpy and on Python ints for a few counters, its
words turned into uniforms of 53 bits and, by Box–Muller, into standard normals.
"""

from __future__ import annotations

import numpy as np

_MULTIPLIERS = np.array([[0xD2511F53], [0xCD9E8D57]], dtype=np.uint64)
_WEYL = np.array([[0x9E3779B9], [0xBB67AE85]], dtype=np.uint64)
_LOW32 = np.uint64(0xFFFFFFFF)
_SHIFT32 = np.uint64(32)


def philox4x32(counter, key, rounds: int = 10) -> np.ndarray:
    """Philox4x32-R, the counter-based generator of Salmon et al. (2011), vectorised.

    Each round multiplies words 0 and 2 by the two Philox multipliers (32 x 32 -> 64
    bits, exact in uint64) and mixes:
    ``(c0, c1, c2, c3) <- (hi(M1 c2) ^ c1 ^ k0, lo(M1 c2), hi(M0 c0) ^ c3 ^ k1, lo(M0 c0))``;
    the key is bumped by the Weyl constants between rounds.

    Parameters
    ----------
    counter : array_like
        ``(4, N)`` 32-bit words (any integer dtype), one counter per column.
    key : sequence of int
        Two 32-bit words.
    rounds : int
        Rounds (10 is the standard Philox4x32-10).

    Returns
    -------
    ndarray
        ``(4, N)`` uint64 holding the 32-bit output words.
    """
    return _philox_rounds(np.asarray(counter, dtype=np.uint64), _round_key_array(_round_keys(key, rounds)))


def _round_keys(key, rounds: int = 10) -> list[tuple[int, int]]:
    """The key of each round: ``key + r (W0, W1)`` mod 2^32."""
    w0, w1 = int(_WEYL[0, 0]), int(_WEYL[1, 0])
    return [((int(key[0]) + r * w0) & 0xFFFFFFFF, (int(key[1]) + r * w1) & 0xFFFFFFFF) for r in range(rounds)]


def _round_key_array(round_keys) -> np.ndarray:
    return np.array(round_keys, dtype=np.uint64)[:, :, None]


def _philox_rounds(words: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """:func:`philox4x32` of uint64 words ``(4, N)`` with the round keys ``(R, 2, 1)``."""
    even, odd = words[0::2].copy(), words[1::2].copy()        # (c0, c2) and (c1, c3)
    high = np.empty_like(even)
    for r in range(keys.shape[0]):
        np.bitwise_xor(odd, keys[r], out=odd)                   # (c1 ^ k0, c3 ^ k1)
        np.multiply(even, _MULTIPLIERS, out=even)               # (M0 c0, M1 c2)
        np.right_shift(even, _SHIFT32, out=high)
        np.bitwise_and(even, _LOW32, out=even)
        np.bitwise_xor(odd, high[::-1], out=odd)                # (hi(M1 c2) ^ c1 ^ k0, hi(M0 c0) ^ c3 ^ k1)
        even, odd = odd, even[::-1]                             # the new (c0, c2) and (lo(M1 c2), lo(M0 c0))
    out = np.empty((4, words.shape[1]), dtype=np.uint64)
    out[0::2], out[1::2] = even, odd
    return out


def uniforms(words: np.ndarray) -> np.ndarray:
    """Two uniforms on ``[0, 1)`` with 53 random bits each from four 32-bit words.

    ``u = (2^26 (w_0 >> 5) + (w_1 >> 6)) 2^-53``, and likewise from ``w_2, w_3``.

    Parameters
    ----------
    words : ndarray
        ``(4, N)`` uint64 (the output of :func:`philox4x32`).

    Returns
    -------
    ndarray
        ``(2, N)`` float.
    """
    high = (words[0::2] >> np.uint64(5)) << np.uint64(26)
    high |= words[1::2] >> np.uint64(6)
    return high.astype(float) * 2.0**-53


def standard_normals(counter, key) -> np.ndarray:
    """Two independent standard normals per counter: Philox4x32-10, then Box–Muller.

    With the two uniforms ``u_1, u_2`` of :func:`uniforms`,
    ``z_1 = r cos(2π u_2)``, ``z_2 = r sin(2π u_2)``, ``r = sqrt(-2 log(1 - u_1))``
    (``1 - u_1`` lies in ``(0, 1]``). Exact: no rejection, so every counter
    yields exactly two normals.

    Parameters
    ----------
    counter : array_like
        ``(4, N)`` 32-bit words.
    key : sequence of int
        Two 32-bit words.

    Returns
    -------
    ndarray
        ``(2, N)`` float.
    """
    return _box_muller(uniforms(philox4x32(counter, key)))


def _box_muller(u: np.ndarray) -> np.ndarray:
    """Two standard normals ``(2, N)`` from two uniforms ``(2, N)`` (see :func:`standard_normals`)."""
    radius = np.sqrt(-2.0 * np.log(1.0 - u[0]))
    angle = (2.0 * np.pi) * u[1]
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)])


#: Up to this many counters, Philox runs on Python ints (the same words, without numpy's per-call cost).
_SMALL = 12


def _philox_small(counter: np.ndarray, round_keys) -> np.ndarray:
    """:func:`philox4x32` on Python ints, for a few counters (the same words)."""
    out = np.empty(counter.shape, dtype=np.uint64)
    m0, m1 = int(_MULTIPLIERS[0, 0]), int(_MULTIPLIERS[1, 0])
    for n, (c0, c1, c2, c3) in enumerate(counter.T.tolist()):
        for k0, k1 in round_keys:
            p0, p1 = m0 * c0, m1 * c2
            c0, c1, c2, c3 = (p1 >> 32) ^ c1 ^ k0, p1 & 0xFFFFFFFF, (p0 >> 32) ^ c3 ^ k1, p0 & 0xFFFFFFFF
        out[:, n] = (c0, c1, c2, c3)
    return out
