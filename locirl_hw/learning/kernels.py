"""Compiled (numba) bookkeeping of the trainer, equal to its numpy code bit for bit.

:func:`accumulate_ratios` is the Polyak averaging of ``TrainConfig.average``: every
tenth cycle of the second half of a layer's steps, the selecting ratios of all the
layer's rows (98,304 rows of 32 for layer 3) are added to a running sum, which in
numpy allocates and sweeps three arrays of that size each time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import encoding as enc
from ..tables.policy_kernels import GROUPS, sensor_objects_rows

N_DIR = enc.N_DIRECTIONS
STOP = enc.STOP
_SECTOR = enc.SECTOR


@njit(cache=True, inline="always")
def _row_sum32(v):
    """numpy's float32 sum of one row of 32 (its pairwise blocks, float32 accumulators; the
    general float64 form is ``sim_bus.world_kernels._pairwise8``, kept apart so that nothing
    here is promoted to float64)."""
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


@njit(cache=True)
def apply_updates(scores, baseline, rows, behaviours, e, rate, acc, count):
    """The score update of one cycle, as the trainer's numpy code makes it.

    ``rows``/``behaviours``/``e`` (float32): the evaluated look-ups in order.  With
    ``rate`` > 0 (reinforcement comparison) each ``e`` becomes its advantage
    ``e - baseline[row]`` and every row's baseline moves by ``rate`` times the mean
    advantage of the row's look-ups (numpy: ``np.unique`` + ``np.bincount``, float64 sums
    in order, the mean rounded to float32 and scaled in float32).  Then all the adds
    (``np.add.at``: in order, float32), then the clamp at 0 (``np.maximum.at``).
    ``acc`` (float64) and ``count`` (int64), one entry per row, must be zero and are
    left zero (scratch that spares a sort).
    """
    n = rows.shape[0]
    adv = np.empty(n, np.float32)
    for k in range(n):
        adv[k] = e[k] - baseline[rows[k]] if rate > 0 else e[k]
    if rate > 0:
        for k in range(n):
            acc[rows[k]] += np.float64(adv[k])
            count[rows[k]] += 1
        r32 = np.float32(rate)
        for k in range(n):
            r = rows[k]
            if count[r]:
                baseline[r] = baseline[r] + r32 * np.float32(acc[r] / count[r])
                acc[r] = 0.0
                count[r] = 0
    for k in range(n):
        scores[rows[k], behaviours[k]] += adv[k]
    for k in range(n):
        if scores[rows[k], behaviours[k]] < 0:
            scores[rows[k], behaviours[k]] = np.float32(0.0)


@njit(cache=True)
def cycle_inputs_from(
    active,
    reached,
    kind,
    code,
    rx_speed,
    motion_dir,
    speed,
    goal_atan,
    pos,
    goal,
    heading,
    wi,
    ri,
    goal_sector,
    own,
    objs,
    counts,
):
    """The trainer's deciding robots and their decision inputs in one pass (all arrays (W, R, ...)).

    The robots that decide (active, not arrived) go to ``wi``/``ri`` in ``np.nonzero`` order; their
    goal sector (from ``goal_atan``, numpy's ``arctan2`` of the goal vector, as
    :func:`sim_bus.rollout.goal_polar` takes it), own speed and object codes
    (:func:`locirl_hw.tables.policy_kernels.sensor_objects_rows`) to ``goal_sector``/``own``/``objs``.
    ``counts`` (6,): how many look-ups each layer's selection calls make
    (:func:`locirl_hw.tables.policy_kernels.explore_counts`): all robots, seen sensors, robots
    seeing something in each sensor group, robots seeing anything.  Returns the number deciding.
    With ``pos`` and ``goal`` (W, R, 2) given (not empty), the bearings are taken here, of the
    deciding robots only (``goal_atan`` unread): where a compiled ``atan2`` is numpy's
    (:func:`sim_bus.world_kernels.atan2_matches_numpy`)."""
    W, R = active.shape
    n = 0
    for w in range(W):
        for i in range(R):
            if active[w, i] and not reached[w, i]:
                wi[n] = w
                ri[n] = i
                n += 1
    sensor_objects_rows(kind, code, rx_speed, motion_dir, wi[:n], ri[:n], objs[:n])
    for c in range(6):
        counts[c] = 0
    counts[0] = n
    for m in range(n):
        w, i = wi[m], ri[m]
        if pos.shape[0]:  # numpy's arctan2 of goal - position (a complex difference: per component)
            bearing = math.atan2(goal[w, i, 1] - pos[w, i, 1], goal[w, i, 0] - pos[w, i, 0])
        else:
            bearing = goal_atan[w, i]
        sector = np.int64(math.floor((bearing - heading[w, i]) / _SECTOR + 0.5)) % N_DIR
        goal_sector[m] = (sector - motion_dir[w, i]) % N_DIR
        own[m] = speed[w, i]
        seen_any = False
        for s in range(N_DIR):
            if objs[m, s] >= 0:
                counts[1] += 1
                seen_any = True
        for g in range(3):
            for c in range(3):
                if objs[m, GROUPS[g, c]] >= 0:
                    counts[2 + g] += 1
                    break
        if seen_any:
            counts[5] += 1
    return n


@njit(cache=True)
def evaluate_and_record(
    slot,
    p_rows,
    p_b,
    p_pos,
    p_dw,
    p_dr,
    p_dg,
    dw,
    dr,
    dg,
    dr_then,
    alpha,
    beta,
    gamma,
    scores,
    baseline,
    rate,
    acc,
    count,
    n,
    wi,
    ri,
    rows,
    executed,
    pos,
    visits,
    behaviour,
):
    """One cycle of the trainer's bookkeeping, as its numpy code does it (``train_layer``).

    The look-ups recorded in ``slot`` (``window`` cycles ago) are evaluated against now,
    ``E = alpha*dd_w + beta*(d_r - dr_then) - gamma*dd_g`` per robot, and applied in
    ``np.nonzero`` order (:func:`apply_updates`); then this cycle's look-ups ``rows`` (n, k) and
    behaviours ``executed`` of the deciding robots (``wi``, ``ri``) and the state (``pos``,
    ``dw``, ``dr``, ``dg``) take the slot, ``visits`` counts the rows, and ``behaviour`` (W, R)
    is the command (STOP for the others).  Returns the learning steps (robots with a look-up)."""
    W, R = dw.shape
    k = p_rows.shape[3]
    m = 0
    for w in range(W):
        for r in range(R):
            for c in range(k):
                if p_rows[slot, w, r, c] >= 0:
                    m += 1
    if m:
        rr = np.empty(m, np.int64)
        bb = np.empty(m, np.int64)
        ee = np.empty(m, np.float32)
        m = 0
        for w in range(W):
            for r in range(R):
                e = alpha * (dw[w, r] - p_dw[slot, w, r]) + beta * (dr[w, r] - dr_then[w, r])
                e = e - gamma * (dg[w, r] - p_dg[slot, w, r])
                for c in range(k):
                    if p_rows[slot, w, r, c] >= 0:
                        rr[m] = p_rows[slot, w, r, c]
                        bb[m] = p_b[slot, w, r]
                        ee[m] = np.float32(e)
                        m += 1
        apply_updates(scores, baseline, rr, bb, ee, rate, acc, count)
    for w in range(W):
        for r in range(R):
            for c in range(k):
                p_rows[slot, w, r, c] = -1
            behaviour[w, r] = STOP
            p_pos[slot, w, r, 0] = pos[w, r, 0]
            p_pos[slot, w, r, 1] = pos[w, r, 1]
            p_dw[slot, w, r] = dw[w, r]
            p_dr[slot, w, r] = dr[w, r]
            p_dg[slot, w, r] = dg[w, r]
    steps = 0
    for q in range(n):
        w, r = wi[q], ri[q]
        used = False
        for c in range(k):
            row = rows[q, c]
            p_rows[slot, w, r, c] = row
            if row >= 0:
                visits[row] += 1
                used = True
        p_b[slot, w, r] = executed[q]
        behaviour[w, r] = executed[q]
        steps += used
    return steps


@njit(cache=True)
def after_step(collided, active, reached, new_p, new_s, reached_now, p_rows, p_b, scores, cycles, episode_cycles, done):
    """The trainer's bookkeeping after a step of the world (``train_layer`` without ``stall_cycles``),
    as its numpy code does it: a robot that collided (``collided`` and ``active``, (W, R)) has every
    behaviour waiting for its evaluation in ``p_rows``/``p_b`` disabled (score 0) and its slots
    cleared; each world's episode counts a cycle in ``cycles``, and ``done`` (W,) says which ended
    (every robot arrived or inactive, or ``episode_cycles`` run), their cycles reset to 0 and their
    slots cleared.  Returns the new contacts (robot pairs counted once), the arrivals and the
    episodes ended."""
    window, W, R, k = p_rows.shape
    pairs = statics = arrived = ended = 0
    for w in range(W):
        over = True
        for i in range(R):
            if collided[w, i] and active[w, i]:
                for s in range(window):
                    for c in range(k):
                        row = p_rows[s, w, i, c]
                        if row >= 0:
                            scores[row, p_b[s, w, i]] = np.float32(0.0)
                            p_rows[s, w, i, c] = -1
            for j in range(R):
                pairs += new_p[w, i, j]
            statics += new_s[w, i]
            arrived += reached_now[w, i]
            if active[w, i] and not reached[w, i]:
                over = False
        cycles[w] += 1
        over = over or cycles[w] >= episode_cycles
        done[w] = over
        if over:
            ended += 1
            cycles[w] = 0
            for s in range(window):
                for i in range(R):
                    for c in range(k):
                        p_rows[s, w, i, c] = -1
    return pairs // 2 + statics, arrived, ended
