"""Telemetry: spec strings, Rerun imported only when on, .rrd contents read back, long runs."""

from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from locirl_hw import telemetry as tm
from locirl_hw.telemetry import (
    NullTelemetry,
    RerunTelemetry,
    Telemetry,
    TelemetrySpec,
    new_recording_id,
    open_telemetry,
    parse_spec,
    per_process_path,
)

pytestmark = pytest.mark.timeout(30)

REPO = Path(__file__).resolve().parents[1]
# Rerun analytics are off: tests/conftest.py runs ``rerun analytics disable`` once per run


# --- spec strings ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, kind, target",
    [
        ("off", "off", None),
        (" off ", "off", None),
        ("spawn", "spawn", None),
        ("save:out/run.rrd", "save", "out/run.rrd"),
        ("save:C:\\runs\\a.rrd", "save", "C:\\runs\\a.rrd"),
        ("connect:rerun+http://127.0.0.1:9876/proxy", "connect", "rerun+http://127.0.0.1:9876/proxy"),
        ("connect:rerun://localhost:9877", "connect", "rerun://localhost:9877"),
    ],
)
def test_parse_spec_accepts(spec, kind, target):
    parsed = parse_spec(spec)
    assert parsed == TelemetrySpec(kind, target)
    assert parsed.enabled is (kind != "off")
    assert parse_spec(str(parsed)) == parsed


@pytest.mark.parametrize(
    "spec",
    [
        "",
        "on",
        "OFF",
        "none",
        "save",
        "save:",
        "save:  ",
        "connect",
        "connect:",
        "connect:http://127.0.0.1:9876",
        "connect:rerun+http://",
        "connect:rerun+http://h:99999/proxy",
        "spawn:9876",
        "file:x.rrd",
        "offline",
    ],
)
def test_parse_spec_rejects_with_a_clear_message(spec):
    with pytest.raises(
        ValueError,
        match=r"telemetry spec .*(expected off, save:PATH, connect:URL"
        r" or spawn|needs)",
    ):
        parse_spec(spec)


def test_parse_spec_rejects_non_strings():
    with pytest.raises(TypeError):
        parse_spec(None)  # type: ignore[arg-type]


def test_per_process_path():
    assert per_process_path("out/run.rrd", None) == Path("out/run.rrd")
    assert per_process_path("out/run.rrd", "robot3") == Path("out/run.robot3.rrd")
    assert per_process_path("out/run", "robot3") == Path("out/run.robot3.rrd")
    with pytest.raises(ValueError):
        per_process_path("out/run.rrd", "../x")


# --- off means off ------------------------------------------------------------------------


def test_off_is_a_null_telemetry():
    t = open_telemetry("off", recording_id="whatever", name="robot1")
    assert isinstance(t, NullTelemetry) and isinstance(t, Telemetry)
    assert t.enabled is False
    t.log_daemon_cycle(0.0, 1, (0, 0, 0), "INIT", {}, {}, 0.2, 0.0)
    t.log_daemon_status(0.0, 1, faults=["locis_silent"], speed=0.0, counters={"safe_stop_cycles": 1})
    t.close()


OFF_CHILD = """
import sys
from locirl_hw.telemetry import open_telemetry
with open_telemetry('off', recording_id='r', name='robot1') as t:
    t.log_world_static([((0, 0), (1, 0))], [((1, 1), 0.2)])
    t.log_robots(0.0, [1], [[0, 0]], 0.2, [[1, 1]], cycle=0)
    t.log_receptions(0.0, [1], [[0, 0]], [[0] * 8])
    t.log_collision(0.0, [1], (0, 0))
    t.log_daemon_cycle(0.0, 1, (0, 0, 0), 'INIT', {'goal': 3}, {'crc': 0}, 0.2, 0.0, cycle=0)
    t.log_daemon_status(0.0, 1, faults=['locis_silent'], speed=0.0, counters={'safe_stop_cycles': 1}, cycle=0)
loaded = sorted(m for m in sys.modules if m == 'rerun' or m.startswith(('rerun.', 'rerun_')))
print(loaded)
"""


def test_off_never_imports_rerun():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p))
    out = subprocess.run([sys.executable, "-c", OFF_CHILD], env=env, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# --- reading .rrd files back ----------------------------------------------------------------


def read_rrd(path: Path):
    """(store entry, {entity: [(is_static, {column: pylist})]}) of one .rrd file."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    [store] = reader.recordings()
    chunks: dict[str, list] = {}
    for c in reader.stream().to_chunks():
        b = c.to_record_batch()
        cols = {}
        for f in b.schema:
            if f.name in ("log_time", "rerun.controls.RowId"):
                continue
            col = b.column(f.name)
            cols[f.name] = col.cast("int64").to_pylist() if f.name == "sim" else col.to_pylist()
        chunks.setdefault(c.entity_path, []).append((c.is_static, cols))
    return store, chunks


def temporal(chunks, entity: str, component: str) -> list[tuple[float, int | None, object]]:
    """(sim seconds, cycle, value) rows of one component, in sim-time order."""
    rows = []
    for is_static, cols in chunks.get(entity, []):
        if is_static or component not in cols:
            continue
        cyc = cols.get("cycle", [None] * len(cols[component]))
        rows += [(ns / 1e9, c, v) for ns, c, v in zip(cols["sim"], cyc, cols[component])]
    return sorted(rows, key=lambda r: r[0])


def static(chunks, entity: str, component: str) -> list:
    """The instances of a static component (its last logged row)."""
    vals = [cols[component] for is_static, cols in chunks.get(entity, []) if is_static and component in cols]
    assert vals, f"no static {component} on {entity}"
    return vals[-1][-1]


BEHAVIOURS = {"goal": 9, "single": [9, 9, 17, None, 9, 9, 9, 9], "groups": [17, 9, 9], "final": 17}


@pytest.fixture
def run_files(tmp_path):
    """A simulator and two daemons of one run, in one process, saving side by side."""
    rid = new_recording_id()
    target = f"save:{tmp_path / 'run' / 'demo.rrd'}"
    sim = open_telemetry(target, recording_id=rid)
    d1 = open_telemetry(target, recording_id=rid, name="robot1")
    d2 = open_telemetry(target, recording_id=rid, name="robot2")
    assert isinstance(sim, RerunTelemetry) and sim.enabled
    ids = [1, 2]
    sim.log_world_static([((-1.0, 3.5), (5.0, 3.5))], [((2.0, -1.0), 0.25), ((3.0, 0.0), 0.1)])
    for k in range(11):  # 2 s of simulated time
        t = 0.2 * k
        pos = np.array([[0.1 * k, 0.0], [4.0 - 0.1 * k, 0.0]])
        sim.log_robots(t, ids, pos, 0.2, [[4.0, 0.0], [0.0, 0.0]], cycle=k)
        senders = np.zeros((2, 8), dtype=np.int64)
        senders[0, 0] = 2  # robot 1 receives robot 2 on its channel 0
        senders[1, 4] = 2  # robot 2 sees a reflection on channel 4 (own id)
        sim.log_receptions(t, ids, pos, senders, cycle=k)
        state = "INIT" if k < 2 else "ACTIVE"
        d1.log_daemon_cycle(
            t,
            1,
            (0.1 * k + 0.01, 0.02, 0.0),
            state,
            {**BEHAVIOURS, "stalled": k >= 8, "shielded": k in (3, 5), "sidestepped": k == 5, "following": k == 9},
            {"crc_errors": 0, "lost": k // 5},
            0.2,
            0.003,
            cycle=k,
            neighbours=[(2, 4.0 - 0.1 * k, 0.05, 0.06)] if k < 6 else [],
        )
        d2.log_daemon_cycle(
            t, 2, (4.0 - 0.1 * k, 0.0, math.pi), "ACTIVE", {"final": 1}, {}, 0.2, 0.004
        )  # no cycle number: no 'cycle' time
    sim.log_collision(2.0, [1, 2], (2.0, 0.0), cycle=10)
    sim.log_collision(2.0, [2], (3.0, 0.3), cycle=10)
    for t in (sim, d1, d2):
        t.close()
        t.close()  # idempotent
    d1.log_daemon_cycle(9.0, 1, (0, 0, 0), "LATE", {}, {}, 0.2, 0.0)  # after close: ignored
    return rid, tmp_path / "run"


def test_one_recording_id_one_file_per_process(run_files):
    rid, out = run_files
    names = sorted(p.name for p in out.iterdir())
    assert names == ["demo.robot1.rrd", "demo.robot2.rrd", "demo.rrd"]
    for p in out.iterdir():
        store, _ = read_rrd(p)
        assert store.recording_id == rid and store.application_id == "locirl"


def test_daemon_view_round_trip(run_files):
    _, out = run_files
    _, ch = read_rrd(out / "demo.robot1.rrd")
    assert not any(e.startswith("/world") for e in ch), "a daemon logs only its own view"
    pose = temporal(ch, "/robots/1/pose", "Points2D:positions")
    assert len(pose) == 11
    t, cyc, [[x, y]] = pose[4]
    assert t == pytest.approx(0.8) and cyc == 4
    assert x == pytest.approx(0.41) and y == pytest.approx(0.02)
    assert static(ch, "/robots/1/pose", "Points2D:labels") == ["R1 odom"]
    odo = temporal(ch, "/robots/1/odometry", "Scalars:scalars")
    assert odo[10][2] == pytest.approx([1.01, 0.02, 0.0])
    assert static(ch, "/robots/1/odometry", "SeriesLines:names") == ["x", "y", "theta"]
    states = temporal(ch, "/robots/1/state", "TextLog:text")
    assert [(round(t, 6), s) for t, _, s in states] == [(0.0, ["INIT"]), (0.4, ["INIT -> ACTIVE"])]
    e2e = temporal(ch, "/robots/1/e2e", "Scalars:scalars")
    assert static(ch, "/robots/1/e2e", "SeriesLines:names") == ["crc_errors", "lost"]
    assert [v for _, _, v in e2e] == [[0.0, k // 5] for k in range(11)]
    names = static(ch, "/robots/1/behaviour", "SeriesLines:names")
    assert names == ["b_g"] + [f"s{n}" for n in range(8)] + ["A", "B", "C", "b"]
    beh = temporal(ch, "/robots/1/behaviour", "Scalars:scalars")[0][2]
    assert beh[:3] == [9, 9, 9] and beh[3] == 17 and math.isnan(beh[4]) and beh[-4:] == [17, 9, 9, 17]
    timing = temporal(ch, "/robots/1/timing", "Scalars:scalars")
    assert timing[0][2] == pytest.approx([0.2, 0.003])
    assert static(ch, "/robots/1/rules", "SeriesLines:names") == ["stalled", "shielded", "sidestepped", "following"]
    rules = [v for _, _, v in temporal(ch, "/robots/1/rules", "Scalars:scalars")]
    assert rules[3] == [0.0, 1.0, 0.0, 0.0] and rules[5] == [0.0, 1.0, 1.0, 0.0]
    assert rules[9] == [1.0, 0.0, 0.0, 1.0]
    assert len(rules) == 11
    seen = temporal(ch, "/robots/1/ranging", "Points2D:positions")
    assert len(seen) == 11 and seen[2][2][0] == pytest.approx([3.8, 0.05])
    assert temporal(ch, "/robots/1/ranging", "Points2D:labels")[0][2] == ["R1 sees R2"]
    assert not seen[8][2], "nothing tracked: the estimate is cleared"

    _, ch2 = read_rrd(out / "demo.robot2.rrd")
    beh2 = temporal(ch2, "/robots/2/behaviour", "Scalars:scalars")
    assert all(math.isnan(v) for v in beh2[0][2][:-1]) and beh2[0][2][-1] == 1
    assert "/robots/2/e2e" not in ch2 and "/robots/2/rules" not in ch2  # no flags given: no series
    assert all(c is None for _, c, _ in temporal(ch2, "/robots/2/pose", "Points2D:positions"))
    assert temporal(ch2, "/robots/2/odometry", "Scalars:scalars")[0][2][2] == pytest.approx(math.pi)


def test_world_round_trip(run_files):
    _, out = run_files
    _, ch = read_rrd(out / "demo.rrd")
    assert not any(e.startswith("/robots") for e in ch)
    assert static(ch, "/world/walls", "LineStrips2D:strips") == [[[-1.0, 3.5], [5.0, 3.5]]]
    assert static(ch, "/world/obstacles", "Points2D:radii") == pytest.approx([0.25, 0.1])
    robots = temporal(ch, "/world/robots", "Points2D:positions")
    assert len(robots) == 11 and np.allclose(robots[3][2], [[0.3, 0.0], [3.7, 0.0]])
    assert static(ch, "/world/robots", "Points2D:labels") == ["R1", "R2"]
    goals = temporal(ch, "/world/goals", "Points2D:positions")
    assert len(goals) == 1, "unchanged goals are logged once"
    trails = temporal(ch, "/world/trails", "LineStrips2D:strips")
    assert [t for t, _, _ in trails] == pytest.approx([0.0, 1.0, 2.0])  # once per trail_period
    assert np.allclose(trails[-1][2][0], [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    links = temporal(ch, "/world/receptions/links", "LineStrips2D:strips")
    assert links[0][2] == [[[0.0, 0.0], [4.0, 0.0]]]  # robot 1 -> robot 2
    arrows = temporal(ch, "/world/receptions/obstacles", "Arrows2D:vectors")
    [[vx, vy]] = arrows[0][2]
    assert vx == pytest.approx(-0.35) and abs(vy) < 1e-9  # channel 4 of robot 2, heading 0
    assert temporal(ch, "/world/receptions/obstacles", "Arrows2D:origins")[0][2] == [[4.0, 0.0]]
    events = [v[0] for _, _, v in temporal(ch, "/world/events", "TextLog:text")]
    assert events[0].startswith("collision: R1-R2") and "wall/obstacle" in events[1]
    marks = temporal(ch, "/world/collisions", "Points2D:positions")
    assert np.allclose(marks[-1][2], [[2.0, 0.0], [3.0, 0.3]])


def test_receptions_with_headings_and_unknown_senders(tmp_path):
    with open_telemetry(f"save:{tmp_path / 'r.rrd'}", recording_id="r") as t:
        senders = np.zeros((2, 8), dtype=np.int64)
        senders[0, 2] = 5  # robot id 5 gets its own id on channel 2: a reflection
        senders[0, 3] = 7  # robot 7 is not among ids: not drawn
        senders[1, 1] = 5  # robot id 9 receives robot id 5
        t.log_receptions(1.0, [5, 9], [[0, 0], [1, 1]], senders, headings=[math.pi / 2, 0.0])
    _, ch = read_rrd(tmp_path / "r.rrd")
    assert temporal(ch, "/world/receptions/links", "LineStrips2D:strips")[0][2] == [[[1.0, 1.0], [0.0, 0.0]]]
    [[vx, vy]] = temporal(ch, "/world/receptions/obstacles", "Arrows2D:vectors")[0][2]
    assert vx == pytest.approx(-0.35) and vy == pytest.approx(0.0, abs=1e-9)  # pi/2 + 2 * 45 deg


def test_several_telemetries_leave_the_global_recording_alone(tmp_path):
    import rerun as rr

    a = open_telemetry(f"save:{tmp_path / 'a.rrd'}", recording_id="same")
    b = open_telemetry(f"save:{tmp_path / 'a.rrd'}", recording_id="same", name="robot1")
    assert rr.get_global_data_recording() is None
    a.close()
    b.close()


# --- live sinks ------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_with_nobody_listening_fails_fast(monkeypatch):
    """The port is probed before Rerun is asked to connect (which would block for seconds)."""
    import rerun as rr

    made = []
    monkeypatch.setattr(
        rr,
        "RecordingStream",
        lambda *a, **kw: (
            made.append(a) or pytest.fail("a recording stream was made for a connect URL nobody listens on")
        ),
    )
    with pytest.raises(ConnectionError, match="nothing answers"):
        open_telemetry(f"connect:rerun+http://127.0.0.1:{free_port()}/proxy", recording_id="r")
    assert made == []


def test_spawned_loopback_viewer_and_connect():
    port = free_port()
    proc = tm.spawn_viewer(port, headless=True)
    try:
        assert proc is not None
        assert tm.spawn_viewer(port, headless=True) is None  # reuses the running viewer
        if shutil.which("ss"):
            out = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
            listening = [line for line in out.splitlines() if f":{port} " in line]
            assert listening and all("127.0.0.1:" in line for line in listening), listening
        rid = new_recording_id()
        for name in (None, "robot1"):
            t = open_telemetry(
                f"connect:rerun+http://127.0.0.1:{port}/proxy", recording_id=rid, name=name, flush_timeout=5.0
            )
            t.log_robots(0.0, [1], [[0, 0]], 0.2, [[1, 1]])
            t.log_daemon_cycle(0.0, 1, (0, 0, 0), "INIT", {"final": 3}, {"lost": 0}, 0.2, 0.0)
            t.close()
        t = open_telemetry("spawn", recording_id=rid, viewer_port=port)  # finds it, connects
        t.close()
        assert proc.poll() is None
    finally:
        if proc is not None:
            proc.kill()
            proc.wait(timeout=5)


def test_connect_streams_of_one_run_merge_live(tmp_path):
    """Simulator and daemon stream to one loopback sink; it holds one recording with both."""
    port, sink = free_port(), tmp_path / "live.rrd"
    proc = subprocess.Popen(
        [str(tm._rerun_executable()), "--bind", "127.0.0.1", "--port", str(port), "--save", str(sink)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 10
        while not tm._listening(port):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        rid, url = new_recording_id(), f"connect:rerun+http://127.0.0.1:{port}/proxy"
        sim = open_telemetry(url, recording_id=rid)
        daemon = open_telemetry(url, recording_id=rid, name="robot1")
        sim.log_robots(0.0, [1], [[0.0, 0.0]], 0.2, [[1.0, 1.0]], cycle=0)
        daemon.log_daemon_cycle(0.0, 1, (0.5, 0.0, 0.0), "INIT", {"final": 3}, {"lost": 2}, 0.2, 0.0, cycle=0)
        sim.close()
        daemon.close()
        want = {"/world/robots", "/robots/1/pose", "/robots/1/e2e"}
        while True:  # the sink writes asynchronously
            try:
                with warnings.catch_warnings():  # a file still being streamed has no footer
                    warnings.simplefilter("ignore")
                    store, ch = read_rrd(sink)
                if want <= set(ch):
                    break
            except (OSError, ValueError, AssertionError, RuntimeError):
                pass  # RuntimeError: the reader met a frame the sink has not finished writing
            assert time.monotonic() < deadline + 5, "the live sink never got both streams"
            time.sleep(0.1)
        assert store.recording_id == rid
        assert temporal(ch, "/robots/1/e2e", "Scalars:scalars")[0][2] == [2.0]
    finally:
        proc.kill()
        proc.wait(timeout=5)


# --- many cycles -----------------------------------------------------------------------------


def test_a_long_run_keeps_every_cycle_and_logs_states_and_names_once(tmp_path):
    """Per-cycle series get a row per cycle; labels, series names and unchanged states do not."""
    n = 200
    e2e = {"crc_errors": 0, "lost": 0, "repeated": 0, "timeouts": 0}
    with open_telemetry(f"save:{tmp_path / 'long.rrd'}", recording_id="c", name="robot1") as t:
        t.log_daemon_cycle(0.0, 1, (0, 0, 0), "INIT", BEHAVIOURS, e2e, 0.2, 0.0, cycle=0)
        for k in range(1, n + 1):
            t.log_daemon_cycle(0.2 * k, 1, (0.001 * k, 0.0, 0.0), "ACTIVE", BEHAVIOURS, e2e, 0.2, 0.001, cycle=k)
    _, ch = read_rrd(tmp_path / "long.robot1.rrd")
    pose = temporal(ch, "/robots/1/pose", "Points2D:positions")
    assert [c for _, c, _ in pose] == list(range(n + 1))
    assert pose[-1][2][0] == pytest.approx([0.001 * n, 0.0])
    assert len(temporal(ch, "/robots/1/e2e", "Scalars:scalars")) == n + 1
    states = temporal(ch, "/robots/1/state", "TextLog:text")
    assert [s for _, _, s in states] == [["INIT"], ["INIT -> ACTIVE"]]
    assert sum(is_static for is_static, cols in ch["/robots/1/pose"] if "Points2D:labels" in cols) == 1
    assert static(ch, "/robots/1/e2e", "SeriesLines:names") == list(e2e)
