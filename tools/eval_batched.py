"""Table files side by side on hundreds of random instances (batched), plus the circle swaps.

The acceptance set of ``locirl eval`` has 20 random instances: too few to tell two
tables apart.  This runs every table on ``--count`` instances of the random family
(seeds ``--seed0`` ..; keep them away from the acceptance seeds 0-19) and on the
circle swaps, through :func:`sim_bus.batch_eval.run_batched` (greedy, the runtime's
stalled-robot rule unless ``--unstick-after 0``, the shield unless ``--no-shield``), and
prints one markdown row per table.

    .venv/bin/python tools/eval_batched.py tables/default.lcrt other.lcrt [--count 500] [--seed0 100000]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from locirl_hw.params import parse_overrides
from locirl_hw.pipeline import UNSTICK_AFTER, DeploymentRules
from locirl_hw.tables.format import load_tables
from sim_bus.batch_eval import run_batched, summarise
from sim_bus.families import circle_swap, random_instance


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    ap.add_argument("--count", type=int, default=500)
    ap.add_argument("--seed0", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0, help="controller seed (the stalled robots' draws)")
    ap.add_argument("--robots", type=int, default=6, help="robots per random instance (the family: 6)")
    ap.add_argument("--side", type=float, default=5.0, help="side of the random square, m (the family: 5)")
    ap.add_argument("--unstick-after", type=int, default=UNSTICK_AFTER)
    ap.add_argument("--no-shield", action="store_true", help="no shield (locirl_hw.controllers.shield)")
    ap.add_argument(
        "--no-sidestep",
        action="store_true",
        help="the shield without its sidestep away from a parallel robot right beside",
    )
    ap.add_argument(
        "--ir-loss",
        type=float,
        default=0.0,
        help="per-channel IR frame loss of the random instances (scenario [params] ir_loss)",
    )
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a physical parameter of the random instances (scenario [params]), e.g. comm_range=1.5",
    )
    ap.add_argument(
        "--random-headings",
        action="store_true",
        help="give every robot of the random instances a random body orientation (seeded)",
    )
    ap.add_argument(
        "--no-ranging", action="store_true", help="shield and restarts without ranging (locirl_hw.controllers.ranging)"
    )
    ap.add_argument(
        "--tables-only", action="store_true", help="every deployment rule off: the tables' choice goes to the wheels"
    )
    args = ap.parse_args()
    randoms = [random_instance(s, n=args.robots, side=args.side) for s in range(args.seed0, args.seed0 + args.count)]
    if args.random_headings:
        rng = np.random.default_rng(args.seed0)
        randoms = [
            dataclasses.replace(
                s, robots=tuple(dataclasses.replace(r, heading=float(rng.uniform(-math.pi, math.pi))) for r in s.robots)
            )
            for s in randoms
        ]
    overrides = {"ir_loss": args.ir_loss} if args.ir_loss else {}
    overrides.update(parse_overrides(args.param))
    if overrides:
        randoms = [dataclasses.replace(s, params=s.params.with_overrides(overrides)) for s in randoms]
    if args.tables_only:
        rules_text = "every deployment rule off (tables only)"
    else:
        rules_text = (
            f"unstick_after {args.unstick_after}, "
            f"shield {'off' if args.no_shield else 'on'}{' (no sidestep)' if args.no_sidestep else ''}, "
            f"ranging {'off' if args.no_ranging else 'on'}"
        )
    print(
        f"random: {args.robots} robots in {args.side:g} m x {args.side:g} m, "
        f"seeds {args.seed0}..{args.seed0 + args.count - 1}, "
        f"controller seed {args.seed}, {rules_text}, "
        f"ir_loss {args.ir_loss:g}{', random headings' if args.random_headings else ''}"
        f"{''.join(', ' + kv for kv in args.param)}; "
        "success = every robot arrived, clean = success without contact"
    )
    print(
        "| table | random success | clean | collisions | instances with collisions "
        "| circle4 | circle8 | circle16 | seconds |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    rules = (
        DeploymentRules.tables_only()
        if args.tables_only
        else DeploymentRules(
            unstick_after=args.unstick_after,
            shield=not args.no_shield,
            sidestep=not args.no_sidestep,
            ranging=not args.no_ranging,
        )
    )
    for path in args.tables:
        t0 = time.perf_counter()
        tables = load_tables(path, check=())  # any table on any instances: a comparison tool
        r = summarise(run_batched(tables, randoms, rules, seed=args.seed))
        circles = []
        for n in (4, 8, 16):
            o = run_batched(tables, [circle_swap(n)], rules, seed=args.seed)[0]
            circles.append(f"{'yes' if o.success else 'no'} / {o.collisions}")
        print(
            f"| {path} | {100 * r['success_rate']:.1f}% | {100 * r['clean_rate']:.1f}% | {r['collisions']} "
            f"| {r['instances_with_collisions']} | " + " | ".join(circles) + f" | {time.perf_counter() - t0:.0f} |"
        )


if __name__ == "__main__":
    main()
