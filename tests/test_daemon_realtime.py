"""The daemon on its own real-time timer, in process and as a ``locirl run`` process (SIGTERM)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from daemon_fakes import FakeRobot, no_leaked_channels, unique_channel  # noqa: F401 - fixture

from drivers.messages import RuntimeState, WheelMode
from locirl_hw.runtime import Fault, RobotConfig, RobotDaemon
from locirl_hw.runtime.loop import DeadlineTimer, LoopStats, spread_times

ROOT = Path(__file__).resolve().parent.parent
TICK = 0.05

pytestmark = pytest.mark.timeout(60)


def feed(fake: FakeRobot, seconds: float, *, locis: bool = True, until=None) -> None:
    """Play LOCISS board and base in real time: encoders every 50 ms, status every 100 ms,
    a LOCISS window every 200 ms; take the daemon's frames in between."""
    t0 = time.monotonic()
    tick = 0
    while True:
        deadline = t0 + tick * TICK
        while (rem := deadline - time.monotonic()) > 0:
            fake.t = time.monotonic()
            fake.drain(rem)
        if time.monotonic() - t0 >= seconds or (until is not None and until()):
            return
        fake.send_encoders(1, TICK)
        if tick % 2 == 0:
            fake.send_status()
        if locis and tick % 4 == 0:
            fake.send_window()
        tick += 1


# --- timing helpers ------------------------------------------------------------------------------


def test_deadline_timer_counts_missed_deadlines_and_jitter():
    stats = LoopStats()
    timer = DeadlineTimer(0.2, 10.0, stats)
    assert timer.begin_cycle(10.0) == 10.0 and timer.deadline == pytest.approx(10.2)
    assert timer.begin_cycle(10.21) == pytest.approx(10.2)  # 10 ms late
    # two whole periods late: skipped, not burst
    assert timer.begin_cycle(10.85) == pytest.approx(10.8) and stats.missed_deadlines == 2
    assert timer.deadline == pytest.approx(11.0)
    assert stats.lateness.maximum == pytest.approx(0.05)
    assert stats.period_jitter.count == 2 and stats.period_jitter.minimum == pytest.approx(0.01)


def test_deadline_timer_aligns_its_phase_to_an_event():
    stats = LoopStats()
    timer = DeadlineTimer(0.2, 10.0, stats)
    timer.begin_cycle(10.0)  # next deadline 10.2
    # an event just after the cycle that ran at 10.0: the next deadline moves so that the next
    # event (at 10.208) comes 2 ms before it
    assert timer.align(10.008, now=10.009, margin=0.002, max_lead=0.02) == pytest.approx(0.01)
    assert timer.deadline == pytest.approx(10.21)
    timer.begin_cycle(10.21)  # next 10.41
    # an event 150 ms after the cycle: nearer to the next deadline, which moves 58 ms earlier
    assert timer.align(10.36, now=10.36, margin=0.002, max_lead=0.02) == pytest.approx(-0.048)
    assert timer.deadline == pytest.approx(10.362)
    timer.begin_cycle(10.362)  # next 10.562
    # an event 3 ms before the deadline is fresh enough: left alone (no chasing a synchronised peer)
    assert timer.align(10.559, now=10.559, margin=0.002, max_lead=0.02) == 0.0
    assert stats.phase_corrections == 2


def test_event_started_cycles_move_the_schedule_and_keep_the_deadline_as_fallback():
    stats = LoopStats()
    timer = DeadlineTimer(0.2, 10.0, stats)
    timer.begin_cycle(10.0)  # a timer cycle; next deadline 10.2
    # the window completes 30 ms before the deadline: the cycle starts now, the next deadline is
    # one period + margin on; this first switch is a phase shift, not jitter
    assert timer.begin_on_event(10.17, margin=0.005) == pytest.approx(10.17)
    assert timer.deadline == pytest.approx(10.375)
    assert stats.period_jitter.count == 0
    timer.begin_on_event(10.3715, margin=0.005)  # the next window, 1.5 ms early
    assert stats.period_jitter.count == 1 and stats.period_jitter.maximum == pytest.approx(0.0015)
    # no window: the deadline runs the cycle, counted against its schedule
    assert not timer.due(10.576) and timer.due(10.577)
    timer.begin_cycle(10.577)
    assert stats.missed_deadlines == 0


def test_spread_times_give_each_message_its_period():
    msgs = [can.Message(arbitration_id=i, is_extended_id=False) for i in (0x183, 0x183, 0x182, 0x183, 0x183, 0x282)]
    assert spread_times(msgs, 1.0, 1.2) == pytest.approx([1.05, 1.1, 1.2, 1.15, 1.2, 1.2])


# --- in process ------------------------------------------------------------------------------------


def test_realtime_loop_in_process(no_leaked_channels):  # noqa: F811
    ch = unique_channel("rt")
    fake = FakeRobot(ch)
    daemon = RobotDaemon(RobotConfig(robot_id=1, bus=f"virtual:{ch}", controller="rules", goal=(10.0, 0.0), log=None))
    try:
        daemon.start()
        feed(fake, 1.5)
        assert daemon.state is RuntimeState.ACTIVE
        moving = [c for c in fake.commands if c.mode is WheelMode.VELOCITY and any(c.speeds)]
        assert moving, "the daemon never drove"
        st = daemon.stats
        assert 6 <= st.cycles <= 9
        assert st.missed_deadlines <= 1
        assert st.period_jitter.median < 0.02
        # frame-to-command latency: the timer follows the board's windows (align_to_locis)
        assert st.latency.count > 0 and 0.0 <= st.latency.median <= 0.03
        assert daemon.pose.x > 0.05  # dead-reckoned from the fake's encoders
        syncs = [rx for rx in fake.received if rx.name == "SYNC"]
        assert len(syncs) >= 20  # the runtime is the SYNC producer in real time (50 ms)
        assert [rx.record.step for rx in syncs[:5]] == list(range(syncs[0].record.step, syncs[0].record.step + 5))
        # the LOCISS board goes silent: zero command and SAFE_STOP in the first cycle without a
        # window, counted in the daemon's own cycles (at most the last window's cycle runs ACTIVE:
        # no decision on a window older than one cycle); the feed's time limit only bounds a hang
        active = daemon.counters.state_cycles["ACTIVE"]
        feed(fake, 5.0, locis=False, until=lambda: daemon.state is RuntimeState.SAFE_STOP)
        assert daemon.state is RuntimeState.SAFE_STOP and Fault.LOCISS_SILENT in daemon.faults
        assert daemon.counters.state_cycles["ACTIVE"] - active <= 1
        assert daemon.summary()["old_window_cycles"] >= 1
        fake.drain(0.25)
        last = fake.commands[-1]
        assert last.mode is WheelMode.BRAKE and not any(last.speeds)
    finally:
        daemon.stop()
        fake.close()
    assert daemon.state is RuntimeState.FINALIZED and not daemon.running


def test_realtime_decides_only_on_a_window_younger_than_one_cycle(no_leaked_channels):  # noqa: F811
    """On the monotonic clock: a cycle that finds only the window the previous cycle decided on
    (older than one cycle) commands zero and counts it; the next window drives again."""
    ch = unique_channel("rt-age")
    fake = FakeRobot(ch)
    clock = [100.0]
    daemon = RobotDaemon(
        RobotConfig(robot_id=1, bus=f"virtual:{ch}", controller="rules", goal=(10.0, 0.0), log=None),
        clock=lambda: clock[0],
    )

    def cycle(dt: float, *, window: bool = True):
        clock[0] += dt
        fake.send_encoders(4, dt / 4)
        fake.send_status()
        if window:
            fake.send_window()
        return daemon.cycle(clock[0])

    try:
        daemon.configure()
        daemon.activate()
        for _ in range(2):
            r = cycle(0.2)
        assert r.state is RuntimeState.ACTIVE and r.decision is not None and r.latency_s == pytest.approx(0.0, abs=1e-3)
        # the next window is late: a cycle one period and 1 ms on has only the old one
        r = cycle(0.201, window=False)
        assert r.state is RuntimeState.SAFE_STOP and r.decision is None
        assert r.command is not None and r.command.mode is WheelMode.BRAKE
        assert daemon.faults == frozenset({Fault.LOCISS_SILENT}) and daemon.summary()["old_window_cycles"] == 1
        r = cycle(0.02)  # the late window: decided on at once
        assert r.state is RuntimeState.ACTIVE and r.decision is not None
        # a window 199 ms old is still this cycle's
        clock[0] += 0.199
        r = daemon.cycle(clock[0])
        assert r.state is RuntimeState.ACTIVE and r.decision is not None
        assert daemon.summary()["old_window_cycles"] == 1
    finally:
        daemon.stop()
        fake.close()


def test_realtime_ages_a_frame_by_its_receive_timestamp(no_leaked_channels):  # noqa: F811
    """A loop that gets round to its frames late (a flooded bus, an interpreter busy with other
    daemons) sees them as old as their receive timestamps say: a window that waited in the
    receive queue for more than a cycle is not decided on."""
    from drivers.messages import LocissReport

    ch = unique_channel("rt-queued")
    fake = FakeRobot(ch)
    stamped = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)  # frames keep their stamps
    clock = [100.0]
    daemon = RobotDaemon(
        RobotConfig(robot_id=1, bus=f"virtual:{ch}", controller="rules", goal=(10.0, 0.0), log=None),
        clock=lambda: clock[0],
    )

    def devices(window: bool) -> None:
        clock[0] += 0.2
        fake.send_encoders(4, 0.05)
        fake.send_status()
        if window:
            fake.send_window()

    try:
        daemon.configure()
        daemon.activate()
        for _ in range(2):
            devices(window=True)
            r = daemon.cycle(clock[0])
        assert r.state is RuntimeState.ACTIVE
        for waited, decided in ((0.05, True), (0.25, False)):
            devices(window=False)
            halves = LocissReport.split(fake.window % 16, fake.channels)
            fake.window += 1
            for half in halves:  # received ``waited`` s ago, taken from the queue only now
                frame = fake.tx.frame(half)
                frame.timestamp = time.time() - waited
                stamped.send(frame)
            r = daemon.cycle(clock[0])
            assert (r.decision is not None) is decided, waited
            if decided:
                assert r.latency_s == pytest.approx(waited, abs=0.02)
        assert r.state is RuntimeState.SAFE_STOP and daemon.summary()["old_window_cycles"] == 1
    finally:
        daemon.stop()
        stamped.shutdown()
        fake.close()


# --- a locirl run process and SIGTERM --------------------------------------------------------------


def test_sigterm_sends_a_zero_command_and_exits_0(tmp_path):
    from sim_bus.socketcand_gateway import SocketcandGateway  # the peer side only; the daemon never imports it

    ch = unique_channel("sigterm")
    log = tmp_path / "robot5.jsonl"
    with SocketcandGateway(channels=[ch]) as gw:
        cfg = tmp_path / "robot5.toml"
        cfg.write_text(
            f'robot_id = 5\nbus = "socketcand:127.0.0.1:{gw.port}/{ch}"\n'
            f'controller = "rules"\ngoal = [10.0, 0.0]\nlog = "{log.name}"\n'
        )
        fake = FakeRobot(ch, robot_id=5)
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        proc = subprocess.Popen(
            [sys.executable, "-m", "locirl_hw.cli", "run", "--config", str(cfg)],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        try:
            driving = lambda: any(c.mode is WheelMode.VELOCITY and any(c.speeds) for c in fake.commands)  # noqa: E731
            feed(fake, 20.0, until=lambda: driving() or proc.poll() is not None)
            assert driving(), proc.stderr.read().decode() if proc.poll() is not None else "never drove"
            n = len(fake.commands)
            proc.send_signal(signal.SIGTERM)
            feed(fake, 5.0, until=lambda: proc.poll() is not None)
            fake.drain(0.3)
            out, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            fake.close()
    assert proc.returncode == 0, err.decode()
    after = fake.commands[n:]
    assert after and after[-1].mode is WheelMode.BRAKE and not any(after[-1].speeds)
    assert fake.heartbeats[-1].state is RuntimeState.FINALIZED
    records = [json.loads(line) for line in log.read_text().splitlines()]
    events = [r["event"] for r in records]
    assert events[0] == "link_state" and "configured" in events and events[-2:] == ["stopped", "link_state"]
    stopped = records[events.index("stopped")]
    assert stopped["reason"] == "SIGTERM" and stopped["robot"] == 5
    assert len(records) < 40  # events and summaries only, not a line per cycle
