"""Test helpers of the daemon tests: a tiny scripted LOCISS board + base (device side of the DBC).

:class:`FakeRobot` sits on one robot bus as the LOCISS board, the base, the
operator tool and the lock-step time master, all through the drivers' own codec
and E2E (:class:`drivers.endpoint.FrameSender`), and judges what the daemon
sends with a :class:`drivers.endpoint.FrameReceiver` (so every daemon frame is
E2E-checked too).  The base integrates the commanded wheel speeds into its
encoder counters, so dead reckoning is exercised end to end.  Not the real
emulators (sim_bus/), just enough to script each test; ``emulated_base=True`` puts the
real base emulator (:class:`sim_bus.emulators.BaseEmulator`) behind the fake's base, so
that what the base accepts and reports is the emulator's.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import can
import numpy as np
import pytest
from can.interfaces import virtual

from drivers.codec import Codec
from drivers.endpoint import FrameReceiver, FrameSender, Received
from drivers.kinematics import OmniGeometry, wheel_speeds
from drivers.messages import (
    BaseState,
    BaseStatus,
    Emergency,
    EncoderSample,
    Heartbeat,
    LocissConfig,
    LocissReport,
    RuntimeState,
    RuntimeStatus,
    WheelCommand,
    WheelMode,
)
from drivers.node import GoalSender, SyncProducer
from locirl_hw.observation import NOTHING, ChannelReport, Reception
from locirl_hw.params import PhysicalParams
from locirl_hw.runtime import RobotConfig, RobotDaemon
from locirl_hw.runtime.hardware import shared_protocol

TPR = 4096
PERIOD = 0.2
_channel_ids = itertools.count()


def unique_channel(name: str) -> str:
    """A virtual channel name no other test uses."""
    return f"daemon-{name}-{next(_channel_ids)}-{time.monotonic_ns()}"


def robot(sender: int, code: int = 0, speed: int = 0) -> ChannelReport:
    return ChannelReport(Reception.ROBOT, sender, code, speed)


def obstacle(own_id: int) -> ChannelReport:
    return ChannelReport(Reception.OBSTACLE, own_id)


@dataclass
class Step:
    """What the daemon sent in reply to one SYNC."""

    command: WheelCommand | None
    config: LocissConfig | None
    heartbeat: Heartbeat | None
    emcy: list[Emergency] = field(default_factory=list)
    #: the fault counters (STATUS_RUNTIME) sent in this step, if any
    status: RuntimeStatus | None = None

    @property
    def zero(self) -> bool:
        return self.command is not None and all(s == 0.0 for s in self.command.speeds)


class FakeRobot:
    """The device side of one robot bus (see the module docstring)."""

    def __init__(
        self, channel: str, robot_id: int = 1, geometry: OmniGeometry | None = None, *, emulated_base: bool = False
    ) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.codec = Codec(shared_protocol())
        self.robot_id = robot_id
        self.geometry = geometry or OmniGeometry.regular(3)
        self.tx = FrameSender(self.codec, self.bus)
        self.goals = GoalSender(self.bus, codec=self.codec)
        self.sync = SyncProducer(self.bus, codec=self.codec, step_period=PERIOD, first_step=1)
        self.rx = FrameReceiver(
            self.codec,
            ("BASE_WheelCmd", "LOCISS_Config", "HEARTBEAT_RUNTIME", "STATUS_RUNTIME", "EMCY_RUNTIME", "SYNC"),
        )
        self.angles = np.zeros(self.geometry.n_wheels)
        self.speeds = np.zeros(self.geometry.n_wheels)
        self.window = 0
        self.channels: list[ChannelReport] = [NOTHING] * 8
        self.wheel_count = self.geometry.n_wheels
        self.base_state = BaseState.ENABLED
        #: BASE_Status.RejectedCmds of the scripted base
        self.rejected = 0
        self.base = None
        if emulated_base:
            from sim_bus.emulators import BaseEmulator, BaseModel, DeviceCounters

            self.base = BaseEmulator(
                self.tx,
                self.codec,
                DeviceCounters(),
                BaseModel(geometry=self.geometry, max_wheel_accel=None),
                PhysicalParams(),
                np.random.default_rng(0),
            )
        self.command_id = self.codec.protocol.spec("BASE_WheelCmd").frame_id
        #: the daemon's last wheel command frame as it was on the wire
        self.last_command_frame: can.Message | None = None
        self.received: list[Received] = []
        self.commands: list[WheelCommand] = []
        self.configs: list[LocissConfig] = []
        self.heartbeats: list[Heartbeat] = []
        self.emcys: list[Emergency] = []
        #: STATUS_RUNTIME frames, with the fake's time at their arrival
        self.statuses: list[tuple[float, RuntimeStatus]] = []
        self.t = 0.0

    def close(self) -> None:
        self.bus.shutdown()

    # -- device frames --------------------------------------------------------------------

    def send_window(self, channels: list[ChannelReport] | None = None) -> tuple[can.Message, can.Message]:
        a, b = LocissReport.split(self.window % 16, channels if channels is not None else self.channels)
        self.window += 1
        fa, fb = self.tx.frame(a), self.tx.frame(b)
        self.bus.send(fa)
        self.bus.send(fb)
        return fa, fb

    def send_raw(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def inject(self, msg: can.Message) -> None:
        """A frame of another node on the bus: the base sees it, and so does the daemon."""
        if self.base is not None:
            self.base.handle(msg, self.t)
            self.speeds = self.base.target.copy()
        self.bus.send(msg)

    def corrupted(self, msg: can.Message, byte: int = 3) -> can.Message:
        data = bytearray(msg.data)
        data[byte] ^= 0x10
        return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)

    def encoder_frame(self, fault_mask: int = 0) -> can.Message:
        ticks = tuple(int(round(a * TPR / (2 * math.pi))) % 4096 for a in self.angles)
        return self.tx.frame(EncoderSample(ticks, fault_mask))

    def send_encoders(self, n: int = 4, dt: float = 0.05) -> None:
        """n samples, the base moving with the last commanded wheel speeds for dt each."""
        for _ in range(n):
            self.angles += self.speeds * dt
            self.bus.send(self.encoder_frame())

    def send_status(self) -> None:
        if self.base is not None:
            self.bus.send(self.tx.frame(self.base.status()))
            return
        status = BaseStatus(
            self.base_state,
            wheel_count=self.wheel_count,
            supply_voltage=24.0,
            temperature=30,
            rejected_commands=self.rejected % 256,
        )
        self.bus.send(self.tx.frame(status))

    def move_without_encoders(self, dt: float) -> None:
        self.angles += self.speeds * dt

    # -- daemon frames --------------------------------------------------------------------

    def _take(self, msg: can.Message) -> Received | None:
        if msg.arbitration_id == self.command_id and not msg.is_extended_id:
            self.last_command_frame = msg
            if self.base is not None:
                self.base.handle(msg, self.t)
        rx = self.rx.receive(msg, self.t)
        if rx is None:
            return None
        assert rx.record is not None, f"daemon sent an undecodable frame: {rx}"
        assert rx.result is None or rx.fresh, f"daemon frame failed E2E: {rx}"
        self.received.append(rx)
        r = rx.record
        if isinstance(r, WheelCommand):
            self.commands.append(r)
            n = self.geometry.n_wheels
            if self.base is not None:  # what the base drives, whoever commanded it
                self.speeds = self.base.target.copy()
            else:
                self.speeds = np.zeros(n) if r.mode != WheelMode.VELOCITY else np.asarray(r.speeds[:n], dtype=float)
        elif isinstance(r, LocissConfig):
            self.configs.append(r)
        elif isinstance(r, Heartbeat):
            self.heartbeats.append(r)
        elif isinstance(r, Emergency):
            self.emcys.append(r)
        elif isinstance(r, RuntimeStatus):
            self.statuses.append((self.t, r))
        return rx

    def drain(self, timeout: float = 0.0) -> list[Received]:
        out = []
        deadline = time.monotonic() + timeout
        while True:
            msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            if msg is None:
                return out
            rx = self._take(msg)
            if rx is not None:
                out.append(rx)

    def wait_for(self, predicate, timeout: float = 3.0) -> Received:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            if msg is None:
                break
            rx = self._take(msg)
            if rx is not None and predicate(rx):
                return rx
        raise AssertionError("the daemon did not send the expected frame in time")

    # -- lock step --------------------------------------------------------------------------

    def step(
        self,
        *,
        locis: bool = True,
        encoders: bool = True,
        status: bool = True,
        channels: list[ChannelReport] | None = None,
        extra: list[can.Message] = (),
    ) -> Step:
        """One lock-step step: device frames, SYNC(k), then the daemon's reply (config,
        wheel command, fault counters once a second, heartbeat)."""
        if encoders:
            self.send_encoders(4, PERIOD / 4)
        else:
            self.move_without_encoders(PERIOD)
        if locis:
            self.send_window(channels)
        if status:  # every 100 ms, as the DBC says
            self.send_status()
            self.send_status()
        for msg in extra:
            self.inject(msg)
        self.t += PERIOD
        n_cmd, n_cfg, n_emcy, n_status = len(self.commands), len(self.configs), len(self.emcys), len(self.statuses)
        self.sync.send()
        self.wait_for(lambda rx: rx.name == "BASE_WheelCmd")
        self.wait_for(lambda rx: rx.name == "HEARTBEAT_RUNTIME")
        assert len(self.commands) == n_cmd + 1, "exactly one wheel command per step"
        return Step(
            self.commands[-1],
            self.configs[-1] if len(self.configs) > n_cfg else None,
            self.heartbeats[-1],
            self.emcys[n_emcy:],
            self.statuses[-1][1] if len(self.statuses) > n_status else None,
        )


def body_wheels(geometry: OmniGeometry, vx: float, vy: float) -> tuple[float, ...]:
    """The wheel command the base driver sends for a body velocity (rounded as on the wire)."""
    return tuple(round(float(v), 2) for v in wheel_speeds(geometry, vx, vy, 0.0))


@pytest.fixture
def no_leaked_channels():
    """Fail a test that leaves a virtual bus open (as tests/drivers/conftest.py does)."""
    before = set(virtual.channels)
    yield
    deadline = time.monotonic() + 2.0
    while set(virtual.channels) - before and time.monotonic() < deadline:
        time.sleep(0.01)
    leaked = set(virtual.channels) - before
    assert not leaked, f"virtual bus channel(s) left open: {leaked}"


def heartbeat_states(fake: FakeRobot) -> list[RuntimeState]:
    """The distinct states in the heartbeats so far, in order."""
    out: list[RuntimeState] = []
    for hb in fake.heartbeats:
        if not out or out[-1] != hb.state:
            out.append(RuntimeState(hb.state))
    return out


class Rig:
    """A daemon in lock step (own loop thread, own virtual bus) and its fake devices on one
    channel; ``emulated_base``: the real base emulator behind the fake's base;
    ``daemon_controller``: a controller object for the daemon (default: the config's); the rest
    replaces config fields (``controller`` among them)."""

    def __init__(self, name: str, *, emulated_base: bool = False, daemon_controller=None, **overrides) -> None:
        self.channel = unique_channel(name)
        kw = dict(robot_id=1, bus=f"virtual:{self.channel}", time_mode="lockstep", controller="rules", log=None)
        kw.update(overrides)
        self.config = RobotConfig(**kw)
        self.fake = FakeRobot(self.channel, robot_id=self.config.robot_id, emulated_base=emulated_base)
        self.daemon = RobotDaemon(self.config, controller=daemon_controller)

    def start(self):
        self.daemon.start()
        return self

    def wheels(self, vx: float, vy: float) -> tuple[float, ...]:
        return body_wheels(self.fake.geometry, vx, vy) + (0.0,)

    def warm_up(self, **kw):
        """Two steps: E2E windows filled, the daemon ACTIVE (or not, if told otherwise)."""
        self.fake.step(**kw)
        return self.fake.step(**kw)

    def close(self) -> None:
        self.daemon.stop()
        self.fake.drain(0.05)
        self.fake.close()


def closing_rigs(cls=Rig):
    """A fixture's body: a factory of rigs of ``cls``, each closed at the end of the test."""
    made = []

    def make(name: str, **kw):
        r = cls(name, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()
