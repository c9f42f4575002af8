"""Compiled (numba) pass through the four layers for the trainer, equal to the numpy code.

:meth:`locirl_hw.tables.policy.BatchPolicy._compose` for robots that have not
stalled, compiled: the same rows, the same behaviours, and the same random draws
in the same order (drawn by the caller from its ``numpy.random.Generator``
before the kernel runs, since their number is known from the object codes:
:func:`explore_counts`).  Also the decision inputs (:func:`sensor_objects_rows`).
Integer arithmetic and float32 cumulative sums only, so the results are the
numpy code's bit for bit (tested in ``tests/test_compiled_world.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import encoding as enc

N_DIR = enc.N_DIRECTIONS
N_SPD = enc.N_SPEEDS
N_BEH = enc.N_BEHAVIOURS
STOP = enc.STOP
GROUPS = np.array(enc.SENSOR_GROUPS, dtype=np.int64)  # (3, 3)


def explore_counts(objs: np.ndarray, explore_layer: int | None) -> list[int]:
    """How many rows the explored layer looks up, per call of its selection, in draw order."""
    n = objs.shape[0]
    if explore_layer is None:
        return []
    seen = objs >= 0
    if explore_layer == 0:
        return [n]
    if explore_layer == 1:
        m = int(seen.sum())
        return [m] if m else []
    if explore_layer == 2:
        out = []
        for sensors in enc.SENSOR_GROUPS:
            m = int(seen[:, list(sensors)].any(axis=1).sum())
            if m:
                out.append(m)
        return out
    m = int(seen.any(axis=1).sum())
    return [m] if m else []


@njit(cache=True)
def sensor_objects_rows(kind, code, speed, motion_dir, wi, ri, objs):
    """Object codes by sensor number (:func:`locirl_hw.observation.sensor_objects_batch`) of the
    robots (wi, ri) of a batch; ``kind``/``code``/``speed`` (W, R, 8), ``objs`` (N, 8) out."""
    for n in range(wi.shape[0]):
        w, i = wi[n], ri[n]
        m = motion_dir[w, i]
        for s in range(N_DIR):
            k = (s + m) % N_DIR
            kd = kind[w, i, k]
            if kd == 2:
                objs[n, s] = ((s + 4 - code[w, i, k]) % N_DIR) * N_SPD + speed[w, i, k]
            elif kd == 1:
                objs[n, s] = N_DIR * N_SPD
            else:
                objs[n, s] = -1


@njit(cache=True)
def _merge_slowest(ins, act, k):
    """The slowest active input (first on ties), as :func:`policy.merge_slowest`."""
    best = -1
    key_best = k * N_SPD
    for c in range(k):
        key = (ins[c] % N_SPD) * k + c if act[c] else k * N_SPD
        if best < 0 or key < key_best:
            best = c
            key_best = key
    return ins[best]


@njit(cache=True)
def _explore(scores, row, greedy, u, wild_u, eps, wild_b, cursor):
    """One explored row: roulette (or argmax when greedy), then maybe a uniform behaviour.

    ``cursor`` (2,): position in this call's uniforms and in the wild behaviours."""
    if greedy:
        b = 0
        top = scores[row, 0]
        for c in range(1, N_BEH):
            if scores[row, c] > top:
                top = scores[row, c]
                b = c
    else:
        # numpy's float32 cumulative sum, once for the total and again (the same additions, so the
        # same values) to count the partial sums at most the drawn point: no array per row
        total = np.float32(0.0)
        for c in range(N_BEH):
            total = np.float32(total + scores[row, c])
        x = u[cursor[0]] * np.float64(total)
        acc = np.float32(0.0)
        cnt = 0
        for c in range(N_BEH):
            acc = np.float32(acc + scores[row, c])
            if np.float64(acc) <= x:
                cnt += 1
        b = min(cnt, N_BEH - 1) if total > 0 else STOP
    if eps > 0 and wild_u[cursor[0]] < eps:
        b = wild_b[cursor[1]]
        cursor[1] += 1
    cursor[0] += 1
    return b


@njit(cache=True)
def compose(
    goal_sector,
    speed,
    objs,
    scores,
    visited,
    choice,
    usable,
    explore,
    greedy,
    eps,
    u,
    wild_u,
    wild_b,
    starts,
    behaviour,
    b_goal,
    goal_rows,
    single_rows,
    single_b,
    group_rows,
    group_b,
    final_rows,
    single_first,
    group_first,
    final_first,
):
    """One pass through the four layers for N robots (``BatchPolicy._compose`` with none stalled).

    Each layer's selection (pass through / explore / greedy) is written out in place: one
    shared helper taking the arrays made the whole trainer markedly slower (numba does not inline it).

    ``u``/``wild_u``/``wild_b``: the explored layer's draws, concatenated over its selection
    calls; ``starts`` (4, 2): where each call's uniforms and wild behaviours begin (call 0 of
    layers 0, 1, 3; calls 0-2 for the groups).  Row offsets of each layer: ``*_first``.
    """
    n_rob = goal_sector.shape[0]
    cursor = np.zeros(2, np.int64)
    # layer 1
    if explore == 0:
        cursor[0], cursor[1] = starts[0, 0], starts[0, 1]
    for n in range(n_rob):
        head = goal_sector[n] * N_SPD + (N_SPD - 1)
        row = goal_sector[n] * N_SPD + speed[n]
        goal_rows[n] = row
        if 0 >= usable:
            b = head
        elif explore == 0:
            b = _explore(scores, row, greedy, u, wild_u, eps, wild_b, cursor)
        else:
            b = choice[row] if visited[row] else head
        b_goal[n] = b
    # layer 2, robot by robot and sensor by sensor (numpy's nonzero order)
    if explore == 1:
        cursor[0], cursor[1] = starts[0, 0], starts[0, 1]
    for n in range(n_rob):
        for s in range(N_DIR):
            single_b[n, s] = b_goal[n]
            if objs[n, s] < 0:
                single_rows[n, s] = -1
                continue
            row = single_first + s * (enc.N_OBJECTS * N_BEH) + objs[n, s] * N_BEH + b_goal[n]
            single_rows[n, s] = row
            if 1 >= usable:
                b = b_goal[n]
            elif explore == 1:
                b = _explore(scores, row, greedy, u, wild_u, eps, wild_b, cursor)
            else:
                b = choice[row] if visited[row] else b_goal[n]
            single_b[n, s] = b
    # layer 3, group by group (each group is one selection call in numpy)
    ins = np.empty(3, np.int64)
    act = np.empty(3, np.bool_)
    grp_active = np.zeros((n_rob, 3), np.bool_)
    call = 0
    for g in range(3):
        if explore == 2:
            cursor[0], cursor[1] = starts[call, 0], starts[call, 1]
        any_on = False
        for n in range(n_rob):
            group_rows[n, g] = -1
            group_b[n, g] = b_goal[n]
            on = False
            for c in range(3):
                s = GROUPS[g, c]
                act[c] = objs[n, s] >= 0
                ins[c] = single_b[n, s]
                on = on or act[c]
            if not on:
                continue
            any_on = True
            grp_active[n, g] = True
            row = group_first + g * (N_BEH**3) + (ins[0] * N_BEH + ins[1]) * N_BEH + ins[2]
            group_rows[n, g] = row
            fallback = _merge_slowest(ins, act, 3)
            if 2 >= usable:
                b = fallback
            elif explore == 2:
                b = _explore(scores, row, greedy, u, wild_u, eps, wild_b, cursor)
            else:
                b = choice[row] if visited[row] else fallback
            group_b[n, g] = b
        if any_on:
            call += 1
    # layer 4
    if explore == 3:
        cursor[0], cursor[1] = starts[0, 0], starts[0, 1]
    for n in range(n_rob):
        final_rows[n] = -1
        behaviour[n] = b_goal[n]
        on = grp_active[n, 0] or grp_active[n, 1] or grp_active[n, 2]
        if not on:
            continue
        for c in range(3):
            ins[c] = group_b[n, c]
            act[c] = grp_active[n, c]
        row = final_first + (ins[0] * N_BEH + ins[1]) * N_BEH + ins[2]
        final_rows[n] = row
        fallback = _merge_slowest(ins, act, 3)
        if 3 >= usable:
            b = fallback
        elif explore == 3:
            b = _explore(scores, row, greedy, u, wild_u, eps, wild_b, cursor)
        else:
            b = choice[row] if visited[row] else fallback
        behaviour[n] = b
