"""The layered controller vectorised over many robots (the batched evaluation and the trainer).

Same composition rules as :class:`locirl_hw.controllers.layered.LayeredController` (the
pipeline's conformance test checks both give the same behaviours), plus what learning needs:
which rows each robot used, roulette selection in the layer being trained, and the
pass-through standing in for layers that are not trained yet.  After the tables' pass the
decisions walk the deployment-rule stages of :mod:`locirl_hw.pipeline` that the policy's
:class:`~locirl_hw.pipeline.DeploymentRules` turn on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import encoding as enc
from ..controllers.ranging import RingView
from ..controllers.wall_follow import Following
from ..pipeline.config import DeploymentRules
from ..pipeline.stages import active_stages, walk_batch
from ..pipeline.steps import BatchStep
from . import policy_kernels
from .scores import (
    FINAL_OFFSET,
    GROUP_OFFSET,
    SINGLE_OFFSET,
    UNSTICK_CHOICES,
    ScoreTables,
    final_row,
    goal_row,
    group_row,
    single_row,
)


@dataclass
class Forward:
    """Per robot: the rows looked up in every layer (-1: not looked up) and the choices."""

    behaviour: np.ndarray  # (N,) executed behaviour
    b_goal: np.ndarray  # (N,)
    goal_rows: np.ndarray  # (N,)
    single_rows: np.ndarray  # (N, 8)
    single_b: np.ndarray  # (N, 8)
    group_rows: np.ndarray  # (N, 3)
    group_b: np.ndarray  # (N, 3)
    final_rows: np.ndarray  # (N,)
    #: (N,) wall-following state after this cycle (:mod:`locirl_hw.controllers.wall_follow`); None: off
    follow: Following | None = None
    #: (N,) the tables' choice before any deployment rule (a stalled robot's: the greedy one)
    tables: np.ndarray | None = None

    def rows_of_layer(self, layer: int) -> np.ndarray:
        """(N, k) rows of one layer (k = 1, 8, 3, 1), -1 where not looked up."""
        return (self.goal_rows[:, None], self.single_rows, self.group_rows, self.final_rows[:, None])[layer]


def roulette(scores: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Roulette selection over rows of scores (M, 32): P(b) = S_b / sum S; all-zero rows stop."""
    if scores.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    cs = np.cumsum(scores, axis=1)  # float32 is precise enough to sample from
    total = cs[:, -1]
    u = rng.random(scores.shape[0]) * total
    b = (cs <= u[:, None]).sum(axis=1)
    b = np.minimum(b, enc.N_BEHAVIOURS - 1)
    return np.where(total > 0, b, enc.STOP)


def merge_slowest(inputs: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Vectorised pass-through: the slowest active input (first on ties); (N, k) -> (N,)."""
    k = inputs.shape[1]
    key = np.where(active, enc.behaviour_speed(inputs) * k + np.arange(k), k * enc.N_SPEEDS)
    return inputs[np.arange(inputs.shape[0]), key.argmin(axis=1)]


def explore_draws(
    rng: np.random.Generator, sizes: list[int], greedy: bool, epsilon: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The explored layer's draws for selection calls of ``sizes`` robots, in the numpy pass's order
    (per selection call: roulette uniforms unless greedy, then epsilon uniforms, then the wild
    behaviours): u, wild_u, wild_b, starts (each call's first index into u and wild_b)."""
    starts = np.zeros((4, 2), dtype=np.int64)
    us, wus, wbs = [], [], []
    n_u = n_wild = 0
    for c, m in enumerate(sizes):
        starts[c] = n_u, n_wild
        if not greedy:
            us.append(rng.random(m))
        if epsilon > 0:
            wu = rng.random(m)
            wb = rng.integers(0, enc.N_BEHAVIOURS, int((wu < epsilon).sum()))
            wus.append(wu)
            wbs.append(wb)
            n_wild += wb.size
        n_u += m
    u = np.concatenate(us) if us else np.zeros(0)
    wild_u = np.concatenate(wus) if wus else np.zeros(0)
    wild_b = np.concatenate(wbs).astype(np.int64) if wbs else np.zeros(0, dtype=np.int64)
    return u, wild_u, wild_b, starts


class BatchPolicy:
    """Layered decisions for many robots at once.

    ``usable_layers``: layers 0..usable_layers-1 are looked up (the rest pass
    through); ``explore_layer``: that layer selects by roulette over the live
    float scores (and ignores the visited flags, since it is being learned), and
    with probability ``epsilon`` picks a behaviour uniformly instead.  ``rules``: the
    deployment rules behind the tables (default: none, the trainer's pass).  ``layout``: the
    tables' layout, which says how the callers encode the objects; ``goal_hysteresis``: the
    tables' (degrees), by which the callers hold the goal sectors; ``learned_range``: the ring range
    the tables were learned for (m, 0: any), beyond which the callers hide robots from them.
    """

    def __init__(
        self,
        scores: np.ndarray,
        visited: np.ndarray,
        usable_layers: int = 4,
        explore_layer: int | None = None,
        epsilon: float = 0.0,
        rules: DeploymentRules | None = None,
        compiled: bool = True,
        layout: str = enc.TABLE1,
        goal_hysteresis: float = 0.0,
        learned_range: float = 0.0,
    ) -> None:
        if layout not in enc.LAYOUTS:
            raise ValueError(f"unknown table layout {layout!r} (known: {', '.join(enc.LAYOUTS)})")
        #: how the objects are encoded (:data:`locirl_hw.encoding.LAYOUTS`): the callers feed
        #: ``forward`` object codes of this layout
        self.layout = layout
        #: the tables' goal hysteresis (degrees): the callers hold each robot's goal sector
        #: (:class:`locirl_hw.observation.HeldGoal`) when it is not 0
        self.goal_hysteresis = goal_hysteresis
        #: the ring range the tables were learned for (``ScoreTables.learned_range``): on a ring
        #: that reaches farther the callers hide the robots the ranging places beyond it
        self.learned_range = learned_range
        #: robots that have not stalled go through the compiled pass
        #: (:mod:`locirl_hw.tables.policy_kernels`; the same results, tested); False: numpy only
        self.compiled = compiled
        self.rules = rules if rules is not None else DeploymentRules.tables_only()
        self._stages = active_stages(self.rules)
        self.scores = scores
        self.visited = visited
        self.usable_layers = usable_layers
        self.explore_layer = explore_layer
        self.epsilon = epsilon
        #: the explored layer selects by roulette (learning) or by argmax of the live scores (polishing)
        self.explore_greedy = False
        self.choice = np.argmax(scores, axis=1)  # frozen layers: greedy, computed once
        self._top: tuple[np.ndarray, np.ndarray] | None = None  # stalled robots' draw, made on first use

    @classmethod
    def deployed(cls, tables: ScoreTables, rules: DeploymentRules | None = None) -> BatchPolicy:
        """The policy of a table file as robots run it: its one-byte scores, visited flags,
        layout and goal hysteresis, behind ``rules`` (default: every deployment rule)."""
        q = tables.quantised()
        return cls(
            q.scores.astype(np.float32),
            q.visited,
            rules=rules or DeploymentRules(),
            layout=q.layout,
            goal_hysteresis=q.goal_hysteresis,
            learned_range=q.learned_range,
        )

    def _draw_moving(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Stalled robots: roulette over each row's best moving behaviours (as the runtime does)."""
        if self._top is None:
            self._top = ScoreTables(self.scores, self.visited).quantised().top_moving(UNSTICK_CHOICES)
        top_b, top_s = self._top
        pick = roulette(top_s[rows].astype(np.float64), rng)
        pick = np.minimum(pick, UNSTICK_CHOICES - 1)
        b = top_b[rows, pick].astype(np.int64)
        return np.where(top_s[rows].sum(axis=1) > 0, b, enc.STOP)

    def _pick(
        self,
        layer: int,
        rows: np.ndarray,
        fallback: np.ndarray,
        rng: np.random.Generator,
        stalled: np.ndarray | None = None,
    ) -> np.ndarray:
        if layer >= self.usable_layers:
            return fallback
        if layer == self.explore_layer:
            live = self.scores[rows]
            b = np.argmax(live, axis=1) if self.explore_greedy else roulette(live, rng)
            if self.epsilon > 0:
                # a disabled (zero-score) behaviour is never drawn by roulette again; trying a
                # random one now and then lets it earn its score back if it was disabled by bad luck
                wild = rng.random(b.shape[0]) < self.epsilon
                b[wild] = rng.integers(0, enc.N_BEHAVIOURS, int(wild.sum()))
            return b
        b = np.where(self.visited[rows], self.choice[rows], fallback)
        if stalled is not None and stalled.any():
            b[stalled] = np.where(self.visited[rows[stalled]], self._draw_moving(rows[stalled], rng), fallback[stalled])
        return b

    def forward(
        self,
        goal_sector: np.ndarray,
        speed: np.ndarray,
        objs: np.ndarray,
        rng: np.random.Generator,
        stalled: np.ndarray | None = None,
        view: RingView | None = None,
        shield_objs: np.ndarray | None = None,
        follow: Following | None = None,
        goal_distance: np.ndarray | None = None,
        reach: float = 0.0,
        parked: np.ndarray | None = None,
    ) -> Forward:
        """Decide for N robots: goal sector (N,), own speed (N,), object codes (N, 8).

        ``stalled`` (N,) marks robots that have stood still too long: in the frozen layers they
        draw among each row's best moving behaviours (see :mod:`locirl_hw.controllers.unstick`).
        ``view``: the ranging of the N robots for the shield (None: no ranging, every standing
        robot counts as unranged).  ``shield_objs`` (N, 8): the object codes the rules judge
        (this cycle's and held ones; default ``objs``).  ``follow``: the robots' wall-following
        state (needed with ``rules.wall_follow``), with ``goal_distance`` (N,) and the ring's
        ``obstacle_range`` as ``reach``; the new state is in ``Forward.follow``.  ``parked``
        (N, 8) by sensor: robots received standing for long
        (:func:`locirl_hw.controllers.wall_follow.parked_sensors`; None: none).
        """
        guard = objs if shield_objs is None else shield_objs
        st = stalled if stalled is not None and stalled.any() else None
        fwd = self._compose(goal_sector, speed, objs, rng, st)
        if not self._stages:
            return fwd
        fwd.tables = fwd.behaviour.copy()
        if st is not None:  # the tables' own (greedy) choice of the stalled robots
            sub = np.flatnonzero(st)
            fwd.tables[sub] = self._compose_numpy(goal_sector[sub], speed[sub], objs[sub], rng, None).behaviour

        def redraw(sub: np.ndarray) -> Forward:
            return self._compose(goal_sector[sub], speed[sub], objs[sub], rng, np.ones(sub.size, dtype=bool))

        walk_batch(
            self._stages,
            BatchStep(
                self.rules,
                goal_sector,
                speed,
                objs,
                guard,
                stalled,
                view,
                follow,
                goal_distance,
                reach,
                parked,
                fwd,
                redraw,
            ),
        )
        return fwd

    def _compose(
        self,
        goal_sector: np.ndarray,
        speed: np.ndarray,
        objs: np.ndarray,
        rng: np.random.Generator,
        st: np.ndarray | None,
    ) -> Forward:
        """One pass through the four layers for N robots."""
        # compiled for float32 scores (training) or none explored (the kernel's roulette sums float32)
        if st is None and self.compiled and (self.explore_layer is None or self.scores.dtype == np.float32):
            return self._compose_compiled(goal_sector, speed, objs, rng)
        return self._compose_numpy(goal_sector, speed, objs, rng, st)

    def _compose_compiled(
        self, goal_sector: np.ndarray, speed: np.ndarray, objs: np.ndarray, rng: np.random.Generator
    ) -> Forward:
        """:meth:`_compose_numpy` with none stalled, compiled; the explored layer's draws are made
        here, in numpy's order (per selection call: roulette, then epsilon, then wild behaviours)."""
        explore = (
            self.explore_layer if self.explore_layer is not None and self.explore_layer < self.usable_layers else None
        )
        u, wild_u, wild_b, starts = explore_draws(
            rng, list(policy_kernels.explore_counts(objs, explore)), self.explore_greedy, float(self.epsilon)
        )
        n = goal_sector.shape[0]
        fwd = Forward(
            np.empty(n, np.int64),
            np.empty(n, np.int64),
            np.empty(n, np.int64),
            np.empty((n, enc.N_DIRECTIONS), np.int64),
            np.empty((n, enc.N_DIRECTIONS), np.int64),
            np.empty((n, 3), np.int64),
            np.empty((n, 3), np.int64),
            np.empty(n, np.int64),
        )
        policy_kernels.compose(
            np.ascontiguousarray(goal_sector, dtype=np.int64),
            np.ascontiguousarray(speed, dtype=np.int64),
            np.ascontiguousarray(objs, dtype=np.int64),
            self.scores,
            self.visited,
            self.choice,
            self.usable_layers,
            -1 if explore is None else explore,
            self.explore_greedy,
            float(self.epsilon),
            u,
            wild_u,
            wild_b,
            starts,
            fwd.behaviour,
            fwd.b_goal,
            fwd.goal_rows,
            fwd.single_rows,
            fwd.single_b,
            fwd.group_rows,
            fwd.group_b,
            fwd.final_rows,
            SINGLE_OFFSET,
            GROUP_OFFSET,
            FINAL_OFFSET,
        )
        return fwd

    def _compose_numpy(
        self,
        goal_sector: np.ndarray,
        speed: np.ndarray,
        objs: np.ndarray,
        rng: np.random.Generator,
        st: np.ndarray | None,
    ) -> Forward:
        """One pass through the four layers for N robots (numpy; stalled robots ``st``)."""
        n_rob = goal_sector.shape[0]
        head = enc.behaviour_index(goal_sector, enc.N_SPEEDS - 1)
        g_rows = goal_row(goal_sector, speed)
        b_goal = self._pick(0, g_rows, head, rng, st)

        seen = objs >= 0
        s_rows = np.where(seen, single_row(np.arange(enc.N_DIRECTIONS), np.maximum(objs, 0), b_goal[:, None]), -1)
        single_b = np.repeat(b_goal[:, None], enc.N_DIRECTIONS, axis=1)
        if seen.any():
            idx = np.nonzero(seen)
            single_b[idx] = self._pick(1, s_rows[idx], b_goal[idx[0]], rng, None if st is None else st[idx[0]])

        grp_rows = np.full((n_rob, 3), -1, dtype=np.int64)
        grp_b = np.repeat(b_goal[:, None], 3, axis=1)
        grp_active = np.zeros((n_rob, 3), dtype=bool)
        for g, sensors in enumerate(enc.SENSOR_GROUPS):
            sens = list(sensors)
            act = seen[:, sens]
            on = act.any(axis=1)
            if not on.any():
                continue
            ins = single_b[on][:, sens]
            rows = group_row(g, ins[:, 0], ins[:, 1], ins[:, 2])
            grp_rows[on, g] = rows
            grp_b[on, g] = self._pick(2, rows, merge_slowest(ins, act[on]), rng, None if st is None else st[on])
            grp_active[:, g] = on

        fin_rows = np.full(n_rob, -1, dtype=np.int64)
        behaviour = b_goal.copy()
        on = grp_active.any(axis=1)
        if on.any():
            ins = grp_b[on]
            rows = final_row(ins[:, 0], ins[:, 1], ins[:, 2])
            fin_rows[on] = rows
            behaviour[on] = self._pick(3, rows, merge_slowest(ins, grp_active[on]), rng, None if st is None else st[on])
        return Forward(behaviour, b_goal, g_rows, s_rows, single_b, grp_rows, grp_b, fin_rows)
