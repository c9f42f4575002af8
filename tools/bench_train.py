"""Trainer throughput (selection and score updates included) beside the bare world model.

For each layer's curriculum, one run of ``train_layer`` for a fixed number of
learning steps, and the same batch of worlds stepped with no learning at all
(sense + step + distances), measured side by side in one run: robot-cycles per
second of each and their ratio.  Results: tools/results/bench_train.txt.

    .venv/bin/python tools/bench_train.py [--worlds 512] [--steps 200000]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from locirl_hw import encoding as enc
from locirl_hw.tables.curriculum import CURRICULA, sample_episode, write_episode
from locirl_hw.tables.learn import TrainConfig, train_layer
from locirl_hw.tables.scores import ScoreTables
from sim_bus.world import World

ROOT = Path(__file__).resolve().parent.parent


def bare_world(cur, cfg: TrainConfig, cycles: int) -> float:
    rng = np.random.default_rng(1)
    world = World(cfg.physical, cfg.n_worlds, cur.n_robots, n_walls=cur.n_walls, n_obstacles=cur.n_obstacles, seed=1)
    for w in range(cfg.n_worlds):
        write_episode(world, w, sample_episode(rng, cur, cfg.physical.robot_radius), rng, False)
    behaviour = np.full((cfg.n_worlds, cur.n_robots), enc.behaviour_index(0, 3))
    n = 0
    t0 = time.perf_counter()
    for _ in range(cycles):
        world.sense()
        world.distances()
        world.step(behaviour)
        world.distances()
        n += int(world.active.sum())
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=512)
    ap.add_argument("--steps", type=int, default=200_000)
    args = ap.parse_args()
    cfg = TrainConfig(n_worlds=args.worlds)
    lines = [f"batch of {args.worlds} worlds; {args.steps:,} learning steps per layer",
             f"{'layer':<6} {'robots/world':>12} {'trainer rc/s':>14} {'bare world rc/s':>16} {'trainer/bare':>13}"]
    tables = ScoreTables.fresh()
    rng = np.random.default_rng(0)
    for cur in CURRICULA:
        st = train_layer(tables, cur, args.steps, cfg, rng)
        trainer = st.robot_cycles / st.seconds
        bare = bare_world(cur, cfg, max(20, int(st.robot_cycles / max(cur.n_robots * args.worlds * 0.6, 1))))
        lines.append(f"{cur.layer + 1:<6} {cur.n_robots:>12} {trainer:>14,.0f} {bare:>16,.0f} {trainer / bare:>12.2f}x")
    lines.append("target: trainer >= 500,000 robot-cycles/s (robot-cycles = robots x control cycles, all layers)")
    text = "\n".join(lines)
    print(text)
    (ROOT / "tools" / "results" / "bench_train.txt").write_text(text + "\n")


if __name__ == "__main__":
    main()
