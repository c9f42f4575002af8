"""The ``standing-range`` table layout: a standing robot's object code carries its coarse range."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from locirl_hw import encoding as enc
from locirl_hw.controllers import ranging as rg
from locirl_hw.controllers.layered import LayeredController
from locirl_hw.learning.config import TrainConfig
from locirl_hw.learning.train import train
from locirl_hw.observation import with_standing_ranges
from locirl_hw.params import PhysicalParams
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.resources import default_tables
from locirl_hw.tables.format import TableFileError, TableMeta, load_tables, save_tables, table_layout
from locirl_hw.tables.scores import ScoreTables
from sim_bus.rollout import layout_ranges, ring_view
from sim_bus.world import World

PHYS = PhysicalParams()
FULL_AHEAD = enc.behaviour_index(0, 3)


def _ranged(tables: ScoreTables) -> ScoreTables:
    return ScoreTables(tables.scores, tables.visited, enc.STANDING_RANGE)


def _drive_past(goal_x: float) -> list[tuple[float, int]]:
    """Robot 0 drives along +x towards its goal (goal_x, 0), robot 1 standing at (1.5, 0.45):
    (distance, standing-robot code) of every cycle robot 1 is received."""
    world = World(PHYS, 1, 2, seed=0)
    world.pos[0, 0] = (0.0, 0.0)
    world.goal[0, 0] = (goal_x, 0.0)
    world.pos[0, 1] = (1.5, 0.45)
    world.goal[0, 1] = (9.0, 9.0)
    world.reset_contacts(np.ones(1, bool))
    state = rg.RangingState.empty(2, 2)
    deciding = np.array([[True, False]])
    seen = []
    for _ in range(22):
        sensing = world.sense()
        idx = np.nonzero(deciding)
        view = ring_view(world, sensing, idx, state, deciding)
        ranges = layout_ranges(sensing, idx, view)[0]
        k = np.flatnonzero(ranges >= 0)
        if k.size:
            seen.append((float(np.hypot(*(world.pos[0, 1] - world.pos[0, 0]))), int(ranges[k[0]])))
        world.step(np.array([[FULL_AHEAD, enc.STOP]]))
    return seen


def test_a_standing_robots_range_falls_bin_by_bin_as_a_robot_drives_up_to_it():
    seen = _drive_past(5.0)  # robot 1 stands 0.45 m beside the way: not clear of it
    codes = [c for _, c in seen]
    assert all(c < rg.CLEAR for c in codes)
    assert codes[0] == 3 and min(codes) == 1  # ranged from the moment it came within reach, then nearer
    assert codes == sorted(codes, reverse=True)
    for dist, c in seen:  # never farther than the truth: the range is judged by the nearest candidate
        assert c == 0 or dist >= ((2 * PHYS.robot_radius,) + rg.RANGE_EDGES)[c - 1] - 1e-9


def test_a_standing_robot_beyond_the_goal_is_clear_of_the_way():
    near_goal = [c for _, c in _drive_past(0.9)]  # the goal 0.9 m ahead, robot 1 beyond it
    assert near_goal and all(c >= rg.CLEAR for c in near_goal)
    assert near_goal[0] == rg.CLEAR + 3


def test_an_unranged_standing_robot_has_range_zero_and_moving_robots_keep_their_codes():
    state = rg.RangingState.empty(1, 2)
    sender = np.array([[0, -1, 1, -1, -1, -1, -1, -1]])
    speed = np.array([[0, 0, 2, 0, 0, 0, 0, 0]])
    ranges = rg.standing_ranges(state, np.zeros(1, np.int64), np.zeros((1, 2)), sender, speed, PHYS)
    assert ranges.tolist() == [[0, -1, -1, -1, -1, -1, -1, -1]]  # never tracked: not ranged, not clear
    objs = np.array([[enc.robot_object(5, 0), -1, enc.robot_object(3, 2), enc.OBSTACLE_OBJECT, -1, -1, -1, -1]])
    for m in (0, 3):
        ranges_m = np.roll(ranges, m, axis=1)  # the same robots on the channels of motion direction m
        out = with_standing_ranges(objs, ranges_m, np.array([m]))
        want = [enc.standing_object(0), -1, enc.robot_object(3, 2), enc.OBSTACLE_OBJECT, -1, -1, -1, -1]
        assert out.tolist() == [want]


def test_the_layout_changes_decisions_only_beside_standing_robots():
    """The same scores read as Table 1 and as standing-range, fed the same observations: the
    decisions differ first where a standing robot is received (after that, a pair's internal
    states, its draws and counts, may differ, so a pair is compared up to its first difference)."""
    from sim_bus.families import random_instance
    from sim_bus.runner import world_from_scenario

    base = load_tables(default_tables())
    differ = {"standing": 0, "other": 0, "standing_cycles": 0}
    for seed in (930, 931):
        scen = random_instance(seed)
        world = world_from_scenario(scen, seed=0)
        pairs = [(LayeredController(base, seed=0), LayeredController(_ranged(base), seed=0)) for _ in scen.robots]
        for a, b in pairs:
            for c in (a, b):
                c.configure(scen.params)
        behaviour = np.zeros((1, len(scen.robots)), dtype=np.int64)
        alike = [True] * len(pairs)
        for _ in range(150):
            sensing = world.sense()
            for i, (a, b) in enumerate(pairs):
                if world.reached[0, i]:
                    behaviour[0, i] = enc.STOP
                    continue
                obs = world.observation(0, i, sensing)
                da, db = a.decide(obs), b.decide(obs)
                standing = any(r.kind == 2 and r.speed == 0 for r in obs.channels)
                differ["standing_cycles"] += standing
                if alike[i] and da.behaviour != db.behaviour:
                    differ["standing" if standing else "other"] += 1
                    alike[i] = False
                behaviour[0, i] = da.behaviour
            world.step(behaviour)
    assert differ["other"] == 0
    assert differ["standing_cycles"] > 0


def test_the_layout_travels_in_the_table_file_and_an_unknown_one_is_refused(tmp_path: Path):
    meta = TableMeta(PhysicalParams().to_dict(), {}, 0, [1, 1, 1, 1])
    p = save_tables(tmp_path / "r.lcrt", ScoreTables.fresh(enc.STANDING_RANGE), meta)
    assert load_tables(p).layout == enc.STANDING_RANGE and table_layout(p) == enc.STANDING_RANGE
    assert load_tables(default_tables()).layout == enc.TABLE1  # a file from before layouts: Table 1
    import json

    raw = p.read_bytes()
    n = int.from_bytes(raw[8:12], "little")
    header = json.loads(raw[12 : 12 + n])
    header["layout"] = "table2"
    header.pop("header_sha256")
    body = json.dumps(header, sort_keys=True).encode()
    forged = tmp_path / "forged.lcrt"
    forged.write_bytes(raw[:8] + len(body).to_bytes(4, "little") + body + raw[12 + n :])
    with pytest.raises(TableFileError, match=r"forged.lcrt: table layout 'table2'"):
        load_tables(forged)


def test_a_daemon_refuses_tables_of_another_layout_with_one_message(tmp_path: Path):
    from locirl_hw.runtime import RobotConfig, RobotConfigError
    from locirl_hw.runtime.daemon import build_controller

    meta = TableMeta(PhysicalParams().to_dict(), {}, 0, [1, 1, 1, 1])
    p = save_tables(tmp_path / "r.lcrt", ScoreTables.fresh(enc.STANDING_RANGE), meta)
    with pytest.raises(RobotConfigError, match=r"table layout 'standing-range', this config expects layout = 'table1'"):
        build_controller(RobotConfig(robot_id=1, bus="virtual:x", tables=str(p)))
    with pytest.raises(RobotConfigError, match=r"table layout 'table1', this config expects layout = 'standing-range'"):
        build_controller(RobotConfig(robot_id=1, bus="virtual:x", layout=enc.STANDING_RANGE))
    ctl = build_controller(RobotConfig(robot_id=1, bus="virtual:x", tables=str(p), layout=enc.STANDING_RANGE))
    assert isinstance(ctl, LayeredController) and ctl.layout == enc.STANDING_RANGE
    with pytest.raises(RobotConfigError, match=r"layout"):
        RobotConfig(robot_id=1, bus="virtual:x", layout="standing_range")


def test_training_in_the_ranged_layout_feeds_range_codes_and_records_the_layout():
    cfg = TrainConfig(steps_per_layer=(300, 3000, 600, 600), n_worlds=16, layout=enc.STANDING_RANGE)
    t, _ = train(cfg)
    assert t.layout == enc.STANDING_RANGE and cfg.options()["layout"] == enc.STANDING_RANGE
    base, _ = train(TrainConfig(steps_per_layer=(300, 3000, 600, 600), n_worlds=16))
    assert not np.array_equal(t.scores, base.scores)  # standing robots are other situations
    np.testing.assert_array_equal(t.scores[:32], base.scores[:32])  # layer 1 sees no robot
    with pytest.raises(ValueError, match="layout"):
        train(cfg, tables=ScoreTables.fresh())


def test_validate_alone_judges_every_validation_on_the_tables_alone():
    assert TrainConfig(validate_alone=True).validation_rules() == DeploymentRules.tables_only()
    assert TrainConfig().validation_rules() == DeploymentRules()
    assert TrainConfig(validate_alone=True).options()["validate_alone"] is True  # recorded in the table file


@pytest.mark.parametrize("name", ["standing_range_trained.lcrt", "standing_range.lcrt"])
def test_the_shipped_standing_range_tables_are_of_that_layout_and_were_learned_so(name):
    from locirl_hw.tables.format import read_header

    path = Path(__file__).resolve().parent.parent / "tables" / name
    tables = load_tables(path)
    assert tables.layout == enc.STANDING_RANGE
    config = read_header(path)[0]["trainer"]["config"]
    assert config["layout"] == enc.STANDING_RANGE and config["shield"] and config["shield_ranging"]
    # the standing robots' codes are in use: rows of several of them were visited
    from locirl_hw.tables.scores import single_row

    used = {
        c
        for c in range(enc.N_STANDING_CODES)
        for b in range(32)
        if tables.visited[single_row(0, enc.standing_object(c), b)]
    }
    assert len(used) >= 4
    # deployed with a goal hysteresis set after training (tools/set_goal_hysteresis.py)
    assert tables.goal_hysteresis == 20.0
    assert read_header(path)[0]["trainer"]["goal_hysteresis_set_after_training"]["degrees"] == 20.0


def test_the_shipped_standing_range_tables_are_the_trained_ones_after_the_row_search():
    from locirl_hw.tables.format import read_header

    root = Path(__file__).resolve().parent.parent / "tables"
    trained, searched = load_tables(root / "standing_range_trained.lcrt"), load_tables(root / "standing_range.lcrt")
    (search,) = read_header(root / "standing_range.lcrt")[0]["trainer"]["row_searches"]
    assert search["payload_sha256"] == read_header(root / "standing_range_trained.lcrt")[0]["sha256"]
    changed = np.flatnonzero((trained.scores != searched.scores).any(axis=1))
    last = {row: new for row, _old, new, _gain in search["changes"]}  # a row's last change stands
    assert set(changed.tolist()) == set(last) and len(last) > 0
    assert np.array_equal(trained.visited, searched.visited)
    assert all(np.argmax(searched.scores[row]) == new for row, new in last.items())


def test_the_near_range_file_is_standing_range_learned_for_a_shorter_ring():
    from locirl_hw.tables.scores import hides_beyond

    near = load_tables(Path(__file__).resolve().parent.parent / "tables" / "near_range.lcrt")
    assert near.layout == enc.STANDING_RANGE and near.goal_hysteresis == 20.0
    assert near.learned_range == 0.8 and hides_beyond(near.learned_range, PhysicalParams().comm_range)
