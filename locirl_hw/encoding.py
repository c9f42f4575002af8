"""The one encoding of behaviours and situations used everywhere.

Controllers, the trainer, the table files, the CAN drivers and the telemetry all
index behaviours and situations through these functions and nowhere else.  The
functions are pure and use only integer arithmetic, so each one works on plain
``int`` values (the runtime) and on numpy integer arrays (the trainer) alike.

Conventions (the paper as docs/paper.md reads it, sections 1, 2 and 4):

* physical channel ``k`` (0..7) is centred at body angle 45k degrees, CCW;
  sectors are half-open: ``[45k - 22.5, 45k + 22.5)`` degrees;
* ``m`` is the motion direction, the body sector the robot moves in;
* sensor number ``n = (k - m) mod 8``: sensor 0 looks where the robot goes,
  1 is front-left, 7 front-right; every robot transmits ``n`` as its code ``c``
  on channel ``k``;
* a behaviour is (direction offset ``d`` 0..7, speed level ``s`` 0..3); its
  index is ``b = 4 d + s``; the new motion direction is ``(m + d) mod 8``;
* a robot seen on sensor ``n`` sending code ``c`` moves in direction
  ``(n + 4 - c) mod 8`` relative to our own motion direction.
"""

from __future__ import annotations

import math
from typing import TypeVar, overload

import numpy as np

#: int -> int and array -> array where every argument is one or the other alike
IntLike = TypeVar("IntLike", int, np.ndarray)
#: an argument of the functions whose ``@overload`` s say: all ints give an int, any array an
#: array (a call mixing an int and an array, which ``IntLike`` cannot type)
IntOrArray = int | np.ndarray

N_DIRECTIONS = 8
N_SPEEDS = 4
N_BEHAVIOURS = N_DIRECTIONS * N_SPEEDS  # 32
SECTOR = 2.0 * math.pi / N_DIRECTIONS  # 45 degrees

#: direction offsets with a name (the rule table's vocabulary)
STRAIGHT, LEFT, BACK, RIGHT = 0, 1, 4, 7

#: layer-2 object codes: robots 0..31 (relative direction x speed), obstacle 32
N_ROBOT_OBJECTS = N_DIRECTIONS * N_SPEEDS
OBSTACLE_OBJECT = N_ROBOT_OBJECTS  # 32
N_OBJECTS = N_ROBOT_OBJECTS + 1  # 33
NO_OBJECT = -1  # sensor receives nothing: its layer-2 controller passes b_g through

#: sensor groups of layer 3 (paper Fig. 14); sensor 0 is in A and in C
SENSOR_GROUPS: tuple[tuple[int, int, int], ...] = ((0, 1, 2), (3, 4, 5), (6, 7, 0))
GROUP_NAMES = ("A", "B", "C")

#: situations per controller and controllers per layer (paper Table 1)
GOAL_SITUATIONS = N_DIRECTIONS * N_SPEEDS  # 32
SINGLE_OBJECT_SITUATIONS = N_OBJECTS * N_BEHAVIOURS  # 1056 per sensor
GROUP_SITUATIONS = N_BEHAVIOURS**3  # 32768 per group
FINAL_SITUATIONS = N_BEHAVIOURS**3  # 32768


# --- behaviours -------------------------------------------------------------


@overload
def behaviour_index(offset: int, speed: int) -> int: ...
@overload
def behaviour_index(offset: np.ndarray, speed: IntOrArray) -> np.ndarray: ...
@overload
def behaviour_index(offset: int, speed: np.ndarray) -> np.ndarray: ...
def behaviour_index(offset: IntOrArray, speed: IntOrArray) -> IntOrArray:
    """Index of the behaviour (direction offset 0..7, speed level 0..3)."""
    return offset * N_SPEEDS + speed


@overload
def behaviour_offset(b: int) -> int: ...
@overload
def behaviour_offset(b: np.ndarray) -> np.ndarray: ...
def behaviour_offset(b: IntOrArray) -> IntOrArray:
    """Direction offset (0..7, CCW in 45 degree steps) of behaviour ``b``."""
    return b // N_SPEEDS


@overload
def behaviour_speed(b: int) -> int: ...
@overload
def behaviour_speed(b: np.ndarray) -> np.ndarray: ...
def behaviour_speed(b: IntOrArray) -> IntOrArray:
    """Speed level (0..3) of behaviour ``b``."""
    return b % N_SPEEDS


STOP = behaviour_index(STRAIGHT, 0)


@overload
def new_motion_direction(m: int, b: int) -> int: ...
@overload
def new_motion_direction(m: np.ndarray, b: IntOrArray) -> np.ndarray: ...
@overload
def new_motion_direction(m: int, b: np.ndarray) -> np.ndarray: ...
def new_motion_direction(m: IntOrArray, b: IntOrArray) -> IntOrArray:
    """Body sector the robot moves in after executing behaviour ``b`` from ``m``."""
    return (m + behaviour_offset(b)) % N_DIRECTIONS


@overload
def behaviour_towards(m: int, target_direction: int, speed: int) -> int: ...
@overload
def behaviour_towards(m: np.ndarray, target_direction: IntOrArray, speed: IntOrArray) -> np.ndarray: ...
@overload
def behaviour_towards(m: int, target_direction: np.ndarray, speed: IntOrArray) -> np.ndarray: ...
@overload
def behaviour_towards(m: int, target_direction: int, speed: np.ndarray) -> np.ndarray: ...
def behaviour_towards(m: IntOrArray, target_direction: IntOrArray, speed: IntOrArray) -> IntOrArray:
    """The behaviour that makes a robot moving in ``m`` move in body sector ``target_direction``."""
    return behaviour_index((target_direction - m) % N_DIRECTIONS, speed)


# --- sensing geometry ----------------------------------------------------------


def sector_of_angle(angle: float) -> int:
    """Body sector (0..7) containing a body-frame angle in radians."""
    return int(math.floor(angle / SECTOR + 0.5)) % N_DIRECTIONS


def sectors_of_angles(angle: np.ndarray) -> np.ndarray:
    """Vectorised :func:`sector_of_angle`."""
    return np.floor(angle / SECTOR + 0.5).astype(np.int64) % N_DIRECTIONS


def held_sector(angle: float, held: int, margin: float) -> int:
    """:func:`sector_of_angle` with hysteresis: sector ``held`` (-1: none) is kept while the angle
    lies within half a sector plus ``margin`` (radians) of its centre, so that an angle on a
    sector boundary does not flip the sector from cycle to cycle."""
    if held >= 0 and abs((angle - held * SECTOR + math.pi) % (2.0 * math.pi) - math.pi) <= SECTOR / 2 + margin:
        return held
    return sector_of_angle(angle)


def held_sectors(angle: np.ndarray, held: np.ndarray, margin: float) -> np.ndarray:
    """Vectorised :func:`held_sector`."""
    off = np.abs((angle - held * SECTOR + np.pi) % (2.0 * np.pi) - np.pi)
    return np.where((held >= 0) & (off <= SECTOR / 2 + margin), held, sectors_of_angles(angle))


@overload
def sensor_number(channel: int, m: int) -> int: ...
@overload
def sensor_number(channel: np.ndarray, m: IntOrArray) -> np.ndarray: ...
@overload
def sensor_number(channel: int, m: np.ndarray) -> np.ndarray: ...
def sensor_number(channel: IntOrArray, m: IntOrArray) -> IntOrArray:
    """Sensor number of physical channel ``channel`` for motion direction ``m``."""
    return (channel - m) % N_DIRECTIONS


@overload
def channel_of_sensor(n: int, m: int) -> int: ...
@overload
def channel_of_sensor(n: np.ndarray, m: IntOrArray) -> np.ndarray: ...
@overload
def channel_of_sensor(n: int, m: np.ndarray) -> np.ndarray: ...
def channel_of_sensor(n: IntOrArray, m: IntOrArray) -> IntOrArray:
    """Physical channel carrying sensor number ``n`` for motion direction ``m``."""
    return (n + m) % N_DIRECTIONS


@overload
def relative_direction(n: int, c: int) -> int: ...
@overload
def relative_direction(n: np.ndarray, c: IntOrArray) -> np.ndarray: ...
@overload
def relative_direction(n: int, c: np.ndarray) -> np.ndarray: ...
def relative_direction(n: IntOrArray, c: IntOrArray) -> IntOrArray:
    """Motion direction of a robot seen on sensor ``n`` sending code ``c``, relative to ours."""
    return (n + 4 - c) % N_DIRECTIONS


# --- situations ------------------------------------------------------------------


@overload
def goal_situation(goal_sector: int, own_speed: int) -> int: ...
@overload
def goal_situation(goal_sector: np.ndarray, own_speed: IntOrArray) -> np.ndarray: ...
@overload
def goal_situation(goal_sector: int, own_speed: np.ndarray) -> np.ndarray: ...
def goal_situation(goal_sector: IntOrArray, own_speed: IntOrArray) -> IntOrArray:
    """Layer 1: goal sector in the motion frame (0..7) x own speed level (0..3)."""
    return goal_sector * N_SPEEDS + own_speed


@overload
def robot_object(rel_direction: int, speed: int) -> int: ...
@overload
def robot_object(rel_direction: np.ndarray, speed: IntOrArray) -> np.ndarray: ...
@overload
def robot_object(rel_direction: int, speed: np.ndarray) -> np.ndarray: ...
def robot_object(rel_direction: IntOrArray, speed: IntOrArray) -> IntOrArray:
    """Layer-2 object code of a robot: its relative direction and speed level."""
    return rel_direction * N_SPEEDS + speed


@overload
def single_object_situation(obj: int, b_goal: int) -> int: ...
@overload
def single_object_situation(obj: np.ndarray, b_goal: IntOrArray) -> np.ndarray: ...
@overload
def single_object_situation(obj: int, b_goal: np.ndarray) -> np.ndarray: ...
def single_object_situation(obj: IntOrArray, b_goal: IntOrArray) -> IntOrArray:
    """Layer 2 (per sensor): object code (0..32) x the goal behaviour b_g (0..31)."""
    return obj * N_BEHAVIOURS + b_goal


@overload
def triple_situation(b1: int, b2: int, b3: int) -> int: ...
@overload
def triple_situation(b1: np.ndarray, b2: IntOrArray, b3: IntOrArray) -> np.ndarray: ...
@overload
def triple_situation(b1: int, b2: np.ndarray, b3: IntOrArray) -> np.ndarray: ...
@overload
def triple_situation(b1: int, b2: int, b3: np.ndarray) -> np.ndarray: ...
def triple_situation(b1: IntOrArray, b2: IntOrArray, b3: IntOrArray) -> IntOrArray:
    """Layers 3 and 4: three input behaviours, in group order, as one index."""
    return (b1 * N_BEHAVIOURS + b2) * N_BEHAVIOURS + b3


# --- layouts -----------------------------------------------------------------------

#: Table 1 as the paper has it: a standing robot's object code is its relative direction
#: (its last motion direction, which says nothing of where it will go) at speed level 0
TABLE1 = "table1"
#: the same shapes, but a standing robot's object code carries its coarse range from the
#: ranging and whether the straight way to the goal passes it
#: (:func:`locirl_hw.controllers.ranging.standing_ranges`) where Table 1 has its relative
#: direction: a near standing robot and a far one, one in the way and one beside it, are
#: different situations
STANDING_RANGE = "standing-range"
LAYOUTS = (TABLE1, STANDING_RANGE)
#: codes of a standing robot in layout ``standing-range`` (its coarse range and whether the
#: way to the goal passes it: :func:`locirl_hw.controllers.ranging.standing_ranges`), as many
#: as Table 1 has relative directions
N_STANDING_CODES = N_DIRECTIONS


def standing_object(code: IntLike) -> IntLike:
    """Layer-2 object code of a standing robot of code ``code`` (0..7, layout
    ``standing-range``): the object code Table 1 gives a standing robot of relative direction
    ``code``, so that the table keeps Table 1's shape."""
    return robot_object(code, 0)


group_situation = triple_situation
final_situation = triple_situation


def split_triple(index: IntLike) -> tuple[IntLike, IntLike, IntLike]:
    """Inverse of :func:`triple_situation`."""
    return (index // (N_BEHAVIOURS * N_BEHAVIOURS), (index // N_BEHAVIOURS) % N_BEHAVIOURS, index % N_BEHAVIOURS)


def layer_sizes() -> list[tuple[str, int, int]]:
    """(layer name, controllers, situations per controller) of the four layers."""
    return [
        ("goal", 1, GOAL_SITUATIONS),
        ("single object", N_DIRECTIONS, SINGLE_OBJECT_SITUATIONS),
        ("sensor groups", len(SENSOR_GROUPS), GROUP_SITUATIONS),
        ("all objects", 1, FINAL_SITUATIONS),
    ]


def flat_situations() -> int:
    """Situations a single flat table would need (paper Fig. 11, about 5.7e13).

    Each of the 8 sensors sees nothing, an obstacle, or a robot with one of 8
    relative directions and 4 speeds (8*4 + 1 + 1 = 34 states); with the goal
    sector (8) and own speed (4): ``32 * 34**8`` situations, times 32 scores
    each gives the paper's "about 1.8e15".
    """
    per_sensor = N_OBJECTS + 1
    return GOAL_SITUATIONS * per_sensor**N_DIRECTIONS
