"""One decision of the layered controller on the runtime's code path, beside the rule controller.

Prints the median and p99 of one ``decide()`` (13 look-ups and a selection) for
greedy and roulette selection, greedy for a stalled robot (every layer draws among
its row's best moving behaviours), and for the rules, measured side by side in one
run on the same random observations, and the memory the loaded tables take
(tracemalloc).  Results: tools/results/bench_controller.txt.

    .venv/bin/python tools/bench_controller.py [--tables PATH]
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
import tracemalloc
from pathlib import Path

import numpy as np

from locirl_hw.controllers.layered import LayeredController
from locirl_hw.controllers.rules import RuleController
from locirl_hw.observation import ChannelReport, Observation, Reception
from locirl_hw.tables.format import load_tables

ROOT = Path(__file__).resolve().parent.parent


def observations(n: int, seed: int = 0) -> list[Observation]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ch = []
        for _ in range(8):
            r = rng.random()
            if r < 0.7:
                ch.append(ChannelReport())
            elif r < 0.8:
                ch.append(ChannelReport(Reception.OBSTACLE, 1))
            else:
                ch.append(ChannelReport(Reception.ROBOT, int(rng.integers(2, 9)), int(rng.integers(0, 8)),
                                        int(rng.integers(0, 4))))
        out.append(Observation(tuple(ch), int(rng.integers(0, 8)), int(rng.integers(0, 4)),
                               float(rng.uniform(-math.pi, math.pi)), 2.0))
    return out


def time_decisions(ctl, obs: list[Observation], repeats: int = 3) -> list[float]:
    samples = []
    for _ in range(repeats):
        for o in obs:
            t0 = time.perf_counter_ns()
            ctl.decide(o)
            samples.append((time.perf_counter_ns() - t0) / 1000.0)
    return samples


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", default=str(ROOT / "tables" / "default.lcrt"))
    ap.add_argument("--n", type=int, default=5000)
    args = ap.parse_args()

    def resident(greedy: bool, unstick_after: int = 10) -> tuple[LayeredController, int]:
        """A controller built from the file, and the bytes it keeps once the file's tables are dropped."""
        tracemalloc.start()
        t = load_tables(args.tables)
        ctl = LayeredController(t, greedy=greedy, unstick_after=unstick_after)
        del t
        kept = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        return ctl, kept

    greedy, greedy_bytes = resident(True)
    roulette, roulette_bytes = resident(False)
    stalled, _ = resident(True, unstick_after=1)
    tables = load_tables(args.tables)

    obs = observations(args.n)
    standing = [Observation(o.channels, o.motion_dir, 0, o.goal_bearing, o.goal_distance) for o in obs]
    ctls = {"layered greedy": greedy, "layered roulette": roulette, "greedy, stalled": stalled,
            "rules": RuleController()}
    results = {}
    for name, ctl in ctls.items():  # interleave rounds so drift hits every controller alike
        results[name] = []
    for _ in range(3):
        for name, ctl in ctls.items():
            results[name] += time_decisions(ctl, standing if ctl is stalled else obs, repeats=1)
    lines = [f"decide() over {args.n} random observations x 3 rounds, interleaved; tables {args.tables}",
             f"{'controller':<18} {'median us':>10} {'p99 us':>10} {'vs rules':>9}"]
    rules_med = statistics.median(results["rules"])
    for name, s in results.items():
        s.sort()
        med = statistics.median(s)
        p99 = s[int(0.99 * (len(s) - 1))]
        lines.append(f"{name:<18} {med:>10.2f} {p99:>10.2f} {med / rules_med:>8.2f}x")
    lines.append(f"target: layered greedy median <= 20 us -> "
                 f"{'met' if statistics.median(results['layered greedy']) <= 20 else 'NOT met'}")
    lines.append(f"tables in memory (tracemalloc, what the controller keeps): roulette {roulette_bytes / 1e6:.3f} MB "
                 f"(a byte per score + a bit per situation), greedy {greedy_bytes / 1e6:.3f} MB "
                 f"(an argmax byte per situation + the 3 best moving behaviours and their scores); target <= 4.5 MB -> "
                 f"{'met' if max(roulette_bytes, greedy_bytes) <= 4.5e6 else 'NOT met'}")
    del tables
    text = "\n".join(lines)
    print(text)
    out = ROOT / "tools" / "results" / "bench_controller.txt"
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
