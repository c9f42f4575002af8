"""Many scenarios of one shape at once: the layered tables over a batch of worlds.

``locirl eval`` runs every scenario through the runtime's controller, one robot
at a time, which is what a robot does but slow for the hundreds of instances a
researcher needs to tell two tables apart (20 random instances cannot separate
25 % from 35 %).  This runs the same composition vectorised
(:class:`locirl_hw.tables.policy.BatchPolicy`, greedy, with the runtime's
deployment rules) over one world per scenario; a test checks that it agrees
with ``locirl eval``'s path scenario by scenario when no robot stalls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from locirl_hw.pipeline.config import DeploymentRules
from locirl_hw.tables.policy import BatchPolicy
from locirl_hw.tables.scores import ScoreTables

from .metrics import robot_efficiency
from .rollout import RowsSeen, greedy_rollout
from .runner import load_scenario_into
from .scenario import Scenario
from .world import World


@dataclass(frozen=True)
class BatchOutcome:
    """One scenario's outcome: ``success`` (every robot reached its goal before
    ``duration``), contact events, least gap (m); ``clean`` is success without any contact;
    the decisions taken with a reception and those of them the rules changed; efficiency."""

    scenario: str
    success: bool
    reached: int
    robots: int
    collisions: int
    min_separation: float
    received_decisions: int = 0
    overridden_decisions: int = 0
    #: SPEC's efficiency (the mean over robots of straight-line time at full speed / arrival time)
    efficiency: float = 0.0

    @property
    def clean(self) -> bool:
        return self.success and self.collisions == 0


def run_batched(
    tables: ScoreTables,
    scenarios: list[Scenario],
    rules: DeploymentRules | None = None,
    seed: int = 0,
    overrides: np.ndarray | None = None,
    policy_type: type[BatchPolicy] = BatchPolicy,
    rows_seen: RowsSeen | None = None,
) -> list[BatchOutcome]:
    """Run every scenario (same robot count and physical parameters) to its end, greedily, behind
    the deployment rules ``rules`` (default: all on); ``overrides`` (2,), if given, accumulates the
    decisions with a reception and those of them the rules changed.  ``policy_type``: a subclass of
    the batched policy (research tools record or change its decisions through it); ``rows_seen``, if
    given, records the table rows each scenario's run looked up (world index = scenario index)."""
    if not scenarios:
        return []
    first = scenarios[0]
    n_rob = len(first.robots)
    if any(len(s.robots) != n_rob or s.params != first.params for s in scenarios):
        raise ValueError("run_batched needs scenarios with one robot count and one set of parameters")
    n = len(scenarios)
    world = World(
        first.params,
        n,
        n_rob,
        n_walls=max(len(s.walls) for s in scenarios),
        n_obstacles=max(len(s.obstacles) for s in scenarios),
        seed=seed,
    )
    for w, s in enumerate(scenarios):
        load_scenario_into(world, w, s)
    world.reset_contacts(np.ones(n, dtype=bool))
    policy = policy_type.deployed(tables, rules)
    # every world runs to its own scenario's duration (a finished world just stands)
    limit = np.array([int(math.ceil(s.duration / s.params.cycle - 1e-9)) for s in scenarios])
    per_world = np.zeros((n, 2), dtype=np.int64)
    arrival = np.full((n, n_rob), np.nan)
    collisions, gap = greedy_rollout(
        world, policy, limit, np.random.default_rng(seed), overrides=per_world, rows_seen=rows_seen, arrival=arrival
    )
    if overrides is not None:
        overrides += per_world.sum(axis=0)
    done = world.reached | ~world.active
    return [
        BatchOutcome(
            s.name,
            bool(done[w].all()),
            int((world.reached[w] & world.active[w]).sum()),
            len(s.robots),
            int(collisions[w]),
            float(gap[w]),
            int(per_world[w, 0]),
            int(per_world[w, 1]),
            float(
                np.mean(
                    [
                        robot_efficiency(r.start, r.goal, None if np.isnan(t) else float(t), s.params)
                        for r, t in zip(s.robots, arrival[w])
                    ]
                )
            ),
        )
        for w, s in enumerate(scenarios)
    ]


def summarise(outcomes: list[BatchOutcome]) -> dict:
    """Success rate (every robot arrived before the duration), share of clean successes, collision
    events and instances with any, mean efficiency."""
    n = max(len(outcomes), 1)
    return {
        "scenarios": len(outcomes),
        "success_rate": sum(o.success for o in outcomes) / n,
        "clean_rate": sum(o.clean for o in outcomes) / n,
        "collisions": sum(o.collisions for o in outcomes),
        "instances_with_collisions": sum(o.collisions > 0 for o in outcomes),
        "efficiency": sum(o.efficiency for o in outcomes) / n,
    }
