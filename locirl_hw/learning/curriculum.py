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

import numpy as np

from .. import encoding as enc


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


def sample_episode(rng: np.random.Generator, cur: LayerCurriculum, radius: float):
    """(starts, goals, headings, walls, obstacles, parked) of one random episode of layer ``cur``.

    ``parked`` maps the robots that have already arrived (``cur.parked``; start = goal) to the
    world-frame bearing of their last move; empty otherwise.  Layers 3 and 4 are sampled compiled
    (:func:`_sample_nb`) unless ``scatter`` or ``parked`` is on: the same episodes from the same
    draws; in layers 1 and 2 the call would cost more than the Python sampler."""
    if cur.scatter > 0 or cur.parked > 0 or cur.layer not in (2, 3):
        return _sample_episode_py(rng, cur, radius)
    from .curriculum_kernels import _sample_nb  # numba: the trainer's extra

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


def _written_columns(world) -> tuple:
    """The world's arrays an episode is written into, in the compiled writers' order."""
    return (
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


def write_episode(world, w: int, episode, rng: np.random.Generator, random_motion: bool) -> None:
    """Write one sampled episode into world ``w`` (padding robots, walls, obstacles off).

    A parked robot (:func:`sample_episode`) is written as an arrived robot is left by the world
    model: reached, speed 0, its motion direction that of its last move, still active (sensed,
    sensing, transmitting, an obstacle to the others)."""
    starts, goals, headings, walls, obstacles, parked = episode
    n = len(starts)
    world.time[w] = 0.0
    from .curriculum_kernels import _write_nb  # numba: the simulator's and trainer's extra

    _write_nb(
        w,
        np.array(starts, dtype=np.float64).reshape(n, 2),
        np.array(goals, dtype=np.float64).reshape(n, 2),
        np.array(headings, dtype=np.float64).reshape(n),
        np.array(walls, dtype=np.float64).reshape(len(walls), 2, 2),
        np.array([c for c, _ in obstacles], dtype=np.float64).reshape(len(obstacles), 2),
        np.array([r for _, r in obstacles], dtype=np.float64).reshape(len(obstacles)),
        not random_motion,
        *_written_columns(world),
    )
    if random_motion:
        for i in range(n):  # one draw of each per robot, in this order
            world.motion_dir[w, i] = int(rng.integers(0, enc.N_DIRECTIONS))
            world.speed[w, i] = int(rng.integers(0, enc.N_SPEEDS))
    for i, bearing in parked.items():
        world.reached[w, i] = True
        world.speed[w, i] = 0
        world.motion_dir[w, i] = enc.sector_of_angle(bearing - headings[i])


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
    from .curriculum_kernels import _sample_write_nb  # numba: the trainer's extra

    _sample_write_nb(
        rng,
        worlds,
        cur.layer,
        cur.n_robots,
        cur.n_walls,
        cur.n_obstacles,
        float(radius),
        *_written_columns(world),
    )
