"""``locirl eval``: a controller over the paper scenarios and generated families."""

from __future__ import annotations

import argparse
import json
from typing import Any

from ..pipeline.config import DeploymentRules
from .common import UsageError, add_rule_flags, controller_factory, needs, rules_from_args


def add_parser(sub: Any) -> None:
    e = sub.add_parser("eval", help="evaluate a controller on the paper scenarios and generated families")
    e.add_argument("--controller", choices=("layered", "rules"), default="layered")
    e.add_argument("--tables")
    e.add_argument("--random", type=int, default=20, help="random 6-robot instances")
    e.add_argument("--random-seed0", type=int, default=0, help="first seed of the random instances")
    e.add_argument("--circles", type=int, nargs="*", default=[4, 8, 16], help="circle swap sizes")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--roulette", action="store_true", help="roulette selection instead of greedy")
    add_rule_flags(e)
    e.add_argument(
        "--ablation",
        action="store_true",
        help="per family side by side: the tables alone, layer 1 alone behind the rules, and the "
        "full default (what the learning contributes); rule switches set the two columns behind the rules",
    )
    e.add_argument("--json", action="store_true")
    e.add_argument("--verbose", action="store_true", help="print every run's summary")
    e.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    needs("sim", "eval")
    from sim_bus.evaluate import evaluate, format_ablation, format_table
    from sim_bus.families import families

    fams = families(random_count=args.random, circles=tuple(args.circles), random_seed0=args.random_seed0)
    if args.ablation:
        if args.controller != "layered":
            raise UsageError("--ablation compares the layered tables with and without their rules")
        if args.tables_only:
            raise UsageError("--ablation runs the tables alone itself: rule switches set its columns behind the rules")
        behind = rules_from_args(args)  # the columns behind the rules: the default ones, or as switched
        variants = {
            "tables alone": (DeploymentRules.tables_only(), 4),
            "layer 1 + rules": (behind, 1),
            "default" if behind == DeploymentRules() else "tables + these rules": (behind, 4),
        }
        results = {}
        for label, (rules, layers) in variants.items():
            factory, _ = controller_factory(
                "layered", args.tables, greedy=not args.roulette, seed=args.seed, rules=rules, layers=layers
            )
            results[label] = evaluate(factory, "layered", fams, seed=args.seed)
        print(format_ablation(results))
        if args.json:
            print(json.dumps({label: [fr.row for fr in frs] for label, frs in results.items()}))
        return 0
    factory, name = controller_factory(
        args.controller, args.tables, greedy=not args.roulette, seed=args.seed, rules=rules_from_args(args)
    )
    results_one = evaluate(factory, name, fams, seed=args.seed)
    print(format_table(results_one, name))
    if args.verbose:
        for fr in results_one:
            for r in fr.runs:
                print(json.dumps(r))
    if args.json:
        print(json.dumps([fr.row for fr in results_one]))
    return 0
