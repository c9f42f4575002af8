"""The operator's layout (the Rerun blueprint) and the status series it shows, read back from .rrd files.

A blueprint sent to a file sink is a blueprint store in the same .rrd beside the recording
(``RrdReader.blueprints()``); a viewer serving as a live sink keeps the one of every stream.
Rerun analytics are off: tests/conftest.py runs ``rerun analytics disable`` once per run.
"""

from __future__ import annotations

import logging
import math
import socket
import subprocess
import time
import warnings
from pathlib import Path

import pytest
from daemon_fakes import (
    FakeRobot,
    no_leaked_channels,  # noqa: F401 - fixture (used below)
    unique_channel,
)

from locirl_hw import telemetry as tm
from locirl_hw.params import SPEED_LEVELS
from locirl_hw.runtime import Fault, RobotConfig, RobotDaemon
from locirl_hw.telemetry import RobotPaths, new_recording_id, open_telemetry

pytestmark = pytest.mark.timeout(60)

rr_chunk = pytest.importorskip("rerun.chunk")

_SKIP = {"rerun.controls.RowId", "log_time", "blueprint"}


# --- reading back ------------------------------------------------------------------------------


def blueprint_stores(path: Path) -> list[dict[str, dict[str, list]]]:
    """Every blueprint store of one .rrd file, as {entity: {component: last value}}."""
    reader = rr_chunk.RrdReader(str(path))
    out = []
    for store in reader.blueprints():
        entities: dict[str, dict[str, list]] = {}
        for c in reader.stream(store=store).to_chunks():
            b = c.to_record_batch()
            for f in b.schema:
                if f.name not in _SKIP:
                    entities.setdefault(c.entity_path, {})[f.name] = b.column(f.name).to_pylist()[-1]
        out.append(entities)
    return out


def views(bp: dict[str, dict[str, list]]) -> dict[str, dict]:
    """The views a blueprint lays out (reachable from its viewport), by display name:
    class, origin, content queries."""
    [root] = bp["/viewport"]["ViewportBlueprint:root_container"]
    import uuid

    todo = [f"container/{uuid.UUID(bytes=bytes(root))}"]
    found = {}
    while todo:
        part = bp[f"/{todo.pop()}"]
        if "ContainerBlueprint:contents" in part:
            todo += part["ContainerBlueprint:contents"]
            continue
        [name] = part["ViewBlueprint:display_name"]
        [origin] = part["ViewBlueprint:space_origin"]
        [cls] = part["ViewBlueprint:class_identifier"]
        key = next(k for k, v in bp.items() if v is part)
        found[name] = {
            "class": cls,
            "origin": origin,
            "query": bp.get(f"{key}/ViewContents", {}).get("ViewContents:query", ["$origin/**"]),
        }
    return found


def shows(view: dict, entity: str) -> bool:
    """Whether ``view``'s query takes ``entity`` (Rerun's rules: the most specific match
    wins, an exact rule is more specific than a subtree rule of the same path)."""
    best: tuple[int, int, bool] | None = None
    for rule in view["query"]:
        rule = rule.strip().replace("$origin", view["origin"].rstrip("/"))
        include = not rule.startswith("-")
        path = rule.lstrip("+- ").strip()
        subtree = path.endswith("/**")
        base = path[: -len("/**")] if subtree else path
        base = "/" + base.strip("/") if base.strip("/") else ""
        if entity == base or (subtree and (base == "" or entity.startswith(base + "/"))):
            rank = (len(base), 0 if subtree else 1)
            if best is None or rank >= best[:2]:
                best = (*rank, include)
    return best is not None and best[2]


def entities(path: Path) -> set[str]:
    return {c.entity_path for c in rr_chunk.RrdReader(str(path)).stream().to_chunks()}


def temporal(path: Path, entity: str, component: str) -> list[tuple[int | None, object]]:
    """(cycle, value) of every temporal row of one component, in cycle order."""
    rows = []
    for c in rr_chunk.RrdReader(str(path)).stream().to_chunks():
        if c.entity_path != entity or c.is_static:
            continue
        b = c.to_record_batch()
        if component in b.schema.names:
            cyc = b.column("cycle").to_pylist() if "cycle" in b.schema.names else [None] * b.num_rows
            rows += zip(cyc, b.column(component).to_pylist())
    return sorted(rows, key=lambda r: -1 if r[0] is None else r[0])


def static(path: Path, entity: str, component: str) -> list:
    vals = [
        c.to_record_batch().column(component).to_pylist()[-1]
        for c in rr_chunk.RrdReader(str(path)).stream().to_chunks()
        if c.entity_path == entity and c.is_static and component in c.to_record_batch().schema.names
    ]
    assert vals, f"no static {component} on {entity}"
    return vals[-1]


# --- one run: a simulator and two daemons, saving side by side ---------------------------------


def log_run(target: str, rid: str, *, with_world: bool = True) -> None:
    """Two robots for 3 s of simulated time; robot 2 loses its LOCISS board in cycles 5-7."""
    sim = open_telemetry(target, recording_id=rid) if with_world else None
    daemons = {i: open_telemetry(target, recording_id=rid, name=f"robot{i}") for i in (1, 2)}
    if sim is not None:
        sim.log_world_static([((-1.0, 3.5), (5.0, 3.5))], [((2.0, -1.0), 0.25)])
    for k in range(16):
        t = 0.2 * k
        pos = [[0.1 * k, 0.0], [4.0 - 0.05 * k, 0.0]]
        if sim is not None:
            sim.log_robots(t, [1, 2], pos, 0.2, [[4.0, 0.0], [0.0, 0.0]], cycle=k)
            sim.log_receptions(t, [1, 2], pos, [[2] + [0] * 7, [0] * 8], cycle=k)
        for i, d in daemons.items():
            lost = i == 2 and LOST[0] <= k < LOST[1]
            d.log_daemon_cycle(
                t,
                i,
                (*pos[i - 1], 0.0),
                "SAFE_STOP" if lost else "ACTIVE",
                {"final": 3, "stalled": False, "shielded": False, "sidestepped": False, "following": False},
                {"locis.ok": k},
                0.2,
                0.001,
                cycle=k,
                neighbours=[(3 - i, *pos[2 - i], 0.1)],
            )
            d.log_daemon_status(
                t,
                i,
                faults=[Fault.LOCISS_SILENT.value] if lost else [],
                speed=0.0 if lost else SPEED_LEVELS[-1],
                counters={
                    "safe_stop_cycles": sum(i == 2 and LOST[0] <= j < LOST[1] for j in range(k + 1)),
                    "e2e.locis": 0,
                },
                cycle=k,
            )
    if sim is not None:
        sim.log_collision(3.0, [1, 2], (1.5, 0.0), cycle=15)
    for tel in [*daemons.values(), *([sim] if sim is not None else [])]:
        tel.close()


#: the cycles in which robot 2 is in SAFE_STOP, LOCISS silent
LOST = (5, 8)


@pytest.fixture
def run(tmp_path):
    rid = new_recording_id()
    log_run(f"save:{tmp_path / 'run.rrd'}", rid)
    return rid, sorted(tmp_path.glob("run*.rrd"))


def test_every_file_of_a_run_holds_the_same_blueprint_once(run):
    rid, files = run
    assert [f.name for f in files] == ["run.robot1.rrd", "run.robot2.rrd", "run.rrd"]
    layouts = []
    for f in files:
        reader = rr_chunk.RrdReader(str(f))
        [store] = reader.blueprints()
        assert store.application_id == "locirl"
        assert [r.recording_id for r in reader.recordings()] == [rid]
        [bp] = blueprint_stores(f)
        layouts.append(bp)
    # fixed view ids and the same contents: whichever stream's blueprint a viewer takes last
    assert layouts[0] == layouts[1] == layouts[2]


def test_the_blueprint_lays_out_the_operator_views(run):
    _, files = run
    [bp] = blueprint_stores(files[0])
    v = views(bp)
    assert {name: view["class"] for name, view in v.items()} == {
        tm.VIEW_MAP: "2D",
        tm.VIEW_LIFECYCLE: "StateTimeline",
        tm.VIEW_SPEEDS: "TimeSeries",
        tm.VIEW_COUNTERS: "TimeSeries",
        tm.VIEW_EVENTS: "TextLog",
    }
    assert bp["/time_panel"]["TimePanelBlueprint:timeline"] == ["sim"]


def test_each_view_shows_the_entities_logged_for_it(run):
    _, files = run
    logged = set().union(*(entities(f) for f in files))
    v = views(blueprint_stores(files[0])[0])
    robots = [RobotPaths.of(i) for i in (1, 2)]

    def shown(name: str) -> set[str]:
        return {e for e in logged if shows(v[name], e)}

    speeds = {f"/{p}" for r in robots for p in (r.speed_commanded, r.speed_odometry)} | {f"/{tm.WORLD_SPEEDS}"}
    assert speeds <= logged and shown(tm.VIEW_SPEEDS) == speeds  # the speeds and nothing else
    counters = {f"/{r.counters}" for r in robots}
    assert counters <= logged and shown(tm.VIEW_COUNTERS) == counters
    states = {f"/{p}" for r in robots for p in (r.lifecycle, r.faults)}
    assert states <= logged and states <= shown(tm.VIEW_LIFECYCLE)
    world = {f"/{p}" for p in (tm.WORLD_WALLS, tm.WORLD_OBSTACLES, tm.WORLD_ROBOTS, tm.WORLD_GOALS, tm.WORLD_TRAILS)}
    world |= {f"/{p}" for p in (tm.WORLD_LINKS, tm.WORLD_REFLECTIONS, tm.WORLD_COLLISIONS)}
    believed = {f"/{p}" for r in robots for p in (r.pose, r.ranging)}
    on_map = shown(tm.VIEW_MAP)
    assert world | believed <= logged and world | believed <= on_map
    assert not on_map & (speeds | counters), "no time series on the map"
    texts = {f"/{tm.WORLD_EVENTS}"} | {f"/{r.state}" for r in robots}
    assert texts <= logged and texts <= shown(tm.VIEW_EVENTS)


def test_lifecycle_faults_speeds_and_counters_round_trip(run):
    _, files = run
    r1, r2 = RobotPaths.of(1), RobotPaths.of(2)
    d1, d2, world = files
    assert temporal(d2, f"/{r2.lifecycle}", "StateChange:state") == [
        (0, ["ACTIVE"]),
        (LOST[0], ["SAFE_STOP"]),
        (LOST[1], ["ACTIVE"]),
    ]
    assert temporal(d2, f"/{r2.faults}", "StateChange:state") == [
        (0, [tm.NO_FAULT]),
        (LOST[0], [Fault.LOCISS_SILENT.value]),
        (LOST[1], [tm.NO_FAULT]),
    ]
    assert [s for _, s in temporal(d1, f"/{r1.faults}", "StateChange:state")] == [[tm.NO_FAULT]]
    assert static(d2, f"/{r2.lifecycle}", "StateConfiguration:values") == list(tm.LIFECYCLE_COLORS)
    texts = sorted((c, s[0]) for c, s in temporal(d2, f"/{r2.state}", "TextLog:text"))
    assert texts == [
        (0, "ACTIVE"),
        (LOST[0], "ACTIVE -> SAFE_STOP"),
        (LOST[0], f"faults: {Fault.LOCISS_SILENT.value}"),
        (LOST[1], "SAFE_STOP -> ACTIVE"),
        (LOST[1], "faults cleared"),
    ]
    assert static(d2, f"/{r2.counters}", "SeriesLines:names") == ["R2 safe_stop_cycles", "R2 e2e.locis"]
    counts = temporal(d2, f"/{r2.counters}", "Scalars:scalars")
    assert len(counts) == 16 and counts[-1][1] == [LOST[1] - LOST[0], 0.0]
    commanded = temporal(d2, f"/{r2.speed_commanded}", "Scalars:scalars")
    assert [c for c, v in commanded if v == [0.0]] == list(range(*LOST))
    assert {v[0] for c, v in commanded if not LOST[0] <= c < LOST[1]} == {SPEED_LEVELS[-1]}
    # dead-reckoned speed: from one pose to the next (robot 1 drives 0.1 m per 0.2 s cycle)
    odometry = temporal(d1, f"/{r1.speed_odometry}", "Scalars:scalars")
    assert [c for c, _ in odometry] == list(range(1, 16))
    assert all(v[0] == pytest.approx(0.1 / 0.2) for _, v in odometry)
    # true speeds from the simulator's positions: robot 2 drives 0.05 m per cycle
    assert static(world, f"/{tm.WORLD_SPEEDS}", "SeriesLines:names") == ["R1 true", "R2 true"]
    true = temporal(world, f"/{tm.WORLD_SPEEDS}", "Scalars:scalars")
    assert len(true) == 15 and all(v == pytest.approx([0.5, 0.25]) for _, v in true)


def test_a_blueprint_that_cannot_be_sent_costs_the_layout_only(tmp_path, monkeypatch, caplog):
    import rerun as rr

    def refuse(self, *a, **kw):
        raise RuntimeError("no blueprint today")

    monkeypatch.setattr(rr.RecordingStream, "send_blueprint", refuse)
    with caplog.at_level(logging.WARNING, logger="locirl_hw.telemetry"):
        tel = open_telemetry(f"save:{tmp_path / 'r.rrd'}", recording_id="r", name="robot1")
        tel.log_daemon_cycle(0.0, 1, (0.0, 0.0, 0.0), "ACTIVE", {}, {}, 0.2, 0.0, cycle=0)
        tel.log_daemon_status(0.0, 1, faults=[], speed=0.1, counters={"safe_stop_cycles": 0}, cycle=0)
        tel.close()
    assert isinstance(tel, tm.RerunTelemetry) and not tel.blueprint_sent
    assert [r.getMessage() for r in caplog.records if "blueprint" in r.getMessage()] != []
    written = tmp_path / "r.robot1.rrd"
    assert rr_chunk.RrdReader(str(written)).blueprints() == []
    assert {f"/{RobotPaths.of(1).pose}", f"/{RobotPaths.of(1).counters}"} <= entities(written)


# --- several daemons, one viewer ------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_daemons_streaming_live_with_one_recording_id_land_in_one_recording(tmp_path):
    """Robots with no simulator, each its own process in the field, connect to one viewer
    (here a loopback sink that saves what it receives): one recording, per-robot paths,
    and every stream's blueprint the same."""
    port, sink = free_port(), tmp_path / "live.rrd"
    proc = subprocess.Popen(
        [str(tm._rerun_executable()), "--bind", "127.0.0.1", "--port", str(port), "--save", str(sink)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 20
        while not tm._listening(port):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        rid = new_recording_id()
        log_run(f"connect:rerun+http://127.0.0.1:{port}/proxy", rid, with_world=False)
        want = {f"/{p}" for i in (1, 2) for p in vars(RobotPaths.of(i)).values()}  # every path of both
        while True:  # the sink writes asynchronously
            try:
                with warnings.catch_warnings():  # a file still being streamed has no footer
                    warnings.simplefilter("ignore")
                    reader = rr_chunk.RrdReader(str(sink))
                    recordings, layouts = reader.recordings(), blueprint_stores(sink)
                    logged = entities(sink)
                if want <= logged and len(layouts) == 2:
                    break
            except (OSError, ValueError, RuntimeError):
                pass  # RuntimeError: the reader met a frame the sink has not finished writing
            assert time.monotonic() < deadline, "the live sink never got both daemons"
            time.sleep(0.1)
        assert [(r.recording_id, r.application_id) for r in recordings] == [(rid, "locirl")]
        assert layouts[0] == layouts[1]
        assert not any(e.startswith(f"/{tm.WORLD}") for e in logged)
    finally:
        proc.kill()
        proc.wait(timeout=5)


# --- a daemon's own counters and lifecycle ------------------------------------------------------------


@pytest.mark.usefixtures("no_leaked_channels")
def test_a_daemon_logs_its_lifecycle_faults_speeds_and_counters(tmp_path):
    channel = unique_channel("blueprint-daemon")
    config = RobotConfig(
        robot_id=1,
        bus=f"virtual:{channel}",
        time_mode="lockstep",
        controller="rules",
        log=None,
        goal=(10.0, 0.0),
        telemetry=f"save:{tmp_path / 'run.rrd'}",
        recording_id="r-blueprint",
    )
    fake = FakeRobot(channel, robot_id=1)
    daemon = RobotDaemon(config)
    daemon.start()
    try:
        for _ in range(4):
            fake.step()
        for _ in range(3):  # the board falls silent: SAFE_STOP from the second cycle
            fake.step(locis=False)
        for _ in range(5):
            fake.step()
    finally:
        daemon.stop()
        fake.drain(0.05)
        fake.close()
    path, paths = tmp_path / "run.robot1.rrd", RobotPaths.of(1)
    assert len(rr_chunk.RrdReader(str(path)).blueprints()) == 1
    lifecycle = [s[0] for _, s in temporal(path, f"/{paths.lifecycle}", "StateChange:state")]
    assert lifecycle[-3:] == ["ACTIVE", "SAFE_STOP", "ACTIVE"]
    faults = [s[0] for _, s in temporal(path, f"/{paths.faults}", "StateChange:state")]
    assert Fault.LOCISS_SILENT.value in faults and faults[-1] == tm.NO_FAULT
    names = static(path, f"/{paths.counters}", "SeriesLines:names")
    last = dict(zip(names, temporal(path, f"/{paths.counters}", "Scalars:scalars")[-1][1]))
    assert last["R1 safe_stop_cycles"] == daemon.counters.safe_stop_cycles > 0
    assert {"R1 fault_cycles", "R1 e2e.locis", "R1 e2e.encoders", "R1 encoder_faults"} <= set(last)
    assert all(math.isfinite(v) for v in last.values())
    commanded = {v[0] for _, v in temporal(path, f"/{paths.speed_commanded}", "Scalars:scalars")}
    assert 0.0 in commanded and commanded - {0.0} and commanded <= set(SPEED_LEVELS)
