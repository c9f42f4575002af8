"""The curriculum trainer (SPEC 3 and 4): the four layers in order, lower layers frozen.

Every robot of a batch of worlds (:class:`sim_bus.world.World`) runs the shared
tables; after each control cycle the rows of the layer being trained that the
robot looked up get ``S_b += E(t)`` for the executed behaviour ``b``, with
``E = alpha*dd_w + beta*dd_r - gamma*dd_g``; a collision sets ``S_b = 0``;
scores never go below 0.  The layer being trained selects by roulette, the
frozen layers below greedily, the layers above pass their inputs through.

A *learning step* is one robot-cycle in which the trained layer decided (at
least one of its rows was looked up).  The trainer imports the simulator; the
runtime never imports the trainer.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import encoding as enc
from ..observation import goal_sectors_batch, sensor_objects_batch
from ..params import LearningParams, PhysicalParams
from .curriculum import CURRICULA, LayerCurriculum, sample_episode, write_episode
from .policy import BatchPolicy
from .scores import ScoreTables

#: default learning steps per layer (the paper used 1000 each)
DEFAULT_STEPS = (200_000, 3_000_000, 6_000_000, 6_000_000)


@dataclass
class LayerStats:
    layer: int
    steps: int = 0
    robot_cycles: int = 0
    collisions: int = 0
    episodes: int = 0
    reached: int = 0
    seconds: float = 0.0

    def as_dict(self) -> dict:
        return {"layer": self.layer + 1, "steps": self.steps, "robot_cycles": self.robot_cycles,
                "collisions": self.collisions, "episodes": self.episodes, "reached": self.reached,
                "seconds": round(self.seconds, 2),
                "collisions_per_1000_cycles": round(1000 * self.collisions / max(self.robot_cycles, 1), 3)}


@dataclass
class TrainConfig:
    steps_per_layer: tuple[int, ...] = DEFAULT_STEPS
    seed: int = 0
    n_worlds: int = 512
    physical: PhysicalParams = field(default_factory=PhysicalParams)
    learning: LearningParams = field(default_factory=LearningParams)
    layers: tuple[int, ...] = (0, 1, 2, 3)


ProgressFactory = Callable[[int, str], object]


def _no_progress(total: int, desc: str):
    class _Null:
        def update(self, n): pass
        def set_postfix_str(self, s): pass
        def close(self): pass
    return _Null()


def train_layer(tables: ScoreTables, cur: LayerCurriculum, steps: int, cfg: TrainConfig,
                rng: np.random.Generator, progress: ProgressFactory = _no_progress) -> LayerStats:
    """Train one layer in place on ``tables`` (float scores) until ``steps`` learning steps."""
    from sim_bus.world import World  # the trainer drives the simulator's world model

    phys, lp = cfg.physical, cfg.learning
    world = World(phys, cfg.n_worlds, cur.n_robots, n_walls=cur.n_walls, n_obstacles=cur.n_obstacles,
                  seed=int(rng.integers(2**31)))
    for w in range(cfg.n_worlds):
        write_episode(world, w, sample_episode(rng, cur, phys.robot_radius), rng, cur.layer == 0)
    world.reset_contacts(np.ones(cfg.n_worlds, dtype=bool))
    policy = BatchPolicy(tables.scores, tables.visited, usable_layers=cur.layer + 1,
                         explore_layer=cur.layer)
    stats = LayerStats(cur.layer)
    bar = progress(steps, f"layer {cur.layer + 1}")
    t0 = time.perf_counter()
    cycles = np.zeros(cfg.n_worlds, dtype=np.int64)
    behaviour = np.zeros((cfg.n_worlds, cur.n_robots), dtype=np.int64)
    scores = tables.scores
    while stats.steps < steps:
        sensing = world.sense()
        deciding = world.active & ~world.reached
        idx = np.nonzero(deciding)
        objs = sensor_objects_batch(sensing.kind, sensing.code, sensing.speed, world.motion_dir)[idx]
        delta = world.goal[idx] - world.pos[idx]
        bearing = np.arctan2(delta[:, 1], delta[:, 0]) - world.heading[idx]
        gs = goal_sectors_batch(bearing, world.motion_dir[idx])
        fwd = policy.forward(gs, world.speed[idx], objs, rng)
        behaviour[:] = enc.STOP
        behaviour[idx] = fwd.behaviour
        dw0, dr0, dg0 = world.distances()
        result = world.step(behaviour)
        dw1, dr1, dg1 = world.distances()
        e = (lp.alpha * (dw1 - dw0) + lp.beta * (dr1 - dr0) - lp.gamma * (dg1 - dg0))[idx]
        collided = result.collided[idx]

        rows = fwd.rows_of_layer(cur.layer)  # (N, k)
        used = rows >= 0
        r_i, c_i = np.nonzero(used)
        if r_i.size:
            rr = rows[r_i, c_i]
            bb = fwd.behaviour[r_i]
            np.add.at(scores, (rr, bb), e[r_i].astype(np.float32))
            np.maximum.at(scores, (rr, bb), 0.0)
            hit = collided[r_i]
            scores[rr[hit], bb[hit]] = 0.0
            tables.visited[rr] = True
        n_steps = int(used.any(axis=1).sum())
        stats.steps += n_steps
        stats.robot_cycles += int(deciding.sum())
        stats.collisions += int(np.triu(result.new_robot_contacts, 1).sum() + result.new_static_contacts.sum())
        stats.reached += int(result.reached_now.sum())
        bar.update(n_steps)

        cycles += 1
        done = (world.reached | ~world.active).all(axis=1) | (cycles >= cur.episode_cycles)
        if done.any():
            for w in np.flatnonzero(done):
                write_episode(world, w, sample_episode(rng, cur, phys.robot_radius), rng, cur.layer == 0)
            world.reset_contacts(done)
            cycles[done] = 0
            stats.episodes += int(done.sum())
        if stats.robot_cycles and (stats.robot_cycles // cfg.n_worlds) % 20 == 0:
            el = time.perf_counter() - t0
            bar.set_postfix_str(f"{stats.robot_cycles / max(el, 1e-9):,.0f} robot-cycles/s, "
                                f"collisions {1000 * stats.collisions / stats.robot_cycles:.2f}/1000")
    bar.close()
    stats.seconds = time.perf_counter() - t0
    return stats


def train(cfg: TrainConfig, progress: ProgressFactory = _no_progress,
          tables: ScoreTables | None = None) -> tuple[ScoreTables, list[LayerStats]]:
    """Run the curriculum: each layer in ``cfg.layers`` in order, the ones below frozen."""
    rng = np.random.default_rng(cfg.seed)
    tables = tables or ScoreTables.fresh()
    all_stats = []
    for layer in cfg.layers:
        all_stats.append(train_layer(tables, CURRICULA[layer], cfg.steps_per_layer[layer], cfg, rng,
                                     progress))
    return tables, all_stats


def tqdm_progress(total: int, desc: str):
    """A tqdm bar (steps/s shown by tqdm, collision rate in the postfix)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", unit_scale=True, smoothing=0.1)
