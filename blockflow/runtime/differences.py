"""Central differences with Richardson extrapolation: the numerical Jacobian column.

What remains numerical once the block methods are traced: a block whose
method does not trace (:mod:`~blockflow.runtime.partials`) is differentiated
with :func:`central_difference`, one column of its partial derivatives at a
time. Everything that traces is differentiated exactly from its graph.
"""

from __future__ import annotations

import numpy as np

from ..errors import BlockflowError


def central_difference(F, z0: np.ndarray, j: int, h0: float) -> np.ndarray:
    """dF/dz_j at z0: central differences with Richardson extrapolation.

    The estimate is made at steps ``h0 * 10**k``, k = -3 ... 3, and each
    entry takes the estimate whose error, judged by the difference to the
    next larger step's plus the rounding error of the step, is smallest.
    Where F is linear along z_j all estimates agree and the largest step
    wins, which divides the rounding of F's large terms by a large step (so
    linear diagrams come out exact up to rounding, however badly scaled);
    where it is not, truncation shows up as disagreement at large steps and
    rounding at small ones. A step whose evaluation fails or is not finite
    (outside a block's domain) is skipped.
    """
    eps = np.finfo(float).eps
    estimates, rounding, failure = [], [], None
    for k in range(-3, 4):
        h = h0 * 10.0**k
        diffs, size = [], 0.0
        try:
            for hh in (h, h / 2):
                zp, zm = z0.copy(), z0.copy()
                zp[j] += hh
                zm[j] -= hh
                with np.errstate(all="ignore"):
                    fp, fm = F(zp), F(zm)
                diffs.append((fp - fm) / (zp[j] - zm[j]))
                size = np.maximum(size, (np.abs(fp) + np.abs(fm)) / (zp[j] - zm[j]))
        except BlockflowError as exc:
            failure = failure or exc
            estimates.append(None)
            rounding.append(None)
            continue
        estimates.append((4.0 * diffs[1] - diffs[0]) / 3.0)
        rounding.append(100.0 * eps * size)
    good = [e for e in estimates if e is not None]
    if not good:
        raise failure
    best = np.full(good[0].shape, np.nan)
    score = np.full(good[0].shape, np.inf)
    for k in range(1, len(estimates)):
        now, before = estimates[k], estimates[k - 1]
        if now is None or before is None:
            continue
        # The difference to the next larger step bounds the error of the smaller one, whether
        # truncation (larger at the larger step) or rounding (larger at the smaller) dominates.
        with np.errstate(invalid="ignore"):
            err = np.abs(now - before) + rounding[k - 1]
            take = np.isfinite(before) & np.isfinite(err) & (err <= score)
        best = np.where(take, before, best)
        score = np.where(take, err, score)
    # Entries no pair of steps agreed on: the base step's estimate, if it is finite.
    base = estimates[3] if estimates[3] is not None else good[0]
    return np.where(np.isfinite(best), best, base)
