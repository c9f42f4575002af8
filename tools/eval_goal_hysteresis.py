"""Table files with several goal hysteresis values side by side, alone and behind the rules.

Every table's scores are run as they are with each ``--degrees`` value as its goal hysteresis
(:class:`locirl_hw.observation.HeldGoal`; 0 is the paper's sectors) on ``--count`` random
six-robot instances (seeds ``--seed0`` ..; keep them away from the acceptance seeds 0-19 and
the development seeds) and the circle swaps of 4, 8 and 16, through the batched evaluation:
with every deployment rule off (the tables alone) and behind the default rules (with the
override rate: of the decisions with a reception, the share the rules changed).

    .venv/bin/python tools/eval_goal_hysteresis.py tables/standing_range.lcrt [--degrees 0,10,20]

Results: tools/results/eval_goal_hysteresis.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from locirl_hw.pipeline import DeploymentRules  # noqa: E402
from locirl_hw.tables.format import load_tables  # noqa: E402
from locirl_hw.tables.scores import ScoreTables  # noqa: E402
from sim_bus.batch_eval import run_batched, summarise  # noqa: E402
from sim_bus.families import circle_swap, random_instance  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    ap.add_argument("--degrees", default="0,10,20", help="comma-separated goal hysteresis values")
    ap.add_argument("--count", type=int, default=500)
    ap.add_argument("--seed0", type=int, default=300_000)
    args = ap.parse_args()
    degrees = [float(d) for d in args.degrees.split(",")]
    randoms = [random_instance(s) for s in range(args.seed0, args.seed0 + args.count)]
    circles = [circle_swap(n) for n in (4, 8, 16)]
    print(
        f"random6 seeds {args.seed0}..{args.seed0 + args.count - 1} and the circle swaps of 4, 8, 16; "
        "success = every robot arrived, clean = success without contact"
    )
    print(
        "| table | goal hysteresis | alone: success | clean | instances with contacts | circles 4 / 8 / 16 "
        "| rules: success | clean | overrides |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for path in args.tables:
        t = load_tables(path, check=())
        for d in degrees:
            held = ScoreTables(t.scores, t.visited, t.layout, d)
            alone = DeploymentRules.tables_only()
            a = summarise(run_batched(held, randoms, alone))
            c = [run_batched(held, [s], alone)[0] for s in circles]
            circ = " / ".join(f"{'yes' if o.success else 'no'} ({o.collisions})" for o in c)
            ov = np.zeros(2, dtype=np.int64)
            r = summarise(run_batched(held, randoms, DeploymentRules(), overrides=ov))
            print(
                f"| {Path(path).name} | {d:g} | {100 * a['success_rate']:.1f}% | {100 * a['clean_rate']:.1f}% "
                f"| {a['instances_with_collisions']} | {circ} | {100 * r['success_rate']:.1f}% "
                f"| {100 * r['clean_rate']:.1f}% | {100 * ov[1] / max(int(ov[0]), 1):.1f}% |",
                flush=True,
            )


if __name__ == "__main__":
    main()
