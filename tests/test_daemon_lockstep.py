"""The daemon in lock step over a virtual bus against a scripted LOCISS board + base.

Every test runs the daemon's real loop thread (``RobotDaemon.start``): the fake
sends the device frames of step k, then SYNC(k), and waits for the daemon's
wheel command and heartbeat - the protocol of the HIL simulator.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from daemon_fakes import (
    PERIOD,
    heartbeat_states,
    no_leaked_channels,  # noqa: F401 - fixture (pytestmark)
    obstacle,
    robot,
)

from drivers.messages import (
    BaseState,
    EmcyCode,
    GoalState,
    LocissConfig,
    LocissReport,
    NmtState,
    RuntimeFault,
    RuntimeState,
    RuntimeStatus,
    WheelMode,
)
from locirl_hw import encoding as enc
from locirl_hw.controllers.ranging import GRID_SLACK, MEMORY
from locirl_hw.observation import NOTHING
from locirl_hw.params import LearningParams, PhysicalParams
from locirl_hw.runtime import Fault, RobotConfig, RobotDaemon
from locirl_hw.runtime.lifecycle import FAULT_BIT
from locirl_hw.tables.format import TableMeta, save_tables
from locirl_hw.tables.scores import ScoreTables, goal_row

pytestmark = [pytest.mark.usefixtures("no_leaked_channels"), pytest.mark.timeout(60)]


def speeds(step) -> tuple[float, ...]:
    return tuple(step.command.speeds)


# --- lifecycle, heartbeat, one lock-step cycle -------------------------------------------------


def test_lockstep_cycle_sends_config_wheel_command_and_heartbeat(rigs):
    rig = rigs("cycle", goal=(3.0, 0.0))
    rig.daemon.configure()
    rig.fake.wait_for(lambda rx: rx.name == "HEARTBEAT_RUNTIME")
    hb = rig.fake.heartbeats[-1]
    assert hb.state is RuntimeState.INACTIVE and hb.nmt is NmtState.PRE_OPERATIONAL
    rig.start()
    # power-on: no verified data yet -> SAFE_STOP, zero (BRAKE) command, LOCISS speed 0
    s1 = rig.fake.step()
    assert s1.heartbeat.state is RuntimeState.SAFE_STOP and s1.heartbeat.nmt is NmtState.OPERATIONAL
    assert s1.zero and s1.command.mode is WheelMode.BRAKE
    assert s1.config == LocissConfig(1, 0, 0, True)
    assert s1.heartbeat.goal_state is GoalState.ACTIVE and s1.heartbeat.behaviour is None
    assert s1.emcy == []  # power-on is not an error: no EMCY before the data were ever valid
    # second window: E2E VALID -> ACTIVE, heading east at full speed (goal east, body frame)
    s2 = rig.fake.step()
    assert s2.heartbeat.state is RuntimeState.ACTIVE
    assert s2.config == LocissConfig(own_id=1, motion_dir=0, speed=3, transmit=True)
    assert s2.command.mode is WheelMode.VELOCITY and speeds(s2) == rig.wheels(0.3, 0.0)
    hb = s2.heartbeat
    assert (hb.behaviour, hb.motion_dir, hb.speed, hb.goal_id) == (enc.behaviour_index(0, 3), 0, 3, 0)
    assert hb.cycle == s1.heartbeat.cycle + 1
    # dead reckoning from the fake's encoders: 0.3 m/s for one step
    s3 = rig.fake.step()
    assert s3.heartbeat.state is RuntimeState.ACTIVE
    assert rig.daemon.pose.x == pytest.approx(0.3 * PERIOD, abs=2e-3)
    assert rig.daemon.stats.sync_steps == 3 and rig.daemon.stats.cycles == 3
    rig.daemon.stop()
    rig.fake.drain(0.05)
    assert heartbeat_states(rig.fake) == [
        RuntimeState.INACTIVE,
        RuntimeState.SAFE_STOP,
        RuntimeState.ACTIVE,
        RuntimeState.INACTIVE,
        RuntimeState.FINALIZED,
    ]
    assert rig.fake.heartbeats[-1].nmt is NmtState.STOPPED
    last = rig.fake.commands[-1]
    assert last.mode is WheelMode.BRAKE and all(v == 0.0 for v in last.speeds)
    assert rig.fake.configs[-1].speed == 0 and rig.fake.configs[-1].transmit


def test_no_goal_is_active_standing_still(rigs):
    rig = rigs("nogoal").start()
    s = rig.warm_up()
    assert s.heartbeat.state is RuntimeState.ACTIVE and s.heartbeat.goal_state is GoalState.NONE
    assert s.zero and s.command.mode is WheelMode.VELOCITY  # not a brake: nothing is wrong
    assert s.config.speed == 0 and s.config.transmit and s.heartbeat.behaviour is None
    assert rig.daemon.faults == frozenset()


def test_goal_over_can_sets_and_changes_the_direction(rigs):
    rig = rigs("goal").start()
    rig.warm_up()
    rig.fake.goals.set_goal(0.0, 2.0, goal_id=5)  # due north
    s = rig.fake.step()
    assert s.config.motion_dir == 2 and speeds(s) == rig.wheels(0.0, 0.3)
    assert (s.heartbeat.goal_state, s.heartbeat.goal_id) == (GoalState.ACTIVE, 5)
    rig.fake.step()
    rig.fake.goals.set_goal(-5.0, 0.0, goal_id=6)  # changed without restart: due west
    s = rig.fake.step()
    assert s.config.motion_dir == 4 and speeds(s) == rig.wheels(-0.3, 0.0)
    assert s.heartbeat.goal_id == 6
    rig.fake.goals.clear_goal(5)  # a late clear of the old goal is ignored
    s = rig.fake.step()
    assert s.config.motion_dir == 4 and not s.zero
    rig.fake.goals.clear_goal(6)
    s = rig.fake.step()
    assert s.zero and s.heartbeat.goal_state is GoalState.NONE and s.heartbeat.state is RuntimeState.ACTIVE


class Recorder:
    """A rule controller that records the observation of every decision."""

    def __init__(self):
        from locirl_hw.controllers.rules import RuleController

        self.inner = RuleController()
        self.name = "recorder"
        self.seen = []

    def reset(self):
        self.inner.reset()

    def decide(self, obs):
        self.seen.append(obs)
        return self.inner.decide(obs)


def test_a_goal_over_can_aims_a_standing_robot_as_a_config_goal_does(rigs):
    """A standing robot takes a new goal's direction as its motion direction, whether the goal
    came in the config (the power-on direction) or over CAN; a moving one keeps its own."""
    by_config = rigs("aim-config", goal=(0.0, 2.0))
    by_config.daemon = RobotDaemon(by_config.config, controller=Recorder())
    by_can = rigs("aim-can")
    by_can.daemon = RobotDaemon(by_can.config, controller=Recorder())
    by_config.start(), by_can.start()
    by_config.warm_up()
    by_can.warm_up()  # no goal: ACTIVE, standing, facing sector 0
    by_can.fake.goals.set_goal(0.0, 2.0, goal_id=3)  # due north, over CAN
    s = by_can.fake.step()
    first_config, first_can = by_config.daemon.controller.seen[0], by_can.daemon.controller.seen[0]
    assert first_can.motion_dir == first_config.motion_dir == 2 and first_can.speed == 0
    assert first_can.goal_bearing == pytest.approx(first_config.goal_bearing)
    assert s.config.motion_dir == 2 and speeds(s) == by_can.wheels(0.0, 0.3)
    # moving north at full speed: a new goal due east does not turn its motion direction by itself
    by_can.fake.goals.set_goal(5.0, 0.0, goal_id=4)
    by_can.fake.step()
    moving = by_can.daemon.controller.seen[-1]
    assert (moving.motion_dir, moving.speed) == (2, 3)


def test_body_frame_with_a_heading(rigs):
    # the body is turned 90 degrees: a goal due north is straight ahead in the body frame
    rig = rigs("heading", heading=90.0, goal=(0.0, 3.0)).start()
    s = rig.warm_up()
    assert s.config.motion_dir == 0 and speeds(s) == rig.wheels(0.3, 0.0)
    rig.fake.step()
    assert rig.daemon.pose.y == pytest.approx(0.06, abs=2e-3)  # odometry in the world frame
    assert rig.daemon.pose.x == pytest.approx(0.0, abs=2e-3)


def test_goal_reached_stops_and_keeps_broadcasting(rigs):
    rig = rigs("reached", goal=(0.6, 0.0)).start()
    rig.warm_up()
    for _ in range(20):
        s = rig.fake.step()
        if s.heartbeat.goal_state is GoalState.REACHED:
            break
    else:
        pytest.fail("goal not reached")
    assert s.zero and s.command.mode is WheelMode.VELOCITY and s.heartbeat.state is RuntimeState.ACTIVE
    assert math.hypot(rig.daemon.pose.x - 0.6, rig.daemon.pose.y) <= 0.1
    for _ in range(3):  # stays stopped, still broadcasting its id with speed 0
        s = rig.fake.step()
        assert s.zero and s.config == LocissConfig(1, 0, 0, True)
        assert s.heartbeat.goal_state is GoalState.REACHED
    # a new goal over CAN moves it again
    rig.fake.goals.set_goal(0.6, 2.0, goal_id=2)
    s = rig.fake.step()
    assert s.heartbeat.goal_state is GoalState.ACTIVE and s.config.motion_dir == 2 and not s.zero


# --- watchdogs -----------------------------------------------------------------------------------


def test_a_missing_locis_window_stops_the_robot_for_that_cycle_then_recovery(rigs):
    """No decision on a window older than one cycle: the window of the previous step is what
    the previous decision saw, so a step without one is a zero command (counted)."""
    rig = rigs("silent", goal=(10.0, 0.0)).start()
    moving = speeds(rig.warm_up())
    assert moving == rig.wheels(0.3, 0.0)
    s = rig.fake.step(locis=False)  # one window lost: the previous one is a cycle old
    assert s.zero and s.command.mode is WheelMode.BRAKE
    assert s.heartbeat.state is RuntimeState.SAFE_STOP and s.config.speed == 0
    assert rig.daemon.faults == frozenset({Fault.LOCISS_SILENT})
    assert [e.error_code for e in s.emcy] == [EmcyCode.RPDO_TIMEOUT]
    assert rig.daemon.summary()["old_window_cycles"] == 1
    s = rig.fake.step()  # the next window: its stream missed no deadline, so it is used at once
    assert s.heartbeat.state is RuntimeState.ACTIVE and speeds(s) == moving
    assert EmcyCode.ERROR_RESET in [e.error_code for e in s.emcy]
    for _ in range(4):  # a longer outage
        s = rig.fake.step(locis=False)
        assert s.zero and s.heartbeat.state is RuntimeState.SAFE_STOP
    assert rig.daemon.summary()["old_window_cycles"] == 5
    # the board comes back: the E2E window must be convincing again, then ACTIVE by itself
    for n in range(1, 5):  # noqa: B007 - n is read after the loop
        s = rig.fake.step()
        if s.heartbeat.state is RuntimeState.ACTIVE:
            break
        assert s.zero
    assert s.heartbeat.state is RuntimeState.ACTIVE and n <= 3
    assert speeds(s) == moving and rig.daemon.faults == frozenset()
    assert EmcyCode.ERROR_RESET in [e.error_code for e in s.emcy]
    # the steps before the stream was VALID again had no verified window younger than a cycle
    assert rig.daemon.summary()["old_window_cycles"] == 5 + (n - 1)


def test_cycles_without_a_decision_are_told_to_the_controller(rigs):
    """SAFE_STOP cycles call the controller's ``skip`` (its consecutive-cycle counts must not
    bridge the outage); decisions resume after recovery."""
    from locirl_hw.controllers.rules import RuleController

    class Spy(RuleController):
        def __init__(self):
            super().__init__()
            self.log: list[str] = []

        def decide(self, obs):
            self.log.append("decide")
            return super().decide(obs)

        def skip(self):
            self.log.append("skip")
            super().skip()

    rig = rigs("skip", goal=(10.0, 0.0))
    spy = Spy()
    rig.daemon = RobotDaemon(rig.config, controller=spy)
    rig.start()
    rig.warm_up()
    decided = spy.log.count("decide")
    assert decided >= 1 and "skip" not in spy.log[-decided:]
    for _ in range(4):
        rig.fake.step(locis=False)  # every cycle without a window is SAFE_STOP
    assert spy.log[-4:] == ["skip"] * 4
    for _ in range(4):
        s = rig.fake.step()
    assert s.heartbeat.state is RuntimeState.ACTIVE and spy.log[-1] == "decide"


def test_locis_board_on_a_uart(rigs):
    """``locis_uart``: the LOCISS windows come in over a serial link (a pty here), the transmit
    config goes out over it, and a silent UART stops the robot as a silent bus does."""
    import os

    from drivers.framing import FrameDecoder, encode_packet

    master, slave = os.openpty()
    os.set_blocking(master, False)
    rig = rigs("uart", goal=(10.0, 0.0), locis_uart=os.ttyname(slave)).start()

    def uart_step(**kw):
        a, b = LocissReport.split(rig.fake.window % 16, rig.fake.channels)
        rig.fake.window += 1
        for f in (rig.fake.tx.frame(a), rig.fake.tx.frame(b)):
            os.write(master, encode_packet(f.arbitration_id, bytes(f.data)))
        time.sleep(0.01)  # through the pty before the SYNC
        return rig.fake.step(locis=False, **kw)

    try:
        uart_step()
        s = uart_step()
        assert s.heartbeat.state is RuntimeState.ACTIVE and speeds(s) == rig.wheels(0.3, 0.0)
        assert s.config is None and not rig.fake.configs  # nothing of the LOCISS on the bus
        decoder, configs = FrameDecoder(), []
        deadline = time.monotonic() + 2.0
        while not configs and time.monotonic() < deadline:
            try:
                configs = [rig.fake.codec.decode_data(*p) for p in decoder.feed(os.read(master, 4096))]
            except BlockingIOError:
                time.sleep(0.01)
        assert configs and configs[-1] == LocissConfig(1, 0, 3, True)  # moving straight at full speed
        rig.fake.step(locis=False)
        s = rig.fake.step(locis=False)
        assert s.zero and s.heartbeat.state is RuntimeState.SAFE_STOP
        assert Fault.LOCISS_SILENT in rig.daemon.faults
    finally:
        rig.close()
        rig.close = lambda: None  # closed here, before the pty goes
        os.close(master)
        os.close(slave)


def test_stale_encoders_stop_the_robot(rigs):
    rig = rigs("stale", goal=(10.0, 0.0)).start()
    moving = speeds(rig.warm_up())
    s = rig.fake.step(encoders=False)  # 200 ms old: within encoder_stale_s
    assert s.heartbeat.state is RuntimeState.ACTIVE and speeds(s) == moving
    s = rig.fake.step(encoders=False)  # 400 ms > 300 ms: stale
    assert s.zero and s.heartbeat.state is RuntimeState.SAFE_STOP
    assert rig.daemon.faults == frozenset({Fault.ENCODERS_STALE})
    s = rig.fake.step()  # samples again (a new odometry baseline): driving again
    assert s.heartbeat.state is RuntimeState.ACTIVE and speeds(s) == moving
    assert rig.daemon.hw.base.odometry.resyncs >= 1


def test_base_estop_stops_the_robot(rigs):
    rig = rigs("estop", goal=(10.0, 0.0)).start()
    rig.warm_up()
    rig.fake.base_state = BaseState.ESTOP
    s = rig.fake.step()
    assert s.zero and s.heartbeat.state is RuntimeState.SAFE_STOP
    assert Fault.BASE_FAULT in rig.daemon.faults
    rig.fake.base_state = BaseState.ENABLED
    assert rig.fake.step().heartbeat.state is RuntimeState.ACTIVE


def test_wheel_count_mismatch_is_a_fault(rigs):
    rig = rigs("wheels", goal=(10.0, 0.0)).start()
    rig.fake.wheel_count = 4  # the base says 4 wheels, the config has 3
    s = rig.fake.step()
    assert s.heartbeat.state is RuntimeState.FAULT and s.heartbeat.nmt is NmtState.STOPPED
    assert s.zero and s.command.mode is WheelMode.BRAKE
    assert EmcyCode.CONFIG_MISMATCH in [e.error_code for e in s.emcy]
    rig.fake.wheel_count = 3
    for _ in range(3):
        s = rig.fake.step()
        assert s.heartbeat.state is RuntimeState.FAULT and s.zero


class Exploding:
    name = "exploding"

    def reset(self) -> None:
        pass

    def decide(self, obs):
        raise ZeroDivisionError("boom")


def test_an_exception_in_the_cycle_is_a_fault_with_a_zero_command(rigs):
    rig = rigs("boom", goal=(10.0, 0.0))
    rig.daemon = RobotDaemon(rig.config, controller=Exploding())
    rig.start()
    rig.fake.step()
    s = rig.fake.step()
    assert s.heartbeat.state is RuntimeState.FAULT and s.zero and s.command.mode is WheelMode.BRAKE
    assert [e.error_code for e in s.emcy] == [EmcyCode.SOFTWARE]
    s = rig.fake.step()
    assert s.heartbeat.state is RuntimeState.FAULT and s.zero
    assert rig.daemon.faults == frozenset({Fault.INTERNAL})


# --- the fault counters on the bus (STATUS_RUNTIME) -----------------------------------------------


def status_of_summary(summary: dict) -> RuntimeStatus:
    """What STATUS_RUNTIME should carry for a summary: its faults as bits, its lifecycle counts,
    its E2E results other than OK (``lost`` is no result) over every stream group."""
    lifecycle = summary["lifecycle"]
    return RuntimeStatus.of_counts(
        RuntimeFault(sum(RuntimeFault[Fault(f).name] for f in summary["faults"])),
        safe_stops=lifecycle["safe_stops"],
        fault_entries=lifecycle["faults"],
        recoveries=lifecycle["recoveries"],
        e2e_errors=sum(v for d in summary["e2e"].values() for k, v in d.items() if k not in ("ok", "lost")),
        valid_streak=lifecycle["valid_streak"],
    )


def test_every_fault_has_its_own_status_bit():
    assert set(FAULT_BIT) == set(Fault)
    assert {FAULT_BIT[f].name for f in Fault} == {f.name for f in Fault}
    assert sorted(FAULT_BIT.values()) == [1 << i for i in range(len(Fault))]


def test_fault_counters_go_out_once_a_second_through_safe_stop_and_fault(rigs):
    """STATUS_RUNTIME every 5th cycle (1 s of the daemon's lock-step clock), from the first
    cycle on, through a SAFE_STOP (stale encoders), a FAULT (wheel count) and its recovery,
    each time with the counters of the daemon's summary when it is sent (the cycle's end may
    count more: its E2E deadlines are polled after the heartbeat)."""
    rig = rigs("status", goal=(10.0, 0.0), fault_recovery_cycles=3)
    summaries: list[RuntimeStatus] = []  # summary() as the daemon sends each status
    send = rig.daemon.hw.send_runtime_status

    def send_and_note(status: RuntimeStatus) -> RuntimeStatus:
        summaries.append(status_of_summary(rig.daemon.summary()))
        return send(status)

    rig.daemon.hw.send_runtime_status = send_and_note
    rig.start()
    fake = rig.fake
    script: list[dict] = [{}, {}, {"extra": "corrupted encoders"}, {}, {"encoders": False}, {"encoders": False}]
    script += [{}] * 3 + [{"wheels": 4}] + [{}] * 10  # FAULT at step 9, recovered at 12
    with_status: list[int] = []
    seen: dict[RuntimeState, RuntimeStatus] = {}
    for i, what in enumerate(script):
        fake.wheel_count = what.get("wheels", 3)
        extra = [fake.corrupted(fake.encoder_frame())] if "extra" in what else []
        s = fake.step(encoders=what.get("encoders", True), extra=extra)
        if s.status is None:
            continue
        with_status.append(i)
        assert s.status == summaries[-1], i
        seen.setdefault(s.heartbeat.state, s.status)
    assert with_status == list(range(0, len(script), 5)) and len(summaries) == len(with_status)
    times = [t for t, _ in fake.statuses]
    assert [round(b - a, 6) for a, b in zip(times, times[1:])] == [1.0] * (len(times) - 1)  # simulated time
    # step 0: power-on, no data yet; step 5: the encoders are stale
    assert seen[RuntimeState.SAFE_STOP].faults & RuntimeFault.LOCISS_SILENT
    _, stale = fake.statuses[1]
    assert stale.faults == RuntimeFault.ENCODERS_STALE and stale.safe_stops == 2 and stale.e2e_errors >= 1
    # step 10: FAULT, one valid cycle towards the recovery
    fault = seen[RuntimeState.FAULT]
    assert fault.faults == RuntimeFault.CONFIG_MISMATCH and fault.fault_entries == 1 and fault.valid_streak == 1
    # step 15: recovered and driving again
    _, after = fake.statuses[3]
    assert after.faults == RuntimeFault.NONE and after.recoveries == 1 and after.valid_streak == 0
    assert rig.daemon.state is RuntimeState.ACTIVE


# --- E2E: corrupted and replayed frames ----------------------------------------------------------


def test_corrupted_and_replayed_frames_are_rejected_counted_and_never_acted_on(rigs):
    rig = rigs("e2e", goal=(10.0, 0.0)).start()
    fake, hw = rig.fake, rig.daemon.hw
    rig.warm_up()
    for _ in range(2):  # a full E2E window of good frames (4): one bad frame is then tolerated
        moving = speeds(fake.step())
    ahead = [robot(7, code=0, speed=2)] + [NOTHING] * 7  # rules: code 0 on sensor 0 -> turn left
    errors0 = hw.e2e_totals()["locis"]["error"]
    # 1. a window whose A half (the robot ahead) is corrupted on the wire: no complete window
    # in this step, and the previous one is a cycle old, so no decision (a zero command)
    a, b = LocissReport.split(fake.window % 16, ahead)
    fake.window += 1
    bad_a = fake.corrupted(fake.tx.frame(a))
    s = fake.step(locis=False, extra=[bad_a, fake.tx.frame(b)])
    assert rig.daemon.faults == frozenset({Fault.LOCISS_SILENT}), (rig.daemon.faults, hw.e2e_totals())
    assert s.zero and s.config.motion_dir == 0 and s.heartbeat.state is RuntimeState.SAFE_STOP
    assert hw.e2e_totals()["locis"]["error"] == errors0 + 1
    for _ in range(3):
        assert speeds(fake.step()) == moving
    # 2. a replay: the genuine window, then an A frame repeating its alive counter with other content
    fake.send_window()
    genuine_counter = fake.tx._counters["LOCISS_ReportA"].value - 1
    replay = fake.codec.encode(LocissReport(0, (fake.window - 1) % 16, tuple(ahead[:4])), counter=genuine_counter % 15)
    repeated0 = hw.e2e_totals()["locis"]["repeated"]
    s = fake.step(locis=False, extra=[replay])
    assert speeds(s) == moving and s.config.motion_dir == 0
    assert hw.e2e_totals()["locis"]["repeated"] == repeated0 + 1
    # 3. the same robot in a valid window is acted on: the frames above really were ignored
    s = fake.step(channels=ahead)
    assert s.config.motion_dir == 1 and speeds(s) != moving


def test_only_corrupted_frames_never_move_the_robot(rigs):
    rig = rigs("allbad", goal=(10.0, 0.0)).start()
    fake = rig.fake
    for _ in range(6):
        a, b = LocissReport.split(fake.window % 16, [NOTHING] * 8)
        fake.window += 1
        s = fake.step(locis=False, extra=[fake.corrupted(fake.tx.frame(a)), fake.corrupted(fake.tx.frame(b), byte=5)])
        assert s.zero and s.heartbeat.state is RuntimeState.SAFE_STOP
    assert rig.daemon.hw.e2e_totals()["locis"]["error"] == 12
    assert rig.daemon.counters.decisions == 0


def test_corrupted_encoder_samples_are_not_integrated(rigs):
    rig = rigs("badenc", goal=(10.0, 0.0)).start()
    fake, daemon = rig.fake, rig.daemon
    rig.warm_up()
    fake.step()
    x0 = daemon.pose.x
    fake.angles += 50.0  # a corrupted sample claiming a huge jump must not move the pose
    bad = fake.corrupted(fake.encoder_frame(), byte=4)
    fake.angles -= 50.0
    s = fake.step(extra=[bad])
    assert daemon.hw.e2e_totals()["encoders"]["error"] == 1
    assert daemon.pose.x - x0 == pytest.approx(0.3 * PERIOD, abs=2e-3)
    assert s.heartbeat.state is RuntimeState.ACTIVE


# --- the layered controller, cost, several daemons, telemetry -------------------------------------


@pytest.fixture(scope="module")
def goal_tables(tmp_path_factory):
    """A table file whose goal layer heads for the goal and whose other rows are initial scores
    (every row visited, so every decision makes all 13 look-ups)."""
    t = ScoreTables.fresh()
    t.visited[:] = True
    for sector in range(8):
        for s in range(4):
            t.scores[goal_row(sector, s), enc.behaviour_index(sector, 3)] = 1000.0
    path = tmp_path_factory.mktemp("tables") / "goal.lcrt"
    save_tables(
        path,
        t,
        TableMeta(
            physical=PhysicalParams().to_dict(),
            learning=LearningParams().to_dict(),
            seed=0,
            steps_per_layer=[0, 0, 0, 0],
        ),
    )
    return path


class RecordingTelemetry:
    enabled = True

    def __init__(self) -> None:
        self.cycles: list[dict] = []
        self.closed = False

    def log_daemon_cycle(
        self, t, robot_id, pose, state, behaviours, e2e, cycle_time_s, latency_s, *, cycle=None, neighbours=None
    ):
        self.cycles.append(
            dict(
                t=t,
                robot_id=robot_id,
                pose=pose,
                state=state,
                behaviours=behaviours,
                e2e=dict(e2e),
                cycle_time_s=cycle_time_s,
                latency_s=latency_s,
                cycle=cycle,
                neighbours=neighbours,
            )
        )

    def log_daemon_status(self, t, robot_id, *, faults=(), speed=None, counters=None, cycle=None):
        pass

    def close(self):
        self.closed = True


def test_layered_controller_in_lockstep_cycle_cost_and_telemetry(rigs, goal_tables):
    tel = RecordingTelemetry()
    rig = rigs("layered", controller="layered", tables=str(goal_tables), goal=(4.0, 3.0))
    rig.daemon = RobotDaemon(rig.config, telemetry=tel)
    rig.start()
    s = rig.warm_up()
    # nothing received: the goal layer alone decides - goal sector of (4, 3) is 1 (north-east)
    assert s.config.motion_dir == 1 and s.config.speed == 3
    rng = np.random.default_rng(0)
    for _ in range(60):
        ch = [NOTHING] * 8
        for k in rng.choice(8, size=int(rng.integers(0, 4)), replace=False):
            ch[k] = (
                obstacle(1)
                if rng.random() < 0.3
                else robot(int(rng.integers(2, 9)), int(rng.integers(0, 8)), int(rng.integers(0, 4)))
            )
        s = rig.fake.step(channels=ch)
        assert s.heartbeat.state is RuntimeState.ACTIVE and s.heartbeat.behaviour is not None
    stats = rig.daemon.stats
    cost = stats.cycle_cost.median
    # the cycle cost and the SYNC->command time are measured (their figures: tools/bench_hil.py)
    assert 0 < cost < math.inf and 0 < stats.response.median < math.inf
    # telemetry: one record per cycle with every layer's behaviour, state, E2E counters, timing
    # (the daemon logs it after sending the command the fake waits for: give it a moment)
    deadline = time.monotonic() + 2.0
    while len(tel.cycles) < stats.cycles and time.monotonic() < deadline:
        time.sleep(0.002)
    assert not tel.closed and len(tel.cycles) == stats.cycles
    rec = tel.cycles[-1]
    assert rec["robot_id"] == 1 and rec["state"] == "ACTIVE" and rec["t"] == pytest.approx(62 * PERIOD)
    b = rec["behaviours"]
    assert set(b) == {"goal", "single", "groups", "final", "stalled", "shielded", "sidestepped", "following"}
    assert len(b["single"]) == 8 and len(b["groups"]) == 3
    assert any(c["behaviours"]["shielded"] for c in tel.cycles), "random robots around: the shield acts"
    summary = rig.daemon.summary()
    assert summary["shielded_decisions"] == sum(bool(c["behaviours"]["shielded"]) for c in tel.cycles) > 0
    assert summary["stalled_decisions"] == sum(bool(c["behaviours"]["stalled"]) for c in tel.cycles)
    assert summary["sidestepped_decisions"] == sum(bool(c["behaviours"]["sidestepped"]) for c in tel.cycles)
    assert summary["following_decisions"] == sum(bool(c["behaviours"]["following"]) for c in tel.cycles)
    assert {type(c["behaviours"]["stalled"]) for c in tel.cycles} <= {bool, type(None)}  # None: no decision
    assert b["final"] == s.heartbeat.behaviour
    assert rec["e2e"]["locis.ok"] >= 120 and "encoders.error" in rec["e2e"]
    assert rec["pose"][0] > 0 and rec["cycle_time_s"] > 0
    # the ranging's estimates, in the odometry frame: within the ring's range of the robot (a
    # standing robot's track outlives its reception by up to MEMORY cycles of this robot's motion)
    seen = [(c["pose"], n) for c in tel.cycles for n in (c["neighbours"] or [])]
    assert seen and {n[0] for _, n in seen} <= set(range(2, 9))
    reach = 1.2 + GRID_SLACK + MEMORY * 0.3 * PERIOD
    assert all(math.hypot(n[1] - p[0], n[2] - p[1]) <= reach for p, n in seen)
    rig.daemon.stop()
    assert not tel.closed  # the caller's telemetry is the caller's to close


def test_two_daemons_in_one_process(rigs):
    a = rigs("two-a", robot_id=1, goal=(2.0, 0.0)).start()
    b = rigs("two-b", robot_id=2, goal=(-2.0, 0.0)).start()
    for _ in range(2):
        sa, sb = a.fake.step(), b.fake.step()
    assert sa.config == LocissConfig(1, 0, 3, True) and sb.config == LocissConfig(2, 4, 3, True)
    assert speeds(sa) == a.wheels(0.3, 0.0) and speeds(sb) == b.wheels(-0.3, 0.0)


def test_handed_in_bus_is_used_and_left_open(rigs):
    import can

    rig = rigs("handed")
    bus = can.Bus(interface="virtual", channel=rig.channel)
    try:
        rig.daemon = RobotDaemon(
            RobotConfig(
                robot_id=9,
                bus="virtual:ignored-name",
                time_mode="lockstep",
                controller="rules",
                goal=(0.0, -1.0),
                log=None,
            ),
            bus=bus,
        )
        rig.start()
        s = rig.warm_up()
        assert s.config == LocissConfig(9, 6, 3, True)
        rig.daemon.stop()
        bus.send(can.Message(arbitration_id=0x123, data=b"", is_extended_id=False))  # still open
    finally:
        bus.shutdown()


def test_json_logs_events_and_periodic_summary_not_per_cycle(rigs, tmp_path):
    import json

    log = tmp_path / "r1.jsonl"
    rig = rigs("logs", goal=(10.0, 0.0), log=str(log), summary_period=1.0).start()
    rig.warm_up()
    for _ in range(10):
        rig.fake.step()
    rig.fake.step(locis=False)
    rig.fake.step(locis=False)
    rig.daemon.stop()
    records = [json.loads(line) for line in log.read_text().splitlines()]
    events = [r["event"] for r in records]
    assert all(r["robot"] == 1 and r["logger"] == "locirl.runtime.robot1" and "ts" in r for r in records)
    assert events.count("summary") == 2  # t = 1.0 and 2.0 s of simulated time
    summary = records[events.index("summary")]
    assert summary["timing"]["cycles"] == 5 and summary["e2e"]["locis"]["ok"] == 10
    assert summary["state"] == "ACTIVE" and summary["pose"][0] > 0
    changes = [(r["old"], r["new"]) for r in records if r["event"] == "state_change"]
    assert ("ACTIVE", "SAFE_STOP") in changes and changes[-1] == ("INACTIVE", "FINALIZED")
    raised = [r for r in records if r["event"] == "fault_raised" and r["t"] > 1.0]
    assert [r["fault"] for r in raised] == ["locis_silent"] and raised[0]["locis_age_s"] == pytest.approx(0.2)
    assert len(records) < 30  # 14 cycles, but no record per cycle


def test_rerun_telemetry_file(rigs, tmp_path):
    path = tmp_path / "run.rrd"
    rig = rigs("rrd", goal=(2.0, 0.0), telemetry=f"save:{path}", recording_id="r-test").start()
    rig.warm_up()
    rig.fake.step()
    rig.daemon.stop()
    written = tmp_path / "run.robot1.rrd"
    assert written.is_file() and written.stat().st_size > 0
    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(written).stream().to_chunks()}
    assert {"/robots/1/pose", "/robots/1/behaviour", "/robots/1/state"} <= paths


# --- the synchronous API ---------------------------------------------------------------------------


def test_synchronous_cycle_builds_the_observation(rigs):
    rig = rigs("sync-api", goal=(0.0, -2.0))
    d, fake = rig.daemon, rig.fake
    d.configure()
    d.activate()
    assert d.state is RuntimeState.SAFE_STOP
    t = 0.0
    for _ in range(2):
        fake.send_encoders()
        fake.send_window([NOTHING, robot(4, 2, 1)] + [NOTHING] * 6)
        fake.send_status()
        t += PERIOD
        r = d.cycle(t)
    assert r.state is RuntimeState.ACTIVE and r.observation is not None
    obs = r.observation
    assert obs.channels[1] == robot(4, 2, 1)  # by physical channel
    assert obs.motion_dir == 6 and obs.speed == 0  # initial motion: the goal's body sector (south)
    assert obs.goal_bearing == pytest.approx(-math.pi / 2) and obs.goal_distance == pytest.approx(2.0)
    assert r.command is not None and r.behaviour is not None
    d.stop()
    assert d.state is RuntimeState.FINALIZED


def test_a_forged_sync_far_ahead_neither_freezes_nor_jumps_the_clock(rigs):
    from drivers.node import SyncProducer

    rig = rigs("forged-sync", goal=(10.0, 0.0)).start()
    moving = speeds(rig.warm_up())
    t_before = rig.daemon._step_time
    forger = SyncProducer(rig.fake.bus, codec=rig.fake.codec, step_period=0.2)
    forger.send(rig.fake.sync.next_step + 1000)  # valid frame, implausible step
    for _ in range(3):  # the real SYNCs go on being followed, one control cycle each
        s = rig.fake.step()
        assert s.heartbeat.state is RuntimeState.ACTIVE and speeds(s) == moving
    assert rig.daemon._step_time == pytest.approx(t_before + 3 * 0.2)
    assert rig.daemon.hw.sync.jumps_refused == 1
