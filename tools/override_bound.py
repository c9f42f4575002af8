"""How far can a score table agree with the deployed pipeline's choices?

The deployment rules change the tables' choice in about a fifth of the decisions with a
reception (``overrides`` in a run's summary).  A table can only learn what the rules do where
what they do is a function of what the table sees.  This runs the deployed pipeline (tables
behind every rule) on random instances, records every decision taken with a reception by a
robot that has not stalled (a stalled robot's draw is random by design), and asks, per key:

* ``layer-4 row``: the situation of Table 1's last layer (the three group outputs), i.e. the
  best a retrained layer 4 could do above the shipped layers 1-3;
* ``full observation``: goal sector, own speed and the 8 sensors' object codes, i.e. the
  best any table over Table 1's inputs could do, whatever its layout;

how often the behaviour sent to the wheels equals the key's most frequent one.  "In sample"
fits and scores on the same decisions (an upper bound, flattered by keys seen once);
"held out" fits the majority on the instances of the first half of the seeds and scores on
the second half, falling back to the tables' own choice for keys the first half never saw.

    .venv/bin/python tools/override_bound.py [--tables T] [--count 96] [--seed0 200000]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass, field

import numpy as np

from locirl_hw import encoding as enc
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.resources import default_tables
from locirl_hw.tables.format import load_tables
from locirl_hw.tables.policy import BatchPolicy, Forward
from locirl_hw.tables.scores import ScoreTables
from sim_bus.batch_eval import run_batched
from sim_bus.families import random_instance


@dataclass
class Recorder:
    """Per recorded decision: observation key, layer-4 row, the tables' choice, the final one."""

    keys: list[np.ndarray] = field(default_factory=list)
    rows: list[np.ndarray] = field(default_factory=list)
    tables: list[np.ndarray] = field(default_factory=list)
    final: list[np.ndarray] = field(default_factory=list)
    stalled: int = 0

    def add(self, goal: np.ndarray, speed: np.ndarray, objs: np.ndarray, stalled, fwd: Forward) -> None:
        received = (objs >= 0).any(axis=1)
        st = np.zeros(received.shape, dtype=bool) if stalled is None else np.asarray(stalled, dtype=bool)
        self.stalled += int((received & st).sum())
        take = received & ~st
        key = observation_keys(goal, speed, objs)
        assert fwd.tables is not None  # the rules are on: the forward pass keeps the tables' choice
        self.keys.append(key[take])
        self.rows.append(fwd.final_rows[take])
        self.tables.append(fwd.tables[take])
        self.final.append(fwd.behaviour[take])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return tuple(np.concatenate(x) for x in (self.keys, self.rows, self.tables, self.final))  # type: ignore[return-value]


class RecordingPolicy(BatchPolicy):
    """The batched policy as deployed, recording each decision for :class:`Recorder`."""

    recorder: Recorder

    def forward(self, goal_sector, speed, objs, rng, stalled=None, *args, **kwargs) -> Forward:  # type: ignore[override]
        fwd = super().forward(goal_sector, speed, objs, rng, stalled, *args, **kwargs)
        self.recorder.add(goal_sector, speed, objs, stalled, fwd)
        return fwd


def record(tables: ScoreTables, seeds: list[int], robots: tuple[int, ...]) -> tuple[Recorder, dict]:
    """Run random instances of each robot count behind every rule, recording the decisions."""
    rec = Recorder()
    policy = type("Recording", (RecordingPolicy,), {"recorder": rec})
    outcome = {"instances": 0, "success": 0, "collisions": 0}
    for n in robots:
        side = 5.0 * np.sqrt(n / 6.0)
        scenarios = [random_instance(s, n=n, side=side) for s in seeds]
        outs = run_batched(tables, scenarios, rules=DeploymentRules(), policy_type=policy)
        outcome["instances"] += len(outs)
        outcome["success"] += sum(o.success for o in outs)
        outcome["collisions"] += sum(o.collisions for o in outs)
    return rec, outcome


def observation_keys(goal: np.ndarray, speed: np.ndarray, objs: np.ndarray) -> np.ndarray:
    """One integer per robot for everything a table over Table 1's inputs sees."""
    key = goal.astype(np.int64) * enc.N_SPEEDS + speed
    for j in range(enc.N_DIRECTIONS):
        key = key * (enc.N_OBJECTS + 1) + (objs[:, j] + 1)
    return key


def label_counts(keys: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct keys (sorted) and, per key, how often each behaviour was its label (K, 32).
    A key's majority is ``counts.argmax(axis=1)`` (ties: the lowest behaviour)."""
    u, inv = np.unique(keys, return_inverse=True)
    c = np.zeros((u.size, enc.N_BEHAVIOURS), dtype=np.int64)
    np.add.at(c, (inv, labels), 1)
    return u, c


def in_sample(keys: np.ndarray, final: np.ndarray) -> tuple[float, int]:
    """Agreement of one majority choice per key with ``final``, fitted on the same decisions."""
    u, c = label_counts(keys, final)
    return float(c.max(axis=1).sum() / max(final.size, 1)), int(u.size)


def held_out(fit: tuple, test: tuple) -> tuple[float, float]:
    """Agreement on ``test`` (keys, tables' choice, final) of the majority per key of ``fit``
    (keys, final); unseen keys keep the tables' choice.  Returns (agreement, share seen)."""
    k_fit, b_fit = fit
    k_test, t_test, b_test = test
    u, c = label_counts(k_fit, b_fit)
    pos = np.minimum(np.searchsorted(u, k_test), u.size - 1)
    seen = u[pos] == k_test
    pred = np.where(seen, c.argmax(axis=1)[pos], t_test)
    return float((pred == b_test).mean()), float(seen.mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", default=str(default_tables()))
    ap.add_argument("--count", type=int, default=96, help="instances per robot count and half")
    ap.add_argument("--seed0", type=int, default=200_000, help="first seed (keep clear of the acceptance seeds 0-19)")
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 6, 8])
    args = ap.parse_args()
    tables = load_tables(args.tables)
    t0 = time.perf_counter()
    halves = []
    for h in range(2):
        seeds = list(range(args.seed0 + h * args.count, args.seed0 + (h + 1) * args.count))
        rec, outcome = record(tables, seeds, tuple(args.robots))
        halves.append((rec.arrays(), rec.stalled, outcome))
    (k0, r0, t0_, b0), (k1, r1, t1, b1) = halves[0][0], halves[1][0]
    keys, rows, tab, fin = (np.concatenate(x) for x in ((k0, k1), (r0, r1), (t0_, t1), (b0, b1)))
    n = fin.size
    stalled = halves[0][1] + halves[1][1]
    inst = sum(h[2]["instances"] for h in halves)
    succ = sum(h[2]["success"] for h in halves)
    print(f"tables {os.path.relpath(args.tables)}; random instances of {args.robots} robots, seeds {args.seed0}..")
    print(f"{args.seed0 + 2 * args.count - 1}, {inst} instances, success {succ / max(inst, 1):.3f}, collisions")
    print(f"{sum(h[2]['collisions'] for h in halves)}; {time.perf_counter() - t0:.0f} s\n")
    print(f"decisions with a reception: {n + stalled} ({stalled} by stalled robots, not counted below)\n")
    print("| choice per key | keys | in sample | held out | held-out keys seen |")
    print("|---|---|---|---|---|")
    print(f"| the tables' own choice (no fit) | - | {(tab == fin).mean():.3f} | {(t1 == b1).mean():.3f} | - |")
    for name, a, a0, a1 in (("layer-4 row", rows, r0, r1), ("full observation", keys, k0, k1)):
        ins, nk = in_sample(a, fin)
        ho, seen = held_out((a0, b0), (a1, t1, b1))
        print(f"| {name} | {nk} | {ins:.3f} | {ho:.3f} | {seen:.3f} |")


if __name__ == "__main__":
    main()
