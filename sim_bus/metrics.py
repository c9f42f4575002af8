"""The summary of one run, computed the same way for every runner.

The direct runner and the CAN (hardware-in-the-loop) runner both feed this
accumulator with the world's step results, so their numbers mean the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from locirl_hw.params import PhysicalParams

from .scenario import Scenario


def robot_efficiency(
    start: tuple[float, float], goal: tuple[float, float], arrival: float | None, params: PhysicalParams
) -> float:
    """SPEC's efficiency of one robot: the straight-line time at full speed over its arrival
    time (s; None: it never arrived, 0)."""
    if arrival is None or not arrival > 0:
        return 0.0
    # the robot has arrived once within goal_tolerance: the ideal path is that much shorter
    straight = max(math.dist(start, goal) - params.goal_tolerance, 0.0) / params.max_speed
    return min(1.0, straight / arrival)


@dataclass
class RunMetrics:
    """Accumulates collisions, separations and arrival times of one world of a batch."""

    scenario: Scenario
    controller: str
    world_index: int = 0
    collisions: int = 0
    robot_collisions: int = 0
    static_collisions: int = 0
    min_separation: float = math.inf
    min_clearance: float = math.inf
    reach_time: dict[int, float] = field(default_factory=dict)  # robot id -> s
    sim_time: float = 0.0
    cycles: int = 0
    #: decisions taken while the ring received something, and those in which the deployment
    #: rules sent another behaviour to the wheels than the tables chose
    received_decisions: int = 0
    overridden_decisions: int = 0

    def count_decision(self, trace: object, received: bool) -> None:
        """One decision's part of the override rate (a trace without the tables' choice, as the
        rule controller's, counts as not overridden)."""
        if received:
            self.received_decisions += 1
            self.overridden_decisions += bool(getattr(trace, "overridden", False))

    def update(self, world, result) -> None:
        """Fold one cycle's :class:`~sim_bus.world.StepResult` of ``world`` in."""
        w = self.world_index
        pairs = np.triu(result.new_robot_contacts[w], 1)
        n_pairs = int(pairs.sum())
        n_static = int(result.new_static_contacts[w].sum())
        self.robot_collisions += n_pairs
        self.static_collisions += n_static
        self.collisions += n_pairs + n_static
        self.min_separation = min(self.min_separation, float(result.min_robot_gap[w]))
        self.min_clearance = min(self.min_clearance, float(result.min_static_clearance[w]))
        self.sim_time = float(world.time[w])
        self.cycles += 1
        for i in np.flatnonzero(result.reached_now[w]):
            self.reach_time.setdefault(int(world.robot_id[w, i]), self.sim_time)

    @property
    def all_reached(self) -> bool:
        return len(self.reach_time) == len(self.scenario.robots)

    def summary(self, wall_time: float) -> dict:
        """The summary object of a run (``locirl sim --json``, ``summary.json``)."""
        sc = self.scenario
        eff = [robot_efficiency(r.start, r.goal, self.reach_time.get(r.id), sc.params) for r in sc.robots]
        times = list(self.reach_time.values())
        return {
            "scenario": sc.name,
            "controller": self.controller,
            "success": self.all_reached and max(times, default=0.0) <= sc.duration,
            "reached": len(self.reach_time),
            "robots": len(sc.robots),
            "collisions": self.collisions,
            "robot_collisions": self.robot_collisions,
            "static_collisions": self.static_collisions,
            "min_separation": _finite_or_none(self.min_separation),
            "min_clearance": _finite_or_none(self.min_clearance),
            "time_to_goal": (sum(times) / len(times)) if times else None,
            "efficiency": sum(eff) / len(eff),
            "sim_time": round(self.sim_time, 6),
            "wall_time": round(wall_time, 4),
            "overrides": (self.overridden_decisions / self.received_decisions) if self.received_decisions else 0.0,
            "received_decisions": self.received_decisions,
        }


def _finite_or_none(x: float) -> float | None:
    # JSON has no infinity: a run with one robot and no walls has no separation at all
    return None if not math.isfinite(x) else round(x, 4)
