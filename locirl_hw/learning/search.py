"""Policy search over the visited rows: after training, a row's choice is changed where whole runs
say so.

The trainer's rule credits a behaviour with the distance change of a few cycles; it cannot see
that a choice sends a robot back and forth for a minute, or into a deadlock, many cycles later.
This search judges choices by whole runs instead.  It runs the tables (greedily, behind
each of the given rule settings) over a set of training scenarios, recording which rows each
run looked up
(:class:`sim_bus.rollout.RowsSeen`).  Then, for the rows that the failed runs looked up most,
it tries each row's next best behaviours (by the row's own learned scores) in its place.  Only
the runs that looked the row up can change, so only they are run again.  A change is kept when
the summed :func:`run_value` of those runs rises by at least ``min_gain`` and no fewer of them
are clean successes than before.

The scenarios are the caller's: keep them apart from every set the tables are judged on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from sim_bus.batch_eval import BatchOutcome, run_batched
from sim_bus.families import random_instance, random_obstacle_instance
from sim_bus.rollout import RowsSeen
from sim_bus.scenario import Scenario

from ..pipeline.config import DeploymentRules
from ..tables.scores import N_SITUATIONS, ScoreTables
from .config import CLEAN_VALUE, CONTACT_COST, TRAINING_SEED0, SearchConfig


def run_value(o: BatchOutcome, override_cost: float = 0.0, efficiency_weight: float = 0.0) -> float:
    """A run's worth to the search: ``CLEAN_VALUE`` for a clean success, one per robot that
    arrived, ``CONTACT_COST`` off per contact event, ``override_cost`` off per decision the
    rules changed, and ``efficiency_weight`` per robot times the run's efficiency (SPEC's: the
    mean over robots of straight-line time at full speed over arrival time, 0 for a robot that
    does not arrive)."""
    return (
        CLEAN_VALUE * o.clean
        + o.reached
        - CONTACT_COST * o.collisions
        - override_cost * o.overridden_decisions
        + efficiency_weight * o.robots * o.efficiency
    )


@dataclass
class SearchResult:
    """The searched tables and what the search did."""

    tables: ScoreTables
    #: (row, old behaviour, new behaviour, gain) of every change kept, in order
    changes: list[tuple[int, int, int, float]] = field(default_factory=list)
    tried: int = 0
    value_before: float = 0.0
    value_after: float = 0.0
    clean_before: int = 0
    clean_after: int = 0
    seconds: float = 0.0


def training_scenarios(seed0: int = TRAINING_SEED0, count: int = 300) -> list[list[Scenario]]:
    """The default training scenarios, as groups of one robot count: ``count`` random six-robot
    instances of the family's 5 m square, and ``count // 3`` each of 4 and of 8 robots in squares
    of the same density and of 6 robots with two discs and a wall (from seeds ``seed0`` and
    ``seed0`` + 10000, 20000, 30000)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    third = max(1, count // 3)
    groups = [[random_instance(seed0 + k) for k in range(count)]]
    for j, n in ((1, 4), (2, 8)):
        side = 5.0 * math.sqrt(n / 6.0)
        groups.append([random_instance(seed0 + 10_000 * j + k, n=n, side=side) for k in range(third)])
    groups.append([random_obstacle_instance(seed0 + 30_000 + k) for k in range(third)])
    return groups


def with_choice(tables: ScoreTables, row: int, behaviour: int) -> ScoreTables:
    """``tables`` (one byte per score) with ``behaviour`` the greedy choice of ``row``; the
    row's other scores keep their order below it."""
    scores = tables.scores.copy()
    scores[row] = np.minimum(scores[row], 254)
    scores[row, behaviour] = 255
    return tables.with_arrays(scores, tables.visited)


class _Runs:
    """The training runs' current outcomes and the rows each looked up: every group of scenarios
    behind every rule setting is a set of runs of its own."""

    def __init__(
        self,
        groups: list[list[Scenario]],
        rules: Sequence[DeploymentRules],
        override_cost: float = 0.0,
        efficiency_weight: float = 0.0,
    ) -> None:
        self.override_cost = override_cost
        self.efficiency_weight = efficiency_weight
        self.groups = [g for _ in rules for g in groups]
        self.rules = [r for r in rules for _ in groups]
        self.outcomes: list[list[BatchOutcome]] = [[] for _ in self.groups]
        self.rows: list[list[np.ndarray]] = [[] for _ in self.groups]  # per set, per run: rows looked up
        self.version: list[list[int]] = [[0] * len(g) for g in self.groups]  # per run: times it was rerun
        self.by_row: dict[int, set[tuple[int, int]]] = {}

    @property
    def n(self) -> int:
        return sum(len(g) for g in self.groups)

    def value_of(self, o: BatchOutcome) -> float:
        return run_value(o, self.override_cost, self.efficiency_weight)

    def value(self) -> float:
        return sum(self.value_of(o) for out in self.outcomes for o in out)

    def clean(self) -> int:
        return sum(o.clean for out in self.outcomes for o in out)

    def wanting(self) -> list[tuple[tuple[int, int], float]]:
        """The runs a change could mend, each with its weight: the failed ones (1), and when
        efficiency counts the clean ones too, by the efficiency they lack (1 - efficiency)."""
        out = []
        for g, outs in enumerate(self.outcomes):
            for w, o in enumerate(outs):
                if not o.clean:
                    out.append(((g, w), 1.0))
                elif self.efficiency_weight > 0 and o.efficiency < 1.0:
                    out.append(((g, w), 1.0 - o.efficiency))
        return out

    def run(self, tables: ScoreTables, runs: list[tuple[int, int]], record: bool):
        """Outcomes of ``runs`` ((group, index) pairs) under ``tables``; with ``record`` they
        replace the kept outcomes and rows."""
        result: dict[tuple[int, int], BatchOutcome] = {}
        for g in sorted({g for g, _ in runs}):
            idx = [w for gg, w in runs if gg == g]
            seen = RowsSeen(N_SITUATIONS) if record else None
            outs = run_batched(tables, [self.groups[g][w] for w in idx], self.rules[g], rows_seen=seen)
            for w, o in zip(idx, outs):
                result[(g, w)] = o
            if seen is not None:
                worlds, rows = seen.pairs()
                for k, w in enumerate(idx):
                    self._replace_rows(g, w, rows[worlds == k])
                    self.outcomes[g][w] = outs[k]
                    self.version[g][w] += 1
        return result

    def _replace_rows(self, g: int, w: int, rows: np.ndarray) -> None:
        for r in self.rows[g][w].tolist():
            self.by_row[r].discard((g, w))
        self.rows[g][w] = rows
        for r in rows.tolist():
            self.by_row.setdefault(r, set()).add((g, w))

    def start(self, tables: ScoreTables) -> None:
        for g, scens in enumerate(self.groups):
            self.outcomes[g] = [BatchOutcome(s.name, False, 0, len(s.robots), 0, 0.0) for s in scens]
            self.rows[g] = [np.zeros(0, np.int64) for _ in scens]
        self.run(tables, [(g, w) for g, scens in enumerate(self.groups) for w in range(len(scens))], True)


def candidate_rows(runs: _Runs, tables: ScoreTables, cfg: SearchConfig) -> list[int]:
    """Visited rows from ``cfg.first_row`` on, looked up by at most ``cfg.max_share`` of the
    runs: first those that many failed runs and few others looked up (by f^2 / n, f failed runs
    of n), where a change can mend much and costs little to judge.  When efficiency counts
    (``cfg.efficiency_weight``), f also counts the slow clean runs, each by the efficiency it
    lacks (:meth:`_Runs.wanting`)."""
    count: dict[int, float] = {}
    for (g, w), weight in runs.wanting():
        for r in runs.rows[g][w].tolist():
            count[r] = count.get(r, 0.0) + weight
    limit = cfg.max_share * runs.n
    rows = [
        r for r, c in count.items() if r >= cfg.first_row and tables.visited[r] and len(runs.by_row.get(r, ())) <= limit
    ]
    rows.sort(key=lambda r: (-(count[r] ** 2) / len(runs.by_row[r]), r))
    return rows[: cfg.rows]


def _best_choice(
    current: ScoreTables,
    row: int,
    old: int,
    affected: list[tuple[int, int]],
    runs: _Runs,
    cfg: SearchConfig,
    res: SearchResult,
) -> tuple[float, int] | None:
    """(gain, behaviour) of the best of ``row``'s next best behaviours after its choice ``old``
    that passes (module doc), judged on the ``affected`` runs; None if none does."""
    before = sum(runs.value_of(runs.outcomes[g][w]) for g, w in affected)
    clean = sum(runs.outcomes[g][w].clean for g, w in affected)
    order = [int(b) for b in np.argsort(-current.scores[row].astype(np.int64), kind="stable") if b != old]
    best: tuple[float, int] | None = None
    for b in order[: cfg.alternatives]:
        res.tried += 1
        outs = runs.run(with_choice(current, row, b), affected, record=False)
        gain = sum(runs.value_of(o) for o in outs.values()) - before
        kept = sum(o.clean for o in outs.values()) >= clean
        if kept and gain >= cfg.min_gain and (best is None or gain > best[0]):
            best = (gain, b)
    return best


def search_rows(
    tables: ScoreTables,
    groups: list[list[Scenario]],
    rules: DeploymentRules | Sequence[DeploymentRules] | None = None,
    cfg: SearchConfig | None = None,
    log: Callable[[str], None] | None = None,
) -> SearchResult:
    """Search the choices of ``tables`` on the training scenarios ``groups`` (each a list of
    scenarios of one robot count and one set of parameters) behind ``rules`` (one setting or
    several, each judged on every scenario; default: the tables alone); see the module doc."""
    cfg = cfg or SearchConfig()
    if rules is None:
        rules = DeploymentRules.tables_only()
    settings = [rules] if isinstance(rules, DeploymentRules) else list(rules)
    t0 = time.perf_counter()
    current = tables.quantised()
    runs = _Runs(groups, settings, cfg.override_cost, cfg.efficiency_weight)
    runs.start(current)
    res = SearchResult(current, value_before=runs.value(), clean_before=runs.clean())
    judged: dict[int, tuple] = {}  # row -> the runs (and their versions) it was last judged on
    for p in range(cfg.passes):
        changes = len(res.changes)
        for k, row in enumerate(candidate_rows(runs, current, cfg)):
            affected = sorted(runs.by_row.get(row, ()))
            state = tuple((g, w, runs.version[g][w]) for g, w in affected)
            if not affected or judged.get(row) == state:
                continue  # no run looks it up any more, or none changed since it was judged
            judged[row] = state
            old = int(np.argmax(current.scores[row]))
            better = _best_choice(current, row, old, affected, runs, cfg, res)
            if better is not None:
                gain, b = better
                current = with_choice(current, row, b)
                runs.run(current, affected, record=True)
                judged[row] = tuple((g, w, runs.version[g][w]) for g, w in affected)
                res.changes.append((row, old, b, gain))
                if log:
                    log(
                        f"row {row}: {old} -> {b}, gain {gain:g} on {len(affected)} runs "
                        f"(clean {runs.clean()} of {runs.n}; pass {p + 1}, candidate {k + 1})"
                    )
        if len(res.changes) == changes:
            break  # a pass that changed nothing: the next would judge the same
    res.tables = current
    res.value_after, res.clean_after = runs.value(), runs.clean()
    res.seconds = time.perf_counter() - t0
    return res
