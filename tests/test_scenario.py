"""The strict scenario loader: every mistake is one clear message naming file and key."""

import subprocess
import sys
import textwrap

import pytest

from sim_bus.scenario import ScenarioError, load_scenario, resolve_scenario, shipped_scenarios

GOOD = """
name = "t"
duration = 10.0
[params]
comm_range = 1.0
[[walls]]
from = [-1.0, 3.5]
to = [5.0, 3.5]
[[obstacles]]
center = [2.0, -1.0]
radius = 0.25
[[robots]]
id = 1
start = [0.0, 0.0]
goal = [4.0, 0.0]
heading = 90.0
[[robots]]
id = 2
start = [4.0, 0.0]
goal = [0.0, 0.0]
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_good_file_loads(tmp_path):
    s = load_scenario(write(tmp_path, GOOD))
    assert s.name == "t" and s.duration == 10.0
    assert s.params.comm_range == 1.0 and s.params.obstacle_range == 0.6
    assert len(s.robots) == 2 and s.robots[0].heading == pytest.approx(1.5707963)
    assert s.walls[0].end == (5.0, 3.5) and s.obstacles[0].radius == 0.25


@pytest.mark.parametrize(
    "old,new,key",
    [
        ("duration = 10.0", "duraton = 10.0", "duraton"),  # misspelt top key
        ("comm_range = 1.0", "com_range = 1.0", "params.com_range"),  # misspelt param
        ("radius = 0.25", 'radius = "big"', "obstacles[0].radius"),  # wrong type
        ("goal = [4.0, 0.0]\nheading", "goal = [4.0]\nheading", "robots[0].goal"),  # not a point
        ("duration = 10.0", "duration = nan", "duration"),  # non-finite
        ("duration = 10.0", "duration = -1.0", "duration"),  # negative
        ("id = 2", "id = 1", "robots[1].id"),  # duplicate id
        ("start = [4.0, 0.0]", "start = [0.2, 0.1]", "robots[1].start"),  # overlap at start
        ("to = [5.0, 3.5]", "", "walls[0].to"),  # missing field
        ("comm_range = 1.0", "comm_range = 0.0", "params"),  # invalid value
        ("heading = 90.0", "heading = inf", "robots[0].heading"),
        ("start = [0.0, 0.0]", "start = [2.0, -0.9]", "robots[0].start"),  # inside obstacle
        # values past their safe range: a typo, or numbers the world model cannot mean
        ("heading = 90.0", "heading = 1e9", "robots[0].heading"),
        ("duration = 10.0", "duration = 1e308", "duration"),
        ("comm_range = 1.0", "comm_range = 1.0\nobstacle_range = 1e308", "params"),
        ("to = [5.0, 3.5]", "to = [-1.0, 3.5000000001]", "walls[0]"),  # a wall of no length
        ("to = [5.0, 3.5]", "to = [5.0e300, 3.5]", "walls[0].to"),
        ("to = [5.0, 3.5]", "to = [1" + "0" * 400 + ", 3.5]", "walls[0].to[0]"),  # no float holds it
        ("comm_range = 1.0", "cycle = 5e-324", "duration"),  # more control cycles than a run counts
        ("comm_range = 1.0", "cycle = 1e-7", "duration"),  # 100 million cycles
        ("goal = [4.0, 0.0]\nheading", "goal = [2.0, 3.45]\nheading", "robots[0].goal"),  # goal in the wall
        ("goal = [4.0, 0.0]\nheading", "goal = [2.1, -1.0]\nheading", "robots[0].goal"),  # goal in the disc
    ],
)
def test_each_error_names_file_and_key(tmp_path, old, new, key):
    assert old in GOOD
    p = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert msg.startswith(str(p)), msg
    assert f": {key}" in msg, msg


def test_typo_gets_a_suggestion(tmp_path):
    with pytest.raises(ScenarioError, match="did you mean 'duration'"):
        load_scenario(write(tmp_path, GOOD.replace("duration", "duraton", 1)))


def test_missing_name_and_robots(tmp_path):
    with pytest.raises(ScenarioError, match=": name: missing"):
        load_scenario(write(tmp_path, "duration = 1.0\n[[robots]]\nid=1\nstart=[0,0]\ngoal=[1,0]\n"))
    with pytest.raises(ScenarioError, match=": robots: missing"):
        load_scenario(write(tmp_path, 'name="x"\nduration = 1.0\n'))


def test_not_toml(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "name = \n"))


def test_shipped_scenarios_all_load():
    names = shipped_scenarios()
    for want in ("fig10", "fig15a", "fig15b", "fig15c", "fig15d", "fig15e", "fig16"):
        assert want in names
    for n in names:
        load_scenario(resolve_scenario(n))


def test_fig16_geometry_as_the_paper_describes():
    s = load_scenario(resolve_scenario("fig16"))
    r = {x.id: x for x in s.robots}
    assert r[1].goal == r[2].start and r[2].goal == r[1].start
    assert abs(r[1].start[0] - r[2].start[0]) == 4.0
    assert abs(r[3].start[1] - r[1].start[1]) == 2.0
    assert abs(s.walls[0].start[1] - r[3].start[1]) == 1.5


def test_cli_exits_2_with_one_message(tmp_path):
    p = write(tmp_path, GOOD.replace("duration", "duraton", 1))
    out = subprocess.run(
        [sys.executable, "-m", "locirl_hw.cli", "sim", str(p), "--controller", "rules"], capture_output=True, text=True
    )
    assert out.returncode == 2
    assert "duraton" in out.stderr and str(p) in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
