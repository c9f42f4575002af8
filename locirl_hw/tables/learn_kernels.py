"""Compiled (numba) bookkeeping of the trainer, equal to its numpy code bit for bit.

:func:`accumulate_ratios` is the Polyak averaging of ``TrainConfig.average``: every
tenth cycle of the second half of a layer's steps, the selecting ratios of all the
layer's rows (98,304 rows of 32 for layer 3) are added to a running sum, which in
numpy allocates and sweeps three arrays of that size each time.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _row_sum32(v):
    """numpy's float32 sum of one row of 32 (its pairwise blocks, float32 accumulators)."""
    r0, r1, r2, r3, r4, r5, r6, r7 = v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]
    for k in range(8, 32, 8):
        r0 += v[k]
        r1 += v[k + 1]
        r2 += v[k + 2]
        r3 += v[k + 3]
        r4 += v[k + 4]
        r5 += v[k + 5]
        r6 += v[k + 6]
        r7 += v[k + 7]
    return ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))


@njit(cache=True, parallel=True)
def accumulate_ratios(scores, first, avg_sum):
    """``avg_sum += ratio`` for the rows ``first .. first + len(avg_sum)`` of ``scores``
    (float32, 32 columns), ``ratio = scores / scores.sum(axis=1)`` and 0 for all-zero rows."""
    for r in prange(avg_sum.shape[0]):
        row = scores[first + r]
        tot = _row_sum32(row)
        if tot > 0:
            for c in range(32):
                avg_sum[r, c] += np.float32(row[c] / tot)
        else:
            for c in range(32):
                avg_sum[r, c] += np.float32(0.0)
