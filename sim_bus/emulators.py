"""Device emulators: the LOCISS board and the omnidirectional base, speaking robot.dbc from the device side.

Each robot has its own CAN bus; on it, :class:`LocissEmulator` and
:class:`BaseEmulator` are the two device nodes the runtime (the daemon) talks
to.  They use the very codec and E2E code the runtime uses
(:mod:`drivers.codec`, :mod:`drivers.endpoint`) with the roles swapped, so a
frame the emulators accept is a frame the real devices would accept.

The emulators own no thread and no bus: the coordinator (:mod:`sim_bus.hil`)
hands them the frames of their robot's bus (:meth:`RobotDevices.handle`) and
drives their clocks (``now`` arguments, simulated or wall time), so both time
modes and every transport (in-process ``virtual``, SocketCAN ``vcanN``, the
socketcand gateway) use the same device code.

LOCISS board (:class:`LocissEmulator`)
--------------------------------------
* Consumes ``LOCISS_Config`` (E2E checked).  Only frames with result OK are
  used; every other frame of that identifier (bad CRC, bad length, repeated or
  out-of-sequence counter, values outside the DBC) is rejected and counted in
  :attr:`LocissEmulator.rejected`.
* What the ring broadcasts comes from the *last valid* config: own ID, codes
  ``(k - MotionDir) mod 8``, speed level; ``TxEnable`` off or ``OwnId`` 0 (and
  the power-on state before any config) means the transmitters are off: the
  robot is not received by others and sees no reflection of its own ID.  If no
  valid config arrives for ``config_timeout`` (1 s, from the DBC) the board
  keeps broadcasting with speed level 0.
* :meth:`LocissEmulator.send_window` sends one reception window (what the world
  model sensed for this robot, :meth:`sim_bus.world.World.sense`, already with
  the world's ``ir_loss``) as ``LOCISS_ReportA`` and ``LOCISS_ReportB``.

Omnidirectional base (:class:`BaseEmulator`)
--------------------------------------------
* Consumes ``BASE_WheelCmd`` (E2E checked, with the watchdog's timeout as the reception
  timeout; rejected frames counted and reported modulo 256 in ``BASE_Status.RejectedCmds``;
  ``Fault_CommandE2E`` from a refused frame in an INVALID stream until an OK frame in a
  VALID one).  Every OK frame feeds the
  watchdog.  ``VELOCITY`` sets the wheel targets (clipped to the wheel speed
  limit ``params.max_wheel_speed / wheel_radius``), ``BRAKE`` stops at the
  quick-stop deceleration and holds zero (the runtime brakes only when it must not drive:
  unverified or stale data, a fault, deactivation; its ordinary stop is ``VELOCITY`` 0),
  ``FAULT_RESET`` holds zero and clears latched faults, ``DISABLE`` lets the wheels run down.
* Wheel speeds follow their targets (all wheels together, so the body twist ramps
  along a straight line) with the acceleration limit
  :attr:`BaseModel.max_wheel_accel` (``None``: they follow at once, an ideal
  drive); the body twist is the forward kinematics of the wheel speeds
  (:func:`drivers.kinematics.body_velocity`), reduced by ``params.wheel_slip``
  (the wheels turn, the body moves that fraction less; encoders count the
  wheels).  The rotation part is ignored: bodies keep their heading (the physical model, docs/paper.md).
* Encoders: cumulative wheel angles as 12-bit tick counters (wrapping modulo
  4096), sampled every ``encoder_period`` (50 ms); ``params.odom_noise`` is the
  relative standard deviation of the counted increment per sample (seeded).
* Watchdog: when no valid command arrived for ``watchdog_timeout`` (250 ms in real time,
  500 ms in lock step, where the runtime commands once per 200 ms cycle), the
  base brakes with ``quick_stop_decel``, goes ``WATCHDOG_STOP`` with
  ``Fault_Watchdog`` set and sends ``EMCY_BASE`` (``RPDO_TIMEOUT``, detail =
  the command's COB-ID); the next valid ``VELOCITY`` command resumes it
  (``ENABLED``, ``EMCY`` error reset).  Counted in the coordinator's time, so in
  lock-step the 500 ms are simulated time.
* Second producer: a command whose CRC is right but whose alive counter repeats the
  previous one with other content (two senders used one counter), or
  :data:`SEQUENCE_FAULT_LIMIT` counter rejections (repeated or out of sequence) among the
  last :data:`SEQUENCE_WINDOW` commands with a right CRC or within :data:`SEQUENCE_QUIET`
  (two interleaved counter streams, a replay, or a sender whose every frame is refused), is a
  command fault: the base brakes with
  ``quick_stop_decel``, goes ``FAULT`` with ``Fault_CommandE2E`` set, sends ``EMCY_BASE``
  (``E2E_ERROR``, detail = the command's COB-ID) and ignores every command, ``FAULT_RESET``
  included, until :data:`SEQUENCE_CLEAR_RUN` commands in a row were accepted and none was
  refused for :data:`SEQUENCE_QUIET` (one stream again; EMCY error reset).  Without that, a
  forger that stays one counter ahead of the runtime has its frames accepted and every frame
  of the runtime refused as repeated.
* ``BASE_Status`` every ``status_period`` (100 ms).

SecOC (``secoc_key``, :mod:`drivers.secoc`): both devices sign what they send, and take the
runtime's secured frames only once authenticated; frames refused so are reported at most once
per :data:`SECOC_EMCY_INTERVAL` as ``EMCY_BASE`` ``PROTOCOL_ERROR`` (detail = the secured
message's COB-ID), never as refused commands (which would stop the robot on a forger's say).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field, replace

import can
import numpy as np

from drivers.codec import Codec
from drivers.e2e import E2EResult, E2EState
from drivers.endpoint import FrameReceiver, FrameSender, FrameSink
from drivers.kinematics import OmniGeometry
from drivers.messages import (
    BaseFault,
    BaseState,
    BaseStatus,
    EmcyCode,
    EncoderSample,
    ErrorRegister,
    LocissConfig,
    LocissReport,
    NodeId,
    WheelCommand,
    WheelMode,
)
from drivers.node import EmergencyProducer
from drivers.secoc import SecOCGate, SecOCSigner, SecuredSink
from locirl_hw.observation import ChannelReport
from locirl_hw.params import SPEED_LEVELS, PhysicalParams

__all__ = ["BaseModel", "LocissEmulator", "BaseEmulator", "RobotDevices", "DeviceCounters"]

TWO_PI = 2.0 * math.pi

#: commands with a right CRC whose counter verdicts the base keeps (two E2E windows)
SEQUENCE_WINDOW = 8
#: counter rejections (repeated or out of sequence) among them, or within SEQUENCE_QUIET, that
#: make a command fault: a restarted sender costs one, a duplicated frame one; two interleaved
#: streams cost one in two, a replay of recorded commands one per frame of the runtime
SEQUENCE_FAULT_LIMIT = 3
#: accepted commands in a row that end a command fault (one producer again) ...
SEQUENCE_CLEAR_RUN = 8
#: ... with no counter refused for this long (s): a replay of recorded commands has runs of
#: consecutive counters too, and would otherwise clear the fault between two refusals
SEQUENCE_QUIET = 1.0
_SEQUENCE_REJECTS = (E2EResult.REPEATED, E2EResult.WRONG_SEQUENCE)
#: s between two EMCY reports of frames SecOC refused
SECOC_EMCY_INTERVAL = 1.0


@dataclass(frozen=True)
class BaseModel:
    """Parameters of the emulated base (the physical ones come from :class:`PhysicalParams`)."""

    geometry: OmniGeometry = field(default_factory=OmniGeometry.regular)
    ticks_per_rev: int = 4096
    #: rad/s^2 a wheel speed may change by; None = ideal drive (wheels follow commands at once)
    max_wheel_accel: float | None = 50.0
    #: rad/s^2 of the watchdog's quick stop (CiA 402 quick-stop deceleration)
    quick_stop_decel: float = 400.0
    #: s without a valid command before the quick stop: 2.5 command periods of a runtime that
    #: commands every 100 ms, so one lost command is ridden through and a dead runtime's robot
    #: stands within two 200 ms cycles (:func:`lockstep_model` for one command per cycle)
    watchdog_timeout: float = 0.25
    encoder_period: float = 0.05
    status_period: float = 0.1
    supply_voltage: float = 24.0
    temperature: int = 30
    #: ideal drive for exact comparisons: a VELOCITY command within the frame's resolution
    #: (0.01 rad/s per wheel) of a behaviour's body velocity (the physical model: direction 45 m degrees,
    #: speed level s) is executed as exactly that velocity, so the wheels, the encoders and
    #: the world all see the behaviour itself (use with ``max_wheel_accel=None``); a base
    #: that the world blocks stalls (its encoders count what the body really moved) instead
    #: of slipping, so that dead reckoning stays what the direct runner's true pose is
    snap_to_behaviours: bool = False

    def for_command_period(self, period: float) -> BaseModel:
        """This model with its watchdog at 2.5 command periods of ``period`` s, if that is longer
        (lock step: the runtime commands once per cycle)."""
        timeout = 2.5 * period
        return self if timeout <= self.watchdog_timeout else replace(self, watchdog_timeout=timeout)

    def wheel_limit(self, params: PhysicalParams) -> float:
        """Largest wheel angular speed (rad/s) the base drives."""
        return params.max_wheel_speed / self.geometry.wheel_radius


@dataclass
class DeviceCounters:
    """What the emulators of one robot saw (tests and the summary read these)."""

    configs_ok: int = 0
    configs_rejected: int = 0
    commands_ok: int = 0
    commands_rejected: int = 0
    #: commands with a right CRC the base ignored because of a command fault
    commands_ignored: int = 0
    #: command faults (a second producer, or a stream whose frames are refused)
    command_faults: int = 0
    watchdog_trips: int = 0
    emcy_sent: int = 0
    frames_unhandled: Counter = field(default_factory=Counter)  # by COB-ID, frames no device took


class LocissEmulator:
    """Device side of one robot's LOCISS board (see the module doc)."""

    def __init__(
        self,
        sender: FrameSender,
        codec: Codec,
        counters: DeviceCounters,
        *,
        now: float = 0.0,
        config_timeout: float = 1.0,
        initial: LocissConfig | None = None,
    ) -> None:
        self._sender = sender
        self._receiver = FrameReceiver(codec, ("LOCISS_Config",), now=now)
        self.counters = counters
        self.config_timeout = config_timeout
        self.config: LocissConfig | None = initial
        self.config_time = now if initial is not None else -math.inf
        self.window = 0

    @property
    def frame_ids(self) -> frozenset[int]:
        return self._receiver.frame_ids

    def handle(self, msg: can.Message, now: float) -> bool:
        """Consume a frame; True if it was a valid config (applied)."""
        rx = self._receiver.receive(msg, now)
        if rx is None:
            return False
        if rx.fresh:
            self.config = rx.record  # type: ignore[assignment]
            self.config_time = now
            self.counters.configs_ok += 1
            return True
        self.counters.configs_rejected += 1
        return False

    def broadcast(self, now: float) -> tuple[bool, int, int, int]:
        """(transmitting, own id, motion direction, speed level) the ring sends at ``now``."""
        cfg = self.config
        if cfg is None or not cfg.transmit or cfg.own_id == 0:
            return False, 0, 0 if cfg is None else cfg.motion_dir, 0
        speed = cfg.speed if now - self.config_time <= self.config_timeout else 0
        return True, cfg.own_id, cfg.motion_dir, speed

    def send_window(self, channels: tuple[ChannelReport, ...]) -> None:
        """Send one reception window (8 channel reports by physical channel) as two frames."""
        a, b = LocissReport.split(self.window % 16, channels)
        self._sender.send(a)
        self._sender.send(b)
        self.window += 1


class BaseEmulator:
    """Device side of one robot's omnidirectional base (see the module doc)."""

    def __init__(
        self,
        sender: FrameSender,
        codec: Codec,
        counters: DeviceCounters,
        model: BaseModel,
        params: PhysicalParams,
        rng: np.random.Generator,
        *,
        now: float = 0.0,
    ) -> None:
        self.model = model
        self.params = params
        self.counters = counters
        self._sender = sender
        self._emcy = EmergencyProducer(sender.sink, NodeId.BASE, codec=codec)
        # the command stream's reception timeout is the watchdog's: a runtime that sends once a
        # 200 ms lock-step cycle (not every 100 ms) must not make every frame follow a NO_DATA,
        # which would keep the stream INVALID and Fault_CommandE2E set after one refused frame
        self._receiver = FrameReceiver(
            codec, ("BASE_WheelCmd",), now=now, timeouts={"BASE_WheelCmd": model.watchdog_timeout}
        )
        self._cmd_id = codec.protocol.spec("BASE_WheelCmd").frame_id
        self.rng = rng
        n = model.geometry.n_wheels
        self.n_wheels = n
        self.limit = model.wheel_limit(params)
        self.state = BaseState.DISABLED
        self.faults = BaseFault.NONE
        self.target = np.zeros(n)
        self.speed = np.zeros(n)  # actual wheel speeds, rad/s
        self.angle = np.zeros(n)  # true cumulative wheel angles, rad
        self.counted = np.zeros(n)  # what the encoders counted (with noise), rad
        self._counted_at_sample = np.zeros(n)
        self._angle_at_sample = np.zeros(n)
        self.last_command: WheelCommand | None = None
        self.last_command_time = -math.inf  # time of the last valid command
        self.quick_stop = False
        #: a command fault is latched (see the module doc)
        self.command_fault = False
        #: counter verdicts of the last commands with a right CRC, and the accepted run length
        self._sequence: deque[bool] = deque(maxlen=SEQUENCE_WINDOW)
        self._accepted_run = 0
        #: times of the counter refusals in the last SEQUENCE_QUIET seconds
        self._refusals: deque[float] = deque()
        self._last_data: bytes | None = None
        #: (time, event) of state changes, for tests and the report
        self.events: list[tuple[float, str]] = []

    @property
    def frame_ids(self) -> frozenset[int]:
        return self._receiver.frame_ids

    # --- commands -----------------------------------------------------------------

    def handle(self, msg: can.Message, now: float) -> bool:
        """Consume a frame; True if it was a valid wheel command (applied)."""
        rx = self._receiver.receive(msg, now)
        if rx is None:
            return False
        data = bytes(msg.data)
        if rx.result in _SEQUENCE_REJECTS:
            # right CRC, refused counter: a repeat with other content is a second sender
            self._sequence.append(True)
            self._accepted_run = 0
            refusals = self._refusals
            refusals.append(now)
            while now - refusals[0] > SEQUENCE_QUIET:
                refusals.popleft()
            forged = rx.result is E2EResult.REPEATED and self._last_data is not None and data != self._last_data
            if forged or sum(self._sequence) >= SEQUENCE_FAULT_LIMIT or len(refusals) >= SEQUENCE_FAULT_LIMIT:
                self._enter_command_fault(now)
        elif rx.result is E2EResult.OK:
            self._sequence.append(False)
            self._accepted_run += 1
            self._last_data = data
        if not rx.fresh:
            self.counters.commands_rejected += 1
            if self._receiver.state("BASE_WheelCmd") is E2EState.INVALID:
                self.faults |= BaseFault.COMMAND_E2E
            return False
        if self.command_fault:
            quiet = not self._refusals or now - self._refusals[-1] >= SEQUENCE_QUIET  # the latest refusal's age
            if self._accepted_run < SEQUENCE_CLEAR_RUN or not quiet:
                self.counters.commands_ignored += 1
                return False
            self._leave_command_fault(now)
        self.counters.commands_ok += 1
        if self._receiver.state("BASE_WheelCmd") is E2EState.VALID:
            self.faults &= ~BaseFault.COMMAND_E2E
        cmd: WheelCommand = rx.record  # type: ignore[assignment]
        self.apply(cmd, now)
        return True

    def _enter_command_fault(self, now: float) -> None:
        """Brake and report: the commands on this identifier cannot be trusted (module doc)."""
        self._accepted_run = 0
        if self.command_fault:
            return
        self.command_fault = True
        self.state = BaseState.FAULT
        self.faults |= BaseFault.COMMAND_E2E
        self.target = np.zeros(self.n_wheels)
        self.quick_stop = True
        self.counters.command_faults += 1
        self.events.append((now, "command_fault"))
        self._send_emcy(EmcyCode.E2E_ERROR, ErrorRegister.COMMUNICATION, self._cmd_id)

    def _leave_command_fault(self, now: float) -> None:
        """One stream again: standing, enabled, the fault bit cleared; the next command applies."""
        self.command_fault = False
        self.state = BaseState.ENABLED
        self.faults &= ~BaseFault.COMMAND_E2E
        self._sequence.clear()
        self.events.append((now, "command_fault_cleared"))
        self._send_emcy(EmcyCode.ERROR_RESET, 0)

    def apply(self, cmd: WheelCommand, now: float) -> None:
        """Act on one valid command (feeds the watchdog)."""
        self.last_command = cmd
        self.last_command_time = now
        mode = cmd.mode
        if mode == WheelMode.VELOCITY:
            if self.state == BaseState.WATCHDOG_STOP:
                self.faults &= ~BaseFault.WATCHDOG_EXPIRED
                self._send_emcy(EmcyCode.ERROR_RESET, 0)
                self.events.append((now, "watchdog_resume"))
            self.state = BaseState.ENABLED
            self.quick_stop = False
            target = np.asarray(cmd.speeds[: self.n_wheels], float)
            if self.model.snap_to_behaviours:
                target = self._snapped(target)
            self.target = np.clip(target, -self.limit, self.limit)
        elif mode == WheelMode.DISABLE:
            self.state = BaseState.DISABLED
            self.target = np.zeros(self.n_wheels)
        else:  # BRAKE, FAULT_RESET: hold zero
            if mode == WheelMode.FAULT_RESET:
                self.faults = BaseFault.NONE
            else:
                self.quick_stop = True  # cleared by the next VELOCITY command
            if self.state != BaseState.WATCHDOG_STOP:
                self.state = BaseState.ENABLED
            self.target = np.zeros(self.n_wheels)

    def _snapped(self, speeds: np.ndarray) -> np.ndarray:
        """The wheel speeds of the behaviour velocity ``speeds`` stand for, or ``speeds``."""
        g = self.model.geometry
        vx, vy, omega = g.pseudo_inverse @ speeds
        v = math.hypot(vx, vy)
        levels = np.abs(np.asarray(SPEED_LEVELS) - v)
        level = int(levels.argmin())
        if levels[level] > 2e-3 or abs(omega) > 0.05:
            return speeds
        if level == 0:
            return np.zeros_like(speeds)
        angle = math.atan2(vy, vx)
        d = round(angle / (math.pi / 4))
        if abs(angle - d * math.pi / 4) > 0.02:
            return speeds
        a = d * math.pi / 4
        return g.jacobian @ np.array((SPEED_LEVELS[level] * math.cos(a), SPEED_LEVELS[level] * math.sin(a), 0.0))

    def check_watchdog(self, now: float) -> bool:
        """Trip the watchdog if no valid command arrived for ``watchdog_timeout``; True on a trip."""
        if self.state != BaseState.ENABLED or now - self.last_command_time <= self.model.watchdog_timeout:
            return False
        self.state = BaseState.WATCHDOG_STOP
        self.faults |= BaseFault.WATCHDOG_EXPIRED
        self.target = np.zeros(self.n_wheels)
        self.quick_stop = True
        self.counters.watchdog_trips += 1
        self.events.append((now, "watchdog_stop"))
        self._send_emcy(EmcyCode.RPDO_TIMEOUT, ErrorRegister.COMMUNICATION, self._cmd_id)
        return True

    def report_protocol_error(self, frame_id: int) -> None:
        """EMCY PROTOCOL_ERROR: frames of ``frame_id`` were refused (SecOC: not authenticated)."""
        self._send_emcy(EmcyCode.PROTOCOL_ERROR, ErrorRegister.COMMUNICATION, frame_id)

    def _send_emcy(self, code: int, register: int, detail: int = 0) -> None:
        self._emcy.send(code, register, detail)
        self.counters.emcy_sent += 1

    # --- dynamics ---------------------------------------------------------------------

    def advance(self, dt: float) -> np.ndarray:
        """Run the wheels for ``dt`` seconds; returns their mean speeds over the interval (rad/s).

        Speeds ramp towards the targets at the acceleration limit (exactly: a
        ramp that reaches its target inside the interval holds it there).
        """
        s0, target = self.speed, self.target
        accel = self.model.quick_stop_decel if self.quick_stop else self.model.max_wheel_accel
        if accel is None:
            s1 = target.copy()
            mean = s1
        else:
            # coordinated ramp: the wheel with the largest gap ramps at the limit, the others
            # proportionally, so the body twist moves on a straight line from the old to the
            # new one (independent per-wheel ramps would make the body turn and curve)
            gap = target - s0
            peak = float(np.max(np.abs(gap))) if gap.size else 0.0
            reach = peak / accel  # time to reach the target
            if reach <= dt:
                s1 = target.copy()
                mean = (s0 + s1) * 0.5 * (reach / dt) + s1 * (1.0 - reach / dt)
            else:
                s1 = s0 + gap * (dt / reach)
                mean = (s0 + s1) * 0.5
        self.speed = s1
        travel = mean * dt
        self.angle = self.angle + travel
        noise = self.params.odom_noise
        if noise > 0:
            travel = travel * (1.0 + noise * self.rng.standard_normal(self.n_wheels))
        self.counted = self.counted + travel
        return mean

    def body_velocity(self, wheel_mean: np.ndarray) -> tuple[float, float]:
        """Body-frame translation (m/s) for mean wheel speeds, after slip."""
        vx, vy, _omega = self.model.geometry.pseudo_inverse @ wheel_mean
        keep = 1.0 - self.params.wheel_slip
        return float(vx) * keep, float(vy) * keep

    @property
    def standing(self) -> bool:
        """True when every wheel is at rest."""
        return not np.any(self.speed)

    # --- frames out ---------------------------------------------------------------------

    def encoder_sample(self, counted: np.ndarray | None = None) -> EncoderSample:
        """The encoder frame for the counted wheel angles (default: the current ones)."""
        c = self.counted if counted is None else counted
        ticks = np.floor(c * (self.model.ticks_per_rev / TWO_PI)).astype(np.int64) % 4096
        return EncoderSample(tuple(int(t) for t in ticks), 0)

    def stall(self, dx: float, dy: float) -> np.ndarray:
        """The body moved (dx, dy) (body frame, m) less than the wheels drove it (it was
        blocked): the wheels stalled instead of slipping, so take that travel off the wheel
        angles and the encoder counts.  Returns the correction of the wheel angles (rad)."""
        c = self.model.geometry.jacobian @ np.array((-dx, -dy, 0.0))
        self.angle = self.angle + c
        self.counted = self.counted + c
        return c

    def send_encoders(self) -> None:
        self._sender.send(self.encoder_sample())

    def status(self) -> BaseStatus:
        return BaseStatus(
            self.state,
            self.faults,
            self.n_wheels,
            self.model.supply_voltage,
            self.model.temperature,
            self.counters.commands_rejected % 256,
        )

    def send_status(self) -> None:
        self._sender.send(self.status())


class _CachingSender(FrameSender):
    """A :class:`FrameSender` that encodes each distinct status or LOCISS window once.

    Devices send the same content over and over (a standing base's status, a window in
    which nothing is received); the cached payload only gets the next alive counter and
    its CRC (:meth:`drivers.e2e.E2ELayout.protect` rewrites both).  Frames are identical
    to freshly encoded ones (tested).
    """

    CACHED = (BaseStatus, LocissReport)
    MAX_ENTRIES = 512

    def __init__(self, codec: Codec, sink: FrameSink) -> None:
        super().__init__(codec, sink)
        self._cache: dict = {}

    def frame(self, record):
        if type(record) not in self.CACHED:
            return super().frame(record)
        hit = self._cache.get(record)
        if hit is None:
            msg = super().frame(record)
            if len(self._cache) >= self.MAX_ENTRIES:
                self._cache.clear()
            spec = self.codec.protocol.spec(msg.arbitration_id)
            self._cache[record] = (msg.arbitration_id, bytes(msg.data), spec.layout, self._counters[spec.name])
            return msg
        frame_id, data, layout, counter = hit
        buf = bytearray(data)
        layout.protect(buf, counter.value)
        counter.next()
        return can.Message(arbitration_id=frame_id, data=buf, is_extended_id=False, dlc=len(buf))


class RobotDevices:
    """The two device nodes on one robot's bus, sharing one bus connection (``sink``).

    :meth:`handle` routes a frame from the bus to the emulator that consumes it;
    anything else seen on the bus (the runtime's heartbeat, frames of unknown
    identifiers) is counted per COB-ID in ``counters.frames_unhandled``.
    """

    #: the runtime's frames the devices see but have no use for
    _IGNORED_NAMES = (
        "HEARTBEAT_RUNTIME",
        "STATUS_RUNTIME",
        "EMCY_RUNTIME",
        "SYNC",
        "GOAL_Set",
        "GOAL_Clear",
        "SECOC_SYNC",
        "SECOC_GOAL_Set",
        "SECOC_GOAL_Clear",
    )

    def __init__(
        self,
        sink: FrameSink,
        params: PhysicalParams,
        model: BaseModel,
        *,
        codec: Codec | None = None,
        rng: np.random.Generator | None = None,
        now: float = 0.0,
        initial_config: LocissConfig | None = None,
        secoc_key: bytes | None = None,
    ) -> None:
        self.codec = codec or Codec()
        self.counters = DeviceCounters()
        #: SecOC (drivers.secoc) with the robot bus's key: the devices sign what they send and take
        #: the runtime's secured frames only once authenticated
        self.secoc_gate: SecOCGate | None = None
        self._secoc_reported = 0
        self._secoc_emcy_time = -math.inf
        if secoc_key is not None:
            sink = SecuredSink(sink, SecOCSigner(self.codec.protocol, secoc_key))
            self.secoc_gate = SecOCGate(self.codec.protocol, secoc_key)
        self.sender = _CachingSender(self.codec, sink)
        self.locis = LocissEmulator(self.sender, self.codec, self.counters, now=now, initial=initial_config)
        self.base = BaseEmulator(
            self.sender,
            self.codec,
            self.counters,
            model,
            params,
            rng if rng is not None else np.random.default_rng(0),
            now=now,
        )
        self._routes = {fid: self.locis.handle for fid in self.locis.frame_ids}
        self._routes.update({fid: self.base.handle for fid in self.base.frame_ids})
        self._known = frozenset(self.codec.protocol.spec(n).frame_id for n in self._IGNORED_NAMES)

    def handle(self, msg: can.Message, now: float) -> str | None:
        """Give one frame to its device: "config"/"command" if one was applied, else None.

        With SecOC a secured frame is held until its authenticator comes, and is handled then.
        """
        gate = self.secoc_gate
        if gate is None:
            return self._handle(msg, now)
        what = None
        for frame in gate.admit(msg):
            what = self._handle(frame, now) or what
        gate.expire()
        rejected = gate.counters.rejected()
        if rejected > self._secoc_reported and now - self._secoc_emcy_time >= SECOC_EMCY_INTERVAL:
            # frames sent without the key: say so on the bus (the runtime logs device EMCYs)
            self.base.report_protocol_error(gate.last_refused or 0)
            self._secoc_emcy_time, self._secoc_reported = now, rejected
        return what

    def _handle(self, msg: can.Message, now: float) -> str | None:
        route = (
            None
            if (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame)
            else self._routes.get(msg.arbitration_id)
        )
        if route is None:
            if msg.is_extended_id or msg.arbitration_id not in self._known:
                self.counters.frames_unhandled[msg.arbitration_id] += 1
            return None
        if route(msg, now):
            return "config" if route == self.locis.handle else "command"
        return None
