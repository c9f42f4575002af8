"""Scattered crowds with walls and discs: contacts with robots and with static obstacles.

The random6 family has no obstacles.  These are crowds of 4-8 robots scattered over a
4-6.5 m square, sometimes with walls and discs, from the trainer's own episode sampler
(:data:`locirl_hw.learning.train.RESTART_VALIDATION`) drawn from a seed the trainer never
uses by default, run greedily as deployed (stalled-robot rule, ranging, shield); one
markdown row per table and rule setting.

    .venv/bin/python tools/eval_crowds.py tables/default.lcrt [--count 256] [--seed 424242]
"""

from __future__ import annotations

import argparse

import numpy as np

from locirl_hw.learning.train import RESTART_VALIDATION, episode_world, restart_episodes
from locirl_hw.params import PhysicalParams
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.tables.format import load_tables
from locirl_hw.tables.policy import BatchPolicy
from sim_bus.rollout import greedy_rollout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    ap.add_argument("--count", type=int, default=256)
    ap.add_argument("--seed", type=int, default=424_242)
    ap.add_argument("--no-shield", action="store_true")
    ap.add_argument("--no-sidestep", action="store_true", help="the shield without its sidestep")
    ap.add_argument("--no-ranging", action="store_true")
    args = ap.parse_args()
    phys = PhysicalParams()
    cur = RESTART_VALIDATION
    episodes = restart_episodes(args.seed, args.count, phys)
    print(
        f"{args.count} crowds (seed {args.seed}), shield {'off' if args.no_shield else 'on'}"
        f"{' (no sidestep)' if args.no_sidestep else ''}, "
        f"ranging {'off' if args.no_ranging else 'on'}"
    )
    print("| table | success | clean | reached | robot contacts | static contacts | crowds with a static contact |")
    print("|---|---|---|---|---|---|---|")
    for path in args.tables:
        t = load_tables(path).quantised()
        n = len(episodes)
        rng = np.random.default_rng(0)
        world = episode_world(episodes, cur, phys, rng)
        policy = BatchPolicy.deployed(
            t,
            DeploymentRules(
                shield=not args.no_shield, sidestep=not args.no_sidestep, ranging=not args.no_ranging, wall_follow=False
            ),
        )
        static = np.zeros(n, dtype=np.int64)
        per_world, _ = greedy_rollout(world, policy, np.full(n, int(cur.episode_cycles * 1.5)), rng, static=static)
        done = (world.reached | ~world.active).all(axis=1)
        print(
            f"| {path} | {100 * done.mean():.1f}% | {100 * (done & (per_world == 0)).mean():.1f}% "
            f"| {int((world.reached & world.active).sum())}/{int(world.active.sum())} "
            f"| {int(per_world.sum() - static.sum())} | {int(static.sum())} | {int((static > 0).sum())} |"
        )


if __name__ == "__main__":
    main()
