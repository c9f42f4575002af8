"""Table files learned for a shorter ring range than the ring's, side by side with the shipped ones.

A table file learned for ``comm_range`` R runs on a ring that reaches farther with every robot
the ranging places beyond R hidden from the tables (the rules still see them;
``ScoreTables.learned_range``). Per table file and rule setting (the tables alone; the default
rules; ``common_heading`` without the sidestep, for a fleet of one body orientation) on the
held-out sets of ``eval_common_heading.py``: batched greedy runs. Each cell: success, instances
with a contact, override rate (of the decisions with a reception, the share the rules changed),
efficiency (SPEC's: the mean over robots of straight-line time at full speed over arrival time).

    .venv/bin/python tools/eval_learned_range.py tables/default.lcrt tables/standing_range.lcrt ...

Results: tools/results/eval_learned_range.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from eval_common_heading import add_set_options, cell, held_out_sets  # noqa: E402

from locirl_hw.pipeline import DeploymentRules  # noqa: E402
from locirl_hw.tables.format import load_tables  # noqa: E402

SETTINGS = {
    "tables alone": DeploymentRules.tables_only(),
    "default rules": DeploymentRules(),
    "common_heading, no sidestep": DeploymentRules(common_heading=True, sidestep=False),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    add_set_options(ap)
    ap.add_argument("--only", nargs="*", default=None, help="run only the sets whose names start so")
    args = ap.parse_args()
    sets = held_out_sets(args)
    if args.only:
        sets = {k: v for k, v in sets.items() if any(k.startswith(p) for p in args.only)}
    print("Each cell: success / instances with a contact / overrides / efficiency (batched, greedy).")
    print()
    print("| tables | learned range | set | " + " | ".join(SETTINGS) + " |")
    print("|---|---|---|" + "---|" * len(SETTINGS))
    t0 = time.perf_counter()
    for path in args.tables:
        tables = load_tables(path)
        for name, groups in sets.items():
            cells = [cell(tables, groups, rules, efficiency=True) for rules in SETTINGS.values()]
            print(f"| {path} | {tables.learned_range:g} m | {name} | " + " | ".join(cells) + " |", flush=True)
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
