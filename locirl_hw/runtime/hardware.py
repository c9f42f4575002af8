"""The robot as the control loop sees it: a ros2_control-style hardware interface over the drivers.

:class:`RobotHardware` owns the bus (through a :class:`~drivers.transport.BusSupervisor`)
and every driver of the runtime node: the LOCISS driver, the base driver, the
goal receiver, the heartbeat, fault-counter (STATUS_RUNTIME) and EMCY producers and the
SYNC monitor/producer.

* lifecycle: :meth:`configure` (open the bus, build the E2E checkers),
  :meth:`activate`, :meth:`deactivate` (the base brakes, LOCISS announces
  speed 0), :meth:`shutdown`;
* I/O: :meth:`receive` blocks until a frame arrives or the timeout passes (the
  loop sleeps there), :meth:`handle` gives one frame to its driver(s);
* :meth:`read` returns one :class:`HardwareState` - the latest *verified* LOCISS
  window if it is younger than one cycle (:data:`WINDOW_MAX_AGE_CYCLES`: an older one
  is what the robot saw before its last decision, and no decision is taken on it), its
  age, the encoder age, E2E verdicts, the dead-reckoned pose, base status and link
  state; it never blocks and never guesses;
* :meth:`write` sends the LOCISS transmit config and then the wheel command
  (in that order: the lock-step simulator advances on the wheel command, and
  the config must already be there for the next step).

Times are the daemon's clock (monotonic seconds, or simulated seconds in lock step),
passed in explicitly; the drivers' ``clock`` reads the same value.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

import drivers.codec as _codec_module
from drivers.base import BaseDriver, StatusReading
from drivers.codec import Codec, Protocol
from drivers.dispatch import FrameRouter
from drivers.e2e import E2ECounters
from drivers.endpoint import FrameSender, FrameSink
from drivers.errors import TransportError
from drivers.kinematics import Pose2D
from drivers.locis_can import LocissDriver, LocissReading
from drivers.locis_serial import LocissSerialDriver, SerialFrameLink
from drivers.messages import (
    BaseFault,
    BaseState,
    EmcyCode,
    ErrorRegister,
    GoalState,
    Heartbeat,
    NodeId,
    RuntimeState,
    RuntimeStatus,
    Sync,
    WheelCommand,
)
from drivers.node import EmergencyProducer, GoalReceiver, HeartbeatProducer, SyncMonitor, SyncProducer
from drivers.secoc import FreshnessStore, SecOCGate, SecOCSigner, SecuredSink, parse_key
from drivers.transport import BusConfig, BusSupervisor, LinkState, state_from_error_frame
from locirl_hw.observation import ChannelReport

from .config import RobotConfig

__all__ = ["RobotHardware", "HardwareState", "Setpoint", "shared_protocol", "WINDOW_MAX_AGE_CYCLES"]

#: a LOCISS window is handed out for a decision only while younger than this many cycles: one
#: window per cycle, so an older one was already there at the previous decision (lock step: the
#: window of step k is received at k * cycle, so it is 0 old at SYNC(k) and one cycle at SYNC(k+1))
WINDOW_MAX_AGE_CYCLES = 1.0
#: slack (s) when comparing a window's age with the cycle (float noise of step times)
_AGE_EPSILON = 1e-6


@functools.lru_cache(maxsize=1)
def shared_protocol() -> Protocol:
    """The robot DBC, loaded once per process (immutable; shared by every daemon).

    The file is located beside ``drivers/codec.py`` rather than through
    ``drivers.codec.default_dbc_path()`` (``importlib.resources`` on the package),
    which resolves to the wrong directory when a namespace package of the same
    name (the test suite's ``tests/drivers/``) shadows ``drivers`` on ``sys.path``.
    """
    return Protocol(Path(_codec_module.__file__).with_name("robot.dbc"))


@dataclass(frozen=True, slots=True)
class HardwareState:
    """What the hardware says at ``now`` (the daemon decides from this only)."""

    now: float
    #: the latest complete LOCISS window that passed E2E (by physical channel), if it is younger
    #: than WINDOW_MAX_AGE_CYCLES cycles; else None (none yet, or too old to decide on)
    locis_reports: tuple[ChannelReport, ...] | None
    #: arrival time of the latest verified window (-inf: none yet) and its age at ``now``
    locis_time: float
    locis_age: float
    #: LOCISS frames are arriving but their E2E streams are not VALID
    locis_e2e_invalid: bool
    #: age of the latest accepted encoder sample (inf: none yet)
    encoder_age: float
    #: encoder frames are arriving but their E2E stream is not VALID
    encoders_e2e_invalid: bool
    pose: Pose2D
    base_status: StatusReading | None
    wheel_count_mismatch: bool
    link: LinkState
    #: wheel commands the base reported refused in the last ``drivers.base.REJECTION_WINDOW``
    commands_rejected: int = 0


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the loop commands in one cycle: LOCISS broadcast and body velocity.

    ``brake`` sends a BRAKE (zero, hold) wheel command instead of a velocity.
    """

    motion_dir: int
    speed: int
    vx: float = 0.0
    vy: float = 0.0
    brake: bool = False


class _BusOnce:
    """Opener for a bus handed in by the caller: it is returned once, never reopened."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus: can.BusABC | None = bus

    def __call__(self, config: BusConfig) -> can.BusABC:
        bus, self.bus = self.bus, None
        if bus is None:
            raise TransportError(f"the bus handed in for {config} failed and cannot be reopened here")
        return bus


class RobotHardware:
    """Bus, drivers and frame routing of one robot's runtime node."""

    def __init__(
        self,
        config: RobotConfig,
        bus: can.BusABC | None = None,
        *,
        clock: Callable[[], float],
        codec: Codec | None = None,
        on_link_change: Callable[[LinkState, LinkState], None] | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.codec = codec or Codec(shared_protocol())
        self.owns_bus = bus is None
        opener = None if bus is None else _BusOnce(bus)
        self.supervisor = BusSupervisor(config.bus, clock=time.monotonic, opener=opener, on_state_change=on_link_change)
        sink: FrameSink = self.supervisor
        #: SecOC (config.secoc_key): secured frames out are followed by their authenticator, and
        #: secured frames in are used only once authenticated (drivers.secoc); a LOCISS board on a
        #: UART is a point-to-point link and stays outside
        self.secoc_gate: SecOCGate | None = None
        self.secoc_signer: SecOCSigner | None = None
        if config.secoc_key is not None:
            key = parse_key(config.secoc_key)
            store = FreshnessStore(config.secoc_freshness_file)
            self.secoc_signer = SecOCSigner(self.codec.protocol, key, store)
            sink = SecuredSink(self.supervisor, self.secoc_signer)
            local = ("LOCISS_ReportA", "LOCISS_ReportB", "LOCISS_Config") if config.locis_uart is not None else ()
            self.secoc_gate = SecOCGate(self.codec.protocol, key, exclude=local)
        #: the LOCISS board on a UART (config.locis_uart): its frames come in by pumping the port
        self.locis_uart = config.locis_uart is not None
        if self.locis_uart:
            link = SerialFrameLink(config.locis_uart, baudrate=config.locis_baudrate, clock=time.monotonic)
            self.locis: LocissDriver = LocissSerialDriver(
                link, config.robot_id, codec=self.codec, clock=clock, config_period=config.cycle
            )
        else:
            self.locis = LocissDriver(sink, config.robot_id, codec=self.codec, clock=clock, config_period=config.cycle)
        self.base = BaseDriver(sink, config.base, codec=self.codec, clock=clock)
        self.goals = GoalReceiver(codec=self.codec, clock=clock)
        self.sync = SyncMonitor(codec=self.codec, clock=clock)
        self.heartbeat = HeartbeatProducer(sink, codec=self.codec)
        self.emcy = EmergencyProducer(sink, NodeId.RUNTIME, codec=self.codec)
        #: STATUS_RUNTIME's sender (its own alive counter)
        self.status = FrameSender(self.codec, sink)
        #: STATUS_RUNTIME's period from the DBC (s)
        self.status_period = self.codec.protocol.spec("STATUS_RUNTIME").period or 1.0
        self.sync_producer = SyncProducer(sink, codec=self.codec, step_period=config.sync_period)
        self.router = FrameRouter(([] if self.locis_uart else [self.locis]) + [self.base, self.goals, self.sync])
        self.sync_id = self.codec.protocol.spec("SYNC").frame_id
        self.wheel_command_id = self.codec.protocol.spec("BASE_WheelCmd").frame_id
        self.report_ids = frozenset(self.codec.protocol.spec(n).frame_id for n in ("LOCISS_ReportA", "LOCISS_ReportB"))
        enc_spec = self.codec.protocol.spec("BASE_Encoders")
        rep_spec = self.codec.protocol.spec("LOCISS_ReportA")
        # the E2E checkers' reception timeouts (1.5 x the DBC cycle time, drivers.e2e)
        self._encoder_timeout = 1.5 * (enc_spec.period or 0.05)
        self._locis_timeout = 1.5 * (rep_spec.period or config.cycle)
        self._window_max_age = WINDOW_MAX_AGE_CYCLES * config.cycle - _AGE_EPSILON
        self._locis_reports: tuple[ChannelReport, ...] | None = None
        self._locis_time = -math.inf
        #: error frames taken by a blocking receive (the supervisor never saw them)
        self.error_frames = 0
        self.last_error_frame_state: LinkState | None = None

    # -- lifecycle ----------------------------------------------------------------------

    def configure(self) -> None:
        """Open the bus (a failure is retried by :meth:`poll`) and configure the drivers."""
        self.supervisor.open()
        for driver in (self.locis, self.base):
            driver.configure()

    def activate(self) -> None:
        """Allow commands; restart every E2E deadline; drop what was received before.

        :raises drivers.errors.LifecycleError: the base reports another wheel count.
        """
        self.locis.activate()
        try:
            self.base.activate()
        except Exception:
            self.locis.deactivate()
            raise
        self._locis_reports = None
        self._locis_time = -math.inf

    def deactivate(self) -> None:
        """Make the devices safe (BRAKE, LOCISS speed 0) and stop commanding."""
        for driver in (self.base, self.locis):
            if driver.is_active:
                driver.deactivate()

    def shutdown(self) -> None:
        """Deactivate, finalize the drivers, close the bus if this object opened it."""
        self.deactivate()
        for driver in (self.base, self.locis):
            driver.shutdown()
        if self.owns_bus:
            # a TCP-based bus (socketcand) closed with unread frames in its receive buffer
            # resets the connection, and the peer may lose the last frames sent (the BRAKE
            # command, the final heartbeat): read what is waiting, then close at once
            time.sleep(0.02)
            for _ in range(64):
                if not self.supervisor.receive():
                    break
            self.supervisor.close()

    @property
    def active(self) -> bool:
        return self.base.is_active and self.locis.is_active

    # -- frames in ------------------------------------------------------------------------

    def receive(self, timeout: float) -> list[can.Message]:
        """Frames waiting now; if none, block up to ``timeout`` s for the next one.

        ``BusSupervisor.receive`` never blocks, so the wait is one blocking
        ``recv`` on the supervised bus; its failures are left for the
        supervisor's next non-blocking receive to find (and reconnect).
        """
        frames = self._receive(timeout)
        gate = self.secoc_gate
        return frames if gate is None or not frames else gate.admit_all(frames)

    def _receive(self, timeout: float) -> list[can.Message]:
        frames = self.supervisor.receive()
        if frames or timeout <= 0:
            return frames
        bus = self.supervisor.bus
        if bus is None or self.supervisor.state is LinkState.BUS_OFF:
            time.sleep(timeout)
            return self.supervisor.receive()
        try:
            msg = bus.recv(timeout=timeout)
        except (can.CanError, OSError, ValueError):
            return self.supervisor.receive()
        if msg is None:
            return []
        if msg.is_error_frame:
            self.error_frames += 1
            self.last_error_frame_state = state_from_error_frame(msg)
            return self.supervisor.receive()
        return [msg, *self.supervisor.receive()]

    def handle(self, msg: can.Message, now: float) -> int:
        """Give one frame to the drivers that consume it; returns how many took it."""
        return self.router.route(msg, now)

    def poll(self, now: float) -> None:
        """Time-driven driver work: reconnect, E2E deadlines, command/config refresh."""
        self.supervisor.poll()
        if isinstance(self.locis, LocissSerialDriver) and self.config.time_mode == "lockstep":
            # the UART's frames after this step's cycle are the next step's: read() takes them
            # at its SYNC, with its time (on the bus, the daemon holds them until the SYNC)
            self.locis.poll(now, consume=False)
        else:
            self.locis.poll(now)
        self.base.poll(now)

    # -- state in ----------------------------------------------------------------------------

    def read(self, now: float) -> HardwareState:
        """The hardware's state at ``now`` (see :class:`HardwareState`)."""
        self.locis.pump(now)  # a UART's frames come in here; a bus's are routed in
        reading: LocissReading = self.locis.read(now)
        newest_age = min(c.age for c in reading.channels)
        if reading.valid:
            arrival = now - newest_age  # the window's later half: its newest report
            if arrival > self._locis_time:
                self._locis_time = arrival
                self._locis_reports = reading.reports()
            locis_e2e_invalid = False
        else:
            # frames keep coming but the E2E layer will not vouch for them
            locis_e2e_invalid = newest_age <= self._locis_timeout
        base = self.base
        enc = base.encoder
        encoder_age = math.inf if enc is None else enc.age(now)
        encoders_e2e_invalid = (not base.encoders_usable(now)) and encoder_age <= self._encoder_timeout
        locis_age = now - self._locis_time
        return HardwareState(
            now=now,
            locis_reports=self._locis_reports if locis_age < self._window_max_age else None,
            locis_time=self._locis_time,
            locis_age=locis_age,
            locis_e2e_invalid=locis_e2e_invalid,
            encoder_age=encoder_age,
            encoders_e2e_invalid=encoders_e2e_invalid,
            pose=base.pose,
            base_status=base.status(now),
            wheel_count_mismatch=base.wheel_count_mismatch,
            link=self.supervisor.state,
            commands_rejected=base.rejections(now),
        )

    def window_arrival(self, now: float) -> float | None:
        """When the newest complete LOCISS window (two halves that passed their CRC and
        counter checks) was complete, i.e. its later half's arrival; None if there is none.

        For the timer's phase only, so it does not wait for the E2E window to be VALID."""
        reading = self.locis.read(now)
        if reading.cycle is None:
            return None
        return now - min(c.age for c in reading.channels)

    @staticmethod
    def base_faulted(status: StatusReading | None) -> bool:
        """True if a valid base status says the base cannot drive (FAULT or ESTOP)."""
        return status is not None and status.valid and status.status.state in (BaseState.FAULT, BaseState.ESTOP)

    @staticmethod
    def base_refuses_commands(status: StatusReading | None) -> bool:
        """True if a valid base status says the command stream it receives is not valid
        (``Fault_CommandE2E``: frames refused, or a second producer on the command's identifier)."""
        return status is not None and status.valid and bool(status.status.faults & BaseFault.COMMAND_E2E)

    # -- commands out --------------------------------------------------------------------------

    def write(self, setpoint: Setpoint, now: float) -> WheelCommand | None:
        """LOCISS config, then the wheel command; returns the wheel command (None if inactive)."""
        if not self.active:
            return None
        self.locis.write_config(setpoint.motion_dir, setpoint.speed, now=now)
        if setpoint.brake:
            return self.base.stop(now=now)
        return self.base.command_body_velocity(setpoint.vx, setpoint.vy, 0.0, now=now)

    def send_heartbeat(
        self, state: RuntimeState, cycle: int, *, behaviour: int | None, motion_dir: int, speed: int
    ) -> Heartbeat:
        goal = self.goals.goal
        return self.heartbeat.send(
            state,
            cycle,
            behaviour=behaviour,
            motion_dir=motion_dir,
            speed=speed,
            goal_state=self.goals.goal_state,
            goal_id=0 if goal is None else goal.goal_id,
        )

    def send_runtime_status(self, status: RuntimeStatus) -> RuntimeStatus:
        """Send the fault counters (STATUS_RUNTIME); a failed send is counted by the sender."""
        self.status.send(status)
        return status

    def send_emcy(self, code: EmcyCode, detail: int = 0) -> None:
        register = ErrorRegister.NONE if code == EmcyCode.ERROR_RESET else ErrorRegister.COMMUNICATION
        self.emcy.send(int(code), int(register), detail)

    def send_sync(self) -> Sync:
        return self.sync_producer.send()

    # -- diagnostics -----------------------------------------------------------------------

    def e2e_totals(self) -> dict[str, dict[str, int]]:
        """E2E counters summed per stream group: locis, encoders, status, goal."""
        groups = {
            "locis": ("LOCISS_ReportA", "LOCISS_ReportB"),
            "encoders": ("BASE_Encoders",),
            "status": ("BASE_Status",),
            "goal": ("GOAL_Set", "GOAL_Clear"),
        }
        counters: dict[str, E2ECounters] = {}
        counters.update(self.locis.e2e_counters())
        counters.update(self.base.e2e_counters())
        counters.update(self.goals.counters())
        out: dict[str, dict[str, int]] = {}
        for group, names in groups.items():
            total: dict[str, int] = {}
            for name in names:
                c = counters.get(name)
                if c is None:
                    continue
                for k, v in c.as_dict().items():
                    total[k] = total.get(k, 0) + v
            out[group] = total
        return out

    def link_counters(self) -> dict[str, object]:
        s = self.supervisor
        return {
            "state": s.state.value,
            "sent": s.sent,
            "received": s.received,
            "send_failures": s.send_failures,
            "receive_failures": s.receive_failures,
            "error_frames": s.error_frames + self.error_frames,
            "reconnects": s.reconnects,
            "last_error": s.last_error,
        }

    @property
    def goal_state(self) -> GoalState:
        return self.goals.goal_state
