"""Table files before and after the row search (``locirl tables search``), side by side on
scenarios the search never ran.

Per table file: random six-robot instances of the family (seeds ``--seed0`` ..; the default
300000 is kept for reports), and from ``--seed1`` on the search's kinds of training scenario
(:func:`locirl_hw.learning.search.training_scenarios`: 6 robots, 4 and 8 robots at the same
density, 6 robots with two discs and a wall), plus the circle swaps of 4, 8 and 16; each with
the tables alone and behind the default rules (with the override rate: of the decisions with
a reception, the share the rules changed).  One markdown table.

    .venv/bin/python tools/eval_row_search.py tables/standing_range.lcrt searched.lcrt [--count 500]

Results: tools/results/eval_row_search.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from locirl_hw.learning.search import training_scenarios  # noqa: E402
from locirl_hw.pipeline import DeploymentRules  # noqa: E402
from locirl_hw.tables.format import load_tables  # noqa: E402
from sim_bus.batch_eval import run_batched  # noqa: E402
from sim_bus.families import circle_swap, random_instance  # noqa: E402


def cell(tables, scenarios, rules) -> str:
    """'clean % (success %, contacts in k[, overrides %])' of one set under one rule setting."""
    ov = np.zeros(2, dtype=np.int64)
    outs = run_batched(tables, scenarios, rules, overrides=ov)
    n = len(outs)
    text = (
        f"{100 * sum(o.clean for o in outs) / n:.1f} % ({100 * sum(o.success for o in outs) / n:.1f} %, "
        f"{sum(o.collisions > 0 for o in outs)})"
    )
    if rules.shield:
        text += f", {100 * ov[1] / max(ov[0], 1):.1f} %"
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    ap.add_argument("--count", type=int, default=500, help="random six-robot instances of the family")
    ap.add_argument("--seed0", type=int, default=300_000)
    ap.add_argument("--seed1", type=int, default=600_000, help="first seed of the search's kinds of scenario")
    ap.add_argument("--kinds-count", type=int, default=300, help="count passed to training_scenarios")
    args = ap.parse_args()
    sets = {"random6 (family)": [random_instance(s) for s in range(args.seed0, args.seed0 + args.count)]}
    names = ("6 robots", "4 robots", "8 robots", "6 robots, discs and a wall")
    for j, (name, group) in enumerate(zip(names, training_scenarios(args.seed1, args.kinds_count))):
        sets[f"{name}, seeds from {args.seed1 + 10_000 * j}"] = group
    alone, ruled = DeploymentRules.tables_only(), DeploymentRules()
    print(
        f"random6 seeds {args.seed0}..{args.seed0 + args.count - 1}; the search's kinds from seed {args.seed1} "
        f"({args.kinds_count} of 6 robots, a third as many of each other kind). Each cell: clean successes "
        "(success, instances with a contact); behind the rules also the override rate."
    )
    print()
    print("| table | set | alone | behind the rules |")
    print("|---|---|---|---|")
    for path in args.tables:
        tables = load_tables(path, check=())
        for name, scens in sets.items():
            print(f"| {path} | {name} | {cell(tables, scens, alone)} | {cell(tables, scens, ruled)} |", flush=True)
        circles = []
        for rules in (alone, ruled):
            outs = [run_batched(tables, [circle_swap(n)], rules)[0] for n in (4, 8, 16)]
            circles.append(" / ".join(f"{'yes' if o.success else 'no'} ({o.collisions})" for o in outs))
        print(f"| {path} | circles 4 / 8 / 16 | {circles[0]} | {circles[1]} |", flush=True)


if __name__ == "__main__":
    main()
