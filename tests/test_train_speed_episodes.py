"""Episodes sampled and written for many worlds in one call are those of the per-world calls."""

from __future__ import annotations

import numpy as np
import pytest

from locirl_hw.learning import curriculum as C
from locirl_hw.learning import curriculum_kernels as K
from locirl_hw.params import PhysicalParams
from sim_bus.world import World

P = PhysicalParams()
STATE = (
    "time",
    "active",
    "reached",
    "speed",
    "motion_dir",
    "heading",
    "pos",
    "goal",
    "walls",
    "wall_mask",
    "obstacle_center",
    "obstacle_radius",
    "obstacle_mask",
)


def _world(cur: C.LayerCurriculum) -> World:
    w = World(P, 64, cur.n_robots, n_walls=cur.n_walls, n_obstacles=cur.n_obstacles, seed=0)
    w._derived()  # kept from now on
    return w


def _same_derived(world: World) -> None:
    """The derived arrays kept world by world are numpy's of the whole state, bit for bit."""
    kept = world._derived()
    full = world._derive(
        world._active,
        world._wall_mask,
        world._walls_z,
        world._obstacle_mask,
        world._obstacle_radius,
        world._obstacle_z,
    )
    for name in ("pair_add", "pair_valid", "act", "rad2", "walls", "statics"):
        x, y = kept[name], full[name]
        assert (x is None) == (y is None), name
        for u, v in zip(x, y) if isinstance(x, tuple) else [(x, y)]:
            assert np.asarray(u).tobytes() == np.asarray(v).tobytes(), name


@pytest.mark.parametrize("layer", [0, 1, 2, 3])
def test_batched_episodes_are_the_per_world_ones(layer):
    cur = C.CURRICULA[layer]
    one, many = _world(cur), _world(cur)
    a, b = np.random.default_rng(layer), np.random.default_rng(layer)
    pick = np.random.default_rng(99)
    objects = 0
    for _ in range(60):
        worlds = np.flatnonzero(pick.random(64) < 0.3)
        for w in worlds.tolist():
            C.write_episode(one, w, C.sample_episode(a, cur, P.robot_radius), a, cur.layer == 0)
        C.write_episodes(many, worlds, b, cur, P.robot_radius)
        for name in STATE:
            x, y = np.asarray(getattr(one, name)), np.asarray(getattr(many, name))
            assert x.tobytes() == y.tobytes(), name
        many.note_written(worlds)  # the derived arrays of those worlds, compiled (KeptState)
        _same_derived(many)
        objects += int(np.asarray(many.wall_mask).sum() + np.asarray(many.obstacle_mask).sum())
        assert a.bit_generator.random_raw() == b.bit_generator.random_raw()
    assert layer == 0 or objects > 100


def test_layer2_compiled_sampler_is_the_python_one():
    """Layer 2's compiled sampler (``_sample_pair_nb``) against ``_sample_episode_py``: every branch,
    the same episodes and the same stream."""
    cur = C.CURRICULA[1]
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    s, g, wl, ob, rd = np.empty((2, 2)), np.empty((2, 2)), np.empty((1, 2, 2)), np.empty((1, 2)), np.empty(1)
    kinds = [0, 0, 0]
    for _ in range(3000):
        starts, goals, headings, walls, obstacles, _ = C._sample_episode_py(a, cur, P.robot_radius)
        n, nw, no = K._sample_pair_nb(b, P.robot_radius, s, g, wl, ob, rd)
        assert n == len(starts) and nw == len(walls) and no == len(obstacles)
        assert np.asarray(starts).tobytes() == s[:n].tobytes()
        assert np.asarray(goals).tobytes() == g[:n].tobytes()
        assert np.asarray(walls).reshape(nw, 2, 2).tobytes() == wl[:nw].tobytes()
        assert np.asarray([c for c, _ in obstacles]).reshape(no, 2).tobytes() == ob[:no].tobytes()
        assert [r for _, r in obstacles] == rd[:no].tolist()
        kinds[0 if n == 2 else (1 if no else 2)] += 1
        # the headings, drawn after the placement as _sample_write_nb draws them
        assert headings == [0.0 if b.random() < 0.5 else float(b.uniform(-np.pi, np.pi)) for _ in range(n)]
    assert min(kinds) > 300
    assert a.bit_generator.random_raw(4).tolist() == b.bit_generator.random_raw(4).tolist()


def test_goal_bearings_taken_in_the_kernel_are_numpys():
    """``cycle_inputs_from`` with positions and goals gives the goal sectors of numpy's bearings."""
    from locirl_hw.learning.kernels import cycle_inputs_from
    from sim_bus.world_kernels import atan2_matches_numpy

    if not atan2_matches_numpy():
        pytest.skip("a compiled atan2 is not numpy's here: the trainer passes numpy's bearings")
    cur = C.CURRICULA[3]
    world = _world(cur)
    rng = np.random.default_rng(3)
    C.write_episodes(world, np.arange(64), rng, cur, P.robot_radius)
    world.pos = world.pos + rng.normal(0, 0.5, world.pos.shape)
    s = world.sense()
    out = []
    for own in (False, True):
        n = 64 * cur.n_robots
        bufs = [np.empty(n, np.int64) for _ in range(4)] + [np.empty((n, 8), np.int64), np.zeros(6, np.int64)]
        empty = np.empty((0, 0, 2))
        m = cycle_inputs_from(
            world.active, world.reached, s.kind, s.code, s.speed, world.motion_dir, world.speed,
            np.empty((0, 0)) if own else world.goal_atan(), world.pos if own else empty,
            world.goal if own else empty, world.heading, *bufs,
        )  # fmt: skip
        out.append([m] + [b[:m].tobytes() for b in bufs[:5]] + [bufs[5].tobytes()])
    assert out[0] == out[1]
