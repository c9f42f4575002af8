"""The search over visited rows (:mod:`locirl_hw.learning.search`) and what it relies on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from locirl_hw import encoding as enc
from locirl_hw.learning.config import SearchConfig
from locirl_hw.learning.search import run_value, search_rows, training_scenarios, with_choice
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.resources import default_tables
from locirl_hw.tables.format import load_tables
from locirl_hw.tables.scores import N_SITUATIONS, goal_row
from sim_bus.batch_eval import run_batched
from sim_bus.families import random_instance
from sim_bus.rollout import RowsSeen

ALONE = DeploymentRules.tables_only()
STANDING_RANGE = Path(__file__).resolve().parent.parent / "tables" / "standing_range_trained.lcrt"


def _outcome(o):
    return o.success, o.reached, o.collisions


def test_with_choice_makes_a_behaviour_the_choice_and_keeps_the_rest_in_order():
    t = load_tables(default_tables())
    row = int(np.flatnonzero(t.visited)[100])
    b = int(np.argsort(t.scores[row])[3])
    c = with_choice(t, row, b)
    assert int(np.argmax(c.scores[row])) == b and c.scores[row, b] == 255
    others = [k for k in range(enc.N_BEHAVIOURS) if k != b]
    assert np.array_equal(np.argsort(-c.scores[row, others].astype(int), kind="stable"),
                          np.argsort(-np.minimum(t.scores[row, others], 254).astype(int), kind="stable"))  # fmt: skip
    assert np.array_equal(np.delete(c.scores, row, 0), np.delete(t.scores, row, 0))
    assert c.layout == t.layout and c.goal_hysteresis == t.goal_hysteresis


def test_a_run_is_the_same_alone_or_in_a_batch_and_records_its_rows():
    """The search reruns only the runs that looked a row up: that is sound only if a run does
    not depend on the others of its batch."""
    t = load_tables(default_tables())
    scens = [random_instance(s) for s in range(700, 712)]
    seen = RowsSeen(N_SITUATIONS)
    small = RowsSeen(N_SITUATIONS)
    small.FLUSH = 50  # reduced to the distinct pairs every few cycles: the same pairs
    full = run_batched(t, scens, ALONE, rows_seen=seen)
    run_batched(t, scens, ALONE, rows_seen=small)
    assert all(np.array_equal(a, b) for a, b in zip(seen.pairs(), small.pairs()))
    part = run_batched(t, scens[3:6], ALONE)
    assert [_outcome(o) for o in full[3:6]] == [_outcome(o) for o in part]
    worlds, rows = seen.pairs()
    assert set(worlds.tolist()) == set(range(len(scens)))
    first = rows[worlds == 0]
    assert np.all(np.diff(first) > 0)  # distinct, sorted
    assert goal_row(0, 0) <= first.min() < N_SITUATIONS and (first >= goal_row(0, 0)).all()


def test_the_search_mends_a_row_that_was_broken():
    """Lone robots, and the layer-1 row a robot standing at its start meets turned into a stop:
    the runs that meet it never leave; the search finds a move there again and they come home,
    and rows no failed run met are not touched."""
    t = load_tables(STANDING_RANGE)
    scens = [random_instance(s, n=1) for s in range(720, 736)]
    seen = RowsSeen(N_SITUATIONS)
    assert all(o.clean for o in run_batched(t, scens, ALONE, rows_seen=seen))
    worlds, rows = seen.pairs()
    standing = {goal_row(g, 0) for g in range(enc.N_DIRECTIONS)}
    row = next(r for r in rows[worlds == 0].tolist() if r in standing)
    broken = with_choice(t, row, enc.STOP)
    hurt = run_batched(broken, scens, ALONE)
    stuck = [o for o in hurt if not o.success]
    assert stuck and all(o.reached == 0 for o in stuck)
    res = search_rows(broken, [scens], ALONE, SearchConfig(rows=5, alternatives=2, first_row=0, max_share=1.0))
    assert [r for r, *_ in res.changes] == [row]
    assert res.clean_before == len(scens) - len(stuck) and res.clean_after == len(scens)
    assert int(np.argmax(res.tables.scores[row])) != enc.STOP
    assert sum(map(run_value, run_batched(res.tables, scens, ALONE))) == pytest.approx(res.value_after)
    untouched = np.setdiff1d(np.arange(N_SITUATIONS), [row])
    assert np.array_equal(res.tables.scores[untouched], broken.scores[untouched])
    # a second pass starts from runs that all came home: nothing is left to judge
    again = search_rows(
        broken, [scens], ALONE, SearchConfig(rows=5, alternatives=2, first_row=0, max_share=1.0, passes=2)
    )
    assert again.changes == res.changes and again.tried == res.tried


def test_the_search_config_is_checked():
    with pytest.raises(ValueError, match="alternatives"):
        SearchConfig(alternatives=0)
    with pytest.raises(ValueError, match="passes"):
        SearchConfig(passes=0)
    with pytest.raises(ValueError, match="max_share"):
        SearchConfig(max_share=0.0)


def test_the_training_scenarios_are_seeded_groups_of_one_robot_count():
    groups = training_scenarios(123, 6)
    assert [len(g) for g in groups] == [6, 2, 2, 2]
    assert [len(g[0].robots) for g in groups] == [6, 4, 8, 6]
    assert groups[3][0].obstacles and groups[3][0].walls
    assert [s.robots for s in training_scenarios(123, 6)[0]] == [s.robots for s in groups[0]]
    with pytest.raises(ValueError, match="count"):
        training_scenarios(0, 0)


def test_the_cli_writes_the_searched_tables_and_records_the_search(tmp_path, capsys):
    from locirl_hw.cli import main
    from locirl_hw.tables.format import read_header

    out = tmp_path / "searched.lcrt"
    args = [
        "tables",
        "search",
        str(STANDING_RANGE),
        "--out",
        str(out),
        "--count",
        "3",
        "--rows",
        "2",
        "--judge",
        "both",
    ]
    assert main(args) == 0
    header, _ = read_header(out)
    (search,) = header["trainer"]["row_searches"]
    assert search["payload_sha256"] == read_header(STANDING_RANGE)[0]["sha256"]
    assert search["rows"] == 2 and search["judge"] == "both" and search["clean"][2] == 12  # 6 runs alone, 6 behind
    assert search["efficiency_weight"] == 0.0 and search["max_share"] == SearchConfig().max_share
    assert header["layout"] == enc.STANDING_RANGE and header["goal_hysteresis"] == 20.0
    assert "rows changed" in capsys.readouterr().out
    # a second search adds its record to the first's
    again = tmp_path / "again.lcrt"
    assert main(["tables", "search", str(out), "--out", str(again), "--count", "3", "--rows", "1"]) == 0
    first, second = read_header(again)[0]["trainer"]["row_searches"]
    assert first == search and second["payload_sha256"] == header["sha256"] and second["judge"] == "alone"
    # bad input: one message, nothing written
    bad = tmp_path / "cut.lcrt"
    bad.write_bytes(STANDING_RANGE.read_bytes()[:1000])
    for argv in (
        ["--count", "0"],
        ["--passes", "0"],
        ["--rows", "-1"],
        ["--min-gain", "nan"],
        ["--efficiency-weight", "-1"],
        ["--max-share", "0"],
    ):
        assert main([*args[:3], "--out", str(tmp_path / "x.lcrt"), *argv]) == 2
    assert main(["tables", "search", str(bad), "--out", str(tmp_path / "x.lcrt")]) == 2
    err = capsys.readouterr().err
    assert "--count, --alternatives and --passes must be >= 1" in err and "--min-gain must be a finite" in err
    assert "efficiency_weight must be a finite number >= 0" in err and "max_share in (0, 1]" in err
    assert "truncated table file" in err
    assert not (tmp_path / "x.lcrt").exists()


def test_each_run_counts_its_overrides_and_the_value_can_charge_them():
    tables = load_tables(default_tables())
    scens = [random_instance(s) for s in range(3)]
    total = np.zeros(2, dtype=np.int64)
    outs = run_batched(tables, scens, DeploymentRules(), overrides=total)
    assert total[1] > 0  # the rules act on these
    assert sum(o.received_decisions for o in outs) == total[0]
    assert sum(o.overridden_decisions for o in outs) == total[1]
    o = max(outs, key=lambda o: o.overridden_decisions)
    assert run_value(o, 0.5) == pytest.approx(run_value(o) - 0.5 * o.overridden_decisions)
    assert all(o.overridden_decisions == 0 for o in run_batched(tables, scens, ALONE))
    with pytest.raises(ValueError, match="override_cost"):
        SearchConfig(override_cost=-1.0)


def test_with_an_efficiency_weight_the_search_makes_slow_clean_runs_brisker():
    """Lone robots, and the layer-1 row of a goal straight ahead at full speed turned into a crawl:
    every run still comes home cleanly, only slower.  Without an efficiency weight nothing failed
    and the search leaves the tables alone; with it the row moves briskly again."""
    t = load_tables(default_tables())
    scens = [random_instance(s, n=1) for s in range(740, 752)]
    row = goal_row(0, enc.N_SPEEDS - 1)
    slow = with_choice(t, row, enc.behaviour_index(0, 1))
    before = run_batched(slow, scens, ALONE)
    assert all(o.clean for o in before)
    assert np.mean([o.efficiency for o in before]) < np.mean([o.efficiency for o in run_batched(t, scens, ALONE)])
    cfg = dict(rows=5, alternatives=2, first_row=0, max_share=1.0)
    assert search_rows(slow, [scens], ALONE, SearchConfig(**cfg)).changes == []
    res = search_rows(slow, [scens], ALONE, SearchConfig(**cfg, efficiency_weight=10.0))
    assert row in [r for r, *_ in res.changes]
    assert enc.behaviour_speed(int(np.argmax(res.tables.scores[row]))) > 1
    after = run_batched(res.tables, scens, ALONE)
    assert all(o.clean for o in after)
    assert np.mean([o.efficiency for o in after]) > np.mean([o.efficiency for o in before])
    assert sum(run_value(o, 0.0, 10.0) for o in after) == pytest.approx(res.value_after)
    o = after[0]
    assert run_value(o, 0.0, 2.0) == pytest.approx(run_value(o) + 2.0 * o.robots * o.efficiency)
    with pytest.raises(ValueError, match="efficiency_weight"):
        SearchConfig(efficiency_weight=-1.0)
