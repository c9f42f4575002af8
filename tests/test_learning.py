"""The learning rule and the curriculum trainer: determinism, the update, collision disabling."""

import subprocess
import sys

import numpy as np
import pytest

from locirl_hw import encoding as enc
from locirl_hw.learning.curriculum import CURRICULA
from locirl_hw.learning.fig10 import learn_fig10, write_fig10
from locirl_hw.learning.train import TrainConfig, distance_caps, robot_distance_sum, train, train_layer
from locirl_hw.params import PhysicalParams
from locirl_hw.tables.scores import LAYERS, ScoreTables, goal_row, initial_scores

SMALL = (300, 600, 600, 600)


def small_cfg(**kw):
    kw.setdefault("checkpoints", 0)
    kw.setdefault("candidates", 1)
    return TrainConfig(steps_per_layer=SMALL, n_worlds=16, **kw)


def test_same_seed_same_tables_other_seed_differs():
    a, sa = train(small_cfg(seed=3))
    b, sb = train(small_cfg(seed=3))
    c, _ = train(small_cfg(seed=4))
    assert np.array_equal(a.scores, b.scores) and np.array_equal(a.visited, b.visited)
    assert [s.as_dict()["steps"] for s in sa] == [s.as_dict()["steps"] for s in sb]
    assert not np.array_equal(a.scores, c.scores)


def test_each_layer_learns_only_its_own_rows():
    tables = ScoreTables.fresh()
    rng = np.random.default_rng(0)
    before = tables.scores.copy()
    train_layer(tables, CURRICULA[0], 500, small_cfg(), rng)
    changed = np.flatnonzero((tables.scores != before).any(axis=1))
    _, first, n = LAYERS[0]
    assert changed.size > 0 and changed.min() >= first and changed.max() < first + n
    assert (tables.scores >= 0).all()


def test_layer1_learns_to_head_for_the_goal():
    tables, _ = train(
        TrainConfig(steps_per_layer=(20000, 1, 1, 1), n_worlds=64, layers=(0,), checkpoints=0, average=0.0)
    )
    # goal straight ahead in the motion frame, moving at full speed: go straight on at full speed
    row = tables.scores[goal_row(0, 3)]
    assert int(np.argmax(row)) == enc.behaviour_index(0, 3)
    # goal to the left (sector 2): turn there, at speed
    assert enc.behaviour_offset(int(np.argmax(tables.scores[goal_row(2, 3)]))) in (1, 2, 3)


def test_collisions_disable_behaviours():
    # two robots placed nose to nose and told to drive into each other keep colliding:
    # whatever they did in the window before must have lost its score
    tables = ScoreTables.fresh()
    cfg = small_cfg(epsilon=0.0)
    rng = np.random.default_rng(1)
    st = train_layer(tables, CURRICULA[1], 3000, cfg, rng)
    assert st.collisions > 0
    _, first, n = LAYERS[1]
    single = tables.scores[first : first + n]
    assert (single == 0).any(), "a collision must zero a score"
    assert (single >= 0).all()


def test_checkpoints_keep_the_best_validated_scores():
    tables = ScoreTables.fresh()
    cfg = TrainConfig(steps_per_layer=SMALL, n_worlds=16, checkpoints=3, validation_episodes=8)
    st = train_layer(tables, CURRICULA[1], 1500, cfg, np.random.default_rng(0))
    assert len(st.validation) >= 3
    best = max(v["score"] for v in st.validation)
    assert st.kept_step in [v["step"] for v in st.validation if v["score"] == best]


def test_candidates_keep_the_best_on_held_out_episodes():
    cfg = TrainConfig(steps_per_layer=(300, 400, 1, 1), n_worlds=16, layers=(0, 1), candidates=2, validation_episodes=6)
    _, stats = train(cfg)
    cands = [v for v in stats[1].validation if "candidate" in v]
    assert len(cands) == 2
    assert stats[1].kept_candidate == max(cands, key=lambda v: v["score"])["candidate"]


def test_robot_distance_sum_counts_range_and_activity():
    p = np.array([[[0.0, 0.0], [0.5, 0.0], [5.0, 0.0]]])
    active = np.array([[True, True, False]])
    d = robot_distance_sum(p, p, active, 1.2)
    assert d[0, 0] == pytest.approx(0.5) and d[0, 1] == pytest.approx(0.5) and d[0, 2] == 0.0
    far = np.array([[[0.0, 0.0], [3.0, 0.0], [5.0, 0.0]]])
    assert robot_distance_sum(far, far, np.ones((1, 3), bool), 1.2)[0, 0] == pytest.approx(2.4)


def test_robot_distance_sum_caps_each_robot_on_its_own():
    p = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    reached = np.array([[False, True, False]])
    caps = distance_caps(reached, 1.2, 0.0, 0.8)  # an arrived robot counts within 0.8 m only
    assert caps.tolist() == [[1.2, 0.8, 1.2]]
    d = robot_distance_sum(p, p, np.ones((1, 3), bool), caps)
    assert d[0, 0] == pytest.approx(0.8 + 1.0)  # robot 1 (arrived, 1 m away) counts 0.8
    assert d[0, 2] == pytest.approx(1.0 + 0.8)  # robot 0 at 1 m; robot 1 at 1.41 m counts 0.8
    assert d[0, 1] == pytest.approx(1.0 + 1.2)  # robot 1 itself counts the others up to 1.2 m
    # the robots' range alone, the arrived ones the same; never beyond the ring's range
    assert distance_caps(reached, 1.2, 0.6, 0.0).tolist() == [[0.6, 0.6, 0.6]]
    assert distance_caps(reached, 1.2, 2.0, 3.0).tolist() == [[1.2, 1.2, 1.2]]


def test_robot_range_changes_what_approaching_costs():
    base, _ = train(small_cfg(seed=3, parked=1.0))  # arrived robots in every layer 3-4 episode
    for kw in ({"robot_range": 0.8}, {"arrived_range": 0.8}):
        t, _ = train(small_cfg(seed=3, parked=1.0, **kw))
        assert not np.array_equal(t.scores, base.scores), kw


def test_fig10_outputs(tmp_path):
    res = learn_fig10(steps=120, seed=0)
    assert res.ratios.shape == (120, 32)
    assert np.allclose(res.ratios.sum(axis=1)[res.ratios.sum(axis=1) > 0], 1.0, atol=1e-6)
    paths = write_fig10(res, tmp_path)
    assert all(p.exists() and p.stat().st_size > 0 for p in paths)
    header = (tmp_path / "fig10_ratios.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "step" and len(header) == 33
    assert 1 <= res.stable_from <= 121


def test_initial_ratios_before_learning():
    r = initial_scores() / initial_scores().sum()
    assert r[enc.behaviour_index(0, 3)] == pytest.approx(4 * r[enc.STOP])


def test_train_cli_writes_a_loadable_table(tmp_path):
    out = tmp_path / "t.lcrt"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "locirl_hw.cli",
            "train",
            "--steps-per-layer",
            "200",
            "--worlds",
            "8",
            "--checkpoints",
            "1",
            "--candidates",
            "2",
            "--validation-episodes",
            "2",
            "--quiet",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    info = subprocess.run(
        [sys.executable, "-m", "locirl_hw.cli", "tables", "info", str(out)], capture_output=True, text=True, timeout=120
    )
    assert info.returncode == 0, info.stderr
    assert "139,552" in info.stdout and "4,465,664" in info.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "locirl_hw.cli", "train", "--steps-per-layer", "1", "2"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "steps-per-layer" in bad.stderr


def test_train_learns_for_other_physical_parameters(tmp_path):
    from locirl_hw.cli import main
    from locirl_hw.tables.format import TableFileError, load_tables

    out = tmp_path / "far.lcrt"
    assert (
        main(
            [
                "train",
                "--steps-per-layer",
                "50",
                "--worlds",
                "4",
                "--checkpoints",
                "0",
                "--quiet",
                "--validation-episodes",
                "2",
                "--param",
                "comm_range=1.5",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    load_tables(out, PhysicalParams(comm_range=1.5))  # learned for 1.5 ...
    with pytest.raises(TableFileError, match="learned for comm_range=1.5"):
        load_tables(out)  # ... so a runtime at the default 1.2 refuses it
    for bad in ("comm_rang=1.5", "comm_range=-1", "comm_range=far"):
        assert main(["train", "--param", bad, "--out", str(out)]) == 2


@pytest.mark.parametrize("stall_cycles", [0, 3])
def test_standing_still_too_long_disables_like_a_collision(stall_cycles):
    # stop is (nearly) the only behaviour roulette draws: it earns E = 0 and, without the
    # stall rule, keeps its score forever; with it, a robot that stood 3 cycles disables it
    tables = ScoreTables.fresh()
    _, first, n = LAYERS[0]
    tables.scores[first : first + n, enc.STOP] = 1e9
    cfg = small_cfg(epsilon=0.0, window=1, baseline_rate=0.0, average=0.0, stall_cycles=stall_cycles)
    train_layer(tables, CURRICULA[0], 400, cfg, np.random.default_rng(0))
    stop = tables.scores[first : first + n, enc.STOP][tables.visited[first : first + n]]
    assert stop.size > 0
    if stall_cycles:
        assert (stop == 0).any(), "a stall must disable the stop that caused it"
    else:
        assert (stop == 1e9).all()


def test_restarts_keep_the_best_whole_run_and_each_run_repeats_on_its_own():
    from locirl_hw.learning.train import restart_seed

    cfg = TrainConfig(steps_per_layer=(300, 400, 300, 300), n_worlds=16, restarts=2, restart_validation=6)
    tables, stats = train(cfg)
    judged = [v for v in stats[-1].validation if "restart" in v]
    assert [v["seed"] for v in judged] == [restart_seed(0, 0), restart_seed(0, 1)] == [0, 1000]
    k = stats[-1].kept_candidate
    assert judged[k]["score"] == max(v["score"] for v in judged)
    alone, _ = train(TrainConfig(steps_per_layer=(300, 400, 300, 300), n_worlds=16, seed=judged[k]["seed"]))
    np.testing.assert_array_equal(alone.scores, tables.scores)


def test_robot_gaps_body_to_body_among_active_robots():
    from locirl_hw.learning.train import robot_gaps

    pos = np.array([[[0.0, 0.0], [0.5, 0.0], [0.0, 2.0]]])
    active = np.array([[True, True, False]])
    g = robot_gaps(pos, active, 0.1)
    np.testing.assert_allclose(g[0, :2], [0.3, 0.3])
    assert g[0, 2] == np.inf  # inactive robots neither have nor make a gap


def test_penalise_overrides_only_the_replaced_choices():
    from locirl_hw.learning.train import penalise_overrides

    scores = np.full((4, enc.N_BEHAVIOURS), 10.0, dtype=np.float32)
    rows = np.array([[0, 1], [2, -1], [3, -1]])
    chosen = np.array([5, 6, 7])
    executed = np.array([enc.STOP, 6, enc.STOP])  # robot 1's choice went through
    penalise_overrides(scores, rows, chosen, executed, 4.0)
    assert scores[0, 5] == scores[1, 5] == 6.0 and scores[3, 7] == 6.0
    assert scores[2, 6] == 10.0 and (scores[:, enc.STOP] == 10.0).all()
    penalise_overrides(scores, rows, chosen, executed, 100.0)
    assert scores[0, 5] == 0.0  # never below 0


def test_new_options_neutral_values_keep_the_tables():
    base, _ = train(small_cfg(seed=3))
    # a clearance without a penalty, a penalty without a clearance, an override penalty
    # without the shield (nothing overrides) and no stop cost: the same tables
    for kw in ({"clearance": 0.2}, {"clearance_penalty": 50.0}, {"override_penalty": 50.0}, {"stop_cost": 0.0}):
        t, _ = train(small_cfg(seed=3, **kw))
        np.testing.assert_array_equal(t.scores, base.scores)
        np.testing.assert_array_equal(t.visited, base.visited)


@pytest.mark.parametrize("stop_cost", [0.0, 5.0])
def test_stop_cost_makes_standing_lose_score(stop_cost):
    # stop is (nearly) the only behaviour roulette draws and earns E = 0 alone in an empty
    # world; with a stop cost it loses score every time it is evaluated
    tables = ScoreTables.fresh()
    _, first, n = LAYERS[0]
    tables.scores[first : first + n, enc.STOP] = 1e4
    cfg = small_cfg(epsilon=0.0, window=1, baseline_rate=0.0, average=0.0, stop_cost=stop_cost)
    train_layer(tables, CURRICULA[0], 400, cfg, np.random.default_rng(0))
    stop = tables.scores[first : first + n, enc.STOP][tables.visited[first : first + n]]
    assert stop.size > 0
    if stop_cost:
        assert (stop < 1e4).any()
    else:
        assert (stop == 1e4).all()


def test_clearance_penalty_lowers_the_scores_of_near_approaches():
    _, first, n = LAYERS[1]
    totals = []
    for penalty in (0.0, 1000.0):
        tables = ScoreTables.fresh()
        cfg = small_cfg(epsilon=0.0, baseline_rate=0.0, average=0.0, clearance=0.5, clearance_penalty=penalty)
        train_layer(tables, CURRICULA[1], 2000, cfg, np.random.default_rng(2))
        totals.append(float(tables.scores[first : first + n].sum()))
    assert totals[1] < totals[0]


def test_override_penalty_takes_score_from_what_the_shield_replaced():
    _, first, n = LAYERS[1]
    zeros = []
    for penalty in (0.0, 1e6):
        tables = ScoreTables.fresh()
        cfg = small_cfg(shield=True, override_penalty=penalty, average=0.0)
        train_layer(tables, CURRICULA[1], 2000, cfg, np.random.default_rng(2))
        zeros.append(int((tables.scores[first : first + n] == 0).sum()))
    assert zeros[1] > zeros[0]


def test_shield_as_critic_only_executes_the_tables_choice():
    # the shield judging without a penalty changes nothing: the tables' choices are made
    base, _ = train(small_cfg(seed=3))
    critic, _ = train(small_cfg(seed=3, shield=True, shield_critic=True))
    np.testing.assert_array_equal(critic.scores, base.scores)
    judged, _ = train(small_cfg(seed=3, shield=True, shield_critic=True, override_penalty=50.0))
    assert not np.array_equal(judged.scores, base.scores)


def test_train_cli_checks_the_ranges(tmp_path, capsys):
    from locirl_hw.cli import main

    for flag in ("--robot-range", "--arrived-range"):
        for bad in ("-0.5", "inf", "nan"):
            assert main(["train", flag, bad, "--out", str(tmp_path / "t.lcrt")]) == 2
            assert f"{flag} must be a finite number >= 0" in capsys.readouterr().err
    assert not (tmp_path / "t.lcrt").exists()
