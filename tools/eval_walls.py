"""Walls and discs: small obstacle courses and crowds, with and without wall following.

random6 has no obstacles and the paper's three obstacle scenarios are single fixed files.
This runs, greedily and batched as deployed, with wall following
(:mod:`locirl_hw.controllers.wall_follow`) on and off side by side:

* obstacle courses of one or two robots, each turned by a few angles: a disc on the
  path (radius 0.1-0.8 m, offset 0-0.25 m), a wall across the path (half-length
  0.3-2 m), a goal 0.3-0.45 m from a wall beside the path or across it, two robots
  head-on with a disc between them, two robots head-on in a corridor 1.4-2 m wide;
* random6 with obstacles: 300 instances of the random family (seeds 200000..) with two
  discs and a wall each, clear of every start and goal
  (:func:`sim_bus.families.random_obstacle_instance`);
* scattered crowds of 4-8 robots with walls and discs (the trainer's restart sampler,
  five seeded sets of 256 that training never uses), with the body orientations the
  sampler gives (half the robots their own) and with all robots at orientation 0.

    .venv/bin/python tools/eval_walls.py [--tables tables/default.lcrt] [--sets 5] [--random 300] [--direct]

Results: tools/results/eval_walls.md.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from locirl_hw.controllers.layered import LayeredController
from locirl_hw.learning.train import RESTART_VALIDATION, episode_world, restart_episodes
from locirl_hw.params import PhysicalParams
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.tables.format import load_tables
from locirl_hw.tables.policy import BatchPolicy
from sim_bus.batch_eval import run_batched, summarise
from sim_bus.families import random_obstacle_instance
from sim_bus.rollout import greedy_rollout
from sim_bus.runner import run_direct
from sim_bus.scenario import Obstacle, RobotSpec, Scenario, Wall

CROWD_SEEDS = (424_242, 1, 2, 3, 4)


def _turn(a: float, p: tuple[float, float]) -> tuple[float, float]:
    c, s = math.cos(a), math.sin(a)
    return (round(c * p[0] - s * p[1], 6), round(s * p[0] + c * p[1], 6))


def courses(phys: PhysicalParams) -> dict[str, list[Scenario]]:
    """The obstacle-course families, each scenario turned by several angles about the origin."""
    fam: dict[str, list[Scenario]] = {}

    def add(name: str, sc_of, angles=(0, 30, 90, 135, 200)):
        for ang in angles:
            fam.setdefault(name, []).append(sc_of(math.radians(ang), ang))

    for r in (0.1, 0.25, 0.4, 0.6, 0.8):
        for off in (0.0, 0.1, 0.25):
            add(
                "disc on the path",
                lambda a, g, r=r, off=off: Scenario(
                    f"disc{r}-{off}@{g}",
                    80.0,
                    phys,
                    (RobotSpec(1, _turn(a, (0, 0)), _turn(a, (4, 0))),),
                    obstacles=(Obstacle(_turn(a, (2, off)), r),),
                ),
            )
    for h in (0.3, 0.6, 1.0, 1.5, 2.0):
        for off in (0.0, 0.3):
            add(
                "wall across the path",
                lambda a, g, h=h, off=off: Scenario(
                    f"wall{h}-{off}@{g}",
                    100.0,
                    phys,
                    (RobotSpec(1, _turn(a, (0, 0)), _turn(a, (4, 0))),),
                    walls=(Wall(_turn(a, (2, off - h)), _turn(a, (2, off + h))),),
                ),
            )
    for off in (0.3, 0.35, 0.4, 0.45):
        add(
            "goal near a wall beside",
            lambda a, g, off=off: Scenario(
                f"beside{off}@{g}",
                60.0,
                phys,
                (RobotSpec(1, _turn(a, (0, 0)), _turn(a, (4, 0))),),
                walls=(Wall(_turn(a, (-1, off)), _turn(a, (6, off))),),
            ),
        )
        add(
            "goal before a wall across",
            lambda a, g, off=off: Scenario(
                f"before{off}@{g}",
                60.0,
                phys,
                (RobotSpec(1, _turn(a, (0, 0)), _turn(a, (4, 0))),),
                walls=(Wall(_turn(a, (4 + off, -2)), _turn(a, (4 + off, 2))),),
            ),
        )
    for r in (0.15, 0.25, 0.4):
        for off in (0.0, 0.3):
            add(
                "head-on with a disc between",
                lambda a, g, r=r, off=off: Scenario(
                    f"headon{r}-{off}@{g}",
                    90.0,
                    phys,
                    (
                        RobotSpec(1, _turn(a, (0, 0)), _turn(a, (4.5, 0))),
                        RobotSpec(2, _turn(a, (4.5, 2 * off)), _turn(a, (0, 2 * off))),
                    ),
                    obstacles=(Obstacle(_turn(a, (2.25, off)), r),),
                ),
            )
    for width in (1.4, 2.0):
        add(
            "head-on in a corridor",
            lambda a, g, w=width: Scenario(
                f"corridor{w}@{g}",
                120.0,
                phys,
                (RobotSpec(1, _turn(a, (0, 0)), _turn(a, (5, 0))), RobotSpec(2, _turn(a, (5, 0)), _turn(a, (0, 0)))),
                walls=(
                    Wall(_turn(a, (-1, w / 2)), _turn(a, (6, w / 2))),
                    Wall(_turn(a, (-1, -w / 2)), _turn(a, (6, -w / 2))),
                ),
            ),
        )
    return fam


def crowds(tables, phys: PhysicalParams, seed: int, wall_follow: bool, equal: bool = False) -> np.ndarray:
    """[success, crowds with a robot contact, robot contact events, crowds with a static
    contact, static contact events, robots arrived, robots] for one seeded set of 256;
    ``equal``: every robot at body orientation 0 (the sampler gives half of them their own)."""
    cur = RESTART_VALIDATION
    episodes = restart_episodes(seed, 256, phys)
    if equal:
        episodes = [(st, gl, [0.0] * len(hd), walls, discs) for st, gl, hd, walls, discs in episodes]
    n = len(episodes)
    rng = np.random.default_rng(0)
    world = episode_world(episodes, cur, phys, rng)
    policy = BatchPolicy.deployed(tables, DeploymentRules(wall_follow=wall_follow))
    static = np.zeros(n, dtype=np.int64)
    per_world, _ = greedy_rollout(world, policy, np.full(n, int(cur.episode_cycles * 1.5)), rng, static=static)
    robot = per_world - static
    done = (world.reached | ~world.active).all(axis=1)
    return np.array(
        [
            done.sum(),
            (robot > 0).sum(),
            robot.sum(),
            (static > 0).sum(),
            static.sum(),
            (world.reached & world.active).sum(),
            world.active.sum(),
        ]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", default="tables/default.lcrt")
    ap.add_argument("--sets", type=int, default=len(CROWD_SEEDS), help="crowd sets of 256 (at most 5)")
    ap.add_argument("--random", type=int, default=300, help="random6 instances with obstacles")
    ap.add_argument(
        "--direct",
        action="store_true",
        help="also run random6 with obstacles through the runtime controller on the direct runner, "
        "as `locirl sim` runs a file (wall following on)",
    )
    args = ap.parse_args()
    phys = PhysicalParams()
    tables = load_tables(args.tables)
    print(f"# Walls and discs (tools/eval_walls.py), tables {args.tables}\n")
    print("Cell: success / contact events; greedy, batched, as deployed (stalled-robot rule, ranging, shield).\n")
    print("| family | n | wall following | without |")
    print("|---|---|---|---|")
    for name, scs in courses(phys).items():
        cells = []
        for follow in (True, False):
            out = run_batched(tables, scs, DeploymentRules(wall_follow=follow))
            cells.append(f"{sum(o.success for o in out)}/{len(out)} / {sum(o.collisions for o in out)}")
        print(f"| {name} | {len(scs)} | {cells[0]} | {cells[1]} |", flush=True)
    randoms = [random_obstacle_instance(s) for s in range(200_000, 200_000 + args.random)]
    print(f"\nrandom6 with two discs and a wall, {len(randoms)} instances (seeds 200000..):\n")
    print("| wall following | success | clean | collisions | instances with collisions |")
    print("|---|---|---|---|---|")
    for follow in (True, False):
        r = summarise(run_batched(tables, randoms, DeploymentRules(wall_follow=follow)))
        print(
            f"| {'on' if follow else 'off'} | {100 * r['success_rate']:.1f}% | {100 * r['clean_rate']:.1f}% "
            f"| {r['collisions']} | {r['instances_with_collisions']} |",
            flush=True,
        )
    if args.direct:
        ok = clean = events = hit = 0
        for sc in randoms:
            d = run_direct(sc, lambda spec: LayeredController(tables, seed=spec.id), "layered", record=False).summary
            ok += d["success"]
            clean += d["success"] and d["collisions"] == 0
            events += d["collisions"]
            hit += d["collisions"] > 0
        n = len(randoms)
        print(
            f"| on, direct runner (as `locirl sim`) | {100 * ok / n:.1f}% | {100 * clean / n:.1f}% | "
            f"{events} | {hit} |",
            flush=True,
        )
    seeds = CROWD_SEEDS[: max(1, min(args.sets, len(CROWD_SEEDS)))]
    q = tables.quantised()
    print(
        f"\nCrowds of 4-8 robots with walls and discs, {len(seeds)} sets of 256 (seeds {', '.join(map(str, seeds))});"
        " body orientations as sampled (half the robots their own) or all 0:\n"
    )
    print(
        "| orientations | wall following | success | robots arrived | crowds with a robot contact (events) "
        "| crowds with a static contact (events) |"
    )
    print("|---|---|---|---|---|---|")
    for equal in (False, True):
        total = {True: np.zeros(7, dtype=np.int64), False: np.zeros(7, dtype=np.int64)}
        for seed in seeds:
            for follow in (True, False):
                total[follow] += crowds(q, phys, seed, follow, equal)
        for follow in (True, False):
            t = total[follow]
            n = 256 * len(seeds)
            print(
                f"| {'all 0' if equal else 'sampled'} | {'on' if follow else 'off'} | {100 * t[0] / n:.1f}% "
                f"| {t[5]}/{t[6]} | {t[1]} ({t[2]}) | {t[3]} ({t[4]}) |",
                flush=True,
            )


if __name__ == "__main__":
    main()
