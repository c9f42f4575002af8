"""``locirl tables search``: a table file's row choices searched on whole runs, written as a new file."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .common import UsageError, needs


def add_parser(tsub: Any) -> None:
    from ..learning.config import TRAINING_SEED0, SearchConfig

    d = SearchConfig()
    ts = tsub.add_parser(
        "search",
        help="change row choices where whole runs on training scenarios say so (locirl_hw.learning.search)",
    )
    ts.add_argument("path", help="the table file searched")
    ts.add_argument("--out", required=True, help="where the searched tables are written")
    ts.add_argument(
        "--count",
        type=int,
        default=300,
        help="random six-robot training instances (and a third as many each of 4 and 8 robots and with obstacles)",
    )
    ts.add_argument(
        "--seed0",
        type=int,
        default=TRAINING_SEED0,
        help="first seed of the training instances (keep them apart from the seeds the tables are judged on)",
    )
    ts.add_argument("--rows", type=int, default=d.rows, help="candidate rows tried")
    ts.add_argument("--alternatives", type=int, default=d.alternatives, help="other behaviours tried per row")
    ts.add_argument(
        "--passes", type=int, default=d.passes, help="passes over the candidate rows (a pass that changes nothing ends)"
    )
    ts.add_argument("--min-gain", type=float, default=d.min_gain, help="run value a change must add to be kept")
    ts.add_argument(
        "--override-cost",
        type=float,
        default=d.override_cost,
        help="run value lost per decision the rules changed (with --judge rules or both)",
    )
    ts.add_argument(
        "--efficiency-weight",
        type=float,
        default=d.efficiency_weight,
        help="run value gained per robot times the run's efficiency: the search then also makes the robots "
        "brisker, and tries rows of slow clean runs too (0: efficiency not counted)",
    )
    ts.add_argument(
        "--max-share",
        type=float,
        default=d.max_share,
        help="rows looked up by more than this share of the runs are not tried (the cost of rerunning them)",
    )
    ts.add_argument(
        "--judge",
        choices=("alone", "rules", "both"),
        default="alone",
        help="judge the runs of the tables alone, behind the default rules, or both (each scenario run twice)",
    )
    ts.add_argument("--quiet", action="store_true", help="no line per change kept")
    ts.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    needs("sim", "tables search")
    from ..learning.config import SearchConfig
    from ..learning.search import search_rows, training_scenarios
    from ..pipeline import DeploymentRules
    from ..tables.format import TableFileError, TableMeta, load_tables, read_header, save_tables

    if args.count < 1 or args.alternatives < 1 or args.passes < 1 or args.rows < 0:
        raise UsageError("--count, --alternatives and --passes must be >= 1, --rows >= 0")
    if not 0.0 <= args.min_gain < float("inf"):
        raise UsageError(f"--min-gain must be a finite number >= 0, got {args.min_gain}")
    try:
        cfg = SearchConfig(
            rows=args.rows,
            alternatives=args.alternatives,
            min_gain=args.min_gain,
            passes=args.passes,
            override_cost=args.override_cost,
            efficiency_weight=args.efficiency_weight,
            max_share=args.max_share,
        )
    except ValueError as exc:
        raise UsageError(f"locirl tables search: {exc}") from None
    groups = training_scenarios(args.seed0, args.count)
    try:
        tables = load_tables(args.path, check=())
        header, _ = read_header(args.path)
    except TableFileError as exc:
        raise UsageError(str(exc)) from None
    settings = {"alone": [DeploymentRules.tables_only()], "rules": [DeploymentRules()]}
    settings["both"] = settings["alone"] + settings["rules"]
    rules = settings[args.judge]
    res = search_rows(tables, groups, rules, cfg, log=None if args.quiet else lambda s: print(s, flush=True))
    n = sum(len(g) for g in groups) * len(rules)
    trainer = dict(header.get("trainer", {}))
    # every search of the file's history, oldest first
    trainer["row_searches"] = [
        *trainer.get("row_searches", []),
        {
            "payload_sha256": header["sha256"],
            "seed0": args.seed0,
            "count": args.count,
            "rows": cfg.rows,
            "alternatives": cfg.alternatives,
            "passes": cfg.passes,
            "min_gain": cfg.min_gain,
            "override_cost": cfg.override_cost,
            "efficiency_weight": cfg.efficiency_weight,
            "max_share": cfg.max_share,
            "judge": args.judge,
            "changes": [list(c) for c in res.changes],
            "clean": [res.clean_before, res.clean_after, n],
        },
    ]
    out = save_tables(args.out, res.tables, TableMeta.derived(header, trainer))
    print(
        f"{len(res.changes)} rows changed of {res.tried} tries in {res.seconds:.0f} s; training runs clean "
        f"{res.clean_before} -> {res.clean_after} of {n}; wrote {out}",
        file=sys.stderr if args.quiet else sys.stdout,
    )
    return 0
