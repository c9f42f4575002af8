"""Host-side driver of the omnidirectional base: wheel commands, encoders -> pose, status.

Frames are *handed in* (:meth:`BaseDriver.handle`), never read by the driver
itself, so the runtime loop decides when I/O happens and the driver never
blocks; :meth:`BaseDriver.poll` does the time-driven work (deadlines, resending
the command before the base's 500 ms watchdog bites, giving up a stale
command).  Time comes from the injected ``clock`` (or the ``now`` arguments),
so simulated lock-step time and real time behave the same.  One thread.

Odometry integrates only encoder samples that passed E2E with OK:

* REPEATED / ERROR samples are ignored;
* WRONG_SEQUENCE, an encoder fault bit, or a gap longer than
  :attr:`BaseConfig.max_sample_gap` drop the baseline (the next good sample
  starts a new one) and count an odometry resync: with 12-bit counters a
  longer gap could hide a wrap;
* lost samples inside the E2E tolerance cost nothing, because the counters are
  cumulative.

Commands refused by the base: ``BASE_Status.RejectedCmds`` counts, modulo 256, the
wheel commands the base did not accept.  The driver takes the first status after
configure as the baseline and records every rise after it (:meth:`BaseDriver.rejections`):
a base that keeps refusing this node's commands (another node sends on the command's
identifier, or the frames are damaged on the way) is not being commanded by it.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can
import numpy as np

from .codec import Codec
from .consumer import LifecycleConsumer
from .e2e import E2EResult
from .endpoint import FrameSender, FrameSink, Received
from .errors import ConfigError, EncodeError, LifecycleError
from .kinematics import (
    OmniGeometry,
    Pose2D,
    body_displacement,
    body_velocity,
    integrate_pose,
    saturate,
    ticks_to_angles,
    wheel_speeds,
    wrap_delta,
)
from .messages import (
    ENCODER_MODULUS,
    MAX_WHEELS,
    BaseStatus,
    Emergency,
    EncoderSample,
    Record,
    WheelCommand,
    WheelMode,
)

#: slack (s) when comparing clock differences with periods
TIME_EPSILON = 1e-6
#: the largest set-point the wheel command frame can carry (rad/s)
WHEEL_SPEED_FIELD_LIMIT = 20.47
#: the pose a reset starts from by default (Pose2D is frozen: one instance serves every call)
ORIGIN = Pose2D()
#: BASE_Status.RejectedCmds wraps modulo this value (8-bit field)
REJECTED_MODULUS = 256
#: seconds over which :meth:`BaseDriver.rejections` looks back by default: the base's command
#: watchdog, as long as a base may go without a command it takes
REJECTION_WINDOW = 0.5
#: rises of the rejected counter kept (a few seconds of a base refusing every command)
_MAX_REJECTION_RECORDS = 64


@dataclass(frozen=True)
class BaseConfig:
    """Parameters of the base as the host sees it."""

    geometry: OmniGeometry = field(default_factory=OmniGeometry.regular)
    ticks_per_rev: int = 4096  # encoder ticks per wheel revolution (quadrature counts)
    wheel_speed_limit: float = 15.0  # rad/s; commands are scaled down to it
    command_period: float = 0.1  # s, resend interval of the current command
    command_timeout: float = 0.5  # s, a set-point older than this is replaced by BRAKE
    #: the base keeps its body orientation: dead reckoning keeps the pose's heading
    #: instead of integrating the rotation the wheel increments imply, which with noisy encoders
    #: is only drift (a random walk of the heading that turns every later goal bearing)
    hold_heading: bool = True

    def __post_init__(self) -> None:
        if self.geometry.n_wheels > MAX_WHEELS:
            raise ConfigError(f"the wheel frames carry at most {MAX_WHEELS} wheels")
        if not (isinstance(self.ticks_per_rev, int) and self.ticks_per_rev > 0):
            raise ConfigError(f"ticks_per_rev must be a positive int, got {self.ticks_per_rev!r}")
        if not 0 < self.wheel_speed_limit <= WHEEL_SPEED_FIELD_LIMIT:
            raise ConfigError(f"wheel_speed_limit must be in (0, {WHEEL_SPEED_FIELD_LIMIT}] rad/s")
        if not 0 < self.command_period < self.command_timeout:
            raise ConfigError("need 0 < command_period < command_timeout")

    @property
    def max_sample_gap(self) -> float:
        """Longest time (s) between two integrated samples that cannot hide a counter wrap.

        A wheel turning at 1.25 x the speed limit (overshoot, being pushed)
        must move less than half the counter range in between; with the
        defaults (15 rad/s, 4096 ticks/rev) that is 0.17 s, i.e. two lost
        samples at 50 ms.
        """
        ticks_per_second = 1.25 * self.wheel_speed_limit * self.ticks_per_rev / (2.0 * math.pi)
        return (ENCODER_MODULUS / 2) / ticks_per_second


@dataclass(frozen=True, slots=True)
class EncoderReading:
    """The latest accepted encoder sample and when it arrived."""

    sample: EncoderSample
    time: float

    def age(self, now: float) -> float:
        """Seconds since the sample arrived."""
        return now - self.time


@dataclass(frozen=True, slots=True)
class StatusReading:
    """The latest accepted base status, when it arrived, and whether it is still valid."""

    status: BaseStatus
    time: float
    valid: bool


@dataclass
class OdometryCounters:
    """What happened to encoder samples (telemetry)."""

    integrated: int = 0
    resyncs: int = 0  # baseline dropped (gap, wrong sequence, encoder fault)
    encoder_faults: int = 0
    #: samples whose wheels would have turned faster than the base can (a replayed or forged
    #: frame that passed E2E): not integrated, the last good sample stays the baseline
    implausible: int = 0


class BaseDriver(LifecycleConsumer):
    """The runtime's view of the base: commands out, encoders and status in, pose integrated.

    ``sink`` receives the wheel command frames (a bus, a BusSupervisor...).
    """

    RX_MESSAGES = ("BASE_Encoders", "BASE_Status", "EMCY_BASE")

    def __init__(
        self,
        sink: FrameSink,
        config: BaseConfig | None = None,
        *,
        codec: Codec | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(codec=codec, clock=clock)
        self.config = config or BaseConfig()
        self._sender = FrameSender(self.codec, sink)
        self.odometry = OdometryCounters()
        self._pose = Pose2D()
        self._baseline: tuple[int, ...] | None = None
        self._encoder: EncoderReading | None = None
        self._status: tuple[BaseStatus, float] | None = None
        self._velocity = (0.0, 0.0, 0.0)
        self._command: WheelCommand | None = None
        self._command_set_time = -math.inf
        self._command_sent_time = -math.inf
        self.stale_commands = 0
        self.emergencies: list[Emergency] = []
        self.wheel_count_mismatch = False
        #: commands the base reported refused since configure (from BASE_Status.RejectedCmds)
        self.commands_rejected = 0
        self._rejected_seen: int | None = None
        self._rejections: deque[tuple[float, int]] = deque(maxlen=_MAX_REJECTION_RECORDS)

    # -- lifecycle hooks --------------------------------------------------------------

    def _on_configure(self) -> None:
        super()._on_configure()
        self._baseline = None
        self._encoder = None
        self._status = None
        self.wheel_count_mismatch = False  # judged again on the next status, as the status itself
        self._rejected_seen = None  # the next status is the baseline
        self._rejections.clear()

    def _on_activate(self) -> None:
        if self.wheel_count_mismatch:
            assert self._status is not None  # the mismatch was seen in a status since configure
            raise LifecycleError(
                f"the base reports {self._status[0].wheel_count} wheels, configured are {self.config.geometry.n_wheels}"
            )
        super()._on_activate()
        self._command = None

    def _on_deactivate(self) -> None:
        self._send(self._brake_command(), self.clock())
        self._command = None

    def _on_error(self, reason: str) -> None:
        if self.is_active:
            self._send(self._brake_command(), self.clock())
        self._command = None
        super()._on_error(reason)

    # -- frames in -------------------------------------------------------------------

    def _on_received(self, rx: Received, msg: can.Message, now: float) -> None:
        if rx.name == "BASE_Encoders" and rx.result is E2EResult.WRONG_SEQUENCE:
            self._drop_baseline()
        super()._on_received(rx, msg, now)

    def _on_record(self, record: Record, now: float) -> None:
        if isinstance(record, EncoderSample):
            self._on_encoder(record, now)
        elif isinstance(record, BaseStatus):
            self._status = (record, now)
            self.wheel_count_mismatch = record.wheel_count != self.config.geometry.n_wheels
            self._count_rejections(record.rejected_commands, now)
        elif isinstance(record, Emergency):
            self.emergencies.append(record)
            del self.emergencies[:-32]  # the latest few are what matters

    def _count_rejections(self, counter: int, now: float) -> None:
        seen, self._rejected_seen = self._rejected_seen, counter
        if seen is None:
            return
        rise = (counter - seen) % REJECTED_MODULUS
        if rise:
            self.commands_rejected += rise
            self._rejections.append((now, rise))

    def rejections(self, now: float | None = None, window: float = REJECTION_WINDOW) -> int:
        """Commands the base reported refused in the ``window`` seconds up to ``now``."""
        now = self.clock() if now is None else now
        return sum(n for t, n in self._rejections if now - t <= window + TIME_EPSILON)

    def _drop_baseline(self) -> None:
        if self._baseline is not None:
            self.odometry.resyncs += 1
        self._baseline = None

    def _max_turn(self, dt: float) -> float:
        """The most a wheel can turn in ``dt`` seconds (rad): its speed limit with half again as
        margin (a pushed robot, clock jitter) plus two ticks of quantisation."""
        tick = 2 * math.pi / self.config.ticks_per_rev
        return 1.5 * self.config.wheel_speed_limit * max(dt, 0.0) + 2 * tick

    def _on_encoder(self, sample: EncoderSample, now: float) -> None:
        n = self.config.geometry.n_wheels
        previous = self._encoder
        self._encoder = EncoderReading(sample, now)
        if sample.fault_mask & ((1 << n) - 1):
            self.odometry.encoder_faults += 1
            self._drop_baseline()
            return
        ticks = sample.ticks[:n]
        if self._baseline is None or previous is None or now - previous.time > self.config.max_sample_gap:
            if self._baseline is not None:
                self.odometry.resyncs += 1
            self._baseline = ticks
            return
        deltas = [wrap_delta(new, old, ENCODER_MODULUS) for new, old in zip(ticks, self._baseline)]
        angles = ticks_to_angles(deltas, self.config.ticks_per_rev)
        dt = now - previous.time
        if max(abs(a) for a in angles) > self._max_turn(dt):
            self.odometry.implausible += 1
            self._encoder = previous  # the next sample is judged against the last good one
            return
        self._baseline = ticks
        dx, dy, dtheta = body_displacement(self.config.geometry, angles)
        if self.config.hold_heading:
            dtheta = 0.0
        self._pose = integrate_pose(self._pose, dx, dy, dtheta)
        if dt > 0:
            self._velocity = (dx / dt, dy / dt, dtheta / dt)
        self.odometry.integrated += 1

    def poll(self, now: float | None = None) -> None:
        """Time-driven work: E2E deadlines, command refresh, stale-command braking."""
        if self._receiver is None:
            return
        now = self.clock() if now is None else now
        self._receiver.poll(now)
        if not self.is_active or self._command is None:
            return
        if self._command.mode == WheelMode.VELOCITY and now - self._command_set_time > self.config.command_timeout:
            # nobody refreshed the set-point: brake rather than drive on a stale one
            self.stale_commands += 1
            self._command = self._brake_command()
            self._command_set_time = now
        # a loop running at exactly the command period must not skip a beat on float noise
        if now - self._command_sent_time >= self.config.command_period - TIME_EPSILON:
            self._send(self._command, now)

    # -- commands out -------------------------------------------------------------------

    def send_wheel_command(
        self, speeds: Sequence[float] | np.ndarray, mode: WheelMode = WheelMode.VELOCITY, now: float | None = None
    ) -> WheelCommand:
        """Send wheel set-points (rad/s, one per wheel) now and keep refreshing them in poll().

        Speeds are scaled down together if one exceeds the configured limit.

        :raises LifecycleError: the driver is not ACTIVE.
        :raises EncodeError: wrong number of wheels or a non-finite speed.
        """
        self.require_active("send_wheel_command")
        n = self.config.geometry.n_wheels
        if len(speeds) != n:
            raise EncodeError(f"expected {n} wheel speeds, got {len(speeds)}")
        values = np.asarray(speeds, dtype=float)
        if not np.all(np.isfinite(values)):
            raise EncodeError(f"wheel speeds must be finite, got {list(speeds)}")
        limited, _ = saturate(values, self.config.wheel_speed_limit)
        # round to the frame's 0.01 rad/s grid so the recorded command is what the base gets
        command = WheelCommand(tuple(round(float(v), 2) for v in limited), WheelMode(mode))
        now = self.clock() if now is None else now
        self._command = command
        self._command_set_time = now
        self._send(command, now)
        return command

    def command_body_velocity(self, vx: float, vy: float, omega: float = 0.0, now: float | None = None) -> WheelCommand:
        """Drive with a body twist (m/s, m/s, rad/s): inverse kinematics plus saturation."""
        if not all(math.isfinite(v) for v in (vx, vy, omega)):
            raise EncodeError(f"body velocity must be finite, got {(vx, vy, omega)}")
        return self.send_wheel_command(wheel_speeds(self.config.geometry, vx, vy, omega), now=now)

    def stop(self, now: float | None = None) -> WheelCommand:
        """Brake to zero (and keep sending BRAKE)."""
        self.require_active("stop")
        now = self.clock() if now is None else now
        self._command = self._brake_command()
        self._command_set_time = now
        self._send(self._command, now)
        return self._command

    def _brake_command(self) -> WheelCommand:
        return WheelCommand((0.0,) * self.config.geometry.n_wheels, WheelMode.BRAKE)

    def _send(self, command: WheelCommand, now: float) -> None:
        self._sender.send(command)
        self._command_sent_time = now

    # -- state out -----------------------------------------------------------------------

    @property
    def pose(self) -> Pose2D:
        """Dead-reckoned pose from the integrated encoder samples."""
        return self._pose

    def reset_pose(self, pose: Pose2D = ORIGIN) -> None:
        """Set the dead-reckoned pose (e.g. the start pose); the baseline is kept."""
        self._pose = pose

    @property
    def velocity(self) -> tuple[float, float, float]:
        """Body twist (vx, vy, omega) over the last integrated sample interval."""
        return self._velocity

    @property
    def encoder(self) -> EncoderReading | None:
        """The latest accepted encoder sample."""
        return self._encoder

    def status(self, now: float | None = None) -> StatusReading | None:
        """The latest accepted status, with its E2E validity at ``now``."""
        if self._status is None or self._receiver is None:
            return None
        now = self.clock() if now is None else now
        return StatusReading(self._status[0], self._status[1], self._receiver.usable("BASE_Status", now))

    def encoders_usable(self, now: float | None = None) -> bool:
        """True while the encoder stream is E2E-valid (the pose is being kept up to date)."""
        if self._receiver is None:
            return False
        return self._receiver.usable("BASE_Encoders", self.clock() if now is None else now)

    @property
    def last_command(self) -> WheelCommand | None:
        """The command currently being (re)sent."""
        return self._command

    def commanded_body_velocity(self) -> tuple[float, float, float] | None:
        """Body twist implied by the current command (after saturation), or None."""
        if self._command is None:
            return None
        return body_velocity(self.config.geometry, self._command.speeds[: self.config.geometry.n_wheels])

    @property
    def send_failures(self) -> int:
        """Commands the sink failed to send."""
        return self._sender.send_failures
