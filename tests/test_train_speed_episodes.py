"""Episodes sampled and written for many worlds in one call are those of the per-world calls."""

from __future__ import annotations

import numpy as np
import pytest

from locirl_hw.learning import curriculum as C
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
    return World(P, 64, cur.n_robots, n_walls=cur.n_walls, n_obstacles=cur.n_obstacles, seed=0)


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
        n, nw, no = C._sample_pair_nb(b, P.robot_radius, s, g, wl, ob, rd)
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
