"""Base driver: lifecycle, commands and watchdog feeding, encoders -> pose, status validity."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from drivers.base import BaseConfig, BaseDriver
from drivers.codec import Codec
from drivers.e2e import E2EResult
from drivers.endpoint import FrameSender
from drivers.errors import ConfigError, EncodeError, LifecycleError
from drivers.kinematics import OmniGeometry, Pose2D, wheel_speeds
from drivers.lifecycle import LifecycleState
from drivers.messages import (
    BaseFault,
    BaseState,
    BaseStatus,
    EmcyCode,
    Emergency,
    EncoderSample,
    NodeId,
    WheelCommand,
    WheelMode,
)

TPR = 4096


class BaseEmulator:
    """Device side of the base, just enough for the host driver: encoders and status."""

    def __init__(self, codec: Codec, geometry: OmniGeometry) -> None:
        self.geometry = geometry
        self.sender = FrameSender(codec, _Collect())
        self.angles = np.zeros(geometry.n_wheels)

    def move(self, vx: float, vy: float, omega: float, dt: float) -> None:
        self.angles += wheel_speeds(self.geometry, vx, vy, omega) * dt

    def encoder_frame(self, fault_mask: int = 0) -> can.Message:
        ticks = tuple(int(round(a * TPR / (2 * math.pi))) % 4096 for a in self.angles)
        return self.sender.frame(EncoderSample(ticks, fault_mask))

    def status_frame(self, **kw) -> can.Message:
        kw.setdefault("wheel_count", self.geometry.n_wheels)
        return self.sender.frame(BaseStatus(BaseState.ENABLED, **kw))


class _Collect:
    def send(self, msg, timeout=None):
        pass


def make(codec, sink, clock, n_wheels=3, **cfg):
    geometry = OmniGeometry.regular(n_wheels)
    driver = BaseDriver(sink, BaseConfig(geometry=geometry, **cfg), codec=codec, clock=clock)
    return driver, BaseEmulator(codec, geometry)


def drive(driver, base, clock, vx, vy, omega, seconds, period=0.05):
    for _ in range(int(round(seconds / period))):
        clock.advance(period)
        base.move(vx, vy, omega, period)
        assert driver.handle(base.encoder_frame()).result is E2EResult.OK


def test_lifecycle_and_commands_only_when_active(codec, sink, clock):
    driver, _ = make(codec, sink, clock)
    assert driver.lifecycle_state is LifecycleState.UNCONFIGURED
    with pytest.raises(LifecycleError):
        driver.activate()
    driver.configure()
    with pytest.raises(LifecycleError):
        driver.send_wheel_command([1.0, 1.0, 1.0])  # INACTIVE: refused, not silently sent
    assert sink.frames == []
    driver.activate()
    driver.send_wheel_command([1.0, -1.0, 0.5])
    driver.deactivate()
    frames = [codec.decode(m) for m in sink.take()]
    assert frames[0] == WheelCommand((1.0, -1.0, 0.5))
    assert frames[-1].mode is WheelMode.BRAKE and frames[-1].speeds == (0.0,) * 4
    driver.cleanup()
    driver.shutdown()
    driver.shutdown()  # idempotent
    assert driver.lifecycle_state is LifecycleState.FINALIZED


def test_commands_are_refreshed_and_go_stale(codec, sink, clock):
    driver, _ = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.send_wheel_command([2.0, 2.0, 2.0])
    for _ in range(25):  # 1 s of 40 ms loop iterations without a new set-point
        clock.advance(0.04)
        driver.poll()
    frames = [codec.decode(m) for m in sink.take()]
    velocity = [f for f in frames if f.mode is WheelMode.VELOCITY]
    brake = [f for f in frames if f.mode is WheelMode.BRAKE]
    # refreshed every >= 100 ms (feeding the base's 500 ms watchdog) while fresh:
    # at 0, 0.12, 0.24, 0.36, 0.48 s...
    assert len(velocity) == 5
    # ...then replaced by BRAKE: never drive on a set-point nobody renews
    assert brake and driver.stale_commands == 1
    assert driver.last_command.mode is WheelMode.BRAKE


def test_frames_carry_consecutive_alive_counters(codec, sink, clock):
    driver, _ = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    for i in range(20):
        driver.send_wheel_command([0.1 * i, 0.0, 0.0])
    counters = [m.data[1] & 0x0F for m in sink.frames]
    assert counters == [i % 15 for i in range(20)]


def test_body_velocity_command_saturates_keeping_direction(codec, sink, clock):
    driver, _ = make(codec, sink, clock, wheel_speed_limit=5.0)
    driver.configure()
    driver.activate()
    command = driver.command_body_velocity(0.6, 0.3, 0.0)
    assert max(abs(s) for s in command.speeds) == pytest.approx(5.0, abs=0.01)
    vx, vy, omega = driver.commanded_body_velocity()
    assert vy / vx == pytest.approx(0.5, rel=1e-2) and abs(omega) < 1e-2
    with pytest.raises(EncodeError):
        driver.command_body_velocity(math.nan, 0.0)
    with pytest.raises(EncodeError):
        driver.send_wheel_command([1.0, 1.0])  # 3-wheel base


@pytest.mark.parametrize("n_wheels", [3, 4])
def test_dead_reckoning_square(codec, sink, clock, n_wheels):
    driver, base = make(codec, sink, clock, n_wheels=n_wheels)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())  # baseline
    for vx, vy in ((0.3, 0.0), (0.0, 0.3), (-0.3, 0.0), (0.0, -0.3)):
        drive(driver, base, clock, vx, vy, 0.0, 2.0)
    pose = driver.pose
    assert (pose.x, pose.y, pose.theta) == pytest.approx((0.0, 0.0, 0.0), abs=2e-3)
    assert driver.odometry.integrated == 160


def test_pose_follows_motion_across_counter_wrap(codec, sink, clock):
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.reset_pose(Pose2D(1.0, 1.0, 0.0))
    driver.handle(base.encoder_frame())
    drive(driver, base, clock, 0.3, 0.1, 0.0, 6.0)  # 60 rad per wheel: many wraps of 4096
    assert np.max(np.abs(base.angles)) * TPR / (2 * math.pi) > 4 * 4096
    assert (driver.pose.x, driver.pose.y) == pytest.approx((1.0 + 1.8, 1.0 + 0.6), abs=5e-3)
    vx, vy, _ = driver.velocity
    assert (vx, vy) == pytest.approx((0.3, 0.1), abs=0.01)


def test_rotation_is_integrated(codec, sink, clock):
    # a base that does not hold its heading: the wheels' rotation is integrated
    driver, base = make(codec, sink, clock, hold_heading=False)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())
    drive(driver, base, clock, 0.2, 0.0, 0.5, 2.0)
    r, t = 0.2 / 0.5, 1.0
    assert driver.pose.theta == pytest.approx(t, abs=2e-3)
    assert (driver.pose.x, driver.pose.y) == pytest.approx((r * math.sin(t), r * (1 - math.cos(t))), abs=3e-3)


def test_a_base_that_holds_its_heading_keeps_the_pose_heading(codec, sink, clock):
    # the base keeps its orientation (the physical model): whatever rotation noisy wheel increments imply is
    # drift, and the pose keeps its heading (the default)
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())
    drive(driver, base, clock, 0.2, 0.0, 0.05, 2.0)  # a slight rotation in the counts
    assert driver.pose.theta == 0.0
    assert driver.pose.x == pytest.approx(0.4, abs=3e-3) and abs(driver.pose.y) < 3e-3


def test_lost_samples_lose_no_odometry(codec, sink, clock):
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())
    for i in range(40):
        clock.advance(0.05)
        base.move(0.3, 0.0, 0.0, 0.05)
        frame = base.encoder_frame()
        if i % 3 != 1:  # every third sample lost on the bus
            driver.handle(frame)
    assert driver.pose.x == pytest.approx(0.3 * 0.05 * 40, abs=3e-3)
    assert driver.odometry.resyncs == 0
    assert driver.e2e_counters()["BASE_Encoders"].lost > 0


def test_wrong_sequence_and_long_gap_resync(codec, sink, clock):
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())
    drive(driver, base, clock, 0.3, 0.0, 0.0, 0.5)
    for _ in range(5):  # five samples lost: more than E2E tolerates
        base.move(0.3, 0.0, 0.0, 0.05)
        base.encoder_frame()
    clock.advance(0.05)
    assert driver.handle(base.encoder_frame()).result is E2EResult.WRONG_SEQUENCE
    assert driver.odometry.resyncs == 1
    x = driver.pose.x
    clock.advance(2.0)  # a long silence: a hidden wrap is possible, do not integrate across it
    base.move(0.3, 0.0, 0.0, 2.0)
    driver.handle(base.encoder_frame())
    assert driver.pose.x == pytest.approx(x)


def test_a_sample_faster_than_the_wheels_can_turn_is_not_integrated(codec, sink, clock):
    """A replayed or forged encoder frame with a valid counter (E2E passes it) whose ticks
    would mean a wheel turned faster than the base can: counted, not integrated, and the
    next genuine sample is integrated against the last good one."""
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())
    drive(driver, base, clock, 0.3, 0.0, 0.0, 1.0)
    x = driver.pose.x
    genuine = base.angles.copy()
    base.angles = genuine - 3.0  # a sample from seconds ago, sent with the next counter
    clock.advance(0.05)
    assert driver.handle(base.encoder_frame()).result is E2EResult.OK
    assert driver.pose.x == pytest.approx(x) and driver.odometry.implausible == 1
    base.angles = genuine
    drive(driver, base, clock, 0.3, 0.0, 0.0, 0.5)
    assert driver.pose.x == pytest.approx(0.3 * 1.5, abs=5e-3)
    assert driver.odometry.resyncs == 0


def test_encoder_fault_is_not_integrated(codec, sink, clock):
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())
    clock.advance(0.05)
    base.move(0.3, 0.0, 0.0, 0.05)
    driver.handle(base.encoder_frame(fault_mask=0b010))
    assert driver.pose == Pose2D() and driver.odometry.encoder_faults == 1
    # a fault bit on the unused 4th slot of a 3-wheel base does not matter
    clock.advance(0.05)
    base.move(0.3, 0.0, 0.0, 0.05)
    driver.handle(base.encoder_frame(fault_mask=0b1000))
    clock.advance(0.05)
    base.move(0.3, 0.0, 0.0, 0.05)
    driver.handle(base.encoder_frame(fault_mask=0b1000))
    assert driver.pose.x == pytest.approx(0.015, abs=1e-3)


def test_corrupted_and_repeated_samples_are_ignored(codec, sink, clock):
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.handle(base.encoder_frame())
    clock.advance(0.05)
    base.move(0.3, 0.0, 0.0, 0.05)
    good = base.encoder_frame()
    bad = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:7]) + b"\x99", is_extended_id=False)
    assert driver.handle(bad).result is E2EResult.ERROR
    assert driver.handle(good).result is E2EResult.OK
    assert driver.handle(good).result is E2EResult.REPEATED
    assert driver.odometry.integrated == 1


def test_status_validity_and_timeout(codec, sink, clock):
    driver, base = make(codec, sink, clock)
    driver.configure()
    assert driver.status() is None
    for _ in range(3):
        clock.advance(0.1)
        driver.handle(base.status_frame(faults=BaseFault.OVERTEMPERATURE, temperature=81))
    reading = driver.status()
    assert reading.valid and reading.status.faults == BaseFault.OVERTEMPERATURE
    clock.advance(0.2)  # 1.5 status periods without a frame
    assert not driver.status().valid


def test_wheel_count_mismatch_refuses_activation(codec, sink, clock):
    driver, base = make(codec, sink, clock)
    driver.configure()
    driver.handle(base.status_frame(wheel_count=4))
    with pytest.raises(LifecycleError, match="4 wheels"):
        driver.activate()


def test_emergencies_are_kept(codec, sink, clock):
    driver, _ = make(codec, sink, clock)
    driver.configure()
    emcy = codec.encode(Emergency(NodeId.BASE, EmcyCode.OVERCURRENT, 0x02, 0b001))
    driver.handle(emcy)
    assert driver.emergencies[-1].error_code == EmcyCode.OVERCURRENT


def test_error_brakes_and_unconfigures(codec, sink, clock):
    driver, _ = make(codec, sink, clock)
    driver.configure()
    driver.activate()
    driver.send_wheel_command([1.0, 1.0, 1.0])
    sink.take()
    driver.error("encoder stream lost")
    assert codec.decode(sink.frames[-1]).mode is WheelMode.BRAKE
    assert driver.lifecycle_state is LifecycleState.UNCONFIGURED
    assert driver.last_error == "encoder stream lost"
    assert driver.handle(codec.encode(EncoderSample((0, 0, 0)))) is None


def test_send_failures_do_not_raise(codec, clock):
    class Broken:
        def send(self, msg, timeout=None):
            raise can.CanOperationError("bus gone")

    driver = BaseDriver(Broken(), codec=codec, clock=clock)
    driver.configure()
    driver.activate()
    driver.send_wheel_command([0.0, 0.0, 0.0])
    assert driver.send_failures == 1


def test_config_is_validated():
    with pytest.raises(ConfigError):
        BaseConfig(geometry=OmniGeometry.regular(5))
    with pytest.raises(ConfigError):
        BaseConfig(wheel_speed_limit=25.0)
    with pytest.raises(ConfigError):
        BaseConfig(command_period=0.6)
