"""Daemon config: the dataclass and the TOML loader; every mistake is one message naming file and key."""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.base import BaseConfig
from locirl_hw import cli, resources
from locirl_hw.resources import default_tables
from locirl_hw.runtime import RobotConfig, RobotConfigError, load_config

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "deploy" / "robot.sample.toml"
MINIMAL = 'robot_id = 3\nbus = "virtual:robot3"\n'


def write(tmp_path: Path, text: str, name: str = "robot.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(tmp_path: Path, text: str) -> str:
    p = write(tmp_path, text)
    with pytest.raises(RobotConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}: "), msg
    assert "\n" not in msg
    return msg


def test_sample_config_loads_with_defaults():
    c = load_config(SAMPLE)
    assert c.robot_id == 1 and c.bus == "socketcan:can0" and c.time_mode == "realtime"
    assert c.controller == "layered" and c.tables is None and c.tables_path == default_tables()
    assert c.tables_path == resources.default_tables()
    assert c.base == BaseConfig() and c.locis_silent_cycles == 2 and c.encoder_stale_s == 0.3
    assert c.fault_recovery_cycles == 10
    assert c.goal is None and c.start == (0.0, 0.0) and c.source == str(SAMPLE)


def test_the_sample_config_names_every_key():
    """deploy/robot.sample.toml is where an operator finds a key, its default and its range."""
    text = SAMPLE.read_text()
    keys = {m.group(1) for m in re.finditer(r"^#?\s*([a-z_]+)\s*=", text, re.MULTILINE)}
    tables = {m.group(1) for m in re.finditer(r"^\[([a-z_]+)\]", text, re.MULTILINE)}
    in_tables = {"secoc_key": "key", "secoc_freshness_file": "freshness_file"}  # [secoc] key = ...
    fields = {in_tables.get(f.name, f.name) for f in dataclasses.fields(RobotConfig)} - {"source"}
    assert fields - keys - tables == set()
    assert "fault_recovery_cycles" in keys and "watchdog" in tables


def test_minimal_file_and_relative_paths(tmp_path):
    c = load_config(
        write(
            tmp_path,
            MINIMAL + 'tables = "t/x.lcrt"\nlog = "logs/r3.jsonl"\n'
            'telemetry = "save:out/run.rrd"\ngoal = [1, 2]\n'
            "heading = 90\n[base]\nwheels = 4\n"
            "[watchdog]\nlocis_silent_cycles = 3\nfault_recovery_cycles = 0\n",
        )
    )
    assert c.tables == str(tmp_path / "t" / "x.lcrt")
    assert c.log == str(tmp_path / "logs" / "r3.jsonl")
    assert c.telemetry == f"save:{tmp_path / 'out' / 'run.rrd'}"
    assert c.goal == (1.0, 2.0) and math.isclose(c.heading_rad, math.pi / 2)
    assert c.base.geometry.n_wheels == 4 and c.locis_silent_cycles == 3 and c.fault_recovery_cycles == 0
    assert load_config(write(tmp_path, MINIMAL + 'log = ""\n')).log is None


@pytest.mark.parametrize(
    "text, key, words",
    [
        (MINIMAL + "robot_idd = 4\n", "robot_idd", "did you mean 'robot_id'"),
        (MINIMAL + "[base]\nwheel_radios = 0.03\n", "base.wheel_radios", "did you mean 'wheel_radius'"),
        (MINIMAL + "[watchdog]\nencoder_stale = 0.3\n", "watchdog.encoder_stale", "did you mean 'encoder_stale_s'"),
        ('bus = "virtual:r"\n', "robot_id", "missing required key"),
        ("robot_id = 1\n", "bus", "missing required key"),
        ('robot_id = "one"\nbus = "virtual:r"\n', "robot_id", "expected an integer"),
        ('robot_id = 64\nbus = "virtual:r"\n', "robot_id", "1..63"),
        (MINIMAL + "greedy = 1\n", "greedy", "true or false"),
        (MINIMAL + "unstick_after = -1\n", "unstick_after", "0..10000"),
        # values that feed a safety function: bounded
        (MINIMAL + "sync_period = 1e-300\n", "sync_period", ">= 0.01"),
        (MINIMAL + "sync_period = 100\n", "sync_period", "<= 1"),
        (MINIMAL + "heading = 1e9\n", "heading", "<= 360"),
        (MINIMAL + "cycle = 1e-9\n", "cycle", ">= 0.02"),
        (MINIMAL + "[base]\ncommand_timeout = 1e9\n", "base.command_timeout", "<= 2"),
        (MINIMAL + "[watchdog]\nencoder_stale_s = 1e9\n", "watchdog.encoder_stale_s", "<= 2"),
        (MINIMAL + "unstick_after = 2.5\n", "unstick_after", "expected"),
        (MINIMAL + 'shield = "yes"\n', "shield", "true or false"),
        (MINIMAL + "ranging = 0\n", "ranging", "true or false"),
        (MINIMAL + "wall_follow = 1\n", "wall_follow", "true or false"),
        (MINIMAL + "comm_range = 0\n", "comm_range", "> 0"),
        (MINIMAL + "robot_radius = -0.2\n", "robot_radius", "> 0"),
        (MINIMAL + "ir_loss = 1.0\n", "ir_loss", "< 1"),
        (MINIMAL + "ir_loss = -0.1\n", "ir_loss", ">= 0"),
        (MINIMAL + "rangin = false\n", "rangin", "did you mean 'ranging'"),
        (MINIMAL + "heading = nan\n", "heading", "finite"),
        (MINIMAL + "goal = [1.0, inf]\n", "goal[1]", "finite"),
        (MINIMAL + "start = [1.0]\n", "start", "point [x, y]"),
        (MINIMAL + "goal_tolerance = -0.1\n", "goal_tolerance", "> 0"),
        (MINIMAL + 'time_mode = "lockstop"\n', "time_mode", "did you mean 'lockstep'"),
        (MINIMAL + 'controller = "rule"\n', "controller", "did you mean 'rules'"),
        (MINIMAL + 'log_level = "verbose"\n', "log_level", "debug, info"),
        (MINIMAL + 'telemetry = "save"\n', "telemetry", "off, save:PATH"),
        (MINIMAL + "node_id = 5\n", "node_id", "fixes the runtime's node id at 1"),
        (MINIMAL + "[watchdog]\nlocis_silent_cycles = 0\n", "watchdog.locis_silent_cycles", "1..100"),
        (MINIMAL + "[watchdog]\nencoder_stale_s = 0\n", "watchdog.encoder_stale_s", "> 0"),
        (MINIMAL + "[watchdog]\nfault_recovery_cycles = -1\n", "watchdog.fault_recovery_cycles", "0..1000"),
        (MINIMAL + "[watchdog]\nfault_recovery_cycles = 1001\n", "watchdog.fault_recovery_cycles", "0..1000"),
        (MINIMAL + "[watchdog]\nfault_recovery_cycles = 2.5\n", "watchdog.fault_recovery_cycles", "integer"),
        (MINIMAL + "fault_recovery_cycles = 10\n", "fault_recovery_cycles", "unknown key"),  # in [watchdog]
        (MINIMAL + "[base]\nwheels = 2\n", "base.wheels", "3 or 4"),
        (MINIMAL + "[base]\nmount_angles = [0, 0, 0]\n", "base", "cannot produce every body motion"),
        (MINIMAL + "[base]\ncommand_period = 1.0\n", "base", "command_period < command_timeout"),
        (MINIMAL + "base = 3\n", "base", "expected a table"),
        (MINIMAL + 'locis_uart = ""\n', "locis_uart", "serial port URL"),
        (MINIMAL + "locis_uart = 3\n", "locis_uart", "expected a string"),
        (MINIMAL + "locis_baudrate = 0\n", "locis_baudrate", "1200..4000000"),
        (MINIMAL + 'locis_usart = "/dev/ttyUSB0"\n', "locis_usart", "did you mean 'locis_uart'"),
    ],
)
def test_each_mistake_is_one_message_naming_the_key(tmp_path, text, key, words):
    msg = error_of(tmp_path, text)
    assert f": {key}: " in msg, msg
    assert words in msg, msg


def test_bad_bus_strings(tmp_path):
    assert "INTERFACE:CHANNEL" in error_of(tmp_path, 'robot_id = 1\nbus = "virtual"\n')
    msg = error_of(tmp_path, 'robot_id = 1\nbus = "udp_multicast:x"\n')
    assert ": bus: " in msg and "refused" in msg
    assert ": bus: " in error_of(tmp_path, 'robot_id = 1\nbus = "nosuchbus:x"\n')


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(RobotConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    assert "not valid TOML" in error_of(tmp_path, "robot_id = = 1\n")


def test_config_in_code_is_validated_too():
    with pytest.raises(RobotConfigError, match=r"^<RobotConfig>: robot_id: "):
        RobotConfig(robot_id=0, bus="virtual:x")
    with pytest.raises(RobotConfigError, match=r"^<RobotConfig>: encoder_stale_s: must be finite"):
        RobotConfig(robot_id=1, bus="virtual:x", encoder_stale_s=math.inf)
    with pytest.raises(RobotConfigError, match=r"^<RobotConfig>: fault_recovery_cycles: .*0\.\.1000"):
        RobotConfig(robot_id=1, bus="virtual:x", fault_recovery_cycles=-1)
    c = RobotConfig(robot_id=2, bus="virtual:x", goal=(1, 2), start=[0, 1])
    assert c.goal == (1.0, 2.0) and c.start == (0.0, 1.0) and c.name == "robot2"
    assert c.as_dict()["base"]["wheels"] == 3


def test_missing_tables_name_the_key(tmp_path):
    from locirl_hw.runtime import RobotDaemon

    p = write(tmp_path, MINIMAL + 'tables = "nope.lcrt"\nlog = ""\n')
    with pytest.raises(RobotConfigError, match=rf"^{p}: tables: .*nope.lcrt"):
        RobotDaemon(load_config(p))


def test_locirl_run_exits_2_with_one_message(tmp_path, capsys):
    p = write(tmp_path, MINIMAL + "robot_idd = 4\n")
    assert cli.main(["run", "--config", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"locirl run: error: {p}: robot_idd: unknown key (did you mean 'robot_id'?); "
        f"allowed: {err[0].split('allowed: ')[1]}"
    ]
    p2 = write(tmp_path, MINIMAL + 'tables = "nope.lcrt"\nlog = ""\n', "r2.toml")
    assert cli.main(["run", "--config", str(p2)]) == 2
    assert f"{p2}: tables: " in capsys.readouterr().err


def test_locirl_run_subprocess_exit_status_2(tmp_path):
    p = write(tmp_path, 'robot_id = 70\nbus = "virtual:x"\n')
    proc = subprocess.run(
        [sys.executable, "-m", "locirl_hw.cli", "run", "--config", str(p)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"locirl run: error: {p}: robot_id: expected an integer in 1..63, got 70")


def test_the_hil_config_file_carries_every_rule_switch(tmp_path):
    """A daemon process of the CAN runner gets the same rules as an in-process one."""
    from sim_bus.hil import config_toml

    c = RobotConfig(
        robot_id=3,
        bus="socketcand:127.0.0.1:29536/vcan0",
        unstick_after=0,
        shield=False,
        ranging=False,
        wall_follow=False,
        base=dataclasses.replace(BaseConfig(), hold_heading=False, ticks_per_rev=2048),
        comm_range=1.0,
        robot_radius=0.25,
        ir_loss=0.05,
        goal=(1.0, 2.0),
        fault_recovery_cycles=3,
        layout="standing-range",
    )
    p = tmp_path / "r3.toml"
    p.write_text(config_toml(c))
    back = load_config(p)
    for key in (
        "layout",
        "unstick_after",
        "shield",
        "ranging",
        "wall_follow",
        "comm_range",
        "robot_radius",
        "ir_loss",
        "goal",
        "robot_id",
        "fault_recovery_cycles",
    ):
        assert getattr(back, key) == getattr(c, key), key
    assert back.as_dict()["base"] == c.as_dict()["base"] and back.base.hold_heading is False


def test_a_log_that_cannot_be_written_is_one_message_or_counted(tmp_path, capsys):
    import logging

    from locirl_hw.runtime import RobotDaemon

    p = write(tmp_path, MINIMAL + f'log = "{tmp_path}"\n')  # a directory
    assert cli.main(["run", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert f"{p}: log: {tmp_path}: cannot open" in err and "Traceback" not in err
    full = write(tmp_path, MINIMAL + 'log = "/dev/full"\n', "full.toml")  # every write fails: a full disk
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    daemon = RobotDaemon(load_config(full))
    try:
        for _ in range(3):
            daemon._event(logging.WARNING, "probe", n=1)
        assert daemon.summary()["log_write_errors"] >= 3
        assert capsys.readouterr().err.count("cannot write the log") == 1
    finally:
        daemon.finish()


def test_tables_learned_behind_the_shield_are_refused_by_a_config_without_it(tmp_path):
    from locirl_hw.params import PhysicalParams
    from locirl_hw.runtime.daemon import build_controller
    from locirl_hw.tables.format import TableMeta, save_tables
    from locirl_hw.tables.scores import ScoreTables

    def learned(name: str, config: dict) -> Path:
        meta = TableMeta(PhysicalParams().to_dict(), {}, 0, [1, 1, 1, 1], trainer={"config": config})
        return save_tables(tmp_path / name, ScoreTables.fresh(), meta)

    t = learned("behind.lcrt", {"shield": True})
    off = write(tmp_path, MINIMAL + f'tables = "{t}"\nshield = false\n', "off.toml")
    with pytest.raises(RobotConfigError, match=r"tables: .*learned behind the shield.*set shield = true"):
        build_controller(load_config(off))
    on = write(tmp_path, MINIMAL + f'tables = "{t}"\n', "on.toml")
    assert build_controller(load_config(on)).name == "layered"
    assert build_controller(load_config(write(tmp_path, MINIMAL + "shield = false\n", "d.toml"))).name == "layered"
    # learned behind a shield that ranged: a config without the ranging is refused too
    ranged = learned("ranged.lcrt", {"shield": True, "shield_ranging": True})
    no_ranging = write(tmp_path, MINIMAL + f'tables = "{ranged}"\nranging = false\n', "nr.toml")
    with pytest.raises(
        RobotConfigError, match=r"learned behind the ranging \(trainer option shield_ranging\).*set ranging = true"
    ):
        build_controller(load_config(no_ranging))
    assert (
        build_controller(load_config(write(tmp_path, MINIMAL + f'tables = "{ranged}"\n', "r.toml"))).name == "layered"
    )


KEY_HEX = "00112233445566778899aabbccddeeff"


def test_the_secoc_table(tmp_path):
    c = load_config(write(tmp_path, MINIMAL + f'[secoc]\nkey = "{KEY_HEX}"\nfreshness_file = "fv.json"\n'))
    assert c.secoc_key == KEY_HEX and c.secoc_freshness_file == str(tmp_path / "fv.json")
    assert c.as_dict()["secoc_key"] == "<set>" and KEY_HEX not in repr(c)
    assert load_config(write(tmp_path, MINIMAL)).secoc_key is None


@pytest.mark.parametrize(
    "table, key, words",
    [
        ('key = "00"', "secoc.key", "32 hex digits"),
        ('key = "' + "00" * 16 + '"', "secoc.key", "all-zero"),
        ("key = 5", "secoc.key", "expected"),
        ('freshness_file = "fv.json"', "secoc.key", "missing required key"),
        (f'key = "{KEY_HEX}"\nfreshnes_file = "x"', "secoc.freshnes_file", "did you mean 'freshness_file'"),
    ],
)
def test_secoc_mistakes_name_the_key_and_never_echo_it(tmp_path, table, key, words):
    msg = error_of(tmp_path, MINIMAL + "[secoc]\n" + table + "\n")
    assert f": {key}:" in msg and words in msg, msg
    assert KEY_HEX not in msg


def test_a_damaged_freshness_file_stops_the_daemon_with_one_message(tmp_path):
    from locirl_hw.runtime.daemon import RobotDaemon

    (tmp_path / "fv.json").write_text("{")
    c = load_config(write(tmp_path, MINIMAL + f'log = ""\n[secoc]\nkey = "{KEY_HEX}"\nfreshness_file = "fv.json"\n'))
    with pytest.raises(RobotConfigError, match="secoc: SecOC freshness file .* cannot be read"):
        RobotDaemon(c)
    assert (tmp_path / "fv.json").read_text() == "{"


def test_the_hil_config_file_carries_the_secoc_key(tmp_path):
    from sim_bus.hil import config_toml

    c = RobotConfig(robot_id=3, bus="virtual:r3", secoc_key=KEY_HEX, secoc_freshness_file=str(tmp_path / "f.json"))
    p = tmp_path / "r3.toml"
    p.write_text(config_toml(c))
    back = load_config(p)
    assert back.secoc_key == KEY_HEX and back.secoc_freshness_file == c.secoc_freshness_file
