"""Layer 1's goal sector held with hysteresis (a table file's ``goal_hysteresis``)."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from drivers.records import NOTHING
from locirl_hw import encoding as enc
from locirl_hw.controllers.layered import LayeredController
from locirl_hw.learning.config import TrainConfig
from locirl_hw.learning.train import train
from locirl_hw.observation import HeldGoal, Observation
from locirl_hw.params import PhysicalParams
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.resources import default_tables
from locirl_hw.tables.format import MAGIC, TableFileError, TableMeta, load_tables, read_header, save_tables
from locirl_hw.tables.scores import ScoreTables

EMPTY = (NOTHING,) * enc.N_DIRECTIONS


def _meta() -> TableMeta:
    return TableMeta(PhysicalParams().to_dict(), {}, 0, [1, 1, 1, 1])


def _held(tables: ScoreTables, hysteresis: float, layout: str | None = None) -> ScoreTables:
    return ScoreTables(tables.scores, tables.visited, layout or tables.layout, hysteresis)


def test_a_held_sector_changes_only_beyond_the_margin():
    edge = enc.SECTOR / 2  # the boundary between sectors 0 and 1
    margin = math.radians(10)
    assert enc.held_sector(edge + 0.01, -1, margin) == 1  # nothing held: the plain sector
    assert enc.held_sector(edge + 0.01, 0, margin) == 0  # just over the boundary: kept
    assert enc.held_sector(edge + margin - 1e-6, 0, margin) == 0
    assert enc.held_sector(edge + margin + 1e-6, 0, margin) == 1  # beyond the margin: changes
    assert enc.held_sector(-edge - 0.01, 0, margin) == 0  # the other side, and across 0 / 2 pi
    assert enc.held_sector(2 * math.pi - 0.05, 0, margin) == 0
    assert enc.held_sector(math.pi, 0, margin) == 4  # far away: the plain sector
    assert enc.held_sector(edge + 0.01, 0, 0.0) == 1  # no margin: the paper's sectors


def test_the_batched_and_the_scalar_held_sectors_agree():
    rng = np.random.default_rng(0)
    angle = rng.uniform(-3 * math.pi, 3 * math.pi, 5000)
    held = rng.integers(-1, 8, 5000)
    margin = math.radians(15)
    batched = enc.held_sectors(angle, held, margin)
    assert batched.tolist() == [enc.held_sector(float(a), int(h), margin) for a, h in zip(angle, held)]
    hg = HeldGoal.empty(3, 15)
    rows = np.array([0, 2])
    first = hg.update(rows, np.array([enc.SECTOR / 2 + 0.01, 0.0]))
    assert first.tolist() == [1, 0] and hg.body.tolist() == [1, -1, 0]
    hg.reset(np.array([True, False, False]))
    assert hg.body.tolist() == [-1, -1, 0]


def test_the_controller_holds_the_goal_sector_and_forgets_it_on_reset():
    tables = load_tables(default_tables())
    ctl = LayeredController(_held(tables, 15.0), rules=DeploymentRules.tables_only())
    plain = LayeredController(tables, rules=DeploymentRules.tables_only())
    just_over = enc.SECTOR / 2 + math.radians(5)  # sector 1, 5 degrees past the boundary with 0
    ahead = ctl.decide(Observation(EMPTY, 0, 3, 0.0, 2.0)).trace.goal  # goal straight ahead: sector 0
    plain.decide(Observation(EMPTY, 0, 3, 0.0, 2.0))
    assert ctl.decide(Observation(EMPTY, 0, 3, just_over, 2.0)).trace.goal == ahead  # sector 0 held
    free = plain.decide(Observation(EMPTY, 0, 3, just_over, 2.0)).trace.goal
    assert free != ahead  # the shipped layer 1 heads to sector 1 there
    ctl.reset()
    assert ctl.decide(Observation(EMPTY, 0, 3, just_over, 2.0)).trace.goal == free


def test_the_hysteresis_changes_runs(tmp_path):
    """Not a no-op: held sectors change some random instance's run of the shipped tables."""
    from sim_bus.batch_eval import run_batched
    from sim_bus.families import random_instance

    base = load_tables(default_tables())
    scens = [random_instance(s) for s in range(950, 970)]
    plain = run_batched(base, scens, DeploymentRules.tables_only())
    held = run_batched(_held(base, 20.0), scens, DeploymentRules.tables_only())
    assert [(o.reached, o.collisions) for o in plain] != [(o.reached, o.collisions) for o in held]


def test_the_table_file_carries_the_hysteresis_and_refuses_a_wrong_one(tmp_path):
    base = load_tables(default_tables())
    path = save_tables(tmp_path / "h.lcrt", _held(base, 12.5), _meta())
    assert load_tables(path).goal_hysteresis == 12.5
    plain = save_tables(tmp_path / "p.lcrt", base, _meta())
    assert "goal_hysteresis" not in read_header(plain)[0]  # none: no key, as in older files
    assert load_tables(plain).goal_hysteresis == 0.0
    header, payload = read_header(path)
    for bad in (30.0, -1.0, "ten", True):
        h = {**header, "goal_hysteresis": bad}
        h.pop("header_sha256")
        raw = json.dumps(h, sort_keys=True).encode()
        (tmp_path / "bad.lcrt").write_bytes(MAGIC + struct.pack("<I", len(raw)) + raw + payload)
        with pytest.raises(TableFileError, match="goal_hysteresis"):
            load_tables(tmp_path / "bad.lcrt")


def test_training_writes_its_hysteresis_into_the_tables_and_refuses_other_tables():
    cfg = TrainConfig(steps_per_layer=(2000, 2000, 0, 0), layers=(0, 1), n_worlds=16, goal_hysteresis=10.0)
    tables, _ = train(cfg)
    assert tables.goal_hysteresis == 10.0
    with pytest.raises(ValueError, match="goal hysteresis"):
        train(TrainConfig(steps_per_layer=(1000, 0, 0, 0), layers=(0,), n_worlds=8), tables=tables)
