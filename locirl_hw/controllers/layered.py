"""The multi-layered controller of paper section 4 (Table 1), on the runtime's code path.

One decision is 13 look-ups: C_g (layer 1), C_00..C_07 (layer 2), C_sA, C_sB,
C_sC (layer 3) and C_m (layer 4).  The composition rules the paper leaves open:

* a sensor that receives nothing passes b_g through (SPEC 4);
* a sensor group whose three sensors all receive nothing is "through": it
  outputs b_g and is not looked up; likewise layer 4 is not looked up when all
  three groups are through (the robot simply heads for its goal);
* a row that training never visited is not trusted; the layer passes the
  *slowest* of its active inputs through instead (ties: the first in sensor or
  group order).  Layer 2 passes b_g; layer 1 heads for the goal at full speed.
  The same pass-through stands in for a layer that is not trained yet while the
  curriculum trains the layers below (:mod:`locirl_hw.tables.policy`).

Greedy selection (the default for deployment) uses the argmax of every row,
computed once when the tables are loaded; ``greedy=False`` selects by roulette
over the stored scores, as during learning.
"""
from __future__ import annotations

import random

import numpy as np

from .. import encoding as enc
from ..observation import Observation, sensor_objects
from ..tables.scores import ScoreTables, final_row, goal_row, group_row, single_row
from .base import Decision, goal_behaviour


UNVISITED = 255


def merge_slowest(inputs: list[int]) -> int:
    """The pass-through of a layer: the slowest input behaviour, first one on ties."""
    best = inputs[0]
    for b in inputs[1:]:
        if enc.behaviour_speed(b) < enc.behaviour_speed(best):
            best = b
    return best


class LayeredController:
    """Layered score-table controller for one robot."""

    name = "layered"

    def __init__(self, tables: ScoreTables, greedy: bool = True, seed: int = 0) -> None:
        self.greedy = greedy
        if greedy:
            # one argmax byte per situation (139,552 bytes): indexing bytes is the cheapest
            # look-up Python has; UNVISITED marks rows that training never reached
            choice = tables.greedy_choices()
            choice[~tables.visited] = UNVISITED
            self._choice = choice.tobytes()
            self._scores = None
            self._visited_bits = b""
        else:
            # roulette needs the scores themselves (one byte each) and one bit per row
            self._choice = b""
            self._scores = tables.scores
            self._visited_bits = np.packbits(tables.visited).tobytes()
        self._rng = random.Random(seed)
        self._seed = seed

    def reset(self) -> None:
        self._rng = random.Random(self._seed)

    def _pick(self, row: int, fallback: int) -> int:
        if self.greedy:
            b = self._choice[row]
            return fallback if b == UNVISITED else b
        if not (self._visited_bits[row >> 3] >> (7 - (row & 7))) & 1:
            return fallback
        weights = self._scores[row].tolist()
        total = sum(weights)
        if total <= 0:
            return enc.STOP
        return self._rng.choices(range(enc.N_BEHAVIOURS), weights=weights)[0]

    def decide(self, obs: Observation) -> Decision:
        b_goal = self._pick(goal_row(obs.goal_sector, obs.speed), goal_behaviour(obs))
        objs = sensor_objects(obs)
        single = [b_goal if o < 0 else self._pick(single_row(n, o, b_goal), b_goal)
                  for n, o in enumerate(objs)]
        groups: list[int] = []
        group_active: list[bool] = []
        for g, sensors in enumerate(enc.SENSOR_GROUPS):
            active = [single[n] for n in sensors if objs[n] >= 0]
            if not active:
                groups.append(b_goal)
                group_active.append(False)
                continue
            a, b, c = (single[n] for n in sensors)
            groups.append(self._pick(group_row(g, a, b, c), merge_slowest(active)))
            group_active.append(True)
        if any(group_active):
            fallback = merge_slowest([b for b, on in zip(groups, group_active) if on])
            final = self._pick(final_row(*groups), fallback)
        else:
            final = b_goal
        return Decision(final, {"goal": b_goal, "single": single, "groups": groups,
                                "group_active": group_active})
