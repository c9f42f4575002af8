"""The curriculum's episode sampler and writer compiled (numba): the same episodes from the same
draws, and the same writes, as :mod:`locirl_hw.learning.curriculum`'s Python code, which imports
this module only when it samples or writes (the robot's bare install has no numba)."""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

from .. import encoding as enc
from .curriculum import _dot2, _norm_below, _wall_within

_SECTOR = enc.SECTOR  # a module constant numba folds

# --- the sampler compiled -----------------------------------------------------------
# The same episodes from the same draws as the Python sampler above (the reference; it also
# samples the options this one does not take, ``scatter`` and ``parked``): numba's Generator
# draws from the caller's bit generator as numpy's methods do, and every float operation is the
# Python code's, in its order.  numpy's own decisions near a limit (a BLAS dot, numpy's norm)
# are taken in object mode, as rarely as in the Python code.


@njit(cache=True)
def _shorter_nb(dx, dy, limit):
    """:func:`_shorter`."""
    n = math.sqrt(dx * dx + dy * dy)
    if abs(n - limit) > 1e-9:
        return n < limit
    with numba.objmode(r="boolean"):
        r = _norm_below(dx, dy, limit)
    return r


@njit(cache=True)
def _clear_nb(px, py, walls_f, n_walls, obst_f, n_obst, margin):
    """:func:`_clear_of_static` of walls ``walls_f[:n_walls]`` (ax, ay, dx, dy, |d|^2) and discs
    ``obst_f[:n_obst]`` (cx, cy, r)."""
    for k in range(n_walls):
        ax, ay, dx, dy, dd = walls_f[k, 0], walls_f[k, 1], walls_f[k, 2], walls_f[k, 3], walls_f[k, 4]
        rx, ry = px - ax, py - ay
        t = 0.0
        if dd != 0.0:  # Python's min(1.0, max(0.0, v))
            v = (rx * dx + ry * dy) / dd
            t = v if v > 0.0 else 0.0
            t = t if t < 1.0 else 1.0
        ex, ey = rx - t * dx, ry - t * dy
        n = math.sqrt(ex * ex + ey * ey)
        if abs(n - margin) <= 1e-9:
            with numba.objmode(r="boolean"):
                r = _wall_within(ax, ay, dx, dy, px, py, margin)
            if r:
                return False
        elif n < margin:
            return False
    for k in range(n_obst):
        if _shorter_nb(px - obst_f[k, 0], py - obst_f[k, 1], obst_f[k, 2] + margin):
            return False
    return True


@njit(cache=True)
def _statics_nb(walls, n_walls, obst, radii, n_obst, walls_f, obst_f):
    """:func:`_static_floats` into ``walls_f`` and ``obst_f``."""
    for k in range(n_walls):
        dx = walls[k, 1, 0] - walls[k, 0, 0]
        dy = walls[k, 1, 1] - walls[k, 0, 1]
        with numba.objmode(dd="float64"):
            dd = _dot2(dx, dy)
        walls_f[k, 0], walls_f[k, 1], walls_f[k, 2], walls_f[k, 3], walls_f[k, 4] = (
            walls[k, 0, 0],
            walls[k, 0, 1],
            dx,
            dy,
            dd,
        )
    for k in range(n_obst):
        obst_f[k, 0], obst_f[k, 1], obst_f[k, 2] = obst[k, 0], obst[k, 1], radii[k]


@njit(cache=True)
def _place_nb(rng, n, cx, cy, walls_f, n_walls, obst_f, n_obst, radius, lo, hi, starts, goals, tries=60):
    """:func:`_place_robots` into ``starts``/``goals``; returns how many were placed."""
    margin = radius + 0.15
    apart = 2 * radius + 0.25
    span = hi - lo
    m = 0
    for _ in range(n):
        for _ in range(tries):
            u0, u1, u2 = rng.random(), rng.random(), rng.random()
            z0, z1, z2, z3, z4 = (
                rng.standard_normal(),
                rng.standard_normal(),
                rng.standard_normal(),
                rng.standard_normal(),
                rng.standard_normal(),
            )
            a = 0.0 + (2 * math.pi - 0.0) * u0
            r_s = lo + span * u1
            r_g = lo + span * u2
            sx, sy = cx + r_s * math.cos(a) + (0.0 + 0.3 * z0), cy + r_s * math.sin(a) + (0.0 + 0.3 * z1)
            b = a + (0.0 + 0.5 * z2)
            gx, gy = cx - r_g * math.cos(b) + (0.0 + 0.3 * z3), cy - r_g * math.sin(b) + (0.0 + 0.3 * z4)
            if _shorter_nb(gx - sx, gy - sy, 1.0):
                continue
            near = False
            for q in range(m):
                if _shorter_nb(sx - starts[q, 0], sy - starts[q, 1], apart):
                    near = True
                    break
            if near:
                continue
            for q in range(m):
                if _shorter_nb(gx - goals[q, 0], gy - goals[q, 1], apart):
                    near = True
                    break
            if near:
                continue
            if not (
                _clear_nb(sx, sy, walls_f, n_walls, obst_f, n_obst, margin)
                and _clear_nb(gx, gy, walls_f, n_walls, obst_f, n_obst, margin)
            ):
                continue
            starts[m, 0], starts[m, 1] = sx, sy
            goals[m, 0], goals[m, 1] = gx, gy
            m += 1
            break
    return m


@njit(cache=True)
def _sample_nb(rng, layer, n_robots, n_walls, n_obstacles, radius):
    """:func:`_sample_episode_py` of layers 3 and 4 (``layer`` 2, 3) without ``scatter`` and
    ``parked``: starts, goals, headings, walls (k, 2, 2), disc centres (k, 2) and radii."""
    size = n_robots + 8
    starts = np.empty((size, 2))
    goals = np.empty((size, 2))
    headings = np.empty(size)
    walls = np.empty((n_walls + 1, 2, 2))
    obst = np.empty((n_obstacles + 1, 2))
    radii = np.empty(n_obstacles + 1)
    walls_f = np.empty((n_walls + 1, 5))
    obst_f = np.empty((n_obstacles + 1, 3))
    nw = no = 0
    c0 = rng.uniform(-2.0, 2.0)  # the centre
    c1 = rng.uniform(-2.0, 2.0)
    n = rng.integers(3, 5) if layer == 2 else rng.integers(4, n_robots + 1)
    for _ in range(n_obstacles):
        if rng.random() < (0.3 if layer == 2 else 0.4):
            obst[no, 0] = c0 + rng.uniform(-1.0, 1.0)
            obst[no, 1] = c1 + rng.uniform(-1.0, 1.0)
            radii[no] = rng.uniform(0.1, 0.4)
            no += 1
    for _ in range(n_walls):
        if rng.random() < (0.3 if layer == 2 else 0.5):
            w_a = rng.uniform(0.0, math.pi)
            r_c = rng.uniform(1.0, 2.2)
            wx, wy = c0 + r_c * math.cos(w_a + math.pi / 2), c1 + r_c * math.sin(w_a + math.pi / 2)
            half = rng.uniform(1.0, 3.0)
            hx, hy = half * math.cos(w_a), half * math.sin(w_a)
            walls[nw, 0, 0], walls[nw, 0, 1] = wx - hx, wy - hy
            walls[nw, 1, 0], walls[nw, 1, 1] = wx + hx, wy + hy
            nw += 1
    lo, hi = (0.8, 2.0) if layer == 2 else (1.0, 2.6)
    _statics_nb(walls, nw, obst, radii, no, walls_f, obst_f)
    n = _place_nb(rng, n, c0, c1, walls_f, nw, obst_f, no, radius, lo, hi, starts, goals)
    for q in range(n):
        headings[q] = 0.0 if rng.random() < 0.5 else rng.uniform(-math.pi, math.pi)
    return starts[:n], goals[:n], headings[:n], walls[:nw], obst[:no], radii[:no]


@njit(cache=True)
def _write_nb(
    w,
    starts,
    goals,
    headings,
    walls,
    centres,
    radii,
    towards_goal,
    active,
    reached,
    speed,
    motion_dir,
    heading,
    pos,
    goal,
    wall_v,
    wall_mask,
    centre_v,
    radius_v,
    obstacle_mask,
):
    """:func:`write_episode`'s writes into world ``w`` (the world's public (W, ...) arrays): robots
    ``n = len(starts)`` and on parked far apart (1e6 + 10 k m) where nothing meets them; with
    ``towards_goal``, each robot's motion direction the sector of its goal."""
    n = starts.shape[0]
    R = active.shape[1]
    for i in range(R):
        active[w, i] = i < n
        reached[w, i] = False
        speed[w, i] = 0
        if i < n:
            pos[w, i, 0], pos[w, i, 1] = starts[i, 0], starts[i, 1]
            goal[w, i, 0], goal[w, i, 1] = goals[i, 0], goals[i, 1]
            heading[w, i] = headings[i]
            if towards_goal:
                a = math.atan2(goals[i, 1] - starts[i, 1], goals[i, 0] - starts[i, 0]) - headings[i]
                motion_dir[w, i] = np.int64(math.floor(a / _SECTOR + 0.5)) % enc.N_DIRECTIONS
        else:
            far = 1e6 + (i - n) * 10.0
            pos[w, i, 0] = pos[w, i, 1] = goal[w, i, 0] = goal[w, i, 1] = far
    for k in range(wall_mask.shape[1]):
        wall_mask[w, k] = k < walls.shape[0]
        if k < walls.shape[0]:
            for e in range(2):
                wall_v[w, k, e, 0], wall_v[w, k, e, 1] = walls[k, e, 0], walls[k, e, 1]
    for k in range(obstacle_mask.shape[1]):
        obstacle_mask[w, k] = k < centres.shape[0]
        if k < centres.shape[0]:
            centre_v[w, k, 0], centre_v[w, k, 1] = centres[k, 0], centres[k, 1]
            radius_v[w, k] = radii[k]


@njit(cache=True)
def _sample_pair_nb(rng, radius, starts, goals, walls, obst, radii):
    """:func:`_sample_episode_py` of layer 2 (``layer`` 1) into ``starts``/``goals`` (2, 2), ``walls``
    (1, 2, 2), ``obst`` (1, 2) and ``radii`` (1,); returns how many robots, walls and discs."""
    c0 = rng.uniform(-2.0, 2.0)  # the centre
    c1 = rng.uniform(-2.0, 2.0)
    a = rng.uniform(0.0, 2 * math.pi)
    length = rng.uniform(2.5, 4.5)
    ca, sa = math.cos(a), math.sin(a)
    hl = 0.5 * length
    sx, sy = c0 - hl * ca, c1 - hl * sa
    gx, gy = c0 + hl * ca, c1 + hl * sa
    starts[0, 0], starts[0, 1] = sx, sy
    goals[0, 0], goals[0, 1] = gx, gy
    n = 1
    nw = no = 0
    kind = rng.random()
    if kind < 0.55:  # a second robot on a conflicting course
        frac = rng.uniform(0.3, 0.7)
        mx, my = sx + frac * (gx - sx), sy + frac * (gy - sy)
        other = rng.uniform(0.5, 2 * math.pi - 0.5)  # drawn as the list's element, before the choice
        k = rng.integers(0, 4)
        b = a + (math.pi if k < 2 else (other if k == 2 else 0.0))
        travel = frac * length * rng.uniform(0.6, 1.6)
        cb, sb = math.cos(b), math.sin(b)
        s2x, s2y = mx - travel * cb, my - travel * sb
        ahead = rng.uniform(1.0, 2.5)
        g2x, g2y = mx + ahead * cb, my + ahead * sb
        if b % (2 * math.pi) == a % (2 * math.pi):
            lead = rng.uniform(0.6, 1.2)
            s2x, s2y = sx + lead * ca, sy + lead * sa
            g2x, g2y = gx + 0.5 * ca, gy + 0.5 * sa
        apart = 2 * radius + 0.2
        if not _shorter_nb(s2x - sx, s2y - sy, apart) and not _shorter_nb(g2x - gx, g2y - gy, apart):
            starts[1, 0], starts[1, 1] = s2x, s2y
            goals[1, 0], goals[1, 1] = g2x, g2y
            n = 2
    elif kind < 0.8:  # a disc
        f = rng.uniform(0.35, 0.65)
        cx, cy = sx + f * (gx - sx), sy + f * (gy - sy)
        side = rng.uniform(-0.3, 0.3)
        n_ = a + math.pi / 2
        obst[0, 0], obst[0, 1] = cx + side * math.cos(n_), cy + side * math.sin(n_)
        radii[0] = rng.uniform(0.1, 0.45)
        no = 1
    else:  # a wall
        f = rng.uniform(0.3, 0.7)
        mx, my = sx + f * (gx - sx), sy + f * (gy - sy)
        if rng.random() < 0.6:
            off = rng.uniform(0.25, 0.7) * (-1.0 if rng.integers(0, 2) == 0 else 1.0)
            w_a = a + rng.normal(0.0, 0.25)
            n_ = a + math.pi / 2
            cx, cy = mx + off * math.cos(n_), my + off * math.sin(n_)
            half = rng.uniform(0.5, 2.0)
        else:
            w_a = a + math.pi / 2 + rng.normal(0.0, 0.3)
            along = rng.uniform(-0.5, 0.5)
            cx, cy = mx + along * math.cos(w_a), my + along * math.sin(w_a)
            half = rng.uniform(0.2, 0.5)
        cw, sw = math.cos(w_a), math.sin(w_a)
        walls[0, 0, 0], walls[0, 0, 1] = cx - half * cw, cy - half * sw
        walls[0, 1, 0], walls[0, 1, 1] = cx + half * cw, cy + half * sw
        nw = 1
    if nw or no:  # every start and goal clear of the object, or the object goes
        walls_f = np.empty((1, 5))
        obst_f = np.empty((1, 3))
        _statics_nb(walls, nw, obst, radii, no, walls_f, obst_f)
        margin = radius + 0.15
        for q in range(2 * n):
            p = starts[q] if q < n else goals[q - n]
            if not _clear_nb(p[0], p[1], walls_f, nw, obst_f, no, margin):
                nw = no = 0
                break
    return n, nw, no


@njit(cache=True)
def _sample_write_nb(
    rng,
    worlds,
    layer,
    n_robots,
    n_walls,
    n_obstacles,
    radius,
    active,
    reached,
    speed,
    motion_dir,
    heading,
    pos,
    goal,
    wall_v,
    wall_mask,
    centre_v,
    radius_v,
    obstacle_mask,
):
    """:func:`sample_episode` then :func:`write_episode` of each world of ``worlds`` in turn (layers
    2-4, ``layer`` 1-3, without ``scatter`` and ``parked``: no draw in the writer)."""
    p_starts = np.empty((2, 2))
    p_goals = np.empty((2, 2))
    p_walls = np.empty((1, 2, 2))
    p_obst = np.empty((1, 2))
    p_radii = np.empty(1)
    p_head = np.empty(2)
    for w in worlds:
        if layer == 1:
            n, nw, no = _sample_pair_nb(rng, radius, p_starts, p_goals, p_walls, p_obst, p_radii)
            for q in range(n):
                p_head[q] = 0.0 if rng.random() < 0.5 else rng.uniform(-math.pi, math.pi)
            starts, goals, headings = p_starts[:n], p_goals[:n], p_head[:n]
            walls, obst, radii = p_walls[:nw], p_obst[:no], p_radii[:no]
        else:
            starts, goals, headings, walls, obst, radii = _sample_nb(rng, layer, n_robots, n_walls, n_obstacles, radius)
        _write_nb(
            w,
            starts,
            goals,
            headings,
            walls,
            obst,
            radii,
            True,
            active,
            reached,
            speed,
            motion_dir,
            heading,
            pos,
            goal,
            wall_v,
            wall_mask,
            centre_v,
            radius_v,
            obstacle_mask,
        )
