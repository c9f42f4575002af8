"""Robots already arrived in the curriculum (``LayerCurriculum.parked``, ``TrainConfig.parked``)."""

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from locirl_hw.learning.config import TrainConfig
from locirl_hw.learning.curriculum import CURRICULA, sample_episode, write_episode
from locirl_hw.learning.train import train_layer
from locirl_hw.params import PhysicalParams
from locirl_hw.tables.scores import ScoreTables

P = PhysicalParams()

#: digests of 200 episodes per layer (seed 123) and of the stream after them, from the sampler
#: before the option existed: with it off the training stream is the shipped tables' one
UNPARKED = ("09654b3728c93314", "424a50c60a2f01d5", "3f5634d456c41e55", "c7acd2f2b95a732b")


def _digest(cur, seed: int = 123, n: int = 200) -> str:
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    for _ in range(n):
        starts, goals, headings, walls, obstacles, parked = sample_episode(rng, cur, P.robot_radius)
        assert parked == {}
        for p in starts + goals:
            h.update(np.asarray(p, dtype=np.float64).tobytes())
        h.update(np.asarray(headings, dtype=np.float64).tobytes())
        for a, b in walls:
            h.update(np.asarray(a).tobytes())
            h.update(np.asarray(b).tobytes())
        for c, r in obstacles:
            h.update(np.asarray(c).tobytes())
            h.update(np.float64(r).tobytes())
    h.update(rng.bit_generator.random_raw(4).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("layer", range(4))
def test_off_the_episodes_and_draws_are_those_before(layer):
    assert _digest(TrainConfig().curriculum(layer)) == UNPARKED[layer]
    assert TrainConfig().curriculum(layer) is CURRICULA[layer]


def test_the_option_reaches_layers_3_and_4_only():
    cfg = TrainConfig(parked=0.3)
    assert [cfg.curriculum(k).parked for k in range(4)] == [0.0, 0.0, 0.3, 0.3]
    assert cfg.options()["parked"] == 0.3 and TrainConfig().options()["parked"] == 0.0  # in the table file
    for k in (0, 1):  # below layer 3 nothing changes, draws included
        assert _digest(cfg.curriculum(k)) == UNPARKED[k]


def _off_path(p, s, g) -> float:
    """Distance of point ``p`` from segment s-g."""
    d = g - s
    t = min(1.0, max(0.0, float(np.dot(p - s, d) / np.dot(d, d))))
    return float(np.linalg.norm(p - s - t * d))


@pytest.mark.parametrize("layer", [2, 3])
def test_parked_robots_stand_at_their_goals_in_the_others_way(layer):
    cur = dataclasses.replace(CURRICULA[layer], parked=1.0)
    rng = np.random.default_rng(5)
    apart = 2 * P.robot_radius + 0.1
    with_parked = 0
    for _ in range(300):
        starts, goals, headings, walls, obstacles, parked = sample_episode(rng, cur, P.robot_radius)
        n = len(starts)
        assert len(goals) == len(headings) == n <= cur.n_robots
        assert len(parked) <= max(1, round(n / 3))
        with_parked += bool(parked)
        for i, bearing in parked.items():
            assert np.array_equal(starts[i], goals[i]) and -math.pi <= bearing <= math.pi
            moving = [j for j in range(n) if j not in parked]
            assert moving
            assert all(
                np.linalg.norm(starts[i] - p) >= apart for j in range(n) if j != i for p in (starts[j], goals[j])
            )
            in_way = [
                _off_path(goals[i], starts[j], goals[j]) <= 0.35 + 1e-9
                or 0.5 - 1e-9 <= np.linalg.norm(goals[i] - goals[j]) <= 1.2 + 1e-9
                for j in moving
            ]
            assert any(in_way)
        for j in range(n):
            if j not in parked:
                assert not np.array_equal(starts[j], goals[j])
    assert with_parked >= 290  # a place in the way is nearly always found


def test_the_share_of_episodes_with_parked_robots():
    cur = dataclasses.replace(CURRICULA[3], parked=0.3)
    rng = np.random.default_rng(11)
    share = np.mean([bool(sample_episode(rng, cur, P.robot_radius)[5]) for _ in range(1000)])
    assert 0.25 < share < 0.35


def test_written_parked_robots_are_arrived_robots():
    from sim_bus.world import World

    cur = dataclasses.replace(CURRICULA[3], parked=1.0)
    rng = np.random.default_rng(2)
    eps = [sample_episode(rng, cur, P.robot_radius) for _ in range(16)]
    world = World(P, len(eps), cur.n_robots, n_walls=cur.n_walls, n_obstacles=cur.n_obstacles, seed=0)
    for w, ep in enumerate(eps):
        write_episode(world, w, ep, rng, False)
    want = np.zeros_like(world.reached)
    for w, ep in enumerate(eps):
        for i, bearing in ep[5].items():
            want[w, i] = True
            assert world.motion_dir[w, i] == round((bearing - ep[2][i]) / (math.pi / 4)) % 8
    assert want.any()
    np.testing.assert_array_equal(world.reached, want)  # parked robots are arrived, the others not
    assert (world.speed[want] == 0).all() and world.active[want].all() and world.transmitting[want].all()
    np.testing.assert_array_equal(world.pos[want], world.goal[want])
    pos0 = world.pos.copy()
    seen = np.zeros_like(want)
    for _ in range(30):
        s = world.sense()
        for w, i, k in zip(*np.nonzero(s.sender >= 0)):
            j = s.sender[w, i, k]
            if want[w, j]:
                seen[w, j] = True
                assert s.speed[w, i, k] == 0  # reported standing
        world.step(np.full(world.reached.shape, 31))  # everyone tries to move at full speed
    np.testing.assert_array_equal(world.pos[want], pos0[want])  # they stand
    assert world.reached[want].all() and (world.speed[want] == 0).all()
    assert seen.any()  # and the others receive them


def test_training_with_parked_robots_runs():
    cfg = TrainConfig(n_worlds=16, parked=0.5, checkpoints=0, candidates=1)
    st = train_layer(ScoreTables.fresh(), cfg.curriculum(2), 10_000, cfg, np.random.default_rng(3))
    assert st.steps >= 10_000 and st.episodes > 0


def test_train_cli_checks_the_share(tmp_path):
    from locirl_hw.cli import main

    for bad in ("-0.1", "1.5", "nan"):
        assert main(["train", "--parked", bad, "--out", str(tmp_path / "t.lcrt")]) == 2
