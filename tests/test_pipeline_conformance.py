"""Conformance of the decision pipeline: every stage's one-robot form equals its batched form.

One parametrised test per stage of :data:`locirl_hw.pipeline.stages.STAGES`, on generated
cases (sparse and dense rings, reflections, moving and standing robots, stalled or not, any
wall-following state); and the tables' pass, whose one-robot form is the runtime controller
and whose batched forms are the numpy pass and the compiled kernel.  A new stage is covered
by adding it to the list.  (Without ranging history: the ranging's own forms are compared on
whole runs in ``test_ranging.py``.)  And whole runs: the batched rollout and the runtime
controller give the same runs in every table encoding (layout, goal hysteresis).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from locirl_hw import encoding as enc
from locirl_hw.controllers.layered import LayeredController
from locirl_hw.controllers.shield import OneRobotShield
from locirl_hw.controllers.wall_follow import FOLLOWING, Following, OneRobotFollower
from locirl_hw.observation import ChannelReport, Observation, Reception, sensor_objects
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.pipeline.stages import STAGES, Stage
from locirl_hw.pipeline.steps import BatchStep, OneRobotStep
from locirl_hw.resources import default_tables
from locirl_hw.tables.format import load_tables
from locirl_hw.tables.policy import BatchPolicy, Forward
from locirl_hw.tables.scores import ScoreTables

N_CASES = 1500
RULES = DeploymentRules()
REACH = 0.6


def _observation(rng: np.random.Generator, dense: bool) -> Observation:
    ch = []
    for _ in range(enc.N_DIRECTIONS):
        r = rng.random()
        if r < (0.2 if dense else 0.65):
            ch.append(ChannelReport())
        elif r < (0.5 if dense else 0.8):
            ch.append(ChannelReport(Reception.OBSTACLE, 1))
        else:
            ch.append(
                ChannelReport(
                    Reception.ROBOT, int(rng.integers(2, 9)), int(rng.integers(0, 8)), int(rng.integers(0, 4))
                )
            )
    return Observation(
        tuple(ch),
        int(rng.integers(0, 8)),
        int(rng.integers(0, 4)),
        float(rng.uniform(-math.pi, math.pi)),
        float(rng.choice([0.3, 0.55, 0.7, 2.0, 4.0])),
    )


class _Cases:
    """N generated decisions in progress, with everything a stage may read."""

    def __init__(self, seed: int, n: int = N_CASES) -> None:
        rng = np.random.default_rng(seed)
        self.obs = [_observation(rng, dense=k % 2 == 0) for k in range(n)]
        self.objs = np.array([sensor_objects(o) for o in self.obs])
        self.goal_sector = np.array([o.goal_sector for o in self.obs])
        self.speed = np.array([o.speed for o in self.obs])
        self.goal_distance = np.array([o.goal_distance for o in self.obs])
        self.behaviour = rng.integers(0, enc.N_BEHAVIOURS, n)
        self.stalled = rng.random(n) < 0.5
        # reachable wall-following states: a follower has a start distance and counts lost cycles
        following = rng.random(n) < 0.5
        side = rng.choice([-1, 1], n)
        self.follow = Following(
            np.where(following, FOLLOWING * side, rng.integers(-1, 2, n)),
            np.where(following, rng.uniform(0.3, 4.0, n), np.inf),
            rng.uniform(0.2, 4.5, n),
            rng.integers(0, 40, n),
            np.where(following, rng.integers(0, 10, n), 0),
        )
        # a stalled robot's further passes through the tables: the same scripted draws for both forms
        self.draws = rng.integers(0, enc.N_BEHAVIOURS, (n, 8))
        self.n = n

    def batch(self) -> BatchStep:
        used = np.zeros(self.n, dtype=np.int64)

        def redraw(sub: np.ndarray) -> Forward:
            b = self.draws[sub, used[sub]]
            used[sub] += 1
            return _forward(b)

        return BatchStep(
            RULES,
            self.goal_sector,
            self.speed,
            self.objs,
            self.objs,
            self.stalled,
            None,
            self.follow[np.arange(self.n)],
            self.goal_distance,
            REACH,
            None,
            _forward(self.behaviour.copy()),
            redraw,
        )

    def one(self, i: int) -> tuple[OneRobotStep, OneRobotFollower]:
        obs, objs = self.obs[i], self.objs[i].tolist()
        follower = OneRobotFollower()
        f = self.follow
        follower.state, follower.hit, follower.best = int(f.state[i]), float(f.hit[i]), float(f.best[i])
        follower.since, follower.lost = int(f.since[i]), int(f.lost[i])
        draws = iter(self.draws[i].tolist())
        nothing = (ChannelReport(),) * enc.N_DIRECTIONS  # no robot to count as parked (as batched parked=None)
        step = OneRobotStep(
            RULES,
            obs,
            objs,
            objs,
            nothing,
            None,
            OneRobotShield(objs, None) if any(o >= 0 for o in objs) else None,
            bool(self.stalled[i]),
            int(self.behaviour[i]),
            {},
            lambda: (next(draws), {}),
            follower,
            {},
            REACH,
        )
        return step, follower


def _forward(behaviour: np.ndarray) -> Forward:
    n = behaviour.shape[0]
    e1, e8, e3 = np.zeros(n, np.int64), np.zeros((n, 8), np.int64), np.zeros((n, 3), np.int64)
    return Forward(behaviour, e1, e1, e8, e8, e3, e3, e1)


@pytest.mark.parametrize("stage", STAGES, ids=lambda s: s.name)
@pytest.mark.parametrize("seed", [0, 1])
def test_a_stages_one_robot_form_equals_its_batched_form(stage: Stage, seed: int) -> None:
    cases = _Cases(seed)
    batch = cases.batch()
    stage.batch(batch)
    changed = 0
    for i in range(cases.n):
        one, follower = cases.one(i)
        stage.one(one)
        assert one.behaviour == int(batch.behaviour[i]), (stage.name, i, cases.obs[i])
        changed += one.behaviour != int(cases.behaviour[i])
        if batch.fwd.follow is not None:
            f = batch.fwd.follow
            assert (follower.state, follower.hit, follower.best, follower.since, follower.lost) == (
                int(f.state[i]),
                float(f.hit[i]),
                float(f.best[i]),
                int(f.since[i]),
                int(f.lost[i]),
            ), i
    assert changed > 0, f"the generated cases never make {stage.name} act"


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "compiled"])
def test_the_tables_pass_of_the_runtime_controller_equals_the_batched_passes(compiled: bool) -> None:
    rng = np.random.default_rng(3)
    t = ScoreTables.fresh()
    t.scores[:] = rng.random(t.scores.shape).astype(t.scores.dtype) * 100
    t.visited[:] = rng.random(t.visited.shape) < 0.7
    t = t.quantised()
    ctl = LayeredController(t, rules=DeploymentRules.tables_only())
    pol = BatchPolicy(t.scores.astype(np.float32), t.visited, compiled=compiled)
    cases = _Cases(4, 3000)
    fwd = pol.forward(cases.goal_sector, cases.speed, cases.objs, rng)
    for i, o in enumerate(cases.obs):
        d = ctl.decide(o)
        assert d.behaviour == fwd.behaviour[i], i
        assert (d.trace.goal, list(d.trace.groups)) == (fwd.b_goal[i], list(fwd.group_b[i])), i
        assert not d.trace.overridden


def test_every_rule_is_a_stage_and_the_order_is_fixed() -> None:
    assert [s.name for s in STAGES] == ["unstick", "wall_follow", "guard", "sidestep", "slow"]
    off = DeploymentRules.tables_only()
    assert not any(s.enabled(off) for s in STAGES)
    assert all(s.enabled(DeploymentRules()) for s in STAGES)


def test_the_trace_says_what_the_tables_chose_and_which_rules_changed_it() -> None:
    rng = np.random.default_rng(5)
    t = ScoreTables.fresh()
    t.scores[:] = rng.random(t.scores.shape).astype(t.scores.dtype) * 100
    t.visited[:] = True
    t = t.quantised()
    alone = LayeredController(t, rules=DeploymentRules.tables_only())
    ruled = LayeredController(t, rules=DeploymentRules(unstick_after=0, wall_follow=False, ranging=False))
    cases = _Cases(6, 2000)
    counts = {"shielded": 0, "sidestepped": 0}
    for o, objs in zip(cases.obs, cases.objs.tolist()):
        a, d = alone.decide(o), ruled.decide(o)
        assert d.trace.tables == a.behaviour and d.trace.final == d.behaviour
        shield = OneRobotShield(objs, None)
        guarded = shield.guard(a.behaviour, o.goal_sector)
        stepped = shield.sidestep(guarded)
        assert d.behaviour == shield.slow(stepped)
        assert d.trace.shielded == (d.behaviour != a.behaviour) == d.trace.overridden
        assert d.trace.sidestepped == (stepped != guarded)
        counts["shielded"] += d.trace.shielded
        counts["sidestepped"] += d.trace.sidestepped
    assert counts["shielded"] > 0 and counts["sidestepped"] > 0, counts


@pytest.mark.parametrize(
    ("layout", "hysteresis", "seed0", "learned_range"),
    [
        (enc.STANDING_RANGE, 0.0, 920, 0.0),
        (enc.TABLE1, 20.0, 940, 0.0),
        (enc.STANDING_RANGE, 20.0, 944, 0.0),
        (enc.TABLE1, 0.0, 960, 0.8),
        (enc.STANDING_RANGE, 20.0, 964, 0.8),
    ],
)
def test_the_batched_rollout_and_the_runtime_give_the_same_runs(layout, hysteresis, seed0, learned_range) -> None:
    from sim_bus.batch_eval import run_batched
    from sim_bus.families import random_instance
    from sim_bus.runner import run_direct

    shipped = load_tables(default_tables())
    tables = ScoreTables(shipped.scores, shipped.visited, layout, hysteresis, learned_range)
    scens = [random_instance(s) for s in range(seed0, seed0 + 5)]
    if learned_range:  # the tables are shown fewer robots than the ring receives
        full = ScoreTables(shipped.scores, shipped.visited, layout, hysteresis)
        seen = [sum(b.received_decisions for b in run_batched(t, scens)) for t in (tables, full)]
        assert seen[0] < seen[1], seen
    for rules in (DeploymentRules.tables_only(), DeploymentRules(unstick_after=0)):
        batched = run_batched(tables, scens, rules=rules)
        for s, b in zip(scens, batched):
            d = run_direct(
                s, lambda spec, rules=rules: LayeredController(tables, seed=0, rules=rules), "layered", record=False
            ).summary
            assert (b.success, b.reached, b.collisions) == (d["success"], d["reached"], d["collisions"]), s.name
            assert b.efficiency == pytest.approx(d["efficiency"], abs=1e-12), s.name
