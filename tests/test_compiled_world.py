"""The compiled world, decision inputs and layered pass give the numpy code's results bit for bit.

Bit for bit is the point (module doc of :mod:`sim_bus.world_kernels`): the shipped
tables were trained by the numpy code, and one last-bit difference changes a
training stream for good.  Each test fails on a one-ulp difference anywhere.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math

import numpy as np
import pytest

from locirl_hw import encoding as enc
from locirl_hw.learning.config import TrainConfig
from locirl_hw.learning.curriculum import CURRICULA, sample_episode, write_episode
from locirl_hw.learning.train import robot_distance_sum, train_layer
from locirl_hw.observation import sensor_objects_batch
from locirl_hw.params import PhysicalParams
from locirl_hw.tables.policy import BatchPolicy
from locirl_hw.tables.policy_kernels import sensor_objects_rows
from locirl_hw.tables.scores import N_SITUATIONS, ScoreTables
from sim_bus.world import ReferenceWorld, World
from sim_bus.world_kernels import matches_numpy
from sim_bus.world_kernels import robot_distance_sum as robot_distance_sum_compiled

P = PhysicalParams()
# the kernels reproduce numpy's FMA loops; on a CPU without them the trainer uses numpy only
# (test_trainer_falls_back_to_numpy_where_the_kernels_differ) and these comparisons cannot hold
pytestmark = pytest.mark.skipif(
    not matches_numpy(),
    reason="this CPU's numpy computes complex products "
    "without FMA: the compiled kernels differ and the trainer uses numpy",
)


def _same(a, b) -> bool:
    """Equal bit for bit (-0.0 and 0.0 differ, NaNs compare by payload), whatever the layout."""
    a, b = np.asarray(a), np.asarray(b)
    return (
        a.shape == b.shape
        and a.dtype == b.dtype
        and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()
    )


SENSE = ("kind", "sender", "sender_id", "code", "speed", "distance")
STEP = (
    "new_robot_contacts",
    "new_static_contacts",
    "collided",
    "in_contact",
    "reached_now",
    "min_robot_gap",
    "min_static_clearance",
)


def _curriculum_worlds(layer: int, n: int, seed: int, params: PhysicalParams = P):
    cur = CURRICULA[layer]
    out = []
    for cls in (ReferenceWorld, World):
        rng = np.random.default_rng(seed)
        w = cls(params, n, cur.n_robots, n_walls=cur.n_walls, n_obstacles=cur.n_obstacles, seed=seed)
        for k in range(n):
            write_episode(w, k, sample_episode(rng, cur, params.robot_radius), rng, layer == 0)
        w.reset_contacts(np.ones(n, dtype=bool))
        out.append(w)
    return out


def _crowded_worlds(n: int, robots: int, seed: int):
    """Dense scenes: robots packed in 2.4 m, walls and discs across them, some robots inactive,
    silent or already arrived, several headings (contacts and blocked moves every cycle)."""
    out = []
    for cls in (ReferenceWorld, World):
        rng = np.random.default_rng(seed)
        w = cls(P, n, robots, n_walls=2, n_obstacles=2, seed=seed)
        for k in range(n):
            pts: list[np.ndarray] = []
            while len(pts) < robots:
                q = rng.uniform(-1.2, 1.2, 2)
                if all(np.hypot(*(q - p)) > 2 * P.robot_radius + 0.01 for p in pts):
                    pts.append(q)
            w.pos[k] = pts
            w.goal[k] = rng.uniform(-1.2, 1.2, (robots, 2))
            w.motion_dir[k] = rng.integers(0, 8, robots)
            w.heading[k] = rng.choice([0.0, 0.4, math.pi / 2, rng.uniform(-3, 3)], robots)
            for m in range(2):
                a = rng.uniform(-1.5, 1.5, 2)
                w.walls[k, m] = (a, a + rng.uniform(-1.5, 1.5, 2))
                w.obstacle_center[k, m] = rng.uniform(-1.5, 1.5, 2)
                w.obstacle_radius[k, m] = rng.uniform(0.05, 0.3)
            w.wall_mask[k] = rng.random(2) < 0.8
            w.obstacle_mask[k] = rng.random(2) < 0.8
            w.active[k] = rng.random(robots) < 0.9
            w.transmitting[k] = rng.random(robots) < 0.9
            w.reached[k] = rng.random(robots) < 0.05
        out.append(w)
    return out


def _run_side_by_side(a: ReferenceWorld, b: World, cycles: int, seed: int, layer: int | None = None) -> tuple[int, int]:
    """Sense, evaluate and step both batches alike and compare everything; with ``layer``, new
    episodes of that curriculum are written into one or a few worlds now and then, as the
    trainer does (the compiled world updates its derived arrays world by world)."""
    rng = np.random.default_rng(seed)
    events = reflections = 0
    for t in range(cycles):
        if layer is not None and t % 5 == 4:
            for w in rng.choice(a.n_worlds, int(rng.choice([1, 3])), replace=False):
                ep = sample_episode(rng, CURRICULA[layer], P.robot_radius)
                for world in (a, b):
                    write_episode(world, int(w), ep, np.random.default_rng(t), layer == 0)
                    world.reset_contacts(np.arange(a.n_worlds) == w)
        sa, sb = a.sense(), b.sense()
        for f in SENSE:
            assert _same(getattr(sa, f), getattr(sb, f)), (t, f)
        for x, y in zip(a.distances(), b.distances()):
            assert _same(x, y), t
        beh = rng.integers(0, enc.N_BEHAVIOURS, (a.n_worlds, a.n_robots))
        beh[rng.random(beh.shape) < 0.4] = enc.behaviour_index(0, 3)
        ra, rb = a.step(beh), b.step(beh)
        for f in STEP:
            assert _same(getattr(ra, f), getattr(rb, f)), (t, f)
        for name in ("pos", "reached", "speed", "motion_dir"):
            assert _same(getattr(a, name), getattr(b, name)), (t, name)
        events += int(ra.collided.sum())
        reflections += int((sa.kind == 1).sum())
    return events, reflections


@pytest.mark.parametrize("layer", [0, 1, 2, 3])
def test_curriculum_batches_equal(layer):
    a, b = _curriculum_worlds(layer, 96, seed=layer + 11)
    events, reflections = _run_side_by_side(a, b, 60, seed=layer, layer=layer)
    if layer:
        assert events > 0 and reflections > 0  # the scenes did interact


@pytest.mark.parametrize("fast_path", [True, False])
def test_crowded_batches_equal(fast_path):
    a, b = _crowded_worlds(40, 6, seed=3)
    a.fast_path = b.fast_path = fast_path
    events, reflections = _run_side_by_side(a, b, 50, seed=5)
    assert events > 20 and reflections > 20


def test_ir_loss_draws_equal():
    lossy = dataclasses.replace(P, ir_loss=0.2)
    a, b = _curriculum_worlds(3, 80, seed=4, params=lossy)
    _run_side_by_side(a, b, 20, seed=1)
    assert a.rng.random() == b.rng.random()


def test_decision_inputs_and_robot_distance_sum_equal():
    a, b = _curriculum_worlds(3, 80, seed=8)
    rng = np.random.default_rng(0)
    for _ in range(15):
        s = b.sense()
        idx = np.nonzero(b.active & (rng.random(b.active.shape) < 0.7))
        objs = np.empty((idx[0].size, 8), dtype=np.int64)
        sensor_objects_rows(s.kind, s.code, s.speed, b.motion_dir, idx[0], idx[1], objs)
        assert _same(objs, sensor_objects_batch(s.kind, s.code, s.speed, b.motion_dir)[idx])
        then = b.pos.copy()
        b.step(rng.integers(0, 32, b.active.shape))
        out = np.empty(b.active.shape)
        robot_distance_sum_compiled(then, b.pos, b.active, P.comm_range, out)
        assert _same(out, robot_distance_sum(then, b.pos, b.active, P.comm_range))


def test_sense_and_distances_in_one_loop_equal_the_separate_calls():
    a, b = _curriculum_worlds(3, 80, seed=9)
    rng = np.random.default_rng(2)
    then = b.pos.copy()
    for _ in range(15):
        s, d_w, d_r, d_g, d_then = b.sense_and_distances(then)
        ref = a.sense()
        for f in SENSE:
            assert _same(getattr(s, f), getattr(ref, f)), f
        for x, y in zip((d_w, d_r, d_g), a.distances()):
            assert _same(x, y)
        assert _same(d_then, robot_distance_sum(then, a.pos, a.active, P.comm_range))
        assert b.sense_and_distances()[4] is None
        then = b.pos.copy()
        beh = rng.integers(0, 32, b.active.shape)
        a.step(beh)
        b.step(beh)


def test_cycle_inputs_equal_the_decision_inputs():
    from locirl_hw.learning.kernels import cycle_inputs_from
    from locirl_hw.learning.train import explore_sizes
    from locirl_hw.tables.policy_kernels import explore_counts
    from sim_bus.rollout import decision_inputs
    from sim_bus.world_kernels import atan2_matches_numpy

    _, b = _curriculum_worlds(3, 80, seed=10)
    rng = np.random.default_rng(4)
    n_all = b.n_worlds * b.n_robots
    empty = np.empty((0, 0, 2))
    for _ in range(10):
        b.reached[rng.random(b.reached.shape) < 0.1] = True
        s = b.sense()
        idx = np.nonzero(b.active & ~b.reached)
        # the goal bearings given, and (where a compiled atan2 is numpy's) taken in the kernel
        bearings = [(b.goal_atan(), empty, empty)]
        if atan2_matches_numpy():
            bearings.append((np.empty((0, 0)), b.pos, b.goal))
        for goal_atan, pos, goal in bearings:
            wi, ri, gs, own = (np.empty(n_all, np.int64) for _ in range(4))
            objs, counts = np.empty((n_all, 8), np.int64), np.empty(6, np.int64)
            n = cycle_inputs_from(
                b.active, b.reached, s.kind, s.code, s.speed, b.motion_dir, b.speed, goal_atan, pos, goal,
                b.heading, wi, ri, gs, own, objs, counts,
            )  # fmt: skip
            assert n == idx[0].size and _same(wi[:n], idx[0]) and _same(ri[:n], idx[1])
            for x, y in zip((gs[:n], own[:n], objs[:n]), decision_inputs(b, s, idx, compiled=False)):
                assert _same(x, y)
            for layer in range(4):
                assert explore_sizes(layer, counts) == explore_counts(objs[:n], layer)
        b.step(rng.integers(0, 32, b.active.shape))


def test_compiled_pass_equals_numpy_pass_with_the_same_draws():
    rng = np.random.default_rng(3)
    scores = (rng.random((N_SITUATIONS, 32)) * 100).astype(np.float32)
    scores[rng.random(scores.shape) < 0.3] = 0
    scores[rng.random(N_SITUATIONS) < 0.05] = 0  # all-zero rows: roulette stops
    visited = rng.random(N_SITUATIONS) < 0.7
    fields = ("behaviour", "b_goal", "goal_rows", "single_rows", "single_b", "group_rows", "group_b", "final_rows")
    for explore, usable, greedy, eps in itertools.product([None, 0, 1, 2, 3], [1, 2, 3, 4], [False, True], [0.0, 0.05]):
        n = int(rng.integers(1, 300))
        goal, speed = rng.integers(0, 8, n), rng.integers(0, 4, n)
        objs = rng.integers(-1, 33, (n, 8))
        objs[rng.random((n, 8)) < 0.6] = -1
        out = []
        for compiled in (False, True):
            policy = BatchPolicy(
                scores, visited, usable_layers=usable, explore_layer=explore, epsilon=eps, compiled=compiled
            )
            policy.explore_greedy = greedy
            draws = np.random.default_rng(7)
            fwd = policy.forward(goal, speed, objs, draws)
            out.append((fwd, draws.random()))
        (f0, r0), (f1, r1) = out
        for f in fields:
            assert _same(getattr(f0, f), getattr(f1, f)), (explore, usable, greedy, eps, f)
        assert r0 == r1, (explore, usable, greedy, eps)  # the same draws were made


def _digest(tables: ScoreTables) -> str:
    return hashlib.sha1(tables.scores.tobytes() + tables.visited.tobytes()).hexdigest()


@pytest.mark.parametrize("layer", [0, 1, 2, 3])
def test_training_runs_equal(layer):
    results = []
    for compiled in (False, True):
        tables = ScoreTables.fresh()
        cfg = TrainConfig(n_worlds=48, compiled=compiled)
        rng = np.random.default_rng(5)
        st = train_layer(tables, CURRICULA[layer], 12_000, cfg, rng)
        results.append((_digest(tables), st.steps, st.robot_cycles, st.collisions, st.reached, rng.random()))
    assert results[0] == results[1]
    assert results[0][3] > 0 or layer == 0  # the run had collisions to learn from (layer 1: none to have)


def test_shorter_decides_as_numpy_even_at_the_limit():
    from locirl_hw.learning.curriculum import _shorter

    rng = np.random.default_rng(1)
    for _ in range(3000):
        v = rng.normal(0, 1.5, 2)
        exact = float(np.linalg.norm(v))
        for limit in (
            exact,
            np.nextafter(exact, 0),
            np.nextafter(exact, 9),
            exact * 1.1,
            exact * 0.9,
            float(rng.uniform(0, 3)),
        ):
            assert _shorter(float(v[0]), float(v[1]), limit) == bool(np.linalg.norm(v) < limit)


def test_clear_of_static_decides_as_numpy():
    from locirl_hw.learning.curriculum import _clear_of_static, _static_floats

    def reference(p, walls, obstacles, margin):  # the numpy expressions the sampler used
        for a, b in walls:
            d = b - a
            t = min(1.0, max(0.0, float(np.dot(p - a, d) / np.dot(d, d))))
            if np.linalg.norm(p - a - t * d) < margin:
                return False
        for c, r in obstacles:
            if np.linalg.norm(p - c) < r + margin:
                return False
        return True

    rng = np.random.default_rng(2)
    clear = blocked = 0
    for _ in range(2000):
        walls = [(rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)) for _ in range(int(rng.integers(0, 3)))]
        obstacles = [(rng.uniform(-2, 2, 2), float(rng.uniform(0.1, 0.4))) for _ in range(int(rng.integers(0, 3)))]
        margin = 0.35
        p = rng.uniform(-2, 2, 2)
        if walls and rng.random() < 0.3:  # exactly at the margin from a wall's end
            a = walls[0][0]
            p = a + margin * np.array([1.0, 0.0])
        ref = reference(p, walls, obstacles, margin)
        wf, of = _static_floats(walls, obstacles)
        assert _clear_of_static((float(p[0]), float(p[1])), wf, of, margin) == ref
        clear += ref
        blocked += not ref
    assert clear > 100 and blocked > 100


def test_accumulated_ratios_equal():
    from locirl_hw.learning.kernels import accumulate_ratios

    rng = np.random.default_rng(4)
    scores = (rng.random((5000, 32)) * rng.choice([1.0, 1e3, 1e-3], (5000, 1))).astype(np.float32)
    scores[rng.random(scores.shape) < 0.4] = 0
    scores[:50] = 0  # all-zero rows
    avg = np.zeros((3000, 32), np.float32)
    ref = None
    for _ in range(3):
        rows = scores[1000:4000]
        tot = rows.sum(axis=1, keepdims=True)
        ratio = np.divide(rows, tot, out=np.zeros_like(rows), where=tot > 0)
        ref = ratio if ref is None else ref + ratio
        accumulate_ratios(scores, 1000, avg)
        scores[rng.integers(0, 5000, 500), rng.integers(0, 32, 500)] *= np.float32(1.7)
    assert _same(avg, ref)


def test_the_draws_the_sampler_makes_in_one_call_are_numpys():
    """The sampler batches uniform/normal/choice draws; numpy must make them from the same bits."""
    for seed in range(300):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        lo, hi = 0.8, 2.0
        first = [a.uniform(0, 2 * math.pi), a.uniform(lo, hi), a.uniform(lo, hi)]
        first += list(a.normal(0, 0.3, 2)) + [a.normal(0, 0.5)] + list(a.normal(0, 0.3, 2))
        first.append(a.choice([math.pi, math.pi, 0.3, 0.0]))
        u = b.random(3)
        z = b.standard_normal(5)
        second = [0.0 + (2 * math.pi - 0.0) * u[0], lo + (hi - lo) * u[1], lo + (hi - lo) * u[2]]
        second += [0.0 + 0.3 * z[0], 0.0 + 0.3 * z[1], 0.0 + 0.5 * z[2], 0.0 + 0.3 * z[3], 0.0 + 0.3 * z[4]]
        second.append([math.pi, math.pi, 0.3, 0.0][int(b.integers(0, 4))])
        assert first == second and a.random() == b.random()


def test_derived_arrays_and_edge_rays_follow_direct_writes_world_by_world():
    a, b = _crowded_worlds(30, 5, seed=9)
    rng = np.random.default_rng(3)
    for _ in range(40):
        for w in rng.choice(30, int(rng.choice([1, 2, 5])), replace=False):
            what = rng.integers(0, 6)
            for world in (a, b):  # the same write into both
                r = np.random.default_rng(int(w) * 100 + int(what))
                if what == 0:
                    world.active[w] = r.random(5) < 0.7
                elif what == 1:
                    world.wall_mask[w] = r.random(2) < 0.5
                elif what == 2:
                    world.walls[w, 0] = r.uniform(-2, 2, (2, 2))
                elif what == 3:
                    world.obstacle_mask[w] = r.random(2) < 0.5
                elif what == 4:
                    world.obstacle_radius[w] = r.uniform(0.05, 0.4, 2)
                else:
                    world.heading[w] = r.uniform(-3, 3, 5)
        if rng.random() < 0.5:  # a hint, sometimes wrong: the worlds written or others
            a.note_written(rng.choice(30, int(rng.integers(1, 4)), replace=False))
        da, db = a._derived(), b._derived()
        for name in ("pair_add", "pair_valid", "act", "rad2"):
            assert _same(da[name], db[name]), name
        for x, y in zip(da["walls"], db["walls"]):
            assert _same(x, y)
        for x, y in zip(da["statics"], db["statics"]):
            assert _same(x, y)
        assert _same(a._edges(), b._edges())


def test_curriculum_with_validations_equal():
    """Checkpoints and candidates validate greedy rollouts (the deployed rules: ranging,
    shield, wall following, parked robots) on both paths too."""
    from locirl_hw.learning.train import train

    out = []
    for compiled in (False, True):
        cfg = TrainConfig(
            steps_per_layer=(200, 1000, 1000, 1000),
            n_worlds=16,
            checkpoints=2,
            candidates=2,
            validation_episodes=4,
            compiled=compiled,
        )
        tables, stats = train(cfg)
        out.append((_digest(tables), [s.validation for s in stats]))
    assert out[0] == out[1]
    assert any(v for v in out[0][1])  # validations ran


def test_one_world_with_many_robots_equals():
    """A batch of one world sums along a contiguous axis in numpy (pairwise): handed to numpy."""
    a, b = _crowded_worlds(1, 10, seed=12)
    _run_side_by_side(a, b, 30, seed=2)
    a, b = _curriculum_worlds(3, 1, seed=5)
    _run_side_by_side(a, b, 30, seed=3)


def test_a_signed_zero_written_is_seen():
    a, b = _crowded_worlds(4, 3, seed=1)
    for world in (a, b):
        world.walls[2, 0, 0] = (0.0, 0.5)
        world._derived()
        world.walls[2, 0, 0] = (-0.0, 0.5)
    assert _same(a._derived()["walls"][0], b._derived()["walls"][0])


def test_trainer_falls_back_to_numpy_where_the_kernels_differ(monkeypatch):
    from locirl_hw.learning import train as learn

    monkeypatch.setattr(learn, "_kernels_match_numpy", lambda: False)
    assert not learn.compiled_here(TrainConfig()) and not learn.compiled_here(TrainConfig(compiled=False))
    monkeypatch.setattr(learn, "_kernels_match_numpy", lambda: True)
    assert learn.compiled_here(TrainConfig()) and not learn.compiled_here(TrainConfig(compiled=False))
    assert "compiled" not in TrainConfig().options()  # the speed, not the tables: not in the metadata


def test_a_held_contact_releases_as_numpy():
    """Two robots pushed into each other, then one backs off slowly: while their centres are within
    ``2r + contact_release`` the contact is held, beyond it released.  The compiled motion takes
    the end distance of a pair only where a held contact needs it: both must agree throughout."""
    worlds = []
    for cls in (ReferenceWorld, World):
        w = cls(P, 3, 2, seed=0)
        w.pos[:] = [[0.0, 0.0], [2 * P.robot_radius + 0.005, 0.0]]
        w.goal[:] = [[-5.0, 0.0], [5.0, 0.0]]
        w.motion_dir[:] = 0
        w.heading[:] = 0.0
        worlds.append(w)
    a, b = worlds

    def both(b0, b1):  # a behaviour's turn is relative to the robot's motion direction
        return np.array([[enc.behaviour_index(*b0), enc.behaviour_index(*b1)]] * 3)

    toward, push = both((0, 3), (4, 3)), both((0, 3), (0, 3))
    turn_back, back_off = both((4, 1), (0, 0)), both((0, 1), (0, 0))
    seen = []  # (gap at the cycle's end, contact held)
    for beh in [toward, push, turn_back, back_off, back_off, back_off]:
        ra, rb = a.step(beh), b.step(beh)
        for f in STEP:
            assert _same(getattr(ra, f), getattr(rb, f)), f
        assert _same(a.pos, b.pos)
        gap = float(np.hypot(*(b.pos[0, 1] - b.pos[0, 0]))) - 2 * P.robot_radius
        seen.append((gap, bool(rb.in_contact[0, 0])))
    assert seen[1][1]  # pushed into each other
    assert any(g > 0 and held for g, held in seen[2:])  # apart, the contact held (release band)
    assert not seen[-1][1]  # released
