"""Search a table file's row choices on whole runs (:mod:`locirl_hw.learning.search`) and write
the result as a new table file.

The training scenarios are drawn from seeds of their own (``--seed0`` ..; the default 400000
keeps away from the acceptance seeds 0-19, the development seeds 5000-5059 and the evaluation
seeds 100000-100499, 200000-200499 and 300000-300499): random instances of 6 robots in the
family's 5 m square, of 4 and of 8 robots in squares of the same density, and of 6 robots
with two discs and a wall.  The search is recorded in the header's ``trainer`` section.

    .venv/bin/python tools/search_rows.py tables/standing_range.lcrt out.lcrt [--count 300] [--rows 200]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from locirl_hw.learning.search import SearchConfig, search_rows  # noqa: E402
from locirl_hw.pipeline import DeploymentRules  # noqa: E402
from locirl_hw.tables.format import TableFileError, TableMeta, load_tables, read_header, save_tables  # noqa: E402
from sim_bus.families import random_instance, random_obstacle_instance  # noqa: E402
from sim_bus.scenario import Scenario  # noqa: E402


def training_groups(seed0: int, count: int) -> list[list[Scenario]]:
    """``count`` random six-robot instances, and ``count // 3`` each of 4 and 8 robots (same
    density) and of 6 robots with obstacles, from seeds ``seed0`` + 0, 10000, 20000, 30000."""
    third = max(1, count // 3)
    groups = [[random_instance(seed0 + k) for k in range(count)]]
    for j, n in ((1, 4), (2, 8)):
        side = 5.0 * math.sqrt(n / 6.0)
        groups.append([random_instance(seed0 + 10_000 * j + k, n=n, side=side) for k in range(third)])
    groups.append([random_obstacle_instance(seed0 + 30_000 + k) for k in range(third)])
    return groups


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source")
    ap.add_argument("out")
    ap.add_argument("--seed0", type=int, default=400_000)
    ap.add_argument(
        "--count", type=int, default=300, help="random six-robot instances (a third as many of each other kind)"
    )
    ap.add_argument("--rows", type=int, default=SearchConfig.rows)
    ap.add_argument("--alternatives", type=int, default=SearchConfig.alternatives)
    ap.add_argument("--min-gain", type=float, default=SearchConfig.min_gain)
    ap.add_argument(
        "--behind-rules", action="store_true", help="judge runs behind the default rules (else the tables alone)"
    )
    args = ap.parse_args()
    try:
        tables = load_tables(args.source, check=())
        header, _ = read_header(args.source)
        cfg = SearchConfig(rows=args.rows, alternatives=args.alternatives, min_gain=args.min_gain)
    except (TableFileError, ValueError) as exc:
        ap.error(str(exc))
    groups = training_groups(args.seed0, args.count)
    rules = DeploymentRules() if args.behind_rules else DeploymentRules.tables_only()
    res = search_rows(tables, groups, rules, cfg, log=lambda s: print(s, flush=True))
    n = sum(len(g) for g in groups)
    print(
        f"{len(res.changes)} rows changed of {res.tried} tries in {res.seconds:.0f} s; training runs clean "
        f"{res.clean_before} -> {res.clean_after} of {n}, value {res.value_before:g} -> {res.value_after:g}"
    )
    trainer = dict(header.get("trainer", {}))
    trainer["row_search"] = {
        "payload_sha256": header["sha256"],
        "seed0": args.seed0,
        "count": args.count,
        "rows": cfg.rows,
        "alternatives": cfg.alternatives,
        "min_gain": cfg.min_gain,
        "behind_rules": args.behind_rules,
        "changes": [list(c) for c in res.changes],
        "clean": [res.clean_before, res.clean_after, n],
    }
    meta = TableMeta(header["physical"], header["learning"], header["seed"], header["steps_per_layer"], "", trainer)
    out = save_tables(args.out, res.tables, meta)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
