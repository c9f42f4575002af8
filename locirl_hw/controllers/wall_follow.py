"""Wall following: a stalled robot whose way to the goal reflects slides along the obstacle.

The tables are reactive: a robot in front of a wall across its path sees the same
reflections every cycle and learned to stop there (a wall it cannot see the end of
earns nothing whichever way it turns), and the stalled robots' restart draws make it
random-walk along the wall: in crowds with walls and discs most robots that never arrived
stood at a reflection (docs/rules.md).  This is the
bug algorithms' answer, in sectors (the ring reports a reflection per sector, not
its range):

* a robot that has **stalled** (stood still ``unstick_after`` cycles), or has not come
  10.5 cm nearer its goal in 5 s (robots at a wall often dance between the tables' choice
  and the shield's detour), with a reflection in its goal's sector or either neighbour
  *enters* following, on a side (+1: turning counter-clockwise from the goal's
  direction, -1: clockwise): the side it followed last time, else the one whose first
  reflection-free direction is nearer the goal's (counter-clockwise on ties);
* while following it moves at 20 cm/s in the first direction whose sector and both
  neighbours receive no reflection (so it keeps its distance: a direction with a
  reflection right beside it may graze an edge the sector itself does not see),
  turning to its side from the goal's direction when it enters, and afterwards from
  one sector towards the obstacle's side of its present motion (so it turns round
  corners instead of heading back into the wall); with nothing in reach for more than
  a cycle it goes straight on (turning every cycle circled at the edge of the ring's
  reach).  With no direction clear, or where the shield's strict test (robots) refuses
  the move, the tables and the restarts decide as without following; a follower that
  stalls (a robot in its way) turns to the other side;
* it *leaves* once the goal's sector and both neighbours are clear of reflections and
  it is nearer its goal than where it began to follow (Bug2's leave rule: at the end of
  a wall across the path the goal's direction clears while the robot is still beside
  the wall, and the tables would turn it back into it), or after ``LOST_CYCLES`` without
  any reflection.  It keeps the side: a robot that stalls at the same obstacle again
  goes on the same way instead of back and forth;
* a robot received standing (speed level 0) for ``parked_cycles`` (10 s) without a break
  counts as *parked* and is gone round like a disc (:func:`standing_counts`,
  :func:`parked_sensors`): a robot that has reached its goal stops for good and keeps
  broadcasting, and the shield keeps others from creeping past it, so robots stood beside
  it until the run ended.  Robots waiting for each other move again within the stalled
  robots' 2 s, so they are not parked (following round every standing robot at once made
  random instances fail more).  Parked robots count for following only, not for the final
  approach below (approaching a goal past a parked robot made more contacts);
* a robot within ``obstacle_range`` of its goal does not follow (the reflection may lie
  beyond the goal): when it has stalled or the tables choose a fast move into the
  reflection (which the shield would turn away), it makes its final approach, straight
  at the goal at 10 cm/s, if no robot is in the way (:func:`approach_goal`).

A robot's state (:class:`Following`): the side (0 never followed, +-1 the side followed
last, +-2 following on that side now), the goal distance where the present following
began, the progress (least goal distance, cycles since) and the cycles without a
reflection.  The functions are pure and vectorised over robots; the runtime controller
uses their plain-Python twin :class:`OneRobotFollower`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import encoding as enc
from ..observation import Observation, Reception
from .ranging import FAST
from .shield import OneRobotShield, in_or_beside, unsafe

if TYPE_CHECKING:
    from ..pipeline.config import DeploymentRules
    from ..pipeline.steps import BatchStep, OneRobotStep

#: state values: following now on side s is 2 * s; having followed on side s is s
FOLLOWING = 2
#: speed level of a following move (20 cm/s)
FOLLOW_SPEED = 2
#: speed level of the final approach to a goal near a reflection (10 cm/s)
APPROACH_SPEED = 1
#: a robot that has not come this much (m) nearer its goal for ``NO_PROGRESS_CYCLES`` cycles
#: (5 s) counts as stuck for following, even if it never stands still that long (robots at a
#: wall often dance back and forth between the tables' choice and the shield's detour)
PROGRESS = 0.105  # not 0.1: progress along a straight line comes in 2 cm steps, and at an exact
# tie a robot's dead-reckoned goal distance (whole encoder ticks) falls on either side of it
NO_PROGRESS_CYCLES = 25
#: a follower that has received no reflection for this many cycles has lost its obstacle
LOST_CYCLES = 8


@dataclass(frozen=True)
class Following:
    """Wall-following state of N robots (see the module docstring)."""

    state: np.ndarray  # (N,) int: 0, +-1, +-2
    hit: np.ndarray  # (N,) float: goal distance (m) where the present following began
    best: np.ndarray  # (N,) float: least goal distance (m) so far (progress)
    since: np.ndarray  # (N,) int: cycles since it last came PROGRESS nearer (0 on entering)
    lost: np.ndarray  # (N,) int: cycles without any reflection while following

    @classmethod
    def none(cls, n: int) -> Following:
        """N robots that never followed."""
        return cls(
            np.zeros(n, dtype=np.int64),
            np.full(n, np.inf),
            np.full(n, np.inf),
            np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=np.int64),
        )

    def __getitem__(self, idx) -> Following:
        return Following(self.state[idx], self.hit[idx], self.best[idx], self.since[idx], self.lost[idx])

    def assign(self, idx, other: Following) -> None:
        """Write ``other`` into robots ``idx`` (in place)."""
        self.state[idx], self.hit[idx], self.best[idx] = other.state, other.hit, other.best
        self.since[idx], self.lost[idx] = other.since, other.lost

    def progressed(self, goal_distance: np.ndarray) -> Following:
        """The state after a cycle in which nothing but the progress changed."""
        improved = goal_distance < self.best - PROGRESS
        return Following(
            self.state,
            self.hit,
            np.where(improved, goal_distance, self.best),
            np.where(improved, 0, self.since + 1),
            self.lost,
        )


def standing_counts(prev: np.ndarray, sender: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """(B, J): for each of B robots, the cycles each sender slot j has been received standing
    without a break, after this cycle's receptions.

    ``prev`` (B, J) the counts after the last cycle; per physical channel (B, 8) the ``sender``
    slot received there (-1: no robot) and its ``speed`` level.  A sender received moving, or
    not received at all, counts 0.
    """
    out = np.zeros_like(prev)
    b, k = np.nonzero(sender >= 0)
    j = sender[b, k]
    out[b, j] = np.where(speed[b, k] == 0, prev[b, j] + 1, 0)
    return out


def parked_sensors(counts: np.ndarray, sender: np.ndarray, motion_dir: np.ndarray, parked_after: int) -> np.ndarray:
    """(B, 8) by sensor number: the robot received there has stood ``parked_after`` cycles or
    more (``counts`` from :func:`standing_counts`, ``sender`` (B, 8) slots by physical channel,
    ``motion_dir`` (B,) the robots' motion directions)."""
    parked = (sender >= 0) & (np.take_along_axis(counts, np.maximum(sender, 0), axis=1) >= parked_after)
    k = enc.channel_of_sensor(np.arange(enc.N_DIRECTIONS), motion_dir[:, None])
    return np.take_along_axis(parked, k, axis=1)


def parked_one(obs: Observation, channels: tuple, standing: dict[int, int], parked_after: int) -> list[bool] | None:
    """:func:`standing_counts` and :func:`parked_sensors` for one robot: updates ``standing``
    (sender ID -> cycles received standing without a break) from ``channels`` (by physical
    channel) and returns, by sensor number, whether the robot received there is parked
    (None: no robot is)."""
    counts: dict[int, int] = {}
    for r in channels:
        if r.kind == Reception.ROBOT:
            counts[r.sender_id] = standing.get(r.sender_id, 0) + 1 if r.speed == 0 else 0
    standing.clear()
    standing.update(counts)
    if not counts or max(counts.values()) < parked_after:
        return None
    return [
        channels[k].kind == Reception.ROBOT and counts[channels[k].sender_id] >= parked_after
        for k in (enc.channel_of_sensor(n, obs.motion_dir) for n in range(enc.N_DIRECTIONS))
    ]


def parked_as_obstacles(objs: np.ndarray, parked: np.ndarray) -> np.ndarray:
    """``objs`` (N, 8) with every parked robot (``parked`` (N, 8) by sensor) as a reflection:
    what wall following goes round."""
    return np.where(parked, enc.OBSTACLE_OBJECT, objs)


def goal_blocked(objs: np.ndarray, goal_sector: np.ndarray) -> np.ndarray:
    """(N,): a reflection in the goal's sector or either neighbour (``objs`` (N, 8) by sensor)."""
    return in_or_beside(objs == enc.OBSTACLE_OBJECT, goal_sector)


def _first_clear(refl: np.ndarray, goal_sector: np.ndarray, side: np.ndarray) -> np.ndarray:
    """(N,): the least k in 0..7 such that sector ``goal_sector`` + side * k and both its
    neighbours are clear of reflections (8: none)."""
    out = np.full(refl.shape[0], enc.N_DIRECTIONS, dtype=np.int64)
    for k in range(enc.N_DIRECTIONS - 1, -1, -1):
        out = np.where(in_or_beside(refl, goal_sector + side * k), out, k)
    return out


def approach_goal(
    objs: np.ndarray,
    goal_sector: np.ndarray,
    goal_distance: np.ndarray,
    reach: float,
    chosen: np.ndarray,
    stalled: np.ndarray,
) -> np.ndarray:
    """(N,): the final approach of robots within ``reach`` (the ring's ``obstacle_range``) of
    their goal with a reflection in or beside the goal's sector, that have stalled or whose
    ``chosen`` behaviour is a fast move into a reflection: straight at the goal at
    ``APPROACH_SPEED`` (behaviour index; -1 for the others).

    The reflection may as well lie beyond the goal, and the shield forbids fast moves into it,
    so the tables' fast moves there are detoured and the robot circles its goal for ever
    (goals within 0.2 m of a wall were never reached).  Where the tables do not choose such a
    move they are left alone (approaching every goal near a reflection so made robots in
    crowds meet more).  The caller checks the move against
    the robots around (:func:`without_reflections` and the shield's strict test).
    """
    n = np.arange(objs.shape[0])
    into = (objs[n, enc.behaviour_offset(chosen) % enc.N_DIRECTIONS] == enc.OBSTACLE_OBJECT) & (
        enc.behaviour_speed(chosen) >= FAST
    )
    near = (goal_distance <= reach) & goal_blocked(objs, goal_sector) & (stalled | into)
    return np.where(near, enc.behaviour_index(goal_sector % enc.N_DIRECTIONS, APPROACH_SPEED), -1)


def without_reflections(objs: np.ndarray) -> np.ndarray:
    """``objs`` with every reflection taken out (the robots alone, for the strict test)."""
    return np.where(objs == enc.OBSTACLE_OBJECT, enc.NO_OBJECT, objs)


def follow_walls(
    objs: np.ndarray,
    goal_sector: np.ndarray,
    goal_distance: np.ndarray,
    stalled: np.ndarray,
    prev: Following,
    reach: float,
) -> tuple[np.ndarray, Following]:
    """One cycle of wall following for N robots.

    ``objs`` (N, 8) layer-2 object codes by sensor number, ``goal_sector`` (N,) in the motion
    frame, ``goal_distance`` (N,) m, ``stalled`` (N,) bool, ``prev`` the state after the
    last cycle, ``reach`` the ring's ``obstacle_range`` (m).  Returns the following move per
    robot (behaviour index; -1 where the robot does not follow this cycle) and the new state.
    A robot enters when it has stalled or made no progress for ``NO_PROGRESS_CYCLES``.
    """
    tracked = prev.progressed(goal_distance)
    stuck = stalled | (tracked.since >= NO_PROGRESS_CYCLES)
    state = prev.state
    refl = objs == enc.OBSTACLE_OBJECT
    side = np.sign(state)
    was = np.abs(state) == FOLLOWING
    blocked = in_or_beside(refl, goal_sector)
    # stay while the way to the goal reflects or the robot is no nearer than where it began
    # (within reach of the goal the final approach takes over: :func:`approach_goal`)
    stay = was & (blocked | (goal_distance >= prev.hit)) & (goal_distance > reach)
    # a goal within the ring's reach may lie before the reflection: no reason to go round it
    enter = ~was & stuck & blocked & (goal_distance > reach)
    # the obstacle out of reach for LOST_CYCLES while following: it is gone, stop following
    seen = refl.any(axis=1)
    lost = np.where(was & ~seen, prev.lost + 1, 0)
    stay &= lost < LOST_CYCLES
    ccw = _first_clear(refl, goal_sector, np.ones_like(side))
    cw = _first_clear(refl, goal_sector, -np.ones_like(side))
    chosen = np.where(side != 0, side, np.where(cw < ccw, -1, 1))
    # a follower that has stalled (a robot in its way, which the strict test minds) goes round
    # the other way
    chosen = np.where(was & stalled, -chosen, chosen)
    following = stay | enter
    new_state = np.where(following, FOLLOWING * chosen, side)
    hit = np.where(enter, goal_distance, np.where(following, prev.hit, np.inf))
    # entering: the first direction from the goal's; following on: from one sector towards the
    # obstacle's side of the present motion (sensor 0), so that a robot that has just lost the
    # wall at a corner turns back to it instead of heading for the goal and meeting the wall
    # again; with nothing in reach for longer, straight on (turning every cycle circled)
    start = np.where(enter, goal_sector, np.where(seen | (lost == 1), -chosen, 0)) % enc.N_DIRECTIONS
    k = _first_clear(refl, start, chosen)
    move = enc.behaviour_index((start + chosen * k) % enc.N_DIRECTIONS, FOLLOW_SPEED)
    # nowhere clear enough: the tables and the restarts decide, as without following
    behaviour = np.where(following & (k < enc.N_DIRECTIONS), move, -1)
    return behaviour, Following(
        new_state, hit, tracked.best, np.where(enter, 0, tracked.since), np.where(following, lost, 0)
    )


class OneRobotFollower:
    """:func:`follow_walls` and :func:`approach_goal` for one robot in plain Python, with the
    state as numbers (the runtime's code path: numpy on one-element arrays costs ~0.3 ms a
    cycle; property-tested against the vectorised functions)."""

    __slots__ = ("state", "hit", "best", "since", "lost")

    def __init__(self) -> None:
        self.state, self.hit, self.best, self.since, self.lost = 0, math.inf, math.inf, 0, 0

    @property
    def following(self) -> bool:
        return abs(self.state) == FOLLOWING

    @staticmethod
    def _in_or_beside(refl: list[bool], d: int) -> bool:
        n = enc.N_DIRECTIONS
        return refl[d % n] or refl[(d + 1) % n] or refl[(d - 1) % n]

    @classmethod
    def _first_clear(cls, refl: list[bool], start: int, side: int) -> int:
        for k in range(enc.N_DIRECTIONS):
            if not cls._in_or_beside(refl, start + side * k):
                return k
        return enc.N_DIRECTIONS

    def approach(
        self, objs: list[int], goal_sector: int, goal_distance: float, reach: float, chosen: int, stalled: bool
    ) -> int:
        """:func:`approach_goal` for this robot."""
        refl = [o == enc.OBSTACLE_OBJECT for o in objs]
        into = refl[(chosen // enc.N_SPEEDS) % enc.N_DIRECTIONS] and chosen % enc.N_SPEEDS >= FAST
        if goal_distance <= reach and self._in_or_beside(refl, goal_sector) and (stalled or into):
            return enc.behaviour_index(goal_sector % enc.N_DIRECTIONS, APPROACH_SPEED)
        return -1

    def progressed(self, goal_distance: float) -> None:
        """:meth:`Following.progressed`: a cycle in which nothing but the progress changed."""
        if goal_distance < self.best - PROGRESS:
            self.best, self.since = goal_distance, 0
        else:
            self.since += 1

    def step(self, objs: list[int], goal_sector: int, goal_distance: float, stalled: bool, reach: float) -> int:
        """:func:`follow_walls` for this robot: the following move, or -1."""
        self.progressed(goal_distance)
        stuck = stalled or self.since >= NO_PROGRESS_CYCLES
        refl = [o == enc.OBSTACLE_OBJECT for o in objs]
        side = (self.state > 0) - (self.state < 0)
        was = abs(self.state) == FOLLOWING
        blocked = self._in_or_beside(refl, goal_sector)
        seen = any(refl)
        lost = self.lost + 1 if was and not seen else 0
        stay = was and (blocked or goal_distance >= self.hit) and goal_distance > reach and lost < LOST_CYCLES
        enter = not was and stuck and blocked and goal_distance > reach
        if side != 0:
            chosen = side
        else:
            chosen = -1 if self._first_clear(refl, goal_sector, -1) < self._first_clear(refl, goal_sector, 1) else 1
        if was and stalled:
            chosen = -chosen
        following = stay or enter
        self.state = FOLLOWING * chosen if following else side
        self.hit = goal_distance if enter else (self.hit if following else math.inf)
        if enter:
            self.since = 0
        self.lost = lost if following else 0
        if not following:
            return -1
        start = (goal_sector if enter else (-chosen if seen or lost == 1 else 0)) % enc.N_DIRECTIONS
        k = self._first_clear(refl, start, chosen)
        if k >= enc.N_DIRECTIONS:
            return -1
        return enc.behaviour_index((start + chosen * k) % enc.N_DIRECTIONS, FOLLOW_SPEED)


class WallFollow:
    """The final approach near a goal by a reflection, then wall following (both as one stage:
    the follower's state sees the approach's outcome in the same cycle)."""

    name = "wall_follow"

    @staticmethod
    def enabled(rules: DeploymentRules) -> bool:
        return rules.wall_follow

    @staticmethod
    def one(step: OneRobotStep) -> None:
        obs, follower, guard, final = step.obs, step.follower, step.guard, step.behaviour
        parked = parked_one(obs, step.held, step.standing, step.rules.parked_cycles)
        around = guard if parked is None else [enc.OBSTACLE_OBJECT if p else o for o, p in zip(guard, parked)]
        if enc.OBSTACLE_OBJECT not in around and not follower.following:
            follower.progressed(obs.goal_distance)  # nothing to follow: only the progress is kept
            return
        close = follower.approach(guard, obs.goal_sector, obs.goal_distance, step.reach, final, step.stalled)
        # the final approach minds the robots around as the strict test does
        if close >= 0 and not OneRobotShield(
            [enc.NO_OBJECT if o == enc.OBSTACLE_OBJECT else o for o in guard], step.view, step.rules.common_heading
        ).unsafe(close, strict=True):
            final = close
        move = follower.step(around, obs.goal_sector, obs.goal_distance, step.stalled, step.reach)
        # like a restart, a following move must pass the shield's strict test (robots)
        if move >= 0 and (step.shield is None or not step.shield.unsafe(move, strict=True)):
            final = move
        step.behaviour = final

    @staticmethod
    def batch(step: BatchStep) -> None:
        if step.follow is None or step.goal_distance is None:
            raise ValueError("wall following needs the robots' Following state and goal distances")
        guard, view, fwd = step.guard, step.view, step.fwd
        stuck = np.zeros(guard.shape[0], dtype=bool) if step.stalled is None else step.stalled
        around = guard if step.parked is None else parked_as_obstacles(guard, step.parked)
        close = approach_goal(guard, step.goal_sector, step.goal_distance, step.reach, fwd.behaviour, stuck)
        on = np.flatnonzero(close >= 0)
        if on.size:  # the final approach minds the robots around as the strict test does
            ok = ~unsafe(
                close[on], without_reflections(guard[on]), None if view is None else view.subset(on), strict=True
            )
            fwd.behaviour[on[ok]] = close[on[ok]]
        move, fwd.follow = follow_walls(around, step.goal_sector, step.goal_distance, stuck, step.follow, step.reach)
        on = np.flatnonzero(move >= 0)
        if on.size:  # like a restart, a following move must pass the strict test (robots)
            ok = ~unsafe(move[on], guard[on], None if view is None else view.subset(on), strict=True)
            fwd.behaviour[on[ok]] = move[on[ok]]


WALL_FOLLOW = WallFollow()
