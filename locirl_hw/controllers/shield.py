"""The shield: the last check between the layered tables and the wheels.

The LOCISS ring tells a robot *where* another robot is (one of eight sectors), how
it moves and how fast, but not how far away it is.  The tables learn what to do
about such a situation on average; a collision is the one outcome averaging cannot
buy back.  So every behaviour the tables choose passes these rules before it
reaches the base:

* no move towards a **moving** robot: a behaviour whose new motion direction's
  sector, or either neighbouring sector, receives a robot with speed level > 0 is
  blocked (the other robot is coming, passing or leaving; waiting costs 0.2 s);
* no move that could touch a **standing** robot: the ranging of
  :mod:`locirl_hw.controllers.ranging` (sectors seen while the robot moves, and the
  moment a robot comes within range) keeps the places each received robot can be
  in; once those are known to within 0.3 m of range, a move is blocked if any of
  them lies within touching distance (+5 cm) of the path of the next two cycles.
  Before that, a move of 20 cm/s or more into the standing robot's sector is
  blocked (creeping closer stays allowed: it may be parked next to this robot's goal).

A blocked move is not simply replaced by stop: the robot tries the directions next to
it (45 degrees, then 90 degrees either side, the side of its goal first) at the same
speed, and takes the first one that heads neither into nor beside a moving robot, a
reflection or a standing robot whose range is not known, and that the ranging does not
block; if there is none, it stops.  The same strict test guards the stalled robots'
restart draws (:mod:`locirl_hw.controllers.layered`).  Reflections (static obstacles)
are otherwise not shielded: the tables learned those (Fig. 15), and goals may lie near
walls.  Stopping is always allowed.  Measured on 500 held-out random instances
(``tools/results/eval_batched.md``), see README "Evaluation".
"""
from __future__ import annotations

import numpy as np

from .. import encoding as enc
from .ranging import RingView, standing_hazard

#: speed level from which a move into an unranged standing robot's sector is blocked
FAST = 2
#: the detour directions tried for a blocked move: offsets towards the goal's side first
DETOURS = (1, -1, 2, -2)


def _in_or_beside(mask: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,): ``mask`` (N, 8 sensors) holds in sensor ``d[i]`` or either neighbour of it."""
    n = np.arange(mask.shape[0])
    return mask[n, d % enc.N_DIRECTIONS] | mask[n, (d + 1) % enc.N_DIRECTIONS] | mask[n, (d - 1) % enc.N_DIRECTIONS]


def unsafe(behaviour: np.ndarray, objs: np.ndarray, view: RingView | None, strict: bool = False) -> np.ndarray:
    """(N,): moving behaviours the shield blocks; ``objs`` (N, 8) layer-2 object codes by sensor.

    ``strict`` (restarts and detours) also refuses heading into or beside a reflection, and
    treats standing robots whose range is unknown as :func:`ranging.standing_hazard` does
    strictly.  ``view`` None: no ranging (every standing robot counts as unranged).
    """
    d = enc.behaviour_offset(behaviour)
    speed = enc.behaviour_speed(behaviour)
    robot = (objs >= 0) & (objs < enc.OBSTACLE_OBJECT)
    moving = robot & (objs % enc.N_SPEEDS > 0)
    avoid = moving | (objs == enc.OBSTACLE_OBJECT) if strict else moving
    bad = _in_or_beside(avoid, d)
    if view is not None:
        bad |= standing_hazard(view, d, speed, strict)
    else:
        standing = robot & ~moving
        bad |= _in_or_beside(standing, d) if strict else standing[np.arange(d.shape[0]), d] & (speed >= FAST)
    return bad & (speed > 0)


def shield_batch(behaviour: np.ndarray, objs: np.ndarray, goal_sector: np.ndarray,
                 view: RingView | None) -> np.ndarray:
    """The shielded behaviours (N,): the tables' choice, a detour next to it, or stop."""
    blocked = unsafe(behaviour, objs, view)
    if not blocked.any():
        return behaviour
    out = np.where(blocked, enc.STOP, behaviour)
    sub = np.flatnonzero(blocked)
    d = enc.behaviour_offset(behaviour[sub])
    speed = enc.behaviour_speed(behaviour[sub])
    toward = np.where((goal_sector[sub] - d) % enc.N_DIRECTIONS <= enc.N_DIRECTIONS // 2, 1, -1)
    sub_objs, sub_view = objs[sub], None if view is None else view.subset(sub)
    pending = np.ones(sub.size, bool)
    for k in DETOURS:
        alt = enc.behaviour_index((d + k * toward) % enc.N_DIRECTIONS, speed)
        ok = pending & ~unsafe(alt, sub_objs, sub_view, strict=True)
        out[sub[ok]] = alt[ok]
        pending &= ~ok
        if not pending.any():
            break
    return out
