"""`locirl sim` end to end on the direct runner."""

import json
import subprocess
import sys

from locirl_hw.controllers.rules import RuleController
from sim_bus.runner import run_direct
from sim_bus.scenario import load_scenario, resolve_scenario

FIELDS = {
    "scenario",
    "controller",
    "success",
    "reached",
    "robots",
    "collisions",
    "min_separation",
    "min_clearance",
    "time_to_goal",
    "efficiency",
    "sim_time",
    "wall_time",
}


def test_fig15a_reaches_goal_efficiently():
    sc = load_scenario(resolve_scenario("fig15a"))
    s = run_direct(sc, lambda spec: RuleController(), "rules").summary
    assert s["success"] and s["reached"] == 1 and s["collisions"] == 0
    assert s["efficiency"] >= 0.90


def test_sim_json_last_line_is_the_summary(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "locirl_hw.cli",
            "sim",
            "fig16",
            "--controller",
            "rules",
            "--json",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert FIELDS <= summary.keys()
    assert summary["scenario"] == "fig16" and summary["robots"] == 4
    assert json.loads((tmp_path / "summary.json").read_text())["robots"] == 4
    assert (tmp_path / "fig16_trajectories.png").stat().st_size > 1000


def test_same_seed_same_summary():
    sc = load_scenario(resolve_scenario("fig15e"))
    a = run_direct(sc, lambda spec: RuleController(), "rules", seed=5).summary
    b = run_direct(sc, lambda spec: RuleController(), "rules", seed=5).summary
    a.pop("wall_time"), b.pop("wall_time")
    assert a == b


def test_missing_scenario_exits_2():
    out = subprocess.run(
        [sys.executable, "-m", "locirl_hw.cli", "sim", "no_such_scenario"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2 and "no shipped scenario" in out.stderr


def test_eval_without_random_instances(capsys):
    from locirl_hw.cli import main

    assert main(["eval", "--controller", "rules", "--random", "0", "--circles", "4"]) == 0
    out = capsys.readouterr().out
    assert "circle4" in out and "random6" not in out


def test_the_rule_switches_reach_the_daemons_of_the_can_runner(capsys):
    import json

    from locirl_hw.cli import main

    counts = {}
    for flags in ([], ["--no-shield"]):
        assert main(["sim", "fig10", "--bus", "virtual", "--json", *flags]) == 0
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        counts[tuple(flags)] = sum(d["shielded_decisions"] for d in summary["daemons"])
    assert counts[()] > 0 and counts[("--no-shield",)] == 0


def test_sim_secoc_authenticates_every_robot_bus(capsys):
    from locirl_hw.cli import main

    assert main(["sim", "fig10", "--bus", "virtual", "--secoc", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["success"]
    assert all(d["secoc"]["verified"] > 0 and d["secoc"]["mac_failures"] == 0 for d in summary["daemons"])
    assert main(["sim", "fig10", "--json"]) == 0  # the direct runner: no bus, no SecOC
    assert main(["sim", "fig10", "--secoc"]) == 2
    assert "--secoc need --bus" in capsys.readouterr().err


def test_sim_refuses_tables_learned_for_another_robot(tmp_path, capsys):
    from locirl_hw.cli import main

    sc = tmp_path / "big.toml"
    sc.write_text(
        'name = "big"\nduration = 5.0\n[params]\nrobot_radius = 0.25\n'
        "[[robots]]\nid = 1\nstart = [0.0, 0.0]\ngoal = [2.0, 0.0]\n"
    )
    for runner in (["--bus", "virtual"], []):  # the CAN runner's daemons, and the direct runner
        assert main(["sim", str(sc), *runner]) == 2
        assert "learned for robot_radius=0.2" in capsys.readouterr().err


def test_the_direct_simulator_runs_tables_learned_for_another_ring_range_with_a_warning(tmp_path, capsys):
    from locirl_hw.cli import main

    def scenario(comm_range: float):
        sc = tmp_path / f"ring{comm_range}.toml"
        sc.write_text(
            f'name = "ring"\nduration = 30.0\n[params]\ncomm_range = {comm_range}\n'
            "[[robots]]\nid = 1\nstart = [0.0, 0.0]\ngoal = [3.0, 0.0]\n"
            "[[robots]]\nid = 2\nstart = [3.0, 0.0]\ngoal = [0.0, 0.0]\n"
        )
        return str(sc)

    near = scenario(1.0)  # a ring shorter than the tables learned for
    assert main(["sim", near, "--json"]) == 0
    captured = capsys.readouterr()
    assert "warning:" in captured.err and "learned for comm_range=1.2, the scenario has comm_range=1.0" in captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["robots"] == 2
    # a robot's daemon refuses them: the CAN runner says so, and where they would run
    assert main(["sim", near, "--bus", "virtual"]) == 2
    err = capsys.readouterr().err
    assert "learned for comm_range=1.2" in err and "without --bus" in err
    # a ring that reaches farther: the tables are shown the robots within their 1.2 m, no warning
    assert main(["sim", scenario(1.5), "--json"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_wall_following_is_switched_on_both_runners(tmp_path, capsys):
    import json

    from locirl_hw.cli import main

    sc = tmp_path / "wall.toml"  # a 3 m wall across the path: the tables alone stop in front of it
    sc.write_text(
        'name = "wall"\nduration = 100.0\n[[walls]]\nfrom = [2.0, -1.5]\nto = [2.0, 1.5]\n'
        "[[robots]]\nid = 1\nstart = [0.0, 0.0]\ngoal = [4.0, 0.0]\n"
    )
    for flags in ([], ["--no-wall-follow"]):
        assert main(["sim", str(sc), "--json", *flags]) == 0
        direct = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert direct["success"] is not bool(flags) and direct["collisions"] == 0, flags
    for flags in ([], ["--no-wall-follow"]):
        assert main(["sim", str(sc), "--bus", "virtual", "--json", *flags]) == 0
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        following = sum(d["following_decisions"] for d in summary["daemons"])
        assert (following > 0) is not bool(flags) and summary["collisions"] == 0, flags


def test_the_summary_reports_how_much_the_rules_steer(capsys):
    from locirl_hw.cli import main

    runs = {}
    for flags in ([], ["--tables-only"]):
        assert main(["sim", "fig16", "--json", *flags]) == 0
        runs[bool(flags)] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ruled, alone = runs[False], runs[True]
    assert ruled["received_decisions"] > 0 and alone["received_decisions"] > 0
    assert 0.0 < ruled["overrides"] < 1.0  # the shield acts in fig16
    assert alone["overrides"] == 0.0  # nothing between the tables and the wheels
    assert main(["sim", "fig16", "--tables-only", "--no-shield"]) == 2  # one or the other


def test_tables_only_and_a_standing_range_table_run_through_the_can_stack(capsys, tmp_path):
    from locirl_hw import encoding as enc
    from locirl_hw.cli import main
    from locirl_hw.resources import default_tables
    from locirl_hw.tables.format import TableMeta, load_tables, read_header, save_tables
    from locirl_hw.tables.scores import ScoreTables

    shipped = load_tables(default_tables())
    header = read_header(default_tables())[0]
    meta = TableMeta(header["physical"], header["learning"], 0, [1, 1, 1, 1])
    ranged = save_tables(tmp_path / "r.lcrt", ScoreTables(shipped.scores, shipped.visited, enc.STANDING_RANGE), meta)
    runs = {}
    for tables in (None, ranged):
        extra = [] if tables is None else ["--tables", str(tables)]
        assert main(["sim", "fig16", "--bus", "virtual", "--tables-only", "--json", *extra]) == 0
        runs[tables] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for summary in runs.values():  # the daemons took the file's layout and ran without any rule
        assert summary["overrides"] == 0.0 and summary["received_decisions"] > 0


def test_eval_ablation_prints_the_three_variants(capsys):
    from locirl_hw.cli import main

    assert main(["eval", "--ablation", "--random", "0", "--circles", "4"]) == 0
    out = capsys.readouterr().out
    assert "tables alone" in out and "layer 1 + rules" in out and "default" in out and "circle4" in out


def test_eval_ablation_takes_the_rule_switches_for_its_columns_behind_the_rules(capsys):
    from locirl_hw.cli import main

    off = ["--unstick-after", "0", "--no-shield", "--no-wall-follow"]
    assert main(["eval", "--ablation", "--random", "0", "--circles", "4", "--json", *off]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(rows) == {"tables alone", "layer 1 + rules", "tables + these rules"}
    assert all(r["overrides"] == 0.0 for label in rows for r in rows[label])  # no rule acts
    assert main(["eval", "--ablation", "--tables-only"]) == 2
