"""Score tables of the four layers (the paper's sections 3 and 4) in one flat array.

All 139,552 situations of the four layers are rows of one ``(139552, 32)``
array, layer after layer and controller after controller (paper Table 1
order), so the runtime, the trainer and the file format index a situation the
same way: :func:`goal_row`, :func:`single_row`, :func:`group_row`,
:func:`final_row`.

Initial scores (docs/paper.md: equal over directions, increasing with speed, stop still
selectable): ``S0(d, s) = INITIAL_SCORE * (s + 1)``, i.e. 10, 20, 30, 40 for
speed levels 0..3, the same for all 8 direction offsets.

Unvisited situations: a per-row ``visited`` flag is kept (and shipped). A
controller that meets a row that training never reached does not trust its
initial scores (they would pick a random direction at full speed); it passes
its inputs through instead (see :mod:`locirl_hw.controllers.layered`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import encoding as enc

INITIAL_SCORE = 10.0
#: how many of a row's best moving behaviours a stalled robot draws from
UNSTICK_CHOICES = 3
#: draws a stalled robot makes before it stands another cycle (a draw towards a sensed object is void)
UNSTICK_TRIES = 4

GOAL_OFFSET = 0
SINGLE_OFFSET = GOAL_OFFSET + enc.GOAL_SITUATIONS  # 32
GROUP_OFFSET = SINGLE_OFFSET + enc.N_DIRECTIONS * enc.SINGLE_OBJECT_SITUATIONS  # 8480
FINAL_OFFSET = GROUP_OFFSET + len(enc.SENSOR_GROUPS) * enc.GROUP_SITUATIONS  # 106784
N_SITUATIONS = FINAL_OFFSET + enc.FINAL_SITUATIONS  # 139552

#: (name, first row, rows) of each layer
LAYERS = (
    ("goal", GOAL_OFFSET, enc.GOAL_SITUATIONS),
    ("single", SINGLE_OFFSET, enc.N_DIRECTIONS * enc.SINGLE_OBJECT_SITUATIONS),
    ("group", GROUP_OFFSET, len(enc.SENSOR_GROUPS) * enc.GROUP_SITUATIONS),
    ("final", FINAL_OFFSET, enc.FINAL_SITUATIONS),
)
LAYER_INDEX = {name: i for i, (name, _, _) in enumerate(LAYERS)}


def goal_row(goal_sector, own_speed):
    """Row of layer 1's situation."""
    return GOAL_OFFSET + enc.goal_situation(goal_sector, own_speed)


def single_row(sensor, obj, b_goal):
    """Row of layer 2's situation on sensor number ``sensor`` (controller C_0n)."""
    return SINGLE_OFFSET + sensor * enc.SINGLE_OBJECT_SITUATIONS + enc.single_object_situation(obj, b_goal)


def group_row(group, b1, b2, b3):
    """Row of layer 3's situation of sensor group ``group`` (0=A, 1=B, 2=C)."""
    return GROUP_OFFSET + group * enc.GROUP_SITUATIONS + enc.group_situation(b1, b2, b3)


def final_row(b_a, b_b, b_c):
    """Row of layer 4's situation."""
    return FINAL_OFFSET + enc.final_situation(b_a, b_b, b_c)


def initial_scores() -> np.ndarray:
    """One row of initial scores (float32, 32 entries)."""
    s = enc.behaviour_speed(np.arange(enc.N_BEHAVIOURS))
    return (INITIAL_SCORE * (s + 1)).astype(np.float32)


def hides_beyond(learned_range: float, comm_range: float) -> bool:
    """Tables learned for a ring range of ``learned_range`` (0: any) on a ring of ``comm_range``
    are shown only the robots within their own range."""
    return 0.0 < learned_range < comm_range - 1e-9


@dataclass
class ScoreTables:
    """All scores and visited flags; float32 while training, uint8 when deployed."""

    scores: np.ndarray  # (N_SITUATIONS, 32)
    visited: np.ndarray  # (N_SITUATIONS,) bool
    #: how the situations encode the objects (:data:`locirl_hw.encoding.LAYOUTS`)
    layout: str = enc.TABLE1
    #: degrees beyond a sector boundary the goal's bearing must go before layer 1's goal sector
    #: changes (:class:`locirl_hw.observation.HeldGoal`; 0: none, the paper's sectors)
    goal_hysteresis: float = 0.0
    #: the ring range (m) the tables were learned for (the file's ``comm_range``; 0: any).  On a
    #: ring that reaches farther, the robots the ranging places beyond it are hidden from the
    #: tables (:func:`locirl_hw.controllers.ranging.beyond_reach`); the rules still see them
    learned_range: float = 0.0

    @classmethod
    def fresh(cls, layout: str = enc.TABLE1, goal_hysteresis: float = 0.0) -> ScoreTables:
        scores = np.empty((N_SITUATIONS, enc.N_BEHAVIOURS), dtype=np.float32)
        scores[:] = initial_scores()
        return cls(scores, np.zeros(N_SITUATIONS, dtype=bool), layout, goal_hysteresis)

    def with_arrays(self, scores: np.ndarray, visited: np.ndarray) -> ScoreTables:
        """Other scores and visited flags with this table's encoding (layout, goal hysteresis, learned range)."""
        return ScoreTables(scores, visited, self.layout, self.goal_hysteresis, self.learned_range)

    def layer(self, name: str) -> np.ndarray:
        """The rows of one layer (a view)."""
        _, start, n = LAYERS[LAYER_INDEX[name]]
        return self.scores[start : start + n]

    def only_layers(self, n: int) -> ScoreTables:
        """These tables with layers n+1.. as if never trained (every row unvisited: they pass
        their inputs through), for measuring what the upper layers contribute."""
        if not 1 <= n <= len(LAYERS):
            raise ValueError(f"layers must be in 1..{len(LAYERS)}, got {n}")
        visited = self.visited.copy()
        if n < len(LAYERS):
            visited[LAYERS[n][1] :] = False
        return self.with_arrays(self.scores, visited)

    def quantised(self) -> ScoreTables:
        """One unsigned byte per score, scaled per situation so that ratios survive.

        Each row is scaled so that its largest score becomes 255; a positive
        score never rounds to 0 (a selectable behaviour stays selectable), and an
        all-zero row stays all zero (the "stop" fallback).
        """
        if self.scores.dtype == np.uint8:
            return self
        s = np.maximum(self.scores.astype(np.float64), 0.0)
        top = s.max(axis=1, keepdims=True)
        scale = np.divide(255.0, top, out=np.zeros_like(top), where=top > 0)
        q = np.rint(s * scale)
        q = np.where((s > 0) & (q < 1), 1, q)
        return self.with_arrays(q.astype(np.uint8), self.visited.copy())

    def greedy_choices(self) -> np.ndarray:
        """Argmax behaviour of every row (ties: the lowest index; all-zero rows: STOP)."""
        return np.argmax(self.scores, axis=1).astype(np.uint8)

    def top_moving(self, k: int = UNSTICK_CHOICES) -> tuple[np.ndarray, np.ndarray]:
        """Per row the ``k`` best behaviours with a speed above 0 and their scores, best first.

        (choices (N, k) uint8, scores (N, k) of the table's dtype); a zero score means the
        behaviour is disabled.  This is what a stalled robot draws from (see
        :class:`locirl_hw.controllers.layered.LayeredController`).
        """
        moving = enc.behaviour_speed(np.arange(enc.N_BEHAVIOURS)) > 0
        cand = np.flatnonzero(moving)
        sc = self.scores[:, cand]
        order = np.argsort(-sc.astype(np.float64), axis=1, kind="stable")[:, :k]
        return cand[order].astype(np.uint8), np.take_along_axis(sc, order, axis=1)

    @property
    def nbytes(self) -> int:
        """Bytes as deployed: the scores and one visited bit per situation."""
        return self.scores.nbytes + (self.visited.size + 7) // 8
