"""Distil the deployed pipeline (tables behind every rule) into the tables, DAgger style.

Each round runs random instances (4, 6, 8 and 10 robots, squares scaled to the robot count;
seeds from ``--seed0``, clear of the acceptance seeds) with the pipeline deciding; a robot
executes the pipeline's behaviour with probability ``beta`` (1, 0.5, then 0) and the tables'
own choice otherwise, so later rounds see the situations the distilled tables lead into.
Every decision with a reception is a label: the behaviour the pipeline sent to the wheels.
After each round every key with ``--min-count`` labels takes its most frequent label, and the
tables are evaluated on the development set (random6 seeds 5000.., circle4, circle8) alone
and behind the rules.  ``--key``:

* ``layer4``: the layer-4 row (Table 1's layout): the row's best score becomes the label;
* ``observation``: the full observation (goal sector, own speed, the 8 object codes), an
  exceptions list in front of the layered tables (not a layout a table file holds).

    .venv/bin/python tools/distill_pipeline.py --key observation [--rounds 4]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from override_bound import label_counts, observation_keys

from locirl_hw.pipeline import DeploymentRules
from locirl_hw.resources import default_tables
from locirl_hw.tables.format import load_tables
from locirl_hw.tables.policy import BatchPolicy, Forward
from locirl_hw.tables.scores import ScoreTables
from sim_bus.batch_eval import run_batched, summarise
from sim_bus.families import circle_swap, random_instance

BETAS = (1.0, 0.5, 0.0)


class Labels:
    """Labels (key, behaviour) and the fitted majority per key."""

    def __init__(self) -> None:
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []
        self.keys = np.zeros(0, dtype=np.int64)
        self.choice = np.zeros(0, dtype=np.int64)

    def fit(self, min_count: int) -> int:
        keys, counts = label_counts(
            np.concatenate([p[0] for p in self.pairs]), np.concatenate([p[1] for p in self.pairs])
        )
        keep = counts.sum(axis=1) >= min_count
        self.keys, self.choice = keys[keep], counts[keep].argmax(axis=1)
        return int(keep.sum())

    def lookup(self, key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(hit, choice) per key."""
        if not self.keys.size:
            return np.zeros(key.shape, dtype=bool), np.zeros(key.shape, dtype=np.int64)
        pos = np.minimum(np.searchsorted(self.keys, key), self.keys.size - 1)
        return self.keys[pos] == key, self.choice[pos]


class DistilledPolicy(BatchPolicy):
    """The batched policy with ``labels`` (observation keys) in front of the layered tables,
    and, while ``labelling``, recording labels and mixing in the tables' own choices."""

    labels: Labels
    use_exceptions: bool = False
    labelling: bool = False
    key: str = "observation"
    beta: float = 1.0
    mix_rng: np.random.Generator = np.random.default_rng(0)

    def _compose(self, goal_sector, speed, objs, rng, st) -> Forward:  # type: ignore[override]
        fwd = super()._compose(goal_sector, speed, objs, rng, st)
        if self.use_exceptions and st is None:
            hit, b = self.labels.lookup(observation_keys(goal_sector, speed, objs))
            hit &= (objs >= 0).any(axis=1)
            fwd.behaviour[hit] = b[hit]
        return fwd

    def forward(self, goal_sector, speed, objs, rng, stalled=None, *args, **kwargs) -> Forward:  # type: ignore[override]
        fwd = super().forward(goal_sector, speed, objs, rng, stalled, *args, **kwargs)
        if not self.labelling or fwd.tables is None:
            return fwd
        received = (objs >= 0).any(axis=1)
        st = np.zeros(received.shape, dtype=bool) if stalled is None else np.asarray(stalled, dtype=bool)
        if self.key == "observation":
            key = observation_keys(goal_sector, speed, objs)
        else:
            key = fwd.final_rows.copy()
            if st.any():  # a stalled robot's row as its greedy pass meets it (its draws change it)
                sub = np.flatnonzero(st)
                key[sub] = self._compose_numpy(goal_sector[sub], speed[sub], objs[sub], rng, None).final_rows
        take = received & (key >= 0)
        self.labels.pairs.append((key[take], fwd.behaviour[take]))
        own = ~st & (self.mix_rng.random(received.size) >= self.beta)
        fwd.behaviour = np.where(own, fwd.tables, fwd.behaviour)
        return fwd


def layer4_tables(base: ScoreTables, labels: Labels) -> ScoreTables:
    """``base`` with each labelled layer-4 row choosing its label (its other scores kept below)."""
    q, visited = base.scores.copy(), base.visited.copy()
    r = labels.keys
    q[r] = np.minimum(q[r], 254)
    q[r, labels.choice] = 255
    visited[r] = True
    return ScoreTables(q, visited)


def dev_eval(tables: ScoreTables, policy: type[BatchPolicy], dev: list[tuple[str, list]]) -> str:
    cells = []
    for _, scenarios in dev:
        for rules in (DeploymentRules.tables_only(), DeploymentRules()):
            o = np.zeros(2, dtype=np.int64)
            s = summarise(run_batched(tables, scenarios, rules=rules, overrides=o, policy_type=policy))
            cell = f"{100 * s['success_rate']:.1f} % / {s['collisions']}"
            cells.append(cell + (f" / {o[1] / max(o[0], 1):.3f}" if rules.any else ""))
    return " | ".join(cells)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--key", choices=("layer4", "observation"), default="observation")
    ap.add_argument("--tables", default=str(default_tables()))
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--count", type=int, default=96, help="instances per robot count and round")
    ap.add_argument("--seed0", type=int, default=400_000)
    ap.add_argument("--min-count", type=int, default=2)
    ap.add_argument("--dev", type=int, default=120, help="development instances (random6, seeds 5000..)")
    args = ap.parse_args()
    base = load_tables(args.tables).quantised()
    dev = [("random6", [random_instance(5000 + i) for i in range(args.dev)])]
    dev += [(f"circle{n}", [circle_swap(n)]) for n in (4, 8)]
    labels = Labels()
    policy = type("Distilled", (DistilledPolicy,), {"labels": labels, "key": args.key})
    head = " | ".join(f"{name} alone | {name} rules on" for name, _ in dev)
    print(f"key {args.key}, min count {args.min_count}, {args.count} instances per robot count and round;")
    print("cells: success / collisions (/ overrides behind the rules)\n")
    print(f"| round | beta | keys | {head} |")
    print("|---|---|---|" + "---|" * (2 * len(dev)))
    print(f"| shipped | - | - | {dev_eval(base, policy, dev)} |", flush=True)
    tables = base
    for k in range(args.rounds):
        t0 = time.perf_counter()
        policy.beta = BETAS[min(k, len(BETAS) - 1)]
        policy.mix_rng = np.random.default_rng([args.seed0, k])
        policy.labelling = True
        for n in (4, 6, 8, 10):
            side = 5.0 * np.sqrt(n / 6.0)
            seeds = range(args.seed0 + 1000 * k, args.seed0 + 1000 * k + args.count)
            run_batched(tables, [random_instance(s, n=n, side=side) for s in seeds], seed=k, policy_type=policy)
        policy.labelling = False
        n_keys = labels.fit(args.min_count)
        if args.key == "layer4":
            tables = layer4_tables(base, labels)
        else:
            policy.use_exceptions = True
        row = dev_eval(tables, policy, dev)
        print(f"| {k} | {policy.beta} | {n_keys} | {row} | ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
