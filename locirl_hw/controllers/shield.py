"""The shield: the last check between the layered tables and the wheels.

The LOCISS ring tells a robot *where* another robot is (one of eight sectors), how
it moves and how fast, but not how far away it is (anything up to ``comm_range``).
The tables learn what to do about such a situation on average; a collision is the
one outcome averaging cannot buy back.  So every behaviour the tables choose passes
one rule that needs nothing but the ring, before it reaches the base:

* no move towards a **moving** robot: a behaviour whose new motion direction's
  sector, or either neighbouring sector, receives a robot with speed level > 0 is
  replaced by stop (the other robot is coming, passing or leaving; waiting a cycle
  costs 0.2 s);
* no fast move onto a **standing** robot: a behaviour of 20 cm/s or more whose new
  direction's sector receives a robot at speed 0 is replaced by stop (creeping
  closer at 10 cm/s stays allowed: a standing robot may be parked on a goal next to
  this robot's own goal, and the tables must be able to get there).

Reflections (static obstacles) are not shielded: the tables learned those
(Fig. 15), and goals may lie near walls.  Stopping is always allowed.  Measured on
500 held-out random instances (``tools/results/eval_batched.md``), with the shipped
tables the shield cuts the instances with any contact from 168 to 52 and raises
success from 80 % to 88 % (the shield also keeps robots from starting into each other,
so fewer stall); stricter variants (blocking the neighbours of a standing robot too, or
any robot) leave robots waiting for ever and success falls to 30-35 %.
"""
from __future__ import annotations

import numpy as np

from .. import encoding as enc

#: speed level from which a move onto a standing robot is shielded
FAST = 2


def _in_or_beside(mask: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,): ``mask`` (N, 8 sensors) holds in sensor ``d[i]`` or either neighbour of it."""
    n = np.arange(mask.shape[0])
    return mask[n, d] | mask[n, (d + 1) % enc.N_DIRECTIONS] | mask[n, (d - 1) % enc.N_DIRECTIONS]


def shielded(b: int, objs: list[int]) -> int:
    """``b``, or stop if the shield forbids it; ``objs`` are layer-2 object codes by sensor number."""
    speed = enc.behaviour_speed(b)
    if speed == 0:
        return b
    d = enc.behaviour_offset(b)
    for k in (-1, 0, 1):
        o = objs[(d + k) % enc.N_DIRECTIONS]
        if 0 <= o < enc.OBSTACLE_OBJECT:
            other_speed = o % enc.N_SPEEDS
            if other_speed > 0 or (k == 0 and speed >= FAST):
                return enc.STOP
    return b


def shielded_batch(b: np.ndarray, objs: np.ndarray) -> np.ndarray:
    """Vectorised :func:`shielded`: behaviours (N,), object codes (N, 8) -> behaviours (N,)."""
    d = enc.behaviour_offset(b)
    speed = enc.behaviour_speed(b)
    n = np.arange(b.shape[0])
    robot = (objs >= 0) & (objs < enc.OBSTACLE_OBJECT)
    moving = robot & (objs % enc.N_SPEEDS > 0)
    standing = robot & ~moving
    blocked = (speed > 0) & (_in_or_beside(moving, d) | (standing[n, d] & (speed >= FAST)))
    return np.where(blocked, enc.STOP, b)


# --- the stalled robots' restart check (locirl_hw.controllers.layered) ---------------------------

def heads_into_objects(b: int, objs: list[int]) -> bool:
    """A moving behaviour whose new direction's sensor, or a neighbour of it, receives something.

    ``objs`` by sensor number (relative to the current motion direction, as the behaviour's
    direction offset is), NO_OBJECT where nothing is received.
    """
    if enc.behaviour_speed(b) == 0:
        return False
    d = enc.behaviour_offset(b)
    return any(objs[(d + k) % enc.N_DIRECTIONS] >= 0 for k in (-1, 0, 1))


def heads_into_objects_batch(behaviour: np.ndarray, objs: np.ndarray) -> np.ndarray:
    """Vectorised :func:`heads_into_objects`: (N,), (N, 8) -> (N,)."""
    d = enc.behaviour_offset(behaviour)
    return _in_or_beside(objs >= 0, d) & (enc.behaviour_speed(behaviour) > 0)
