"""The shield: the last check between the layered tables and the wheels.

The LOCISS ring tells a robot *where* another robot is (one of eight sectors), how
it moves and how fast, but not how far away it is.  The tables learn what to do
about such a situation on average; a collision is the one outcome averaging cannot
buy back.  So every behaviour the tables choose passes these rules before it
reaches the base:

* no move towards a **moving** robot: a behaviour whose new motion direction's
  sector, or either neighbouring sector, receives a robot with speed level > 0 is
  blocked (the other robot is coming, passing or leaving; waiting costs 0.2 s).  In a
  fleet that shares one body orientation (``common_heading``) the ring reports every
  sender's motion exactly, and with ranging such a move is blocked only if the track of
  that robot has a candidate place the move comes within touching distance of over the
  next two cycles (the sender moving as it reported, give or take a reversal of its move
  this cycle) and the move itself leads nearer to it; a moving robot without a track
  (just received again) still blocks it by its sector;
* no move that could touch a **standing** robot: the ranging of
  :mod:`locirl_hw.controllers.ranging` (sectors seen while the robot moves, and the
  moment a robot comes within range) keeps the places each received robot can be
  in; once those are known to within 0.3 m of range, a move is blocked if the path
  of the next two cycles comes within touching distance (+8 cm, the candidate grid's
  spacing) of any of them, and nearer to it than the robot is now (moving away from a
  robot that may already be that close stays allowed).
  Before that, a move of 20 cm/s or more into the standing robot's sector is
  blocked (creeping closer stays allowed: it may be parked next to this robot's goal).

* no drifting into a robot **beside**: with different body orientations the ring's
  relative direction is right only to within a sector (exact only for equal orientations,
  docs/paper.md), so a robot the ring reports right beside (90 degrees off the move) and
  moving parallel may in truth be closing in at up to 45 degrees, at a constant bearing
  the ranging cannot see.  Such a move is turned 45 degrees away from that robot, if
  nothing reflects within 90 degrees of the new direction and the strict test below
  allows it (the paper's scenarios turned, each robot with its own orientation, are the case:
  docs/rules.md).

A blocked move is not simply replaced by stop: the robot tries the directions next to
it (45 degrees, then 90 degrees either side, the side of its goal first) at the same
speed, and takes the first one that heads neither into nor beside a moving robot, a
reflection or a standing robot whose range is not known, and that the ranging does not
block; if there is none, it stops.  The same strict test guards the stalled robots'
restart draws (:mod:`locirl_hw.controllers.layered`).  A reflection (a static obstacle
within ``obstacle_range``, range unknown) is treated as an unranged standing robot: no
move of 20 cm/s or more into its sector; creeping on, and passing beside it, stay the
tables' business (they learned the Fig. 15 obstacles, and goals may lie near walls), but
last of all a move with a reflection in a neighbouring sector is slowed to 20 cm/s
(:func:`slow_beside_reflections`: the nearest point may lie in the band the body sweeps).
Stopping is always allowed.  What each rule buys is measured in docs/rules.md.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from .. import encoding as enc
from ..observation import Reception
from .ranging import FAST, RingView, moving_hazard, standing_hazard

if TYPE_CHECKING:
    from ..pipeline.config import DeploymentRules
    from ..pipeline.steps import BatchStep, OneRobotStep

#: the detour directions tried for a blocked move: offsets towards the goal's side first
DETOURS = (1, -1, 2, -2)
#: a parallel robot this many sectors (90 degrees) to the side of a move makes it sidestep
SIDE = 2
#: the fastest speed level (20 cm/s) of a move with a reflection in a neighbouring sector
BESIDE_REFLECTION_SPEED = 2


def held_receptions(
    kind: np.ndarray,
    sender_id: np.ndarray,
    code: np.ndarray,
    speed: np.ndarray,
    prev_kind: np.ndarray,
    prev_sender_id: np.ndarray,
    prev_code: np.ndarray,
    prev_speed: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The shield's receptions (..., 8 physical channels): this cycle's, plus last cycle's robots
    that are received nowhere now, on their channels if those receive nothing now
    (``sender_id``: any identity unique per sender; the batched path passes robot indices).

    On a ring that loses frames (``ir_loss`` > 0) a robot that was there a cycle ago and has
    vanished is more likely lost than gone.  Held receptions only ever *restrict* moves (the
    shield and the restarts' strict test); the tables decide on this cycle's alone.  On a
    ring without loss a vanished robot has left the range or is hidden, and holding it only
    makes robots wait: the controllers hold receptions only when ``ir_loss`` > 0.
    """
    robot_now = kind == Reception.ROBOT
    ids_now = np.where(robot_now, sender_id, -1)
    # was last cycle's sender on channel k received on any channel now?
    still_here = (prev_sender_id[..., :, None] == ids_now[..., None, :]).any(axis=-1)
    hold = (kind == Reception.NONE) & (prev_kind == Reception.ROBOT) & ~still_here
    return (
        np.where(hold, prev_kind, kind),
        np.where(hold, prev_sender_id, sender_id),
        np.where(hold, prev_code, code),
        np.where(hold, prev_speed, speed),
    )


def in_or_beside(mask: np.ndarray, d: np.ndarray) -> np.ndarray:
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
    reflection = objs == enc.OBSTACLE_OBJECT
    if view is None or not view.moving_tracks:  # by sectors: no move into or beside a moving robot
        bad = in_or_beside(moving | reflection if strict else moving, d)
    else:  # by the moving robots' tracks, and by sectors for those without one
        bad = moving_hazard(view, d, speed)
        if strict:
            bad |= in_or_beside(reflection, d)
    if not strict:  # a reflection is an object of unknown range (up to obstacle_range): no fast move into it
        bad |= reflection[np.arange(d.shape[0]), d] & (speed >= FAST)
    if view is not None:
        bad |= standing_hazard(view, d, speed, strict)
    else:
        standing = robot & ~moving
        bad |= in_or_beside(standing, d) if strict else standing[np.arange(d.shape[0]), d] & (speed >= FAST)
    return bad & (speed > 0)


def first_free(
    behaviour: np.ndarray,
    objs: np.ndarray,
    goal_sector: np.ndarray,
    view: RingView | None,
    offsets: tuple[int, ...] = DETOURS,
) -> np.ndarray:
    """(N,): the first of ``behaviour`` turned by ``offsets`` (towards the goal's side first; same
    speed) that the strict test lets through, or stop."""
    d = enc.behaviour_offset(behaviour)
    speed = enc.behaviour_speed(behaviour)
    toward = np.where((goal_sector - d) % enc.N_DIRECTIONS <= enc.N_DIRECTIONS // 2, 1, -1)
    out = np.full(behaviour.shape[0], enc.STOP, dtype=np.int64)
    pending = np.ones(behaviour.shape[0], bool)
    for k in offsets:
        alt = enc.behaviour_index((d + k * toward) % enc.N_DIRECTIONS, speed)
        ok = pending & ~unsafe(alt, objs, view, strict=True)
        out[ok] = alt[ok]
        pending &= ~ok
        if not pending.any():
            break
    return out


def parallel_side(behaviour: np.ndarray, objs: np.ndarray) -> np.ndarray:
    """(N,): +1 if the ring reports a moving robot right beside the move (90 degrees to its left)
    moving parallel to it, -1 if one to its right, 0 if neither (or both, or no move)."""
    d = enc.behaviour_offset(behaviour)[:, None]
    moving = (objs >= 0) & (objs < enc.OBSTACLE_OBJECT) & (objs % enc.N_SPEEDS > 0)
    parallel = moving & ((objs // enc.N_SPEEDS - d) % enc.N_DIRECTIONS == 0)
    side = (np.arange(enc.N_DIRECTIONS)[None, :] - d) % enc.N_DIRECTIONS
    left = (parallel & (side == SIDE)).any(axis=1)
    right = (parallel & (side == enc.N_DIRECTIONS - SIDE)).any(axis=1)
    return np.where(left & ~right, 1, np.where(right & ~left, -1, 0)) * (enc.behaviour_speed(behaviour) > 0)


def sidestep_batch(behaviour: np.ndarray, objs: np.ndarray, view: RingView | None) -> np.ndarray:
    """(N,): a move with a parallel robot right beside it turned 45 degrees away from that robot,
    where nothing reflects within 90 degrees of the new direction and the strict test allows;
    other moves unchanged."""
    side = parallel_side(behaviour, objs)
    if not side.any():
        return behaviour
    sub = np.flatnonzero(side)
    alt = enc.behaviour_index(
        (enc.behaviour_offset(behaviour[sub]) - side[sub]) % enc.N_DIRECTIONS, enc.behaviour_speed(behaviour[sub])
    )
    ok = ~unsafe(alt, objs[sub], None if view is None else view.subset(sub), strict=True)
    reflection = objs[sub] == enc.OBSTACLE_OBJECT
    rows = np.arange(sub.size)
    for k in range(-SIDE, SIDE + 1):
        ok &= ~reflection[rows, (enc.behaviour_offset(alt) + k) % enc.N_DIRECTIONS]
    out = behaviour.copy()
    out[sub[ok]] = alt[ok]
    return out


def slow_beside_reflections(behaviour: np.ndarray, objs: np.ndarray) -> np.ndarray:
    """(N,): moves with a reflection in a neighbouring sector slowed to 20 cm/s.

    The reflection's nearest point may lie anywhere in that sector within ``obstacle_range``:
    close and near the sector's edge it is inside the band the robot's body sweeps, which its
    own sector never sees: contacts among discs and walls were such grazes at 20-30 cm/s
    (20 cm/s keeps most of the speed; docs/rules.md).
    """
    d = enc.behaviour_offset(behaviour)
    speed = enc.behaviour_speed(behaviour)
    n = np.arange(behaviour.shape[0])
    beside = (objs[n, (d + 1) % enc.N_DIRECTIONS] == enc.OBSTACLE_OBJECT) | (
        objs[n, (d - 1) % enc.N_DIRECTIONS] == enc.OBSTACLE_OBJECT
    )
    return np.where(
        beside & (speed > BESIDE_REFLECTION_SPEED), enc.behaviour_index(d, BESIDE_REFLECTION_SPEED), behaviour
    )


def guard_batch(behaviour: np.ndarray, objs: np.ndarray, goal_sector: np.ndarray, view: RingView | None) -> np.ndarray:
    """(N,): the behaviour, or where :func:`unsafe` blocks it a detour next to it, or stop."""
    blocked = unsafe(behaviour, objs, view)
    out = behaviour
    if blocked.any():
        out = behaviour.copy()
        sub = np.flatnonzero(blocked)
        out[sub] = first_free(behaviour[sub], objs[sub], goal_sector[sub], None if view is None else view.subset(sub))
    return out


def restart_towards_goal(objs: np.ndarray, goal_sector: np.ndarray, view: RingView | None) -> np.ndarray:
    """(N,): a stalled robot whose every draw was refused heads for its goal at full speed, or
    45 / 90 degrees beside it (goal side first), whichever the strict test lets through; else stop."""
    goal = enc.behaviour_index(goal_sector, enc.N_SPEEDS - 1)
    return first_free(goal, objs, goal_sector, view, offsets=(0,) + DETOURS)


class OneRobotShield:
    """The shield's tests for one robot on the runtime's code path.

    The same decisions as :func:`unsafe`, :func:`guard_batch`, :func:`sidestep_batch`,
    :func:`slow_beside_reflections` and :func:`restart_towards_goal`
    for N = 1 (property-tested against them without ranging; with ranging, whole runs of
    both code paths are compared), in plain Python: the sector rules are integer logic, and
    only a move that concerns a standing robot asks the ranging (:func:`standing_hazard`, once
    per direction, speed and strictness).  ``objs``: layer-2 object codes by sensor number;
    ``view``: the ranging's view, or a function giving it (asked only when a move concerns a
    standing robot: the runtime controller puts the ranging update off until then), or None
    (no ranging: sector rules).
    """

    def __init__(
        self, objs: list[int], view: RingView | Callable[[], RingView] | None, moving_tracks: bool = False
    ) -> None:
        self.objs = objs
        self.view = view
        self.moving_tracks = moving_tracks and view is not None
        self.standing = [0 <= o < enc.OBSTACLE_OBJECT and o % enc.N_SPEEDS == 0 for o in objs]
        self._any_standing = any(self.standing)
        self._hazard: dict[tuple[int, int, bool | None], bool] = {}

    def unsafe(self, b: int, strict: bool = False) -> bool:
        """:func:`unsafe` for one behaviour."""
        speed = b % enc.N_SPEEDS
        if speed == 0:
            return False
        d = b // enc.N_SPEEDS
        near = [(d + k) % enc.N_DIRECTIONS for k in (-1, 0, 1)]
        if strict and any(self.objs[n] == enc.OBSTACLE_OBJECT for n in near):
            return True
        if any(0 <= self.objs[n] < enc.OBSTACLE_OBJECT and self.objs[n] % enc.N_SPEEDS > 0 for n in near):
            if not self.moving_tracks:
                return True
            if self._moving_hazard(d, speed):
                return True
        if not strict and self.objs[d] == enc.OBSTACLE_OBJECT and speed >= FAST:
            return True
        if not self._any_standing:
            return False
        if self.view is None:
            return any(self.standing[n] for n in near) if strict else self.standing[d] and speed >= FAST
        key = (d, speed, strict)
        hit = self._hazard.get(key)
        if hit is None:
            hit = bool(standing_hazard(self._view(), np.array([d]), np.array([speed]), strict)[0])
            self._hazard[key] = hit
        return hit

    def _view(self) -> RingView:
        if callable(self.view):
            self.view = self.view()
        assert self.view is not None  # asked only with ranging
        return self.view

    def _moving_hazard(self, d: int, speed: int) -> bool:
        """:func:`moving_hazard` for one move (the same whether strict or not)."""
        key = (d, speed, None)
        hit = self._hazard.get(key)
        if hit is None:
            hit = bool(moving_hazard(self._view(), np.array([d]), np.array([speed]))[0])
            self._hazard[key] = hit
        return hit

    def first_free(self, b: int, goal_sector: int, offsets: tuple[int, ...] = DETOURS) -> int:
        """:func:`first_free` for one behaviour."""
        d, speed = b // enc.N_SPEEDS, b % enc.N_SPEEDS
        toward = 1 if (goal_sector - d) % enc.N_DIRECTIONS <= enc.N_DIRECTIONS // 2 else -1
        for k in offsets:
            alt = enc.behaviour_index((d + k * toward) % enc.N_DIRECTIONS, speed)
            if not self.unsafe(alt, strict=True):
                return alt
        return enc.STOP

    def sidestep(self, b: int) -> int:
        """:func:`sidestep_batch` for one behaviour."""
        speed = b % enc.N_SPEEDS
        if speed == 0:
            return b
        d = b // enc.N_SPEEDS
        left = right = False
        for n, o in enumerate(self.objs):
            if (
                0 <= o < enc.OBSTACLE_OBJECT
                and o % enc.N_SPEEDS > 0
                and (o // enc.N_SPEEDS - d) % enc.N_DIRECTIONS == 0
            ):
                side = (n - d) % enc.N_DIRECTIONS
                left |= side == SIDE
                right |= side == enc.N_DIRECTIONS - SIDE
        if left == right:
            return b
        alt_d = (d - (1 if left else -1)) % enc.N_DIRECTIONS
        if any(self.objs[(alt_d + k) % enc.N_DIRECTIONS] == enc.OBSTACLE_OBJECT for k in range(-SIDE, SIDE + 1)):
            return b
        alt = enc.behaviour_index(alt_d, speed)
        return b if self.unsafe(alt, strict=True) else alt

    def slow(self, b: int) -> int:
        """:func:`slow_beside_reflections` for one behaviour."""
        d, speed = b // enc.N_SPEEDS, b % enc.N_SPEEDS
        if speed > BESIDE_REFLECTION_SPEED and enc.OBSTACLE_OBJECT in (
            self.objs[(d + 1) % enc.N_DIRECTIONS],
            self.objs[(d - 1) % enc.N_DIRECTIONS],
        ):
            return enc.behaviour_index(d, BESIDE_REFLECTION_SPEED)
        return b

    def guard(self, b: int, goal_sector: int) -> int:
        """:func:`guard_batch` for one behaviour: ``b``, or a detour next to it, or stop."""
        return self.first_free(b, goal_sector) if self.unsafe(b) else b

    def restart(self, goal_sector: int) -> int:
        """:func:`restart_towards_goal` for one robot."""
        return self.first_free(enc.behaviour_index(goal_sector, enc.N_SPEEDS - 1), goal_sector, (0,) + DETOURS)


# --- the shield's three pipeline stages: guard, sidestep, slow-down ------------------------


class Guard:
    """No move towards a moving robot or into a standing one: a detour next to it, or stop."""

    name = "guard"

    @staticmethod
    def enabled(rules: DeploymentRules) -> bool:
        return rules.shield

    @staticmethod
    def one(step: OneRobotStep) -> None:
        if step.shield is not None:
            step.behaviour = step.shield.guard(step.behaviour, step.obs.goal_sector)

    @staticmethod
    def batch(step: BatchStep) -> None:
        step.behaviour = guard_batch(step.behaviour, step.guard, step.goal_sector, step.view)


class Sidestep:
    """A move with a parallel robot right beside turned 45 degrees away from it."""

    name = "sidestep"

    @staticmethod
    def enabled(rules: DeploymentRules) -> bool:
        return rules.shield and rules.sidestep

    @staticmethod
    def one(step: OneRobotStep) -> None:
        if step.shield is not None:
            step.behaviour = step.shield.sidestep(step.behaviour)

    @staticmethod
    def batch(step: BatchStep) -> None:
        step.behaviour = sidestep_batch(step.behaviour, step.guard, step.view)


class Slow:
    """Last: a move with a reflection in a neighbouring sector slowed to 20 cm/s."""

    name = "slow"

    @staticmethod
    def enabled(rules: DeploymentRules) -> bool:
        return rules.shield

    @staticmethod
    def one(step: OneRobotStep) -> None:
        if step.shield is not None:
            step.behaviour = step.shield.slow(step.behaviour)

    @staticmethod
    def batch(step: BatchStep) -> None:
        step.behaviour = slow_beside_reflections(step.behaviour, step.guard)


GUARD, SIDESTEP, SLOW = Guard(), Sidestep(), Slow()
