"""HIL telemetry: the simulator's ground truth and every daemon's view in one Rerun recording.

The saved .rrd files are read back with ``rerun.chunk.RrdReader`` (Rerun analytics
are off: tests/conftest.py runs ``rerun analytics disable``).
"""

from __future__ import annotations

import numpy as np
import pytest

from locirl_hw import telemetry as tm
from locirl_hw.telemetry import RobotPaths
from sim_bus.hil import run_hil
from sim_bus.scenario import load_scenario, resolve_scenario

pytestmark = pytest.mark.timeout(120)

rr_chunk = pytest.importorskip("rerun.chunk")


def _chunks(path):
    return rr_chunk.RrdReader(str(path)).stream().to_chunks()


def _rows(chunks, entity, column):
    """(sim time, value) of every temporal row of ``entity``'s ``column``, in time order."""
    out = []
    for c in chunks:
        if c.entity_path != entity or c.is_static:
            continue
        rb = c.to_record_batch()
        if column not in rb.schema.names:
            continue
        for t, v in zip(rb.column("sim").to_pylist(), rb.column(column).to_pylist()):
            out.append((t, v))
    out.sort(key=lambda tv: tv[0])
    return out


def _seconds(t):
    return t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9


@pytest.fixture(scope="module")
def fig16():
    return load_scenario(resolve_scenario("fig16"))


def test_in_process_run_one_file_ground_truth_and_daemon_views(fig16, tmp_path):
    path = tmp_path / "run.rrd"
    res = run_hil(fig16, controller="rules", telemetry=f"save:{path}")
    reader = rr_chunk.RrdReader(str(path))
    [rec] = reader.recordings()
    chunks = reader.stream().to_chunks()
    entities = {c.entity_path for c in chunks}
    for e in ("/world/walls", "/world/robots", "/world/goals", "/world/trails", "/world/receptions/links"):
        assert e in entities
    for rid in (1, 2, 3, 4):
        assert f"/robots/{rid}/pose" in entities and f"/robots/{rid}/behaviour" in entities
        p = RobotPaths.of(rid)
        for e in (p.lifecycle, p.faults, p.counters, p.speed_commanded, p.speed_odometry):
            assert f"/{e}" in entities
        # every daemon reached ACTIVE; the counters carry the watchdog's and E2E's series
        assert ["ACTIVE"] in [s for _, s in _rows(chunks, f"/{p.lifecycle}", "StateChange:state")]
        [names] = [
            c.to_record_batch().column("SeriesLines:names").to_pylist()[-1]
            for c in chunks
            if c.entity_path == f"/{p.counters}" and c.is_static
        ]
        assert {f"R{rid} safe_stop_cycles", f"R{rid} e2e.locis"} <= set(names)
    assert f"/{tm.WORLD_SPEEDS}" in entities
    # the in-process daemons log into the simulator's stream: one blueprint, sent once
    assert len(reader.blueprints()) == 1
    [walls] = [c for c in chunks if c.entity_path == "/world/walls" and c.is_static]
    strips = walls.to_record_batch().column("LineStrips2D:strips").to_pylist()[0]
    assert np.allclose(strips[0], [[-1.0, 3.5], [5.0, 3.5]])
    # the last ground-truth positions are the recording's
    robots = _rows(chunks, "/world/robots", "Points2D:positions")
    t_last, pos_last = robots[-1]
    assert _seconds(t_last) == pytest.approx(res.summary["sim_time"])
    np.testing.assert_allclose(np.array(pos_last), res.recording.positions[-1], atol=1e-5)
    # robots 1 and 2 see each other head on: receiver -> sender lines are logged
    links = _rows(chunks, "/world/receptions/links", "LineStrips2D:strips")
    assert any(v for _, v in links)
    # each daemon's dead-reckoned pose ends near the truth
    for i, rid in enumerate((1, 2, 3, 4)):
        poses = _rows(chunks, f"/robots/{rid}/pose", "Points2D:positions")
        assert poses
        np.testing.assert_allclose(np.array(poses[-1][1][0]), res.recording.positions[-1][i], atol=0.02)
    assert rec.application_id == "locirl"


def test_processes_write_one_recording_id_across_files(fig16, tmp_path):
    import dataclasses

    path = tmp_path / "run.rrd"
    short = dataclasses.replace(fig16, duration=3.0)
    run_hil(
        short, controller="rules", bus="socketcand", processes=True, telemetry=f"save:{path}", workdir=tmp_path / "wd"
    )
    files = sorted(tmp_path.glob("run*.rrd"))
    assert [f.name for f in files] == [
        "run.robot1.rrd",
        "run.robot2.rrd",
        "run.robot3.rrd",
        "run.robot4.rrd",
        "run.rrd",
    ]
    ids = {r.recording_id for f in files for r in rr_chunk.RrdReader(str(f)).recordings()}
    assert len(ids) == 1
    # every process sends the blueprint once, and they all send the same one
    from test_telemetry_blueprint import blueprint_stores

    layouts = [blueprint_stores(f) for f in files]
    assert all(len(b) == 1 for b in layouts) and all(b == layouts[0] for b in layouts)
    robot3 = {c.entity_path for c in _chunks(tmp_path / "run.robot3.rrd")}
    assert "/robots/3/pose" in robot3 and not any(e.startswith("/world") for e in robot3)
    assert f"/{RobotPaths.of(3).counters}" in robot3 and f"/{RobotPaths.of(3).faults}" in robot3
    world = {c.entity_path for c in _chunks(path)}
    assert "/world/robots" in world and not any(e.startswith("/robots") for e in world)
