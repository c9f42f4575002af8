"""What a controller sees in one cycle, and its encoding into layer-2 object codes.

The same records come from the world model (direct runs) and from the LOCISS
driver (the daemon), so a controller never knows where its data came from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.records import NOTHING, ChannelReport, Reception

from . import encoding as enc

__all__ = [
    "NOTHING",
    "ChannelReport",
    "Observation",
    "Reception",
    "body_bearing",
    "HeldGoal",
    "goal_sectors_batch",
    "object_code",
    "sensor_objects",
    "sensor_objects_batch",
    "with_standing_ranges",
]


@dataclass(frozen=True)
class Observation:
    """Everything a controller decides from, in one control cycle.

    ``channels`` is indexed by *physical* channel k (0..7); ``motion_dir`` and
    ``speed`` are what the robot currently executes; the goal comes from the
    robot's own (dead-reckoned) pose, as body-frame bearing and distance.
    """

    channels: tuple[ChannelReport, ...]
    motion_dir: int
    speed: int
    goal_bearing: float  # radians, body frame
    goal_distance: float  # metres
    #: the goal's body sector as the tables' goal hysteresis holds it (:class:`HeldGoal`);
    #: -1: the sector of ``goal_bearing``
    goal_body_sector: int = -1

    @property
    def goal_sector(self) -> int:
        """Goal sector in the motion frame (0..7): layer 1's input."""
        body = self.goal_body_sector if self.goal_body_sector >= 0 else enc.sector_of_angle(self.goal_bearing)
        return (body - self.motion_dir) % enc.N_DIRECTIONS


def object_code(report: ChannelReport, n: int) -> int:
    """Layer-2 object code of one report seen on sensor number ``n`` (or NO_OBJECT)."""
    if report.kind == Reception.ROBOT:
        return enc.robot_object(enc.relative_direction(n, report.code), report.speed)
    if report.kind == Reception.OBSTACLE:
        return enc.OBSTACLE_OBJECT
    return enc.NO_OBJECT


def sensor_objects(obs: Observation) -> list[int]:
    """Object code per sensor number 0..7 (NO_OBJECT where nothing was received)."""
    return [object_code(obs.channels[enc.channel_of_sensor(n, obs.motion_dir)], n) for n in range(enc.N_DIRECTIONS)]


def sensor_objects_batch(kind: np.ndarray, code: np.ndarray, speed: np.ndarray, motion_dir: np.ndarray) -> np.ndarray:
    """Vectorised :func:`sensor_objects`.

    ``kind``, ``code`` and ``speed`` have shape (..., 8) over physical channels;
    ``motion_dir`` has shape (...). Returns (..., 8) object codes by sensor number.
    """
    n = np.arange(enc.N_DIRECTIONS)
    k = enc.channel_of_sensor(n, motion_dir[..., None])
    kind_n = np.take_along_axis(kind, k, axis=-1)
    code_n = np.take_along_axis(code, k, axis=-1)
    speed_n = np.take_along_axis(speed, k, axis=-1)
    robot = enc.robot_object(enc.relative_direction(n, code_n), speed_n)
    return np.where(
        kind_n == Reception.ROBOT, robot, np.where(kind_n == Reception.OBSTACLE, enc.OBSTACLE_OBJECT, enc.NO_OBJECT)
    )


def goal_sectors_batch(goal_bearing: np.ndarray, motion_dir: np.ndarray, body: np.ndarray | None = None) -> np.ndarray:
    """Vectorised :attr:`Observation.goal_sector`; ``body``: the held body sectors, if any."""
    return ((enc.sectors_of_angles(goal_bearing) if body is None else body) - motion_dir) % enc.N_DIRECTIONS


@dataclass
class HeldGoal:
    """The goal's body sector of N robots with hysteresis (a table file's ``goal_hysteresis``).

    Layer 1 sees the goal by its sector; a goal bearing on a sector boundary would flip the
    situation, and so the behaviour, from cycle to cycle.  The held sector changes only once
    the bearing is ``margin`` beyond the boundary (:func:`locirl_hw.encoding.held_sectors`).
    The runtime holds one robot, the batched rollout and the trainer every robot of a batch.
    """

    margin: float  # radians
    body: np.ndarray  # (N,) int64 held body sector, -1: none yet

    @classmethod
    def empty(cls, n: int, hysteresis_deg: float) -> HeldGoal:
        return cls(math.radians(hysteresis_deg), np.full(n, -1, dtype=np.int64))

    def reset(self, rows: np.ndarray | slice = slice(None)) -> None:
        """Forget robots ``rows`` (a new run or a new goal)."""
        self.body[rows] = -1

    def update(self, rows: np.ndarray, goal_bearing: np.ndarray) -> np.ndarray:
        """The held body sectors of robots ``rows`` after this cycle's bearings (kept)."""
        body = enc.held_sectors(goal_bearing, self.body[rows], self.margin)
        self.body[rows] = body
        return body


def body_bearing(dx: float, dy: float, heading: float) -> float:
    """Body-frame bearing of a world-frame vector for a robot with body ``heading``."""
    return math.atan2(dy, dx) - heading


def without_far(objs: np.ndarray, far: np.ndarray, motion_dir: np.ndarray) -> np.ndarray:
    """Object codes (N, 8) by sensor number with the robots beyond the tables' reach (``far``
    (N, 8) by physical channel, :func:`locirl_hw.controllers.ranging.beyond_reach`) received as
    nothing."""
    k = enc.channel_of_sensor(np.arange(enc.N_DIRECTIONS), motion_dir[:, None])
    return np.where(np.take_along_axis(far, k, axis=1), enc.NO_OBJECT, objs)


def with_standing_ranges(objs: np.ndarray, ranges: np.ndarray, motion_dir: np.ndarray) -> np.ndarray:
    """Object codes (N, 8) by sensor number in layout ``standing-range``: each standing robot's
    object code carries its code (``ranges`` (N, 8) by physical channel: coarse range and way
    to the goal, :func:`locirl_hw.controllers.ranging.standing_ranges`; -1 where no standing
    robot is received) instead of its relative direction."""
    k = enc.channel_of_sensor(np.arange(enc.N_DIRECTIONS), motion_dir[:, None])
    r = np.take_along_axis(ranges, k, axis=1)
    return np.where(r >= 0, enc.standing_object(r), objs)
