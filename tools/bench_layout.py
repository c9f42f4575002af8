"""One decision of the runtime controller with Table 1 tables beside standing-range tables.

The layout ``standing-range`` runs the ranging before the decision whenever a standing robot
is received (Table 1 puts that update off until the wheel command is out), so its
frame-to-command path is longer. Both controllers decide the same recorded random6 cycles
(each robot's observations in order, recorded with the Table 1 tables), tables alone and
deployed (every rule), interleaved in rounds so that drift hits both alike; the ratio is the
cost of the layout. Results: tools/results/bench_layout.txt.

    .venv/bin/python tools/bench_layout.py [--table1 PATH] [--standing-range PATH]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from bench_controller import recorded_cycles, time_sequences

from locirl_hw.controllers.layered import LayeredController
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.tables.format import load_tables

ROOT = Path(__file__).resolve().parent.parent


def _shown(path: str) -> str:
    """A table file's path as the results show it: relative to the repository when inside it."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else p.name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table1", default=str(ROOT / "tables" / "default.lcrt"))
    ap.add_argument("--standing-range", default=str(ROOT / "tables" / "standing_range.lcrt"))
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    files = {"table1": load_tables(args.table1), "standing-range": load_tables(args.standing_range)}
    seqs = recorded_cycles(files["table1"])
    n_cycles = sum(len(q) for q in seqs)
    variants = {
        "alone": DeploymentRules.tables_only(),
        "deployed": DeploymentRules(),
    }
    runs = {
        (layout, rules): LayeredController(tables, seed=0, rules=r)
        for layout, tables in files.items()
        for rules, r in variants.items()
    }
    samples: dict[tuple[str, str], list[float]] = {k: [] for k in runs}
    for _ in range(args.rounds):
        for key, ctl in runs.items():
            samples[key] += time_sequences(ctl, seqs, with_settle=False)
    lines = [
        f"decide() to the command (the put-off ranging update untimed) over {n_cycles} recorded random6 "
        f"cycles x {args.rounds} rounds, interleaved; {_shown(args.table1)} beside {_shown(args.standing_range)}",
        f"{'rules':<10} {'layout':<15} {'median us':>10} {'p99 us':>10} {'vs table1':>10}",
    ]
    for rules in variants:
        base = statistics.median(samples[("table1", rules)])
        for layout in files:
            s = sorted(samples[(layout, rules)])
            med = statistics.median(s)
            p99 = s[int(0.99 * (len(s) - 1))]
            lines.append(f"{rules:<10} {layout:<15} {med:>10.2f} {p99:>10.2f} {med / base:>9.2f}x")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
