"""Hardware in the loop: fig16 through emulated devices, one CAN bus per robot and real daemons.

In-process daemons over python-can ``virtual`` buses, ``locirl run`` processes
over the socketcand gateway; the same over SocketCAN in tests/test_hil_vcan.py.
Timings are measured by tools/bench_hil.py, never asserted here.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from drivers.codec import Codec, default_dbc_path
from drivers.endpoint import FrameSender
from drivers.messages import BaseState, WheelCommand
from locirl_hw.cli import main
from locirl_hw.cli.common import controller_factory
from locirl_hw.pipeline.config import DeploymentRules
from sim_bus.hil import HilOptions, ideal_options, run_hil
from sim_bus.runner import run_direct
from sim_bus.scenario import load_scenario, resolve_scenario, shipped_scenarios

pytestmark = pytest.mark.timeout(120)

#: summary entries that depend on the runner, not on what happened
_RUNNER_KEYS = ("wall_time", "bus", "time_mode", "hil", "daemons")


@pytest.fixture(scope="module")
def fig16():
    return load_scenario(resolve_scenario("fig16"))


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    """A small layered table set, trained in a second (the shipped tables may not exist yet)."""
    from locirl_hw.learning.config import TrainConfig
    from locirl_hw.learning.train import train
    from locirl_hw.params import PhysicalParams
    from locirl_hw.tables.format import TableMeta, save_tables

    cfg = TrainConfig(steps_per_layer=(20000,) * 4, seed=0, n_worlds=512, physical=PhysicalParams())
    tbl, _ = train(cfg)
    path = tmp_path_factory.mktemp("tables") / "small.lcrt"
    save_tables(
        path,
        tbl,
        TableMeta(
            physical=cfg.physical.to_dict(),
            learning=cfg.learning.to_dict(),
            seed=0,
            steps_per_layer=[20000] * 4,
            trainer={},
        ),
    )
    return path


def _same_outcome(a: dict, b: dict) -> dict:
    return {k: v for k, v in a.items() if k not in _RUNNER_KEYS}


def _direct(scenario, controller, tables=None, rules_off=False):
    factory, name = controller_factory(
        controller, None if tables is None else str(tables), rules=DeploymentRules(**_RULES_OFF) if rules_off else None
    )
    return run_direct(scenario, factory, name, seed=0)


#: the deployment rules off (locirl_hw.controllers.layered, .shield), for the quickly trained table:
#: it stalls robots often, and the stalled draws lead fig16's robots onto a goal bearing on a
#: sector boundary, where the daemon's dead-reckoned pose (whole encoder ticks) and the world's
#: true pose fall into neighbouring sectors; the equality is then no longer bit for bit
_RULES_OFF = {"unstick_after": 0, "shield": False}


def _ideal() -> HilOptions:
    return ideal_options()


_SHIPPED = Path(__file__).resolve().parents[1] / "tables" / "default.lcrt"
_CASES = (
    [pytest.param(name, "rules", id=f"{name}-rules") for name in shipped_scenarios()]
    + [pytest.param("fig16", "small", id="fig16-layered-small")]
    + [
        pytest.param(
            name,
            "shipped",
            id=f"{name}-layered-shipped",
            marks=pytest.mark.skipif(not _SHIPPED.exists(), reason="no shipped tables/default.lcrt"),
        )
        for name in shipped_scenarios()
    ]
)


@pytest.mark.parametrize("name, controller", _CASES)
def test_lockstep_ideal_drive_equals_the_direct_run(name, controller, tables):
    """With an ideal drive the CAN run *is* the direct run, bit for bit: every shipped scenario,
    the rules and the layered controller (a small table trained here, and the shipped one), up
    to a goal bearing on a sector boundary (dead reckoning in whole ticks may fall on its other
    side), if the runs part there at all."""
    scenario = load_scenario(resolve_scenario(name))
    tbl = {"rules": None, "small": tables, "shipped": _SHIPPED}[controller]
    ctl = "rules" if controller == "rules" else "layered"
    off = controller == "small"
    hil = run_hil(scenario, controller=ctl, tables=tbl, options=_ideal(), config_overrides=_RULES_OFF if off else None)
    direct = _direct(scenario, ctl, tbl, rules_off=off)
    assert _same_outcome(hil.summary, {}) == _same_outcome(direct.summary, {})
    pos = np.array(direct.recording.positions)
    goals = np.array([r.goal for r in scenario.robots])
    # the daemons decide on a pose dead-reckoned from whole encoder ticks: where a robot's goal
    # bearing lies within a hair of a sector boundary, the two runs may take neighbouring goal
    # sectors, and from that decision on they may part (an arithmetic tie, not a fault); they
    # must be the same up to such a tie, and part nowhere else
    hil_pos = np.array(hil.recording.positions)
    n = min(len(hil_pos), len(pos))
    differ = np.flatnonzero((hil_pos[:n] != pos[:n]).any(axis=(1, 2)))
    if differ.size == 0:
        assert len(hil_pos) == len(pos)
        end = len(pos)
    else:
        end = int(differ[0])  # positions at `end` differ: the decision made at end - 1 did
        parted = (hil_pos[end] != pos[end]).any(axis=-1)  # the robots that moved otherwise
        assert end > 0 and _boundary_tie(pos[end - 1], goals, scenario, parted), (name, end, len(pos))
        end -= 1
    np.testing.assert_array_equal(
        np.array(hil.recording.receptions)[: end + 1], np.array(direct.recording.receptions)[: end + 1]
    )
    # the behaviours, as long as a robot is on its way: once the world has it arrived the direct
    # runner records STOP, while a daemon may need a cycle more to see it from its odometry
    on_way = np.ones(pos.shape[:2], bool)
    on_way[1:] = np.linalg.norm(pos[:-1] - goals, axis=-1) > scenario.params.goal_tolerance + 1e-9
    np.testing.assert_array_equal(
        np.array(hil.recording.behaviours)[:end][on_way[:end]],
        np.array(direct.recording.behaviours)[:end][on_way[:end]],
    )
    assert hil.summary["hil"]["timeouts"] == 0
    for dev in hil.devices:
        assert dev["commands_rejected"] == dev["configs_rejected"] == dev["watchdog_trips"] == 0
        assert dev["heartbeat_goal_id"] == 1  # the goal the simulator sent over CAN is active
        assert dev["frames_unhandled"] == {}


def _boundary_tie(pos: np.ndarray, goals: np.ndarray, scenario, robots: np.ndarray, tol_deg: float = 0.1) -> bool:
    """One of ``robots`` (R,) bool, at ``pos`` (R, 2) and away from its goal, has its body-frame
    goal bearing within ``tol_deg`` of a goal-sector boundary (odd multiples of 22.5 degrees)."""
    heading = np.array([r.heading for r in scenario.robots])
    d = goals - pos
    bearing = np.degrees(np.arctan2(d[:, 1], d[:, 0]) - heading)
    to_boundary = 22.5 - np.abs((bearing - 22.5) % 45.0 - 22.5)  # 0 on a boundary, 22.5 mid-sector
    away = np.linalg.norm(d, axis=-1) > scenario.params.goal_tolerance + 1e-9
    return bool(((to_boundary < tol_deg) & away & robots).any())


def test_lockstep_equals_the_direct_run_with_ir_loss(fig16):
    """``ir_loss`` comes from the world's params and its seeded generator: with losses the
    CAN run is still the direct run (the power-on phase draws from a generator of its own)."""
    import dataclasses

    lossy = dataclasses.replace(fig16, params=fig16.params.with_overrides({"ir_loss": 0.3}))
    hil = run_hil(lossy, controller="rules", options=_ideal(), seed=5)
    factory, name = controller_factory("rules", None)
    direct = run_direct(lossy, factory, name, seed=5)
    np.testing.assert_array_equal(np.array(hil.recording.receptions), np.array(direct.recording.receptions))
    np.testing.assert_array_equal(np.array(hil.recording.positions), np.array(direct.recording.positions))
    assert _same_outcome(hil.summary, {}) == _same_outcome(direct.summary, {})


def _path_deviation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance of a point of trajectory a (T, R, 2) from trajectory b's polyline, per robot."""
    worst = 0.0
    for i in range(a.shape[1]):
        p, q0, q1 = a[:, i], b[:-1, i], b[1:, i]
        d = q1 - q0
        L2 = np.maximum((d * d).sum(-1), 1e-12)
        t = np.clip(((p[:, None] - q0[None]) * d[None]).sum(-1) / L2, 0, 1)
        near = q0[None] + t[..., None] * d[None]
        worst = max(worst, float(np.linalg.norm(p[:, None] - near, axis=-1).min(axis=1).max()))
    return worst


@pytest.mark.parametrize(
    "controller",
    [
        "rules",
        pytest.param(
            "layered", marks=pytest.mark.skipif(not _SHIPPED.exists(), reason="no shipped tables/default.lcrt")
        ),
    ],
)
def test_lockstep_with_acceleration_limits_is_deterministic_and_close_to_direct(fig16, controller):
    """Real wheels need 0.2 s to reach full speed, so every start and turn lags a little and
    the controllers see slightly different situations: the same outcome, paths within 2.5
    robot radii of each other, a little later; and two runs with the same seed are identical.
    (With the shield, a cycle of lag can make a robot wait a cycle for a moving robot where
    the direct run did not: 0.46 m apart at worst on fig16, measured.)
    (The layered case uses the shipped tables: a quickly trained table can be fragile enough
    that the lag turns a clean direct run into a collision.)"""
    tables = _SHIPPED if controller == "layered" else None
    a = run_hil(fig16, controller=controller, tables=tables)
    b = run_hil(fig16, controller=controller, tables=tables)
    np.testing.assert_array_equal(np.array(a.recording.positions), np.array(b.recording.positions))
    assert _same_outcome(a.summary, {}) == _same_outcome(b.summary, {})
    direct = _direct(fig16, controller, tables)
    for key in ("success", "reached", "collisions"):
        assert a.summary[key] == direct.summary[key]
    assert abs(a.summary["time_to_goal"] - direct.summary["time_to_goal"]) <= 2.0
    pa, pd = np.array(a.recording.positions), np.array(direct.recording.positions)
    tol = 2.5 * fig16.params.robot_radius
    assert _path_deviation(pa, pd) <= tol
    assert _path_deviation(pd, pa) <= tol
    np.testing.assert_allclose(pa[-1], pd[-1], atol=fig16.params.goal_tolerance * 2)


def test_processes_over_socketcand_equal_in_process(fig16, tmp_path):
    """Four ``locirl run`` processes on the socketcand gateway: the same deterministic run."""
    proc = run_hil(fig16, controller="rules", bus="socketcand", processes=True, workdir=tmp_path)
    inproc = run_hil(fig16, controller="rules")
    assert proc.summary["success"]
    assert _same_outcome(proc.summary, {}) == _same_outcome(inproc.summary, {})
    np.testing.assert_array_equal(np.array(proc.recording.positions), np.array(inproc.recording.positions))
    assert sorted(p.name for p in tmp_path.glob("robot*.toml")) == [f"robot{i}.toml" for i in (1, 2, 3, 4)]
    # each daemon's fault counters reach the run's summary, from processes as from threads
    for run in (proc, inproc):
        entries = run.summary["daemons"]
        assert sorted(d["robot"] for d in entries) == [1, 2, 3, 4]
        for d in entries:
            assert d["lifecycle"]["faults"] == 0 and d["commands_rejected"] == 0
            assert d["e2e"] and "jumps_refused" in d["sync"] and isinstance(d["watchdog"], dict)
            assert d["decisions"] > 0


def test_killed_daemon_process_is_stopped_by_the_base_watchdog(fig16, tmp_path):
    """kill -9 of robot 1's daemon mid-run: its base stops within 500 ms (+ one cycle) of the
    last command it got, reports WATCHDOG_STOP and an EMCY; the others go on to their goals."""
    state = {"killed_at": None, "trace": []}

    def on_started(sim, daemons):
        def on_cycle(sim, res):
            base = sim.links[0].devices.base
            t = float(sim.world.time[0])
            state["trace"].append(
                (t, sim._dev_time, base.last_command_time, base.standing, sim.world.pos[0, 0].copy(), base.state)
            )
            if state["killed_at"] is None and t >= 3.0:
                daemons.kill(0, signal.SIGKILL)
                state["killed_at"] = t

        sim.on_cycle = on_cycle

    import dataclasses

    opts = HilOptions(step_timeout=1.0)
    short = dataclasses.replace(fig16, duration=30.0)  # robot 2 waits behind the dead robot 1
    res = run_hil(
        short,
        controller="rules",
        bus="socketcand",
        processes=True,
        workdir=tmp_path,
        options=opts,
        on_started=on_started,
    )
    trace = state["trace"]
    kill_i = next(i for i, row in enumerate(trace) if row[0] >= state["killed_at"])
    last_cmd = trace[-1][2]  # device time of the last valid command robot 1's base received
    stopped = [row for row in trace[kill_i:] if row[3]]
    assert stopped, "robot 1 never stopped"
    # device time at the end of the cycle in which the wheels came to rest
    t_stop = stopped[0][1] + 0.05
    assert 0.5 < t_stop - last_cmd <= 0.5 + fig16.params.cycle + 1e-9
    assert trace[-1][5] is BaseState.WATCHDOG_STOP
    # it stays where it stopped
    np.testing.assert_allclose(trace[-1][4], stopped[0][4], atol=1e-9)
    dev = res.devices[0]
    assert dev["watchdog_trips"] == 1 and dev["emcy_sent"] >= 1 and dev["base_state"] == "WATCHDOG_STOP"
    final = np.array(res.recording.positions[-1])
    goals = np.array([r.goal for r in fig16.robots])
    assert (np.linalg.norm(final[2:] - goals[2:], axis=1) <= fig16.params.goal_tolerance).all()
    assert res.summary["hil"]["timeouts"] >= 1


def test_rogue_frames_on_a_robot_bus_are_rejected_and_counted(fig16):
    """Corrupted and replayed wheel commands and configs from a rogue node: counted, not obeyed."""
    rogue = {}

    def on_started(sim, daemons):
        bus = can.Bus(interface="virtual", channel=sim.links[1].channel)
        rogue["bus"] = bus
        sender = FrameSender(Codec(), bus)

        def on_cycle(sim, res):
            if sim.metrics.cycles in (5, 10, 15):
                bad = sender.frame(WheelCommand((15.0, 15.0, 15.0)))
                bad.data[2] ^= 0x01  # wrong CRC
                bus.send(bad)
                msg = can.Message(arbitration_id=0x202, data=bytes(8), is_extended_id=False)
                bus.send(msg)  # a config frame of zeros: CRC wrong

        sim.on_cycle = on_cycle

    try:
        res = run_hil(fig16, controller="rules", options=_ideal(), on_started=on_started)
    finally:
        if "bus" in rogue:
            rogue["bus"].shutdown()
    dev = res.devices[1]
    assert dev["commands_rejected"] == 3 and dev["configs_rejected"] == 3
    assert res.summary["success"] and res.summary["collisions"] == 0
    # the rogue frames did not change the run
    direct = _direct(fig16, "rules")
    np.testing.assert_array_equal(np.array(res.recording.positions), np.array(direct.recording.positions))


def test_realtime_in_process_short_run(fig16):
    """Wall-clock mode: the robots drive on their own timers; the world follows the wheels."""
    import dataclasses

    short = dataclasses.replace(fig16, duration=2.0)
    res = run_hil(short, controller="rules", time_mode="realtime")
    assert res.summary["time_mode"] == "realtime"
    assert res.summary["sim_time"] == pytest.approx(2.0)
    start = np.array([r.start for r in fig16.robots])
    moved = np.linalg.norm(np.array(res.recording.positions[-1]) - start, axis=1)
    assert (moved > 0.2).all()  # about 0.55 m each at 0.3 m/s after the ramp
    assert all(d["commands_ok"] >= 8 for d in res.devices)
    assert res.timing.ticks >= 40


def test_realtime_flood_on_one_robots_bus_leaves_the_others_deciding_on_fresh_windows(fig16):
    """A node floods robot 1's bus at twice what a real bus could carry, from the run's start.
    The other robots, their daemons in the same process, keep deciding on windows younger than
    one cycle and their bases keep being commanded: the flood costs them their share of the
    interpreter, not the coordinator's attention.  Without the flood such a run has no old
    window; with it, the flooding thread and robot 1's reader and daemon keep the interpreter
    busy, and a window the simulator sends more than the fallback grace late now and then
    leaves one cycle without a window younger than one cycle (a zero command, counted), more
    often on a machine busy with other work: hence the bound of one cycle in four, far from a
    starved coordinator (the old shared queue let a flood delay every robot's frames by
    seconds, and nearly every cycle had no young window)."""
    import dataclasses
    import threading

    short = dataclasses.replace(fig16, duration=4.0)
    stop = threading.Event()
    box: dict = {}

    def flood(channel: str) -> None:
        # 8000 frames/s, about twice what a 500 kbit/s bus can carry (a babbling node cannot send
        # faster on a real bus); an unpaced thread on the virtual bus sends many times that and,
        # on a loaded 2-core machine, starves the others of the interpreter, not of the bus
        bus = can.Bus(interface="virtual", channel=channel)
        junk = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False)
        burst, period = 40, 0.005
        try:
            next_t = time.monotonic()
            while not stop.is_set():
                for _ in range(burst):
                    bus.send(junk)
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
        finally:
            bus.shutdown()

    def on_started(sim, daemons):
        box["daemons"] = daemons
        box["thread"] = threading.Thread(target=flood, args=(sim.links[0].channel,), daemon=True)
        box["thread"].start()

    try:
        res = run_hil(short, controller="rules", time_mode="realtime", on_started=on_started)
    finally:
        stop.set()
        if "thread" in box:
            box["thread"].join(timeout=5)
    others = [d.summary() for d in box["daemons"].daemons[1:]]
    seen = [(s["old_window_cycles"], s["decisions"], s["timing"]["latency_ms"]["max"]) for s in others]
    assert all(s["decisions"] >= 10 for s in others), seen
    assert all(s["old_window_cycles"] <= s["decisions"] // 4 for s in others), seen
    devices = [(dev["watchdog_trips"], dev["rx_overruns"]) for dev in res.devices[1:]]
    assert all(trips == 0 and overruns == 0 for trips, overruns in devices), devices
    flooded = box["daemons"].daemons[0].summary()["unrouted"].get("0x555", 0)
    assert flooded > 5000, flooded  # the flood was there, many times robot 1's own traffic
    start = np.array([r.start for r in fig16.robots[1:]])
    moved = np.linalg.norm(np.array(res.recording.positions[-1])[1:] - start, axis=1)
    assert (moved > 0.4).all()


def test_demo_writes_every_output(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--controller", "rules", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in (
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
    ):
        assert key in summary
    assert summary["success"] and summary["scenario"] == "fig16"
    assert json.loads((out / "summary.json").read_text())["reached"] == 4
    for name in ("fig16_trajectories.png", "fig16_commlog.png", "fig16_commlog.csv", "fig16.rrd"):
        assert (out / name).stat().st_size > 0
    db = cantools.database.load_file(str(default_dbc_path()))
    logs = sorted(out.glob("*.log"))
    assert [p.name for p in logs] == [f"fig16_r{i}.log" for i in (1, 2, 3, 4)]
    for p in logs:
        frames = list(can.LogReader(str(p)))
        ids = {m.arbitration_id for m in frames}
        # devices, runtime and simulator (SYNC, goal) frames are all in the log
        assert {0x080, 0x182, 0x282, 0x183, 0x283, 0x201, 0x202, 0x203, 0x701} <= ids
        for m in frames:
            db.decode_message(m.arbitration_id, m.data)
    csv = (out / "fig16_commlog.csv").read_text().splitlines()
    assert csv[0] == "robot,received,kind,start_s,end_s,cycles"
    assert any(line.startswith("1,2,robot,") for line in csv)  # robots 1 and 2 meet head on


def test_wheel_slip_fools_dead_reckoning_not_the_world(fig16):
    """The daemons dead-reckon from the emulated encoders, never from the simulator's truth:
    with 20 % slip each believes it has arrived when it has covered about 80 % of the way."""
    import dataclasses

    from drivers.messages import GoalState

    slippery = dataclasses.replace(fig16, duration=25.0, params=fig16.params.with_overrides({"wheel_slip": 0.2}))
    res = run_hil(slippery, controller="rules", options=_ideal())
    assert not res.summary["success"] and res.summary["reached"] == 0
    assert len(res.devices) == len(fig16.robots) == 4
    for i, (dev, spec) in enumerate(zip(res.devices, fig16.robots)):
        assert dev["heartbeat_goal_state"] == GoalState.REACHED.name  # what robot i believes
        travelled = np.linalg.norm(np.array(res.recording.positions[-1][i]) - spec.start)
        believed = np.linalg.norm(np.array(spec.goal) - spec.start) - fig16.params.goal_tolerance
        assert travelled == pytest.approx(0.8 * believed, abs=0.08)


def test_realtime_processes_over_socketcand_short_run(fig16, tmp_path):
    import dataclasses

    short = dataclasses.replace(fig16, duration=2.0)
    res = run_hil(short, controller="rules", bus="socketcand", processes=True, time_mode="realtime", workdir=tmp_path)
    start = np.array([r.start for r in fig16.robots])
    moved = np.linalg.norm(np.array(res.recording.positions[-1]) - start, axis=1)
    assert (moved > 0.2).all()
    assert all(d["commands_rejected"] == 0 and d["heartbeat_state"] == "ACTIVE" for d in res.devices)


def test_daemon_config_files_hold_absolute_paths(fig16, tmp_path, monkeypatch):
    """A relative --tables or save: path must still name the same file from the config's folder."""
    from locirl_hw.runtime import load_config
    from sim_bus.hil import HilSimulator, ProcessDaemons, robot_configs

    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.lcrt").write_bytes(b"")
    sim = HilSimulator(fig16, HilOptions(bus="virtual"))
    configs = robot_configs(fig16, sim, controller="rules", tables="t.lcrt", telemetry="off")
    pd = ProcessDaemons(configs, tmp_path / "wd")
    loaded = load_config(pd.paths[0])
    assert loaded.tables == str(tmp_path / "t.lcrt")
    assert loaded.bus == sim.daemon_bus(0) and loaded.goal == fig16.robots[0].goal
    assert loaded.start == fig16.robots[0].start and loaded.sync_producer is False
