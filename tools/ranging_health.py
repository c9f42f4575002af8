"""How often the ranging holds a confident track that is wrong.

Over batched random six-robot instances behind the deployment rules, every cycle and every
tracked pair (robot, sender): a track is *ranged* when its candidates' ranges from the robot
lie within ``RANGED_SPREAD`` of each other (the shield then trusts it), and *wrong* when every
candidate is more than ``--off`` from the sender's true place. The script inspects the tracks
through the rollout's own ``ring_view`` (wrapped, the results unchanged). Robots of heading 0.

    .venv/bin/python tools/ranging_health.py tables/default.lcrt [--count 40]

Results: tools/results/ranging_health.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sim_bus.rollout as rollout  # noqa: E402
from locirl_hw.controllers import ranging  # noqa: E402
from locirl_hw.pipeline import DeploymentRules  # noqa: E402
from locirl_hw.tables.format import load_tables  # noqa: E402
from sim_bus.batch_eval import run_batched  # noqa: E402
from sim_bus.families import random_instance  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables")
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--seed0", type=int, default=300_000)
    ap.add_argument("--off", type=float, default=0.10, help="m: a track this far from the truth is wrong")
    args = ap.parse_args()
    counts = {"ranged": 0, "wrong": 0}
    ring_view = rollout.ring_view

    def inspected(world, sensing, idx, state, *rest, **kw):
        view = ring_view(world, sensing, idx, state, *rest, **kw)
        n_rob = world.n_robots
        for n, row in enumerate(view.rows):
            w, i = divmod(int(row), n_rob)
            for j in np.flatnonzero(state.tracked[row] & state.valid[row].any(axis=1)):
                if j == i:
                    continue
                cand = state.cand[row, j][state.valid[row, j]]
                dist = np.hypot(*(cand - view.pos[n]).T)
                if dist.max() - dist.min() > ranging.RANGED_SPREAD:
                    continue
                truth = world.pos[w, j] - world.goal[w, i]  # the goal frame of a robot of heading 0
                counts["ranged"] += 1
                counts["wrong"] += bool(np.hypot(*(cand - truth).T).min() > args.off)
        return view

    rollout.ring_view = inspected
    scens = [random_instance(s) for s in range(args.seed0, args.seed0 + args.count)]
    out = run_batched(load_tables(args.tables), scens, DeploymentRules())
    print(
        f"{args.tables}, random6 seeds {args.seed0}-{args.seed0 + args.count - 1}, default rules: "
        f"{counts['ranged']} ranged track-cycles, {counts['wrong']} of them wrong by more than {args.off:g} m "
        f"({100 * counts['wrong'] / max(counts['ranged'], 1):.2f} %); success {np.mean([o.success for o in out]):.3f}"
    )


if __name__ == "__main__":
    main()
