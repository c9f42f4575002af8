"""Where the robots' time goes: progress lost per decision, by who chose and how near the nearest robot was.

Each decision of a robot short of its goal is one control cycle; at full speed straight at its
goal it makes a cycle's progress of ``max_speed * cycle``. The progress lost is 1 minus the
share of that it made. Summed over the decisions of random six-robot instances through the
runtime controller, it is split by who chose the behaviour (the tables, or a rule that changed
their choice), whether the ring received anything, and the true centre distance to the nearest
other robot (0.2 m bins). Efficiency (SPEC) is what this loss leaves.

    .venv/bin/python tools/time_lost.py tables/standing_range.lcrt [--rules alone|default|common]

Results: tools/results/time_lost.md.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from locirl_hw import encoding as enc  # noqa: E402
from locirl_hw.cli.common import controller_factory  # noqa: E402
from locirl_hw.observation import Reception  # noqa: E402
from locirl_hw.pipeline import DeploymentRules  # noqa: E402
from sim_bus.families import random_instance  # noqa: E402
from sim_bus.metrics import RunMetrics  # noqa: E402
from sim_bus.runner import world_from_scenario  # noqa: E402

RULES = {
    "default": DeploymentRules(),
    "alone": DeploymentRules.tables_only(),
    "common": DeploymentRules(common_heading=True, sidestep=False),
}
BIN = 0.2


def lost(tables: str, rules: DeploymentRules, seeds: range) -> tuple[collections.Counter, collections.Counter, float]:
    """(progress lost by key, decisions by key, mean efficiency) over the instances ``seeds``."""
    factory, name = controller_factory("layered", tables, greedy=True, seed=0, rules=rules)
    loss: collections.Counter = collections.Counter()
    count: collections.Counter = collections.Counter()
    effs = []
    for seed in seeds:
        sc = random_instance(seed)
        world = world_from_scenario(sc, seed=0)
        ctls = [factory(r) for r in sc.robots]
        for c in ctls:
            c.configure(sc.params)
            c.reset()
        metrics = RunMetrics(sc, name)
        n = len(sc.robots)
        behaviour = np.zeros((1, n), dtype=np.int64)
        goals = np.array([r.goal for r in sc.robots])
        step = sc.params.max_speed * sc.params.cycle
        for _ in range(int(math.ceil(sc.duration / sc.params.cycle - 1e-9))):
            sensing = world.sense()
            keys = {}
            for i, c in enumerate(ctls):
                if world.reached[0, i]:
                    behaviour[0, i] = enc.STOP
                    continue
                obs = world.observation(0, i, sensing)
                d = c.decide(obs)
                behaviour[0, i] = d.behaviour
                received = any(r.kind != Reception.NONE for r in obs.channels)
                metrics.count_decision(d.trace, received)
                near = min(math.dist(world.pos[0, i], world.pos[0, j]) for j in range(n) if j != i)
                who = "a rule" if d.trace.overridden else "the tables"
                keys[i] = (who, "received" if received else "nothing", min(int(near / BIN), 7) * BIN)
            before = world.pos[0, :n].copy()
            metrics.update(world, world.step(behaviour))
            for i, key in keys.items():
                to_goal = goals[i] - before[i]
                unit = to_goal / (np.linalg.norm(to_goal) + 1e-12)
                loss[key] += 1.0 - float((world.pos[0, i] - before[i]) @ unit) / step
                count[key] += 1
            if world.reached[0, :n].all():
                break
        effs.append(metrics.summary(0.0)["efficiency"])
    return loss, count, float(np.mean(effs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    ap.add_argument("--rules", choices=list(RULES), nargs="+", default=["default"])
    ap.add_argument("--seed0", type=int, default=5000, help="first random six-robot instance")
    ap.add_argument("--count", type=int, default=40)
    args = ap.parse_args()
    seeds = range(args.seed0, args.seed0 + args.count)
    print(f"random6 seeds {seeds.start}-{seeds.stop - 1}; shares of all progress lost, by who chose the behaviour,")
    print(f"what the ring received and the nearest robot's centre distance ({BIN:g} m bins, 1.4: farther)")
    for path in args.tables:
        for r in args.rules:
            loss, count, eff = lost(path, RULES[r], seeds)
            total = sum(loss.values())
            print(f"\n{path}, rules {r}: efficiency {eff:.3f}\n")
            print("| chosen by | ring | nearest robot m | decisions | progress lost per decision | share of all lost |")
            print("|---|---|---|---|---|---|")
            for key in sorted(loss, key=lambda k: -loss[k]):
                if loss[key] / total >= 0.01:
                    who, ring, near = key
                    print(
                        f"| {who} | {ring} | {near:.1f} | {count[key]} | {loss[key] / count[key]:.2f} | "
                        f"{loss[key] / total:.3f} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
