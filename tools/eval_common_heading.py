"""The shield with and without ``common_heading`` (moving robots judged by their tracks), side by
side on held-out sets.

Per table file and rule setting (the default rules; with ``common_heading``; with it and
without the sidestep, which a fleet of one heading does not need): random six-robot instances
of the family (seeds ``--seed0`` ..), the row search's kinds of scenario (6, 4 and 8 robots, 6
with discs and a wall, from ``--seed1``), circle swaps of 6-24 robots with circle16 turned by
ten angles, and random six-robot instances whose robots have other body orientations (one
common random orientation, or each its own, from ``--seed2``): ``common_heading`` holds only
for the first of these two. Batched greedy runs behind the rules. Each cell: success, instances
with a contact, override rate (of the decisions with a reception, the share the rules changed).

    .venv/bin/python tools/eval_common_heading.py tables/default.lcrt [tables/standing_range.lcrt]

Results: tools/results/eval_common_heading.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from eval_circles import TURNS, turned  # noqa: E402

from locirl_hw.learning.search import training_scenarios  # noqa: E402
from locirl_hw.pipeline import DeploymentRules  # noqa: E402
from locirl_hw.tables.format import load_tables  # noqa: E402
from sim_bus.batch_eval import run_batched  # noqa: E402
from sim_bus.families import circle_swap, random_instance  # noqa: E402
from sim_bus.scenario import Scenario  # noqa: E402

SETTINGS = {
    "default rules": DeploymentRules(),
    "common_heading": DeploymentRules(common_heading=True),
    "common_heading, no sidestep": DeploymentRules(common_heading=True, sidestep=False),
}


def oriented(seed0: int, count: int, each: bool) -> list[Scenario]:
    """Random six-robot instances with random body orientations: one for all, or each its own."""
    rng = np.random.default_rng(seed0)
    out = []
    for s in range(seed0, seed0 + count):
        base = random_instance(s)
        common = float(rng.uniform(-np.pi, np.pi))
        robots = tuple(
            dataclasses.replace(r, heading=float(rng.uniform(-np.pi, np.pi)) if each else common) for r in base.robots
        )
        out.append(dataclasses.replace(base, name=f"{base.name}-{'each' if each else 'common'}", robots=robots))
    return out


def cell(tables, groups: list[list[Scenario]], rules: DeploymentRules, efficiency: bool = False) -> str:
    """'success % / instances with a contact / overrides %' over ``groups`` (one robot count
    each), and ' / ' the mean efficiency if ``efficiency``."""
    outs = [o for g in groups for o in run_batched(tables, g, rules)]
    n = len(outs)
    received = sum(o.received_decisions for o in outs)
    overridden = sum(o.overridden_decisions for o in outs)
    text = (
        f"{100 * sum(o.success for o in outs) / n:.1f} % / {sum(o.collisions > 0 for o in outs)} / "
        f"{100 * overridden / max(received, 1):.1f} %"
    )
    return text + (f" / {np.mean([o.efficiency for o in outs]):.3f}" if efficiency else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    add_set_options(ap)
    args = ap.parse_args()
    sets = held_out_sets(args)
    print("Each cell: success / instances with a contact / overrides (batched, greedy, behind the rules).")
    print()
    print("| tables | set | " + " | ".join(SETTINGS) + " |")
    print("|---|---|" + "---|" * len(SETTINGS))
    for path in args.tables:
        tables = load_tables(path)
        for name, groups in sets.items():
            cells = [cell(tables, groups, rules) for rules in SETTINGS.values()]
            print(f"| {path} | {name} | " + " | ".join(cells) + " |", flush=True)


def add_set_options(ap: argparse.ArgumentParser) -> None:
    """The options of :func:`held_out_sets`."""
    ap.add_argument("--count", type=int, default=500, help="random six-robot instances of the family")
    ap.add_argument("--seed0", type=int, default=300_000)
    ap.add_argument("--seed1", type=int, default=600_000, help="first seed of the search's kinds of scenario")
    ap.add_argument("--seed2", type=int, default=700_000, help="first seed of the instances with orientations")
    ap.add_argument("--oriented", type=int, default=200, help="instances of each orientation setting")


def held_out_sets(args: argparse.Namespace) -> dict[str, list[list[Scenario]]]:
    """The sets, by name, each as groups of one robot count (see the module's docstring)."""
    kinds = training_scenarios(args.seed1, 300)
    return {
        f"random6, seeds {args.seed0}-{args.seed0 + args.count - 1}": [
            [random_instance(s) for s in range(args.seed0, args.seed0 + args.count)]
        ],
        f"6 / 4 / 8 robots, seeds from {args.seed1}": kinds[:3],
        f"6 robots, discs and a wall, seeds from {args.seed1 + 30_000}": kinds[3:],
        "circle swaps of 6-24, circle16 turned by 0-40 deg": [[circle_swap(n)] for n in range(6, 26, 2)]
        + [[turned(circle_swap(16), t)] for t in TURNS],
        f"random6, one common orientation, seeds from {args.seed2}": [oriented(args.seed2, args.oriented, False)],
        f"random6, each its own orientation, seeds from {args.seed2}": [oriented(args.seed2, args.oriented, True)],
    }


if __name__ == "__main__":
    main()
