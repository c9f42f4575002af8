"""Device emulators (sim_bus.emulators): the LOCISS board and the base, from the device side of robot.dbc."""

from __future__ import annotations

import itertools
import math

import can
import cantools
import numpy as np
import pytest

from drivers.base import BaseDriver
from drivers.codec import Codec, default_dbc_path
from drivers.endpoint import FrameSender
from drivers.messages import (
    BaseFault,
    BaseState,
    EmcyCode,
    Emergency,
    LocissConfig,
    WheelCommand,
    WheelMode,
)
from locirl_hw.observation import ChannelReport, Reception
from locirl_hw.params import PhysicalParams
from sim_bus.emulators import BaseModel, RobotDevices

#: the emulated base's command watchdog (s)
WATCHDOG = BaseModel().watchdog_timeout

pytestmark = pytest.mark.timeout(30)
_names = itertools.count()


class Wire:
    """Two virtual buses on one channel: the devices' and a host's."""

    def __init__(self, **model):
        chan = f"emu-test-{next(_names)}"
        self.dev_bus = can.Bus(interface="virtual", channel=chan)
        self.host_bus = can.Bus(interface="virtual", channel=chan)
        self.codec = Codec()
        self.devices = RobotDevices(self.dev_bus, PhysicalParams(), BaseModel(**model), rng=np.random.default_rng(1))
        self.host = FrameSender(Codec(self.codec.protocol), self.host_bus)

    def deliver(self, now: float) -> list[str | None]:
        """Hand every frame the host sent to the devices."""
        out = []
        while (msg := self.dev_bus.recv(timeout=0)) is not None:
            out.append(self.devices.handle(msg, now))
        return out

    def host_frames(self) -> list:
        out = []
        while (msg := self.host_bus.recv(timeout=0)) is not None:
            out.append((msg, self.codec.decode(msg)))
        return out

    def close(self):
        self.dev_bus.shutdown()
        self.host_bus.shutdown()


@pytest.fixture
def wire():
    w = Wire()
    yield w
    w.close()


def test_config_is_obeyed_and_bad_configs_are_rejected_and_counted(wire):
    loc = wire.devices.locis
    assert loc.broadcast(0.0) == (False, 0, 0, 0)  # power-on: transmitters off until configured
    wire.host.send(LocissConfig(5, 3, 2, True))
    assert wire.deliver(0.0) == ["config"]
    assert loc.broadcast(0.1) == (True, 5, 3, 2)
    # corrupted CRC
    bad = wire.host.frame(LocissConfig(5, 4, 1, True))
    bad.data[0] ^= 0xFF
    wire.host_bus.send(bad)
    # repetition of the last good frame (same alive counter)
    good = wire.host.frame(LocissConfig(5, 6, 3, True))
    wire.host_bus.send(good)
    wire.host_bus.send(good)
    # wrong length
    short = wire.host.frame(LocissConfig(5, 1, 1, True))
    short.data = short.data[:5]
    short.dlc = 5
    wire.host_bus.send(short)
    res = wire.deliver(0.2)
    assert res == [None, "config", None, None]
    assert wire.devices.counters.configs_rejected == 3
    assert loc.broadcast(0.2) == (True, 5, 6, 3)  # the last *valid* config
    # no valid config for more than 1 s: keeps its ID and codes, speed level 0
    assert loc.broadcast(1.3) == (True, 5, 6, 0)
    wire.host.send(LocissConfig(5, 6, 3, False))
    wire.deliver(1.4)
    assert loc.broadcast(1.4)[0] is False  # TxEnable off


def test_unknown_and_foreign_frames_are_counted_not_used(wire):
    wire.host_bus.send(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
    wire.host_bus.send(can.Message(arbitration_id=0x203, data=bytes(8), is_extended_id=True))
    wire.host_bus.send(can.Message(arbitration_id=0x203, is_remote_frame=True, is_extended_id=False))
    assert wire.deliver(0.0) == [None, None, None]
    assert sum(wire.devices.counters.frames_unhandled.values()) == 3
    assert wire.devices.counters.commands_ok == 0


def test_locis_window_frames_decode_with_cantools(wire):
    db = cantools.database.load_file(str(default_dbc_path()))
    chans = [ChannelReport()] * 8
    chans[1] = ChannelReport(Reception.ROBOT, 7, 3, 2)
    chans[6] = ChannelReport(Reception.OBSTACLE, 4, 0, 0)
    wire.devices.locis.send_window(tuple(chans))
    frames = wire.host_frames()
    assert [m.arbitration_id for m, _ in frames] == [0x182, 0x282]
    a = db.decode_message(frames[0][0].arbitration_id, frames[0][0].data)
    b = db.decode_message(frames[1][0].arbitration_id, frames[1][0].data)
    assert (a["Ch1_Sender"], a["Ch1_Code"], a["Ch1_Speed"]) == (7, 3, "MEDIUM")
    assert (b["Ch6_Sender"], b["Ch6_Reflected"]) == (4, "OWN_ID_REFLECTED")
    assert frames[0][1].channels[1] == chans[1]


def _tick(base, t, dt=0.05):
    base.check_watchdog(t)
    return base.advance(dt)


def test_wheels_follow_commands_with_the_acceleration_limit(wire):
    base = wire.devices.base
    assert base.state is BaseState.DISABLED
    wire.host.send(WheelCommand((5.0, -5.0, 0.0), WheelMode.VELOCITY))
    wire.deliver(0.0)
    assert base.state is BaseState.ENABLED
    mean = _tick(base, 0.0)
    # 50 rad/s^2: 2.5 rad/s after 50 ms, mean speed over the tick 1.25 rad/s
    np.testing.assert_allclose(base.speed, [2.5, -2.5, 0.0])
    np.testing.assert_allclose(mean, [1.25, -1.25, 0.0])
    _tick(base, 0.05)
    mean = _tick(base, 0.10)  # reaches 5 rad/s exactly at 0.1 s + 0 within this tick
    np.testing.assert_allclose(base.speed, [5.0, -5.0, 0.0])
    # the wheel speed limit: params.max_wheel_speed / wheel radius = 16.67 rad/s
    wire.host.send(WheelCommand((20.0, 0.0, 0.0), WheelMode.VELOCITY))
    wire.deliver(0.15)
    assert base.target[0] == pytest.approx(0.5 / 0.03)


def test_ideal_drive_follows_at_once():
    w = Wire(max_wheel_accel=None)
    try:
        w.host.send(WheelCommand((3.0, 2.0, 1.0)))
        w.deliver(0.0)
        mean = _tick(w.devices.base, 0.0)
        np.testing.assert_allclose(mean, [3.0, 2.0, 1.0])
    finally:
        w.close()


def test_watchdog_stops_the_base_reports_it_and_resumes(wire):
    base = wire.devices.base
    wire.host.send(WheelCommand((8.0, 8.0, 8.0)))
    wire.deliver(0.0)
    t = 0.0
    while t < WATCHDOG - 1e-9:  # commands stop after t = 0
        _tick(base, t)
        t = round(t + 0.05, 10)
    assert base.state is BaseState.ENABLED and base.speed[0] == pytest.approx(8.0)
    stopped_at = None
    while t < 1.0:
        _tick(base, t)
        t = round(t + 0.05, 10)
        if stopped_at is None and base.standing:
            stopped_at = t
    assert base.state is BaseState.WATCHDOG_STOP
    assert base.faults & BaseFault.WATCHDOG_EXPIRED
    assert stopped_at is not None and stopped_at <= WATCHDOG + 0.1 + 1e-9  # the watchdog (+ a tick to brake)
    base.send_status()
    frames = wire.host_frames()
    emcy = [r for _, r in frames if isinstance(r, Emergency)]
    assert [e.error_code for e in emcy] == [EmcyCode.RPDO_TIMEOUT]
    status = [r for _, r in frames if type(r).__name__ == "BaseStatus"][-1]
    assert status.state is BaseState.WATCHDOG_STOP and status.faults & BaseFault.WATCHDOG_EXPIRED
    assert base.counters.watchdog_trips == 1
    # the next valid VELOCITY command resumes
    wire.host.send(WheelCommand((1.0, 1.0, 1.0)))
    wire.deliver(t)
    assert base.state is BaseState.ENABLED and not base.faults & BaseFault.WATCHDOG_EXPIRED
    emcy = [r for _, r in wire.host_frames() if isinstance(r, Emergency)]
    assert [e.error_code for e in emcy] == [EmcyCode.ERROR_RESET]


def test_bad_commands_are_rejected_counted_and_do_not_feed_the_watchdog(wire):
    base = wire.devices.base
    wire.host.send(WheelCommand((4.0, 4.0, 4.0)))
    wire.deliver(0.0)
    for _ in range(2):  # two lost to corruption: the next good one is still in sequence
        bad = wire.host.frame(WheelCommand((9.0, 9.0, 9.0)))
        bad.data[3] ^= 0x10  # corrupted in transit
        wire.host_bus.send(bad)
    replay = wire.host.frame(WheelCommand((9.0, 9.0, 9.0)))
    wire.host_bus.send(replay)
    wire.host_bus.send(replay)  # replayed frame: REPEATED
    assert wire.deliver(0.3) == [None, None, "command", None]
    assert base.counters.commands_rejected == 3
    assert base.status().rejected_commands == 3
    # only the one valid frame fed the watchdog (at 0.3)
    _tick(base, 0.3 + WATCHDOG - 0.05)
    assert base.state is BaseState.ENABLED
    _tick(base, 0.3 + WATCHDOG + 0.05)
    assert base.state is BaseState.WATCHDOG_STOP


def _emcys(wire) -> list[int]:
    return [r.error_code for _, r in wire.host_frames() if isinstance(r, Emergency)]


def test_a_second_producer_one_counter_ahead_is_a_command_fault_until_one_stream_remains(wire):
    """A forger reads each runtime command and sends its own with the next alive counter: the
    runtime's next frame repeats that counter with other content.  The base brakes, reports it
    and ignores every command (FAULT_RESET included) until one stream is left."""
    from sim_bus.emulators import SEQUENCE_CLEAR_RUN, SEQUENCE_QUIET

    base = wire.devices.base
    layout = wire.codec.protocol.spec("BASE_WheelCmd").layout
    t = 0.0
    for _ in range(4):
        wire.host.send(WheelCommand((4.0, 4.0, 4.0)))
        wire.deliver(t)
        t += 0.1
    assert base.state is BaseState.ENABLED and base.target[0] == pytest.approx(4.0)
    wire.host_frames()
    runtime = wire.host

    def forged_after(msg, mode=WheelMode.VELOCITY):
        return wire.codec.encode(WheelCommand((-9.0, -9.0, -9.0), mode), (layout.counter_of(msg.data) + 1) % 15)

    last = runtime.send(WheelCommand((4.0, 4.0, 4.0)))
    assert wire.deliver(t) == ["command"]
    wire.host_bus.send(forged_after(last))  # indistinguishable from the runtime's: applied
    assert wire.deliver(t + 0.01) == ["command"] and base.target[0] == pytest.approx(-9.0)
    last = runtime.send(WheelCommand((4.0, 4.0, 4.0)))  # repeats the forged counter
    assert wire.deliver(t + 0.1) == [None]
    assert base.command_fault and base.state is BaseState.FAULT and base.faults & BaseFault.COMMAND_E2E
    assert not base.target.any() and base.quick_stop
    assert _emcys(wire) == [EmcyCode.E2E_ERROR]
    status = base.status()
    assert status.state is BaseState.FAULT and status.faults & BaseFault.COMMAND_E2E
    # the forger goes on, with FAULT_RESET too: nothing is applied
    t += 0.2
    for _ in range(6):
        wire.host_bus.send(forged_after(last, WheelMode.FAULT_RESET))
        last = runtime.send(WheelCommand((4.0, 4.0, 4.0)))
        assert wire.deliver(t) == [None, None]
        t += 0.1
    assert base.command_fault and not base.target.any() and base.counters.command_faults == 1
    # the forger stops: the runtime's frames alone, SEQUENCE_CLEAR_RUN in a row and none refused
    # for SEQUENCE_QUIET end the fault
    results: list = []
    while not results or results[-1] is None:
        runtime.send(WheelCommand((4.0, 4.0, 4.0)))
        results += wire.deliver(t)
        t += 0.1
    n = len(results)
    assert results == [None] * (n - 1) + ["command"]
    assert n >= SEQUENCE_CLEAR_RUN and n * 0.1 >= SEQUENCE_QUIET - 1e-9
    assert n <= max(SEQUENCE_CLEAR_RUN, SEQUENCE_QUIET / 0.1) + 1
    assert not base.command_fault and base.state is BaseState.ENABLED
    assert not base.faults & BaseFault.COMMAND_E2E and base.target[0] == pytest.approx(4.0)
    assert _emcys(wire) == [EmcyCode.ERROR_RESET]


def test_two_interleaved_counter_streams_are_a_command_fault(wire):
    """A second sender with a counter of its own: the streams' frames refuse each other as out
    of sequence, and the count of refusals makes the fault."""
    from drivers.endpoint import FrameSender
    from sim_bus.emulators import SEQUENCE_FAULT_LIMIT

    base = wire.devices.base
    other = FrameSender(Codec(wire.codec.protocol), wire.host_bus)
    for _ in range(7):  # the other sender's counter is 7 behind
        other.frame(WheelCommand((4.0, 4.0, 4.0)))
    results = []
    for k in range(SEQUENCE_FAULT_LIMIT + 1):
        wire.host.send(WheelCommand((4.0, 4.0, 4.0)))
        other.send(WheelCommand((4.0, 4.0, 4.0)))  # the same content: only the counters tell
        results += wire.deliver(0.1 * k)
    assert base.command_fault and base.state is BaseState.FAULT
    assert results[0] == "command" and results.count("command") <= 2


def test_one_stream_with_a_restart_and_a_duplicated_frame_is_no_command_fault(wire):
    base = wire.devices.base
    t = 0.0
    for _ in range(5):
        wire.host.send(WheelCommand((2.0, 2.0, 2.0)))
        wire.deliver(t)
        t += 0.1
    # the sender restarts: its counter starts again (out of sequence once)
    wire.host = FrameSender(Codec(wire.codec.protocol), wire.host_bus)
    for _ in range(4):
        wire.host.send(WheelCommand((3.0, 3.0, 3.0)))
        wire.deliver(t)
        t += 0.1
    dup = wire.host.frame(WheelCommand((3.0, 3.0, 3.0)))
    wire.host_bus.send(dup)
    wire.host_bus.send(dup)  # a gateway that delivers a frame twice: repeated, same content
    assert wire.deliver(t) == ["command", None]
    assert base.counters.commands_rejected == 2
    assert not base.command_fault and base.state is BaseState.ENABLED and base.target[0] == pytest.approx(3.0)


def test_one_damaged_command_at_the_lockstep_cadence_is_no_command_e2e_fault(wire):
    """A runtime in lock step commands once a 200 ms cycle, not every 100 ms: the stream stays
    VALID (the watchdog's 500 ms is its reception timeout), so one damaged frame is refused
    and counted but does not flag the command stream."""
    base = wire.devices.base
    t = 0.0
    for k in range(12):
        if k == 6:
            bad = wire.host.frame(WheelCommand((9.0, 9.0, 9.0)))
            bad.data[3] ^= 0x10
            wire.host_bus.send(bad)
        wire.host.send(WheelCommand((2.0, 2.0, 2.0)))
        wire.deliver(t)
        assert not base.status().faults & BaseFault.COMMAND_E2E, k
        t += 0.2
    assert base.counters.commands_rejected == 1 and base.state is BaseState.ENABLED


def test_host_base_driver_dead_reckons_the_emulated_base(wire):
    """The runtime's BaseDriver, talking to the emulated base: odometry = what the wheels did."""
    t = [0.0]
    drv = BaseDriver(wire.host_bus, codec=Codec(wire.codec.protocol), clock=lambda: t[0])
    drv.configure()
    drv.activate()
    drv.command_body_velocity(0.2, 0.1, 0.0)
    base = wire.devices.base
    base.send_encoders()  # the baseline, before anything moves
    for k in range(40):  # 2 s
        t[0] = k * 0.05
        while (msg := wire.dev_bus.recv(timeout=0)) is not None:
            wire.devices.handle(msg, t[0])
        _tick(base, t[0])
        base.send_encoders()
        while (msg := wire.host_bus.recv(timeout=0)) is not None:
            drv.handle(msg, t[0] + 0.05)
        if k % 2 == 0:
            drv.command_body_velocity(0.2, 0.1, 0.0)
    # the wheels took 0.2 s to ramp up (here ~10 rad/s peak at 50 rad/s^2): compare with the true travel
    vx, vy, _ = base.model.geometry.pseudo_inverse @ base.angle
    assert drv.pose.x == pytest.approx(vx, abs=2e-3)
    assert drv.pose.y == pytest.approx(vy, abs=2e-3), drv.pose
    assert 0.3 < drv.pose.x < 0.4
    assert base.encoder_sample().ticks[0] == int(math.floor(base.counted[0] * 4096 / (2 * math.pi))) % 4096


def test_encoder_counters_wrap_and_slip_and_noise():
    params = PhysicalParams(wheel_slip=0.25, odom_noise=0.05)
    bus = can.Bus(interface="virtual", channel=f"emu-test-{next(_names)}")
    try:
        dev = RobotDevices(bus, params, BaseModel(max_wheel_accel=None), rng=np.random.default_rng(5))
        base = dev.base
        base.apply(WheelCommand((15.0, 15.0, 15.0)), 0.0)
        for _ in range(20):
            base.advance(0.05)  # (no watchdog here)
        # 15 rad/s for 1 s = 2.39 revolutions = 9778 ticks: the 12-bit counter wrapped twice
        assert base.angle[0] == pytest.approx(15.0)
        assert base.encoder_sample().ticks[0] < 4096
        assert abs(base.counted[0] - 15.0) > 1e-6  # noise on the counted increments
        assert abs(base.counted[0] - 15.0) < 15.0 * 0.05
        vx, vy = base.body_velocity(np.array([3.0, 0.0, -3.0]))
        vx0, vy0, _ = base.model.geometry.pseudo_inverse @ np.array([3.0, 0.0, -3.0])
        assert (vx, vy) == pytest.approx((0.75 * vx0, 0.75 * vy0))  # slip: the body moves less
    finally:
        bus.shutdown()


def test_ideal_drive_snaps_commands_to_behaviour_velocities():
    """snap_to_behaviours: a command within the frame's 0.01 rad/s of a behaviour runs exactly it."""
    from drivers.kinematics import wheel_speeds

    w = Wire(max_wheel_accel=None, snap_to_behaviours=True)
    try:
        g = w.devices.base.model.geometry
        exact = wheel_speeds(g, 0.2 * math.cos(math.radians(135)), 0.2 * math.sin(math.radians(135)), 0.0)
        w.host.send(WheelCommand(tuple(round(float(x), 2) for x in exact)))
        w.deliver(0.0)
        np.testing.assert_allclose(w.devices.base.target, exact, rtol=0, atol=1e-12)
        w.host.send(WheelCommand((1.0, 2.0, 3.0)))  # no behaviour: executed as commanded
        w.deliver(0.1)
        np.testing.assert_allclose(w.devices.base.target, [1.0, 2.0, 3.0])
    finally:
        w.close()


def test_cached_device_frames_equal_freshly_encoded_ones():
    from drivers.messages import BaseStatus, LocissReport
    from sim_bus.emulators import _CachingSender

    class Sink:
        def __init__(self):
            self.frames = []

        def send(self, msg):
            self.frames.append(msg)

    a, b = Sink(), Sink()
    cached, plain = _CachingSender(Codec(), a), FrameSender(Codec(), b)
    records = [
        BaseStatus(BaseState.ENABLED, BaseFault.NONE, 3, 24.0, 30, 0),
        LocissReport(0, 3, (ChannelReport(Reception.ROBOT, 2, 1, 3),) + (ChannelReport(),) * 3),
        LocissReport(1, 3),
    ] * 20
    records.insert(7, WheelCommand((1.0, 2.0, 3.0)))
    for r in records:
        cached.send(r)
        plain.send(r)
    assert [(m.arbitration_id, bytes(m.data)) for m in a.frames] == [
        (m.arbitration_id, bytes(m.data)) for m in b.frames
    ]


def test_a_blocked_ideal_base_stalls_its_encoders_count_the_real_motion():
    bus = can.Bus(interface="virtual", channel=f"emu-test-{next(_names)}")
    try:
        dev = RobotDevices(bus, PhysicalParams(), BaseModel(max_wheel_accel=None, snap_to_behaviours=True))
        base = dev.base
        base.apply(WheelCommand(tuple(base.model.geometry.jacobian @ np.array((0.3, 0.0, 0.0)))), 0.0)
        base.advance(0.2)  # the wheels drove the body 6 cm forward ...
        base.stall(0.04, 0.0)  # ... but it was blocked after 2 cm
        vx, vy, _ = base.model.geometry.pseudo_inverse @ base.counted
        assert (vx, vy) == pytest.approx((0.02, 0.0), abs=1e-12)
    finally:
        bus.shutdown()


def test_the_watchdog_follows_a_runtime_that_commands_once_per_cycle():
    model = BaseModel()
    assert model.for_command_period(0.1) is model  # real time: 2.5 x 100 ms is the default
    assert model.for_command_period(0.2).watchdog_timeout == pytest.approx(0.5)  # lock step: one per cycle


def test_secured_devices_obey_only_authenticated_commands_and_report_the_rest():
    from drivers.secoc import HOLD_TIMEOUT, SecOCSigner, SecuredSink

    key = bytes(range(16))
    chan = f"emu-test-{next(_names)}"
    dev_bus, host_bus = can.Bus(interface="virtual", channel=chan), can.Bus(interface="virtual", channel=chan)
    codec = Codec()
    try:
        devices = RobotDevices(dev_bus, PhysicalParams(), BaseModel(), rng=np.random.default_rng(1), secoc_key=key)
        clock = [0.0]
        devices.secoc_gate.clock = lambda: clock[0]
        runtime = FrameSender(codec, SecuredSink(host_bus, SecOCSigner(codec.protocol, key)))
        forger = FrameSender(Codec(codec.protocol), host_bus)  # CRC and counters right, no key

        def deliver(now):
            out = []
            while (msg := dev_bus.recv(timeout=0)) is not None:
                out.append(devices.handle(msg, now))
            return out

        runtime.send(WheelCommand((2.0, 2.0, 2.0)))
        assert deliver(0.0) == [None, "command"]  # applied once its authenticator came
        forger.send(WheelCommand((9.0, 9.0, 9.0)))
        forger.send(WheelCommand((9.0, 9.0, 9.0)))
        assert deliver(0.05) == [None, None]
        assert devices.base.target[0] == pytest.approx(2.0)
        clock[0] = 2 * HOLD_TIMEOUT  # the forged frames' authenticators never come
        runtime.send(WheelCommand((3.0, 3.0, 3.0)))
        assert deliver(0.1) == [None, "command"]
        assert devices.secoc_gate.counters.unauthenticated == 2 and devices.base.target[0] == pytest.approx(3.0)
        assert devices.counters.commands_rejected == 0  # the forger cannot make the base refuse the runtime
        emcy = []
        while (msg := host_bus.recv(timeout=0)) is not None:
            r = codec.decode(msg)
            if isinstance(r, Emergency):
                emcy.append(r)
        assert [(e.error_code, e.detail) for e in emcy] == [(EmcyCode.PROTOCOL_ERROR, 0x203)]
    finally:
        dev_bus.shutdown()
        host_bus.shutdown()


def test_a_replay_of_recorded_commands_keeps_the_command_fault(wire):
    """A replay has runs of consecutive counters: more than SEQUENCE_CLEAR_RUN of them between
    two of the runtime's frames.  The fault stays while the runtime's frames are refused."""
    base = wire.devices.base
    old = FrameSender(Codec(wire.codec.protocol), wire.host_bus)  # the runtime before a restart
    recorded = [old.frame(WheelCommand((9.0, 9.0, 9.0))) for _ in range(12)]  # its frames, recorded
    t = 0.0
    for _ in range(6):
        wire.host.send(WheelCommand((4.0, 4.0, 4.0)))
        wire.deliver(t)
        t += 0.1
    for k in range(20):  # two seconds of replay, the runtime's frame after each run
        for msg in recorded:
            wire.host_bus.send(msg)
        wire.host.send(WheelCommand((0.0, 0.0, 0.0), WheelMode.BRAKE))
        wire.deliver(t)
        t += 0.1
        # the first run passes (one refusal in it, one for the runtime's frame after it); the
        # third refusal within a second is a command fault, which holds while the replay goes on
        assert k < 1 or (base.command_fault and not base.target.any()), k
    assert base.counters.command_faults == 1


@pytest.mark.parametrize("mode", [WheelMode.VELOCITY, WheelMode.BRAKE])
def test_brake_stops_at_the_quick_stop_deceleration_and_velocity_zero_ramps(wire, mode):
    base, model = wire.devices.base, BaseModel()
    t = 0.0
    while base.speed[0] < 10.0 - 1e-9:  # up to 10 rad/s at the acceleration limit
        wire.host.send(WheelCommand((10.0, 10.0, 10.0)))
        wire.deliver(t)
        _tick(base, t)
        t = round(t + 0.05, 10)
    wire.host.send(WheelCommand((0.0, 0.0, 0.0), mode))
    wire.deliver(t)
    _tick(base, t)
    decel = model.quick_stop_decel if mode is WheelMode.BRAKE else model.max_wheel_accel
    assert base.speed[0] == pytest.approx(max(0.0, 10.0 - decel * 0.05))
