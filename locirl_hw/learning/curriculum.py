"""Randomised training situations for each layer of the curriculum (paper section 4).

Layer 1: one robot, no objects.  Layer 2: one robot and one object, another
robot on a conflicting course or one obstacle (disc or wall) near the path.
Layer 3: several objects per sensor group (3-4 robots converging on one area,
sometimes an obstacle).  Layer 4: several objects all around (4-8 robots crossing,
with walls and obstacles).  ``LayerCurriculum.scatter`` (off by default; tried, not
better) scatters the robots of layers 3-4 over a square instead.  ``LayerCurriculum.parked``
(off by default) has some robots of layers 3-4 stand at their goals from the start, as
arrived robots do, in the others' way.

Each sampler writes one fresh episode into world ``w`` of a batch; nothing is
taken from the shipped scenario files, so the tables generalise instead of
memorising them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numba import njit

from .. import encoding as enc

_SECTOR = enc.SECTOR


@dataclass(frozen=True)
class LayerCurriculum:
    """Shape of one layer's worlds and how long an episode lasts."""

    layer: int
    n_robots: int
    n_walls: int
    n_obstacles: int
    episode_cycles: int
    #: layers 3-4: share of episodes with robots scattered over a square instead of converging
    scatter: float = 0.0
    #: side range (m) of that square; None: 2.5-4 m for layer 3, 3-6 m for layer 4
    scatter_side: tuple[float, float] | None = None
    #: layers 3-4: share of episodes in which 1 to about n/3 of the robots have already arrived
    #: (standing at their goals, marked reached), those goals in the others' way: on another
    #: robot's path or 0.5-1.2 m from its goal (:func:`_park_robots`)
    parked: float = 0.0


CURRICULA = (
    LayerCurriculum(0, 1, 0, 0, 100),
    LayerCurriculum(1, 2, 1, 1, 120),
    LayerCurriculum(2, 4, 1, 1, 160),
    LayerCurriculum(3, 8, 2, 2, 220),
)


def _unit(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def _choose(rng: np.random.Generator, options: list):
    """``rng.choice(options)`` with the same draw (one ``integers(0, len)``, tested), without
    the list-to-array conversion that made it the sampler's costliest line."""
    return options[int(rng.integers(0, len(options)))]


def _shorter(dx: float, dy: float, limit: float) -> bool:
    """``np.linalg.norm((dx, dy)) < limit`` decided exactly as numpy decides it.

    numpy's norm (a dot product) and ``sqrt(dx*dx + dy*dy)`` can differ in the last bit;
    the decision only differs within that of ``limit``, where numpy decides.  The sampler
    runs this ~10^5 times a second, and must give the episodes numpy gives (the shipped
    tables' training stream)."""
    n = math.sqrt(dx * dx + dy * dy)
    if abs(n - limit) > 1e-9:
        return n < limit
    return _norm_below(dx, dy, limit)


def _norm_below(dx: float, dy: float, limit: float) -> bool:
    """numpy's ``np.linalg.norm((dx, dy)) < limit`` (where :func:`_shorter` cannot decide)."""
    return bool(np.linalg.norm(np.array([dx, dy])) < limit)


def _wall_within(ax: float, ay: float, dx: float, dy: float, px: float, py: float, margin: float) -> bool:
    """numpy's test of point p against the wall from a along d: nearer than ``margin``?"""
    a, d, q = np.array([ax, ay]), np.array([dx, dy]), np.array([px, py])
    t = min(1.0, max(0.0, float(np.dot(q - a, d) / np.dot(d, d))))
    return bool(np.linalg.norm(q - a - t * d) < margin)


def _dot2(dx: float, dy: float) -> float:
    """numpy's ``np.dot(d, d)`` of a wall's vector d (a BLAS dot: its last bit is the library's)."""
    d = np.array([dx, dy])
    return float(np.dot(d, d))


def _clear_of_static(p: tuple[float, float], walls: list, obstacles: list, margin: float) -> bool:
    """Is point ``p`` at least ``margin`` from every wall segment and disc (float tuples)?"""
    px, py = p
    for ax, ay, dx, dy, dd in walls:
        rx, ry = px - ax, py - ay
        # a zero-length wall: numpy's 0/0 gave nan, which the clamp made 0
        t = min(1.0, max(0.0, (rx * dx + ry * dy) / dd)) if dd else 0.0
        ex, ey = rx - t * dx, ry - t * dy
        n = math.sqrt(ex * ex + ey * ey)
        if abs(n - margin) <= 1e-9:  # within rounding of the margin: numpy's own expression decides
            if _wall_within(ax, ay, dx, dy, px, py, margin):
                return False
        elif n < margin:
            return False
    for cx, cy, r in obstacles:
        if _shorter(px - cx, py - cy, r + margin):
            return False
    return True


def _static_floats(walls: list, obstacles: list) -> tuple[list, list]:
    """Walls as (ax, ay, dx, dy, |d|^2) and discs as (cx, cy, r), plain floats."""
    w = []
    for a, b in walls:
        d = b - a
        w.append((float(a[0]), float(a[1]), float(d[0]), float(d[1]), _dot2(float(d[0]), float(d[1]))))
    return w, [(float(c[0]), float(c[1]), float(r)) for c, r in obstacles]


def _place_robots(
    rng: np.random.Generator,
    n: int,
    centre: np.ndarray,
    walls: list,
    obstacles: list,
    radius: float,
    spread: tuple[float, float],
    tries: int = 60,
):
    """Starts and goals of ``n`` robots whose straight paths pass near ``centre``."""
    starts: list[tuple[float, float]] = []
    goals: list[tuple[float, float]] = []
    margin = radius + 0.15
    apart = 2 * radius + 0.25
    cx, cy = float(centre[0]), float(centre[1])
    walls_f, obstacles_f = _static_floats(walls, obstacles)
    # plain floats, the same operations in the same order as numpy's element-wise ones
    lo, span = float(spread[0]), float(spread[1]) - float(spread[0])
    for _ in range(n):
        for _ in range(tries):
            # the draws of uniform(0, 2 pi), uniform(*spread) twice, normal(0, 0.3, 2),
            # normal(0, 0.5), normal(0, 0.3, 2), in that order, made in two calls: numpy's
            # uniform is low + (high - low) * next_double and its normal loc + scale * z, with
            # the same bit-generator draws (tested); the calls were the sampler's cost
            u0, u1, u2 = rng.random(3).tolist()
            z0, z1, z2, z3, z4 = rng.standard_normal(5).tolist()
            a = 0.0 + (2 * math.pi - 0.0) * u0
            r_s = lo + span * u1
            r_g = lo + span * u2
            s = (cx + r_s * math.cos(a) + (0.0 + 0.3 * z0), cy + r_s * math.sin(a) + (0.0 + 0.3 * z1))
            b = a + (0.0 + 0.5 * z2)
            g = (cx - r_g * math.cos(b) + (0.0 + 0.3 * z3), cy - r_g * math.sin(b) + (0.0 + 0.3 * z4))
            if _shorter(g[0] - s[0], g[1] - s[1], 1.0):
                continue
            if any(_shorter(s[0] - o[0], s[1] - o[1], apart) for o in starts):
                continue
            if any(_shorter(g[0] - o[0], g[1] - o[1], apart) for o in goals):
                continue
            if not (
                _clear_of_static(s, walls_f, obstacles_f, margin) and _clear_of_static(g, walls_f, obstacles_f, margin)
            ):
                continue
            starts.append(s)
            goals.append(g)
            break
    return [np.array(p) for p in starts], [np.array(p) for p in goals]


def _scatter_robots(
    rng: np.random.Generator,
    n: int,
    centre: np.ndarray,
    side: float,
    walls: list,
    obstacles: list,
    radius: float,
    tries: int = 60,
):
    """Starts and goals of ``n`` robots scattered over a square (paths cross anywhere)."""
    starts: list[tuple[float, float]] = []
    goals: list[tuple[float, float]] = []
    margin = radius + 0.15
    cx, cy = float(centre[0]), float(centre[1])
    walls_f, obstacles_f = _static_floats(walls, obstacles)
    low = -side / 2
    span = side / 2 - low
    for _ in range(n):
        for _ in range(tries):
            u0, u1, u2, u3 = rng.random(4).tolist()  # uniform(-side/2, side/2, 2) twice (see above)
            s = (cx + (low + span * u0), cy + (low + span * u1))
            g = (cx + (low + span * u2), cy + (low + span * u3))
            if _shorter(g[0] - s[0], g[1] - s[1], 1.0):
                continue
            if any(_shorter(s[0] - o[0], s[1] - o[1], 0.8) for o in starts) or any(
                _shorter(g[0] - o[0], g[1] - o[1], 0.8) for o in goals
            ):
                continue
            if not (
                _clear_of_static(s, walls_f, obstacles_f, margin) and _clear_of_static(g, walls_f, obstacles_f, margin)
            ):
                continue
            starts.append(s)
            goals.append(g)
            break
    return [np.array(p) for p in starts], [np.array(p) for p in goals]


def _park_robots(
    rng: np.random.Generator,
    starts: list,
    goals: list,
    walls: list,
    obstacles: list,
    radius: float,
    tries: int = 40,
) -> tuple[list, list, dict[int, float]]:
    """Turn the last 1 to about n/3 of the placed robots into robots that have already arrived.

    Each one's start and goal become one point in another robot's way: on its straight path
    (25-90 % along it, up to 0.35 m to the side) or 0.5-1.2 m from its goal, at least
    ``2 radius + 0.1`` from every other start and goal and clear of walls and discs. A robot
    that finds no such point in ``tries`` is left out. Returns the starts, the goals and, per
    arrived robot (by index), the world-frame bearing of its last move, which its LOCISS code
    reports as an arrived robot's does (its motion direction is kept when it stops)."""
    n = len(starts)
    if n < 2:
        return starts, goals, {}
    k = int(rng.integers(1, max(1, round(n / 3)) + 1))
    m = n - k
    moving_s = [(float(p[0]), float(p[1])) for p in starts[:m]]
    moving_g = [(float(p[0]), float(p[1])) for p in goals[:m]]
    taken = moving_s + moving_g
    apart = 2 * radius + 0.1
    margin = radius + 0.15
    walls_f, obstacles_f = _static_floats(walls, obstacles)
    points: list[tuple[float, float]] = []
    bearings: list[float] = []
    for _ in range(k):
        for _ in range(tries):
            j = int(rng.integers(0, m))
            (sx, sy), (gx, gy) = moving_s[j], moving_g[j]
            if rng.random() < 0.5:  # on the path
                f = float(rng.uniform(0.25, 0.9))
                side = float(rng.uniform(-0.35, 0.35))
                a = math.atan2(gy - sy, gx - sx) + math.pi / 2
                p = (sx + f * (gx - sx) + side * math.cos(a), sy + f * (gy - sy) + side * math.sin(a))
            else:  # beside the goal
                d = float(rng.uniform(0.5, 1.2))
                a = float(rng.uniform(0, 2 * math.pi))
                p = (gx + d * math.cos(a), gy + d * math.sin(a))
            if any(_shorter(p[0] - o[0], p[1] - o[1], apart) for o in taken):
                continue
            if not _clear_of_static(p, walls_f, obstacles_f, margin):
                continue
            taken.append(p)
            points.append(p)
            bearings.append(float(rng.uniform(-math.pi, math.pi)))
            break
    starts = list(starts[:m]) + [np.array(p) for p in points]
    goals = list(goals[:m]) + [np.array(p) for p in points]
    return starts, goals, {m + q: b for q, b in enumerate(bearings)}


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


def sample_episode(rng: np.random.Generator, cur: LayerCurriculum, radius: float):
    """(starts, goals, headings, walls, obstacles, parked) of one random episode of layer ``cur``.

    ``parked`` maps the robots that have already arrived (``cur.parked``; start = goal) to the
    world-frame bearing of their last move; empty otherwise.  Layers 3 and 4 are sampled compiled
    (:func:`_sample_nb`) unless ``scatter`` or ``parked`` is on: the same episodes from the same
    draws; in layers 1 and 2 the call would cost more than the Python sampler."""
    if cur.scatter > 0 or cur.parked > 0 or cur.layer not in (2, 3):
        return _sample_episode_py(rng, cur, radius)
    starts, goals, headings, walls, obst, radii = _sample_nb(
        rng, cur.layer, cur.n_robots, cur.n_walls, cur.n_obstacles, float(radius)
    )
    return (
        list(starts),
        list(goals),
        headings.tolist(),
        [(w[0], w[1]) for w in walls],
        [(c, r) for c, r in zip(obst, radii.tolist())],
        {},
    )


def _sample_episode_py(rng: np.random.Generator, cur: LayerCurriculum, radius: float):
    """:func:`sample_episode` in Python (the reference of the compiled sampler)."""
    walls: list[tuple[np.ndarray, np.ndarray]] = []
    obstacles: list[tuple[np.ndarray, float]] = []
    centre = rng.uniform(-2.0, 2.0, 2)
    # a point is an array in layers 1, 3, 4 and a pair of plain floats in layer 2's sampler
    s: Any
    g: Any
    c: Any
    starts: list[Any]
    goals: list[Any]
    parked: dict[int, float] = {}
    if cur.layer == 0:
        s = centre
        g = s + rng.uniform(0.5, 4.0) * _unit(rng.uniform(0, 2 * math.pi))
        starts, goals = [s], [g]
    elif cur.layer == 1:
        # plain floats, the numpy expressions' element-wise operations in their order
        cx, cy = float(centre[0]), float(centre[1])
        a = rng.uniform(0, 2 * math.pi)
        length = rng.uniform(2.5, 4.5)
        ca, sa = math.cos(a), math.sin(a)
        hl = 0.5 * length
        s = (cx - hl * ca, cy - hl * sa)
        g = (cx + hl * ca, cy + hl * sa)
        starts, goals = [s], [g]
        kind = rng.random()
        if kind < 0.55:  # a second robot on a conflicting course through the middle of the path
            frac = rng.uniform(0.3, 0.7)
            meet = (s[0] + frac * (g[0] - s[0]), s[1] + frac * (g[1] - s[1]))
            b = a + _choose(rng, [math.pi, math.pi, rng.uniform(0.5, 2 * math.pi - 0.5), 0.0])
            travel = frac * length * rng.uniform(0.6, 1.6)
            cb, sb = math.cos(b), math.sin(b)
            s2 = (meet[0] - travel * cb, meet[1] - travel * sb)
            ahead = rng.uniform(1.0, 2.5)
            g2 = (meet[0] + ahead * cb, meet[1] + ahead * sb)
            if b % (2 * math.pi) == a % (2 * math.pi):  # same way: the other one starts ahead, slower
                lead = rng.uniform(0.6, 1.2)
                s2 = (s[0] + lead * ca, s[1] + lead * sa)
                g2 = (g[0] + 0.5 * ca, g[1] + 0.5 * sa)
            apart = 2 * radius + 0.2
            if not _shorter(s2[0] - s[0], s2[1] - s[1], apart) and not _shorter(g2[0] - g[0], g2[1] - g[1], apart):
                starts.append(s2)
                goals.append(g2)
        elif kind < 0.8:  # a disc obstacle on or near the path
            f = rng.uniform(0.35, 0.65)
            c = (s[0] + f * (g[0] - s[0]), s[1] + f * (g[1] - s[1]))
            side = rng.uniform(-0.3, 0.3)
            n_ = a + math.pi / 2
            c = (c[0] + side * math.cos(n_), c[1] + side * math.sin(n_))
            obstacles.append((np.array(c), float(rng.uniform(0.1, 0.45))))
        else:  # a wall beside or across the path
            f = rng.uniform(0.3, 0.7)
            mid = (s[0] + f * (g[0] - s[0]), s[1] + f * (g[1] - s[1]))
            if rng.random() < 0.6:
                off = rng.uniform(0.25, 0.7) * _choose(rng, [-1, 1])
                w_a = a + rng.normal(0, 0.25)
                n_ = a + math.pi / 2
                c = (mid[0] + off * math.cos(n_), mid[1] + off * math.sin(n_))
                half = rng.uniform(0.5, 2.0)
            else:
                w_a = a + math.pi / 2 + rng.normal(0, 0.3)
                along = rng.uniform(-0.5, 0.5)
                c = (mid[0] + along * math.cos(w_a), mid[1] + along * math.sin(w_a))
                half = rng.uniform(0.2, 0.5)
            cw, sw = math.cos(w_a), math.sin(w_a)
            walls.append(
                (np.array((c[0] - half * cw, c[1] - half * sw)), np.array((c[0] + half * cw, c[1] + half * sw)))
            )
        starts, goals = [np.array(p) for p in starts], [np.array(p) for p in goals]
        walls_f, obstacles_f = _static_floats(walls, obstacles)
        if not all(
            _clear_of_static((float(p[0]), float(p[1])), walls_f, obstacles_f, radius + 0.15) for p in starts + goals
        ):
            walls.clear()
            obstacles.clear()
    else:
        n = int(rng.integers(3, 5)) if cur.layer == 2 else int(rng.integers(4, cur.n_robots + 1))
        for _ in range(cur.n_obstacles):
            if rng.random() < (0.3 if cur.layer == 2 else 0.4):
                obstacles.append((centre + rng.uniform(-1.0, 1.0, 2), float(rng.uniform(0.1, 0.4))))
        for _ in range(cur.n_walls):
            if rng.random() < (0.3 if cur.layer == 2 else 0.5):
                w_a = rng.uniform(0, math.pi)
                c = centre + rng.uniform(1.0, 2.2) * _unit(w_a + math.pi / 2)
                half = rng.uniform(1.0, 3.0)
                walls.append((c - half * _unit(w_a), c + half * _unit(w_a)))
        if cur.scatter > 0 and rng.random() < cur.scatter:  # no draw when off: streams stay as shipped
            lo, hi = cur.scatter_side or ((3.0, 6.0) if cur.layer == 3 else (2.5, 4.0))
            side = rng.uniform(lo, hi)
            starts, goals = _scatter_robots(rng, n, centre, side, walls, obstacles, radius)
        else:
            spread = (0.8, 2.0) if cur.layer == 2 else (1.0, 2.6)
            starts, goals = _place_robots(rng, n, centre, walls, obstacles, radius, spread)
        if cur.parked > 0 and rng.random() < cur.parked:  # no draw when off: streams stay as shipped
            starts, goals, parked = _park_robots(rng, starts, goals, walls, obstacles, radius)
    headings = [0.0 if rng.random() < 0.5 else float(rng.uniform(-math.pi, math.pi)) for _ in starts]
    return starts, goals, headings, walls, obstacles, parked


def write_episode(world, w: int, episode, rng: np.random.Generator, random_motion: bool) -> None:
    """Write one sampled episode into world ``w`` (padding robots, walls, obstacles off).

    A parked robot (:func:`sample_episode`) is written as an arrived robot is left by the world
    model: reached, speed 0, its motion direction that of its last move, still active (sensed,
    sensing, transmitting, an obstacle to the others)."""
    starts, goals, headings, walls, obstacles, parked = episode
    n = len(starts)
    world.time[w] = 0.0
    _write_nb(
        w,
        np.array(starts, dtype=np.float64).reshape(n, 2),
        np.array(goals, dtype=np.float64).reshape(n, 2),
        np.array(headings, dtype=np.float64).reshape(n),
        np.array(walls, dtype=np.float64).reshape(len(walls), 2, 2),
        np.array([c for c, _ in obstacles], dtype=np.float64).reshape(len(obstacles), 2),
        np.array([r for _, r in obstacles], dtype=np.float64).reshape(len(obstacles)),
        not random_motion,
        world.active,
        world.reached,
        world.speed,
        world.motion_dir,
        world.heading,
        world.pos,
        world.goal,
        world.walls,
        world.wall_mask,
        world.obstacle_center,
        world.obstacle_radius,
        world.obstacle_mask,
    )
    if random_motion:
        for i in range(n):  # one draw of each per robot, in this order
            world.motion_dir[w, i] = int(rng.integers(0, enc.N_DIRECTIONS))
            world.speed[w, i] = int(rng.integers(0, enc.N_SPEEDS))
    for i, bearing in parked.items():
        world.reached[w, i] = True
        world.speed[w, i] = 0
        world.motion_dir[w, i] = enc.sector_of_angle(bearing - headings[i])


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


def write_episodes(world, worlds: np.ndarray, rng: np.random.Generator, cur: LayerCurriculum, radius: float) -> None:
    """``write_episode(world, w, sample_episode(rng, cur, radius), rng, cur.layer == 0)`` for each
    world ``w`` of ``worlds`` (indices) in order: the same draws and writes.  Layers 2-4 without
    ``scatter`` and ``parked`` in one compiled call (the per-episode calls cost more than the
    sampling), the rest episode by episode."""
    worlds = np.asarray(worlds, dtype=np.int64)
    if cur.layer == 0 or cur.scatter > 0 or cur.parked > 0:
        for w in worlds.tolist():
            write_episode(world, w, sample_episode(rng, cur, radius), rng, cur.layer == 0)
        return
    world.time[worlds] = 0.0
    _sample_write_nb(
        rng,
        worlds,
        cur.layer,
        cur.n_robots,
        cur.n_walls,
        cur.n_obstacles,
        float(radius),
        world.active,
        world.reached,
        world.speed,
        world.motion_dir,
        world.heading,
        world.pos,
        world.goal,
        world.walls,
        world.wall_mask,
        world.obstacle_center,
        world.obstacle_radius,
        world.obstacle_mask,
    )
