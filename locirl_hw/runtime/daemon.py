"""The on-robot runtime: one robot's control loop over its CAN bus (``locirl run``).

Each cycle (200 ms) :class:`RobotDaemon` reads the hardware
(:class:`~locirl_hw.runtime.hardware.RobotHardware`), checks the watchdogs,
builds the :class:`~locirl_hw.observation.Observation` from the latest verified
LOCISS window and the *dead-reckoned* pose, lets the controller (layered
tables or rules) choose a behaviour, and executes it: new motion direction
``(m + d) mod 8``, body velocity ``SPEED_LEVELS[s]`` in body direction
``45 m`` degrees (the base keeps its orientation, omega 0), LOCISS transmit
config (own id, motion direction, speed level) and the wheel command, then the
heartbeat carrying the lifecycle state; once a second (:meth:`RobotDaemon._send_status`, by
the daemon's clock) the fault counters of its summary go out before it (STATUS_RUNTIME).

Watchdogs (any one -> zero command and SAFE_STOP; back to ACTIVE by itself
when all have cleared):

* LOCISS silent: no verified window younger than one cycle
  (:data:`~locirl_hw.runtime.hardware.WINDOW_MAX_AGE_CYCLES`; the hardware hands
  out no older one), or the newest is ``locis_silent_cycles`` cycles old: a
  decision is never taken on a window the previous decision already had, so one
  missing window stops the robot for that cycle (counted as ``old_window_cycles``)
  and the next verified window lets it drive on;
* LOCISS E2E: report frames arrive but their E2E streams are not VALID;
* encoders stale: no accepted encoder sample for more than ``encoder_stale_s``;
* encoders E2E: encoder frames arrive but their E2E stream is not VALID;
* link down (disconnected or bus-off), base FAULT/ESTOP;
* commands refused: the base reports its command stream not valid
  (``Fault_CommandE2E``) or has refused :data:`REJECTED_COMMANDS_LIMIT` of this
  node's wheel commands within ``drivers.base.REJECTION_WINDOW`` (another node
  sends on the command's identifier, or the frames are damaged): a base fault whose
  EMCY is ``E2E_ERROR``, counted in the summary.

A base that drives another number of wheels than configured, or an exception
in the cycle, is FAULT (zero command; left by reconfiguring and re-activating the
drivers once the inputs have been valid for ``fault_recovery_cycles`` cycles,
:mod:`~locirl_hw.runtime.lifecycle`, else a restart).  No goal is not a fault:
the daemon is ACTIVE and commands zero.  Frames that fail E2E (bad CRC,
repeated or out-of-sequence counter) are counted by the drivers and never
reach the controller.

Time modes:

* ``realtime``: the daemon's own timer on the monotonic clock (deadlines every
  ``cycle``; the loop sleeps in the bus receive until the next deadline, so
  frames are time-stamped as they arrive; missed deadlines, period jitter,
  cycle cost and frame-to-command latency are measured).  With
  ``align_to_locis`` the timer's phase follows the LOCISS board's windows, so
  each decision uses a window a few milliseconds old.  With
  ``sync_producer`` it also sends SYNC every ``sync_period`` (the DBC makes the
  runtime the SYNC producer in real time).
* ``lockstep``: exactly one cycle per SYNC (0x080).  On SYNC(k) the daemon's
  clock becomes ``k * StepPeriod`` (``cycle`` if StepPeriod is 0); the frames
  received since SYNC(k-1) are handed to the drivers with their messages'
  times spread over the step (:func:`~locirl_hw.runtime.loop.spread_times`),
  then one cycle runs and sends LOCISS config, wheel command and heartbeat.
  The simulator advances once it has every robot's wheel command.

In-process use (the simulator)::

    d = RobotDaemon(RobotConfig(robot_id=1, bus="virtual:robot1", time_mode="lockstep"),
                    bus=my_virtual_bus, telemetry=shared_telemetry)
    d.start()   # configure + activate, loop thread
    ...
    d.stop()    # zero command, heartbeat, join

Tests may instead call :meth:`RobotDaemon.configure`, :meth:`~RobotDaemon.activate`
and :meth:`~RobotDaemon.cycle` (one synchronous cycle at a given time) themselves.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from drivers.base import StatusReading
from drivers.errors import ConfigError as DriverConfigError
from drivers.errors import DriverError, LifecycleError
from drivers.kinematics import Pose2D
from drivers.messages import EmcyCode, RuntimeState, RuntimeStatus, Sync, WheelCommand
from drivers.node import Goal
from drivers.transport import LinkState
from locirl_hw import encoding as enc
from locirl_hw.controllers.base import Controller, Decision
from locirl_hw.observation import Observation, Reception, body_bearing, sensor_objects
from locirl_hw.params import SPEED_LEVELS, PhysicalParams
from locirl_hw.pipeline import Trace

from .config import RobotConfig, RobotConfigError
from .hardware import HardwareState, RobotHardware, Setpoint
from .lifecycle import FAULT_EMCY, Fault, FaultRecovery, Lifecycle, fault_mask
from .logs import close_logger, event, open_logger
from .loop import DeadlineTimer, LoopStats, spread_times
from .notify import Notifier

__all__ = ["RobotDaemon", "CycleResult", "build_controller", "run_daemon"]

#: the loop wakes at least this often (stop requests, driver polls, reconnects)
_IDLE_WAKE = 0.05
#: lock step: frames buffered before a SYNC beyond this are handled at once (no SYNC coming?)
_MAX_PENDING = 4096
_EPS = 1e-6
#: real time: a cycle runs this long after the LOCISS window it is aligned to
_ALIGN_MARGIN = 0.005
#: real time: a window that arrives at most this fraction of a cycle before the cycle is fresh
#: enough; the phase is left alone (see DeadlineTimer.align)
_ALIGN_MAX_LEAD = 0.1
#: real time: a complete LOCISS window at most this fraction of a cycle before the deadline
#: starts the cycle at once (event-triggered; the deadline is the fallback)
_TRIGGER_LEAD = 0.2
#: real time: after a cycle started by its window, the fallback deadline is one period and this
#: fraction of a cycle later, so that a window that much late still starts its cycle (a later
#: one would find only the previous window, too old to decide on)
_FALLBACK_GRACE = 0.1
#: refused wheel commands within drivers.base.REJECTION_WINDOW that stop the robot: one refusal
#: is what a restart of this node costs (its first counter seldom follows the old one)
REJECTED_COMMANDS_LIMIT = 2


#: real time: the longest wait in the receive queue a frame's receive timestamp is trusted to
#: tell; a longer or negative one means a timestamp on another clock than the host's epoch time
_MAX_QUEUE_WAIT = 5.0


def _received_at(msg: can.Message, now: float, wall: float) -> float:
    """Real time: when ``msg`` arrived, on the daemon's clock ``now`` (taken at ``wall``, the
    host's epoch time): earlier by the time it waited in the receive queue, as its receive
    timestamp says (python-can stamps frames with the epoch time of reception).  A loop that
    falls behind (a flooded bus, an interpreter busy with other threads) then sees its data as
    old as they are, not as fresh as the moment it got round to them."""
    waited = wall - msg.timestamp
    return now - waited if 0.0 < waited <= _MAX_QUEUE_WAIT else now


# --- controllers ------------------------------------------------------------------------------

_tables_lock = threading.Lock()
_tables_cache: dict[tuple, Any] = {}


def _load_tables_cached(path: Path, params: PhysicalParams):
    """Load a table file once per process (several in-process daemons share it)."""
    from locirl_hw.tables.format import COMPATIBILITY_KEYS, load_tables

    st = path.stat()
    # the parameters load_tables checks are part of the key: a daemon with other ones is checked anew
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, tuple(getattr(params, k) for k in COMPATIBILITY_KEYS))
    with _tables_lock:
        tables = _tables_cache.get(key)
        if tables is None:
            tables = load_tables(path, params)
            _tables_cache.clear()  # keep one table set: a new file replaces the old one
            _tables_cache[key] = tables
        return tables


def build_controller(config: RobotConfig) -> Controller:
    """The controller ``config`` asks for; a table problem is a RobotConfigError naming ``tables``."""
    if config.controller == "rules":
        from locirl_hw.controllers.rules import RuleController

        return RuleController()
    from locirl_hw.controllers.layered import LayeredController, robot_seed
    from locirl_hw.tables.format import TableFileError, learned_behind, read_header

    path = config.tables_path
    params = PhysicalParams(
        cycle=config.cycle,
        goal_tolerance=config.goal_tolerance,
        comm_range=config.comm_range,
        robot_radius=config.robot_radius,
        ir_loss=config.ir_loss,
    )
    try:
        tables = _load_tables_cached(path, params)
    except OSError as exc:
        raise RobotConfigError(
            f"{config.source}: tables: {path}: cannot read table file: {exc.strerror or exc}"
        ) from None
    except TableFileError as exc:
        raise RobotConfigError(f"{config.source}: tables: {exc}") from None
    if tables.layout != config.layout:
        raise RobotConfigError(
            f"{config.source}: tables: {path}: table layout {tables.layout!r}, this config expects "
            f"layout = {config.layout!r}; set layout = {tables.layout!r} or use tables of layout {config.layout!r}"
        )
    rules = config.rules
    missing = sorted(r for r in learned_behind(read_header(path)[0]) if not getattr(rules, r))
    if missing:
        raise RobotConfigError(
            f"{config.source}: tables: {path}: learned behind the {missing[0]} "
            f"(trainer option {_TRAINER_OPTION.get(missing[0], missing[0])}), "
            f"which this config turns off; set {missing[0]} = true or use tables learned without it"
        )
    return LayeredController(
        tables,
        greedy=config.greedy,
        seed=robot_seed(config.seed, config.robot_id),
        rules=rules,
        physical=params,
    )


# --- results ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CycleResult:
    """What one cycle saw and did (returned by :meth:`RobotDaemon.cycle`)."""

    cycle: int
    now: float
    state: RuntimeState
    faults: frozenset[Fault]
    pose: Pose2D
    motion_dir: int
    speed: int
    behaviour: int | None  # the controller's choice; None when it was not asked
    decision: Decision | None
    observation: Observation | None
    command: WheelCommand | None
    goal_distance: float | None
    goal_reached: bool
    cost_s: float
    #: newest LOCISS window's arrival -> wheel command (daemon clock); NaN if no decision
    latency_s: float = math.nan


@dataclass
class _Counters:
    decisions: int = 0
    #: decisions of a stalled robot (it drew a move) / the shield replaced the tables' choice
    stalled: int = 0
    shielded: int = 0
    sidestepped: int = 0
    #: decisions taken while following an obstacle (controllers.wall_follow)
    following: int = 0
    #: decisions taken while the ring received something, and those of them in which the
    #: deployment rules sent another behaviour to the wheels than the tables chose
    received: int = 0
    overridden: int = 0
    safe_stop_cycles: int = 0
    #: cycles whose newest verified LOCISS window was older than one cycle (no decision on it)
    old_window_cycles: int = 0
    #: times the robot stopped because the base refused its wheel commands
    command_rejection_stops: int = 0
    state_cycles: dict[str, int] = field(default_factory=dict)
    #: how often each watchdog or fault condition was raised as an error, i.e. with an EMCY
    #: (Fault values; not the wait for data at power-on or after a recovery)
    raised: dict[str, int] = field(default_factory=dict)

    def count(self, decision: Decision, obs: Observation) -> None:
        """One decision's contribution (a rule controller's decision is never an override)."""
        self.decisions += 1
        trace = decision.trace
        received = any(r.kind != Reception.NONE for r in obs.channels)
        self.received += received
        if isinstance(trace, Trace):
            self.stalled += trace.stalled
            self.shielded += trace.shielded
            self.sidestepped += trace.sidestepped
            self.following += trace.following
            self.overridden += received and trace.overridden


# --- the daemon ---------------------------------------------------------------------------------


class RobotDaemon:
    """One robot's runtime.  Thread-safe only in :meth:`start`/:meth:`stop`; everything
    else runs in the thread that owns the loop (the loop thread after :meth:`start`).

    :param config: the robot's configuration.
    :param bus: a python-can bus to use instead of opening ``config.bus`` (the
        simulator's virtual bus); the daemon never shuts a handed-in bus down.
    :param telemetry: a :class:`locirl_hw.telemetry.Telemetry` to log into (not
        closed by the daemon); None opens ``config.telemetry`` (and closes it).
    :param controller: a ready controller instead of the one ``config`` names.
    :param clock: the real-time clock (default ``time.monotonic``).
    :param notifier: systemd's notification socket (:mod:`~locirl_hw.runtime.notify`; ``locirl
        run`` passes the one its environment names); None: no notifications.
    :raises RobotConfigError: the controller's tables cannot be loaded.
    """

    def __init__(
        self,
        config: RobotConfig,
        bus: can.BusABC | None = None,
        telemetry: Any = None,
        *,
        controller: Controller | None = None,
        clock: Callable[[], float] = time.monotonic,
        notifier: Notifier | None = None,
    ) -> None:
        self.config = config
        self._clock = clock
        self.lockstep = config.time_mode == "lockstep"
        self._now = 0.0 if self.lockstep else clock()
        self._t_origin = self._now
        # the controller first: a bad table file must not leave a log handler behind
        self.controller = controller if controller is not None else build_controller(config)
        #: a Settling controller's settle (not part of every Controller): work a decision may put
        #: off until the command is out
        self._settle: Callable[[], None] | None = getattr(self.controller, "settle", None)
        self._skip = getattr(self.controller, "skip", None)
        try:
            self.log, self._log_handler = open_logger(f"locirl.runtime.{config.name}", config.log, config.log_level)
        except OSError as exc:
            raise RobotConfigError(f"{config.source}: log: {config.log}: cannot open: {exc.strerror or exc}") from None
        self.stats = LoopStats()
        self.counters = _Counters()
        self.notify = notifier if notifier is not None else Notifier()
        self.lifecycle = Lifecycle(self._on_state_change)
        self.recovery = FaultRecovery(config.fault_recovery_cycles)
        #: E2E counters of driver configurations a recovery replaced (the summary's are lifetime totals)
        self._e2e_carried: dict[str, dict[str, int]] = {}
        try:
            self.hw = RobotHardware(config, bus, clock=lambda: self._now, on_link_change=self._on_link_change)
        except DriverConfigError as exc:  # the SecOC key or freshness file
            close_logger(self.log, self._log_handler)
            raise RobotConfigError(f"{config.source}: secoc: {exc}") from None
        #: SecOC refusals already reported (a rise is logged once per cycle)
        self._secoc_reported = 0
        #: lock step: how often the SYNC clock followed a new sequence and the drivers restarted
        self._time_base_restarts = 0
        self._telemetry = telemetry
        self._owns_telemetry = telemetry is None
        # what the robot executes (observation inputs and LOCISS broadcast)
        self.motion_dir = self._initial_motion_dir()
        self.speed = 0
        self.behaviour: int | None = None
        self.faults: frozenset[Fault] = frozenset()
        self._ever_active = False  # verified data seen at least once (EMCYs from then on)
        self._emcy_pending = False  # an error EMCY was sent and not yet reset
        self.cycle_count = 0
        self.last: CycleResult | None = None
        self._goal: Goal | None = None
        self._goal_reached_logged = False
        self._step_time: float | None = None
        self._period_warned = False
        self._foreign_sync_warned = False
        self._next_summary = self._now + config.summary_period
        #: when STATUS_RUNTIME is due next (None: at the first cycle)
        self._next_status: float | None = None
        self._seen_emcy = (0, 0)
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._finished = False
        self._lock = threading.Lock()
        self.stop_reason: str | None = None

    # -- small helpers ------------------------------------------------------------------------

    @property
    def state(self) -> RuntimeState:
        return self.lifecycle.state

    @property
    def pose(self) -> Pose2D:
        """The dead-reckoned pose (odometry frame)."""
        return self.hw.base.pose

    @property
    def now(self) -> float:
        """The daemon's clock: monotonic seconds, or simulated seconds in lock step."""
        return self._now

    def _initial_motion_dir(self) -> int:
        c = self.config
        if c.goal is None:
            return 0
        dx, dy = c.goal[0] - c.start[0], c.goal[1] - c.start[1]
        if math.hypot(dx, dy) <= 0:
            return 0
        return enc.sector_of_angle(body_bearing(dx, dy, c.heading_rad))

    def _event(self, level: int, name: str, **fields: Any) -> None:
        # t: simulated seconds in lock step, seconds since the daemon was built in real time
        t = self._now if self.lockstep else self._now - self._t_origin
        event(self.log, level, name, robot=self.config.robot_id, t=round(t, 6), **fields)

    def _on_state_change(self, old: RuntimeState, new: RuntimeState, reason: str) -> None:
        self._event(
            logging.WARNING if new in (RuntimeState.SAFE_STOP, RuntimeState.FAULT) else logging.INFO,
            "state_change",
            old=old.name,
            new=new.name,
            reason=reason,
            cycle=self.cycle_count,
        )
        self.notify.status(f"{new.name}: {reason}" if reason else new.name)

    def _on_link_change(self, old: LinkState, new: LinkState) -> None:
        quiet = new in (LinkState.ACTIVE, LinkState.CLOSED)
        self._event(
            logging.INFO if quiet else logging.WARNING,
            "link_state",
            old=old.value,
            new=new.value,
            error=self.hw.supervisor.last_error if hasattr(self, "hw") else None,
        )

    def _heartbeat(self) -> None:
        self.hw.send_heartbeat(
            self.state, self.cycle_count, behaviour=self.behaviour, motion_dir=self.motion_dir, speed=self.speed
        )

    def _send_status(self, now: float) -> None:
        """STATUS_RUNTIME if it is due at ``now``: every ``status_period`` of the daemon's clock
        (in lock step every 5th cycle), with half a cycle's slack so that real-time jitter does
        not push it to the cycle after; the values are the summary's (:meth:`_fault_counters`)."""
        period = self.hw.status_period
        due = self._next_status
        if due is not None and now < due - self.config.cycle / 2:
            return
        nxt = now + period if due is None else due + period
        if nxt <= now:  # the clock jumped or the loop stalled for more than a period
            nxt = now + period
        self._next_status = nxt
        lifecycle, e2e = self._fault_counters()
        self.hw.send_runtime_status(
            RuntimeStatus.of_counts(
                fault_mask(self.faults),
                safe_stops=lifecycle["safe_stops"],
                fault_entries=lifecycle["faults"],
                recoveries=lifecycle["recoveries"],
                e2e_errors=e2e_errors(e2e),
                valid_streak=lifecycle["valid_streak"],
            )
        )

    # -- lifecycle ------------------------------------------------------------------------------

    def configure(self) -> None:
        """UNCONFIGURED -> INACTIVE: open the bus and telemetry, configure the drivers."""
        with self._lock:
            if not self.lockstep:
                self._now = self._clock()
            try:
                self.hw.configure()
            except DriverConfigError as exc:
                raise RobotConfigError(f"{self.config.source}: bus: {exc}") from None
            if self._telemetry is None and self.config.telemetry != "off":
                from locirl_hw.telemetry import open_telemetry  # Rerun only when telemetry is on

                self._telemetry = open_telemetry(
                    self.config.telemetry, recording_id=self.config.recording_id, name=self.config.name
                )
            self._event(
                logging.INFO,
                "configured",
                config=self.config.as_dict(),
                pid=os.getpid(),
                controller=getattr(self.controller, "name", type(self.controller).__name__),
            )
            self.lifecycle.transition("configure", "configured")
            self._heartbeat()

    def activate(self) -> None:
        """INACTIVE -> ACTIVE (SAFE_STOP at once if the data are not verified yet; FAULT if the
        base refuses): the pose starts at the configured start, the config goal is set."""
        with self._lock:
            if not self.lockstep:
                self._now = self._clock()
            c = self.config
            try:
                self.hw.activate()
            except LifecycleError as exc:
                self.lifecycle.transition("fault", str(exc))
                self.faults = frozenset({Fault.CONFIG_MISMATCH})
                self.hw.send_emcy(FAULT_EMCY[Fault.CONFIG_MISMATCH])
                self._heartbeat()
                return
            self.hw.base.reset_pose(Pose2D(c.start[0], c.start[1], c.heading_rad))
            if c.goal is not None and self.hw.goals.goal is None:
                self.hw.goals.goal = Goal(0, float(c.goal[0]), float(c.goal[1]), self._now)
            self.controller.reset()
            self.lifecycle.transition("activate", "activated")
            self._apply_faults(self._check(self.hw.read(self._now)))
            self._heartbeat()

    def start(self) -> None:
        """Configure and activate (if not done yet) and run the loop in a thread of its own."""
        if self._thread is not None:
            raise RuntimeError("RobotDaemon already started")
        if self.state is RuntimeState.UNCONFIGURED:
            self.configure()
        if self.state is RuntimeState.INACTIVE:
            self.activate()
        self._stop_event.clear()
        self._thread = threading.Thread(
            target=self.run, args=(self._stop_event,), name=f"locirl-{self.config.name}", daemon=True
        )
        self._thread.start()

    def stop(self, timeout: float = 5.0, reason: str = "stop") -> None:
        """Zero command, final heartbeat, drivers finalized, logs flushed; joins the loop thread."""
        self.stop_reason = self.stop_reason or reason
        self._stop_event.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
            if thread.is_alive():
                self._event(logging.ERROR, "stop_timeout", timeout=timeout)
        else:
            self.finish()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def finish(self) -> None:
        """The shutdown sequence (idempotent): zero command, INACTIVE, FINALIZED, close."""
        with self._lock:
            if self._finished:
                return
            self._finished = True
            self.notify.stopping(f"stopping: {self.stop_reason or 'stop'}")
            if not self.lockstep:
                self._now = self._clock()
            try:
                if self.hw.active:
                    self.speed = 0
                    self.behaviour = None
                    self.hw.write(Setpoint(self.motion_dir, 0, brake=True), self._now)
                if self.lifecycle.supervising:
                    self.lifecycle.transition("deactivate", self.stop_reason or "stop")
                    self._heartbeat()
                self.hw.deactivate()
                self.lifecycle.transition("shutdown", self.stop_reason or "stop")
                self._heartbeat()
            except DriverError as exc:  # best effort: the bus may be gone
                self._event(logging.ERROR, "shutdown_error", error=str(exc))
            finally:
                self._event(logging.INFO, "stopped", reason=self.stop_reason or "stop", **self.summary())
                self.hw.shutdown()
                if self._owns_telemetry and self._telemetry is not None:
                    try:
                        self._telemetry.close()
                    except Exception as exc:  # noqa: BLE001 - telemetry must not block shutdown
                        self._event(logging.ERROR, "telemetry_close_failed", error=str(exc))
                self.notify.close()
                close_logger(self.log, self._log_handler)

    # -- the loop ----------------------------------------------------------------------------

    def run(self, stop: threading.Event | None = None) -> None:
        """Run the loop in this thread until ``stop`` is set, then :meth:`finish`."""
        stop = stop or self._stop_event
        try:
            if self.state is RuntimeState.UNCONFIGURED:
                self.configure()
            if self.state is RuntimeState.INACTIVE:
                self.activate()
            self._event(logging.INFO, "running", time_mode=self.config.time_mode, state=self.state.name)
            self._notify_ready()
            if self.lockstep:
                self._run_lockstep(stop)
            else:
                self._run_realtime(stop)
        except Exception as exc:
            self._event(logging.CRITICAL, "loop_crashed", error=f"{type(exc).__name__}: {exc}", exc_info=True)
            self.stop_reason = self.stop_reason or "crash"
            raise
        finally:
            self.finish()

    def _notify_ready(self) -> None:
        """READY=1 once the bus, the drivers and the controller are up and the loop supervises the
        robot (ACTIVE, or SAFE_STOP until its data are verified: STATUS says which)."""
        self.notify.ready(self.state.name)
        watchdog = self.notify.watchdog_interval
        window = self.config.fault_recovery_cycles * self.config.cycle
        if watchdog is not None and window and 2 * watchdog <= window:
            self._event(
                logging.WARNING,
                "watchdog_shorter_than_recovery",
                watchdog_s=2 * watchdog,
                recovery_s=window,
                note="systemd restarts a FAULT before fault_recovery_cycles can leave it",
            )

    def _run_realtime(self, stop: threading.Event) -> None:
        cfg = self.config
        clock = self._clock
        timer = DeadlineTimer(cfg.cycle, clock(), self.stats)
        next_sync = clock()
        report_ids = self.hw.report_ids
        last_aligned = -math.inf
        while not stop.is_set():
            now = clock()
            if timer.due(now):
                timer.begin_cycle(now)
                self.cycle(now)
                continue
            wake = timer.deadline
            if cfg.sync_producer:
                if now >= next_sync:
                    self.hw.send_sync()
                    next_sync += cfg.sync_period
                    if next_sync < now:  # fell behind: no burst of SYNCs
                        next_sync = now + cfg.sync_period
                wake = min(wake, next_sync)
            frames = self.hw.receive(min(max(0.0, wake - now), _IDLE_WAKE))
            t = clock()
            self._now = t
            wall = time.time()
            window = False
            for msg in frames:
                self._handle(msg, _received_at(msg, t, wall))
                window = window or msg.arbitration_id in report_ids
            if window and cfg.align_to_locis:
                # run the cycle right after each LOCISS window, not up to a cycle later
                arrival = self.hw.window_arrival(t)
                if arrival is not None and arrival - last_aligned > 0.75 * cfg.cycle:
                    last_aligned = arrival
                    if t - arrival <= _ALIGN_MARGIN and 0.0 < timer.deadline - t <= _TRIGGER_LEAD * cfg.cycle:
                        # event-triggered: the window complete now is this cycle's input, so decide
                        # at once; the deadline (one period + margin on) stays the fallback
                        self.hw.poll(t)
                        timer.begin_on_event(t, _FALLBACK_GRACE * cfg.cycle)
                        self.cycle(t)
                        continue
                    timer.align(arrival, t, _ALIGN_MARGIN, _ALIGN_MAX_LEAD * cfg.cycle)
            self.hw.poll(t)

    def _run_lockstep(self, stop: threading.Event) -> None:
        sync_id = self.hw.sync_id
        pending: list[can.Message] = []
        while not stop.is_set():
            frames = self.hw.receive(_IDLE_WAKE)
            t_wall = time.perf_counter()
            for msg in frames:
                if msg.arbitration_id == sync_id and not msg.is_extended_id:
                    if self._on_sync(msg, pending, t_wall):
                        pending = []
                else:
                    pending.append(msg)
            if len(pending) > _MAX_PENDING:
                for msg in pending:
                    self._handle(msg, self._now)
                pending = []
            self.hw.supervisor.poll()

    def _on_sync(self, msg: can.Message, pending: list[can.Message], t_wall: float) -> bool:
        """One lock-step step: True if the SYNC was new and a cycle ran."""
        monitor = self.hw.sync
        refused_before, resyncs_before = monitor.jumps_refused, monitor.resyncs
        missed_before = monitor.missed_steps
        rx = monitor.handle(msg, self._now)
        if monitor.jumps_refused != refused_before:
            self._event(
                logging.WARNING,
                "sync_jump_refused",
                step=getattr(rx.record if rx else None, "step", None),
                latest=monitor.step,
                refused=monitor.jumps_refused,
            )
        resynced = monitor.resyncs != resyncs_before
        if resynced:
            self._event(logging.WARNING, "sync_resync", step=monitor.step, resyncs=monitor.resyncs)
        if rx is None or rx.record is None or not monitor.last_accepted:
            self.stats.sync_ignored += 1
            return False
        sync = rx.record
        assert isinstance(sync, Sync)  # the SYNC monitor decodes SYNC frames only
        period = sync.step_period or self.config.cycle
        if abs(period - self.config.cycle) > _EPS and not self._period_warned:
            self._period_warned = True
            self._event(
                logging.WARNING,
                "sync_period_mismatch",
                step_period=period,
                cycle=self.config.cycle,
                note="one control cycle per SYNC regardless",
            )
        t = sync.step * period
        if resynced:
            # the clock jumped (forward, or back to a sequence it had left): what was received and
            # timed on the old one would look fresh, or stale, by mistake; forget it
            self._now = t
            self._restart_time_base()
            pending = []
        t_prev = self._step_time if self._step_time is not None and not resynced else t - period
        t_prev = min(t_prev, t)
        for m, ti in zip(pending, spread_times(pending, t_prev, t)):
            self.hw.handle(m, ti)
        self._step_time = t
        self.stats.sync_steps += 1
        self.stats.sync_missed_steps += monitor.missed_steps - missed_before
        self._run_cycle(t, t_wall=t_wall)
        return True

    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.arbitration_id == self.hw.sync_id and not self.lockstep and not self._foreign_sync_warned:
            self._foreign_sync_warned = True
            self._event(logging.WARNING, "foreign_sync", note="another node sends SYNC on this bus")
        self.hw.handle(msg, now)

    # -- one cycle -----------------------------------------------------------------------------

    def cycle(self, now: float | None = None) -> CycleResult | None:
        """Handle every frame waiting on the bus at ``now``, then run one control cycle.

        ``now`` defaults to the real-time clock (lock step: the current step's time).
        Returns None when the daemon is not ACTIVE/SAFE_STOP/FAULT (not activated or stopped).
        """
        if now is None:
            now = self._now if self.lockstep else self._clock()
        self._now = now
        wall = time.time()
        for msg in self.hw.receive(0.0):
            self._handle(msg, now if self.lockstep else _received_at(msg, now, wall))
        return self._run_cycle(now)

    def _check(self, hs: HardwareState) -> frozenset[Fault]:
        c = self.config
        faults: set[Fault] = set()
        if hs.locis_reports is None or hs.locis_age >= c.locis_silent_cycles * c.cycle - _EPS:
            faults.add(Fault.LOCISS_SILENT)
        if hs.locis_e2e_invalid:
            faults.add(Fault.LOCISS_E2E)
        if hs.encoder_age > c.encoder_stale_s + _EPS:
            faults.add(Fault.ENCODERS_STALE)
        if hs.encoders_e2e_invalid:
            faults.add(Fault.ENCODERS_E2E)
        if hs.link not in (LinkState.ACTIVE, LinkState.ERROR_PASSIVE):
            faults.add(Fault.LINK_DOWN)
        if RobotHardware.base_faulted(hs.base_status) or self._commands_refused(hs):
            faults.add(Fault.BASE_FAULT)
        if hs.wheel_count_mismatch:
            faults.add(Fault.CONFIG_MISMATCH)
        return frozenset(faults)

    @staticmethod
    def _commands_refused(hs: HardwareState) -> bool:
        """The base does not take this node's wheel commands (module doc, watchdogs)."""
        return hs.commands_rejected >= REJECTED_COMMANDS_LIMIT or RobotHardware.base_refuses_commands(hs.base_status)

    def _fault_emcy(self, f: Fault, hs: HardwareState | None) -> tuple[EmcyCode, int]:
        """The EMCY code and detail for fault ``f``: refused commands are an E2E error of the
        wheel command (detail: its COB-ID), not a hardware fault of the base."""
        if f is Fault.BASE_FAULT and hs is not None and self._commands_refused(hs):
            return EmcyCode.E2E_ERROR, self.hw.wheel_command_id
        return FAULT_EMCY[f], 0

    def _apply_faults(self, faults: frozenset[Fault], hs: HardwareState | None = None) -> None:
        """Log raised/cleared faults, send EMCY, move between ACTIVE, SAFE_STOP and FAULT."""
        old = self.faults
        for f in sorted(faults - old):
            self._event(logging.WARNING, "fault_raised", fault=f.value, **self._fault_detail(f, hs))
            # power-on (no verified data yet) is not an error worth an EMCY, as a CANopen
            # consumer starts monitoring at the first frame; fatal faults always are
            if f is Fault.BASE_FAULT and hs is not None and self._commands_refused(hs):
                self.counters.command_rejection_stops += 1
            if self._ever_active or f.fatal:
                self.hw.send_emcy(*self._fault_emcy(f, hs))
                self._emcy_pending = True
                self.counters.raised[f.value] = self.counters.raised.get(f.value, 0) + 1
        if self.state is RuntimeState.FAULT:
            self.faults = old | faults  # latched until the daemon leaves FAULT (recovery or restart)
            return
        for f in sorted(old - faults):
            self._event(logging.INFO, "fault_cleared", fault=f.value)
        self.faults = faults
        fatal = [f for f in faults if f.fatal]
        reason = ",".join(sorted(f.value for f in faults))
        if fatal:
            self.lifecycle.transition("fault", reason)
        elif faults and self.state is RuntimeState.ACTIVE:
            self.lifecycle.transition("safe_stop", reason)
        elif not faults and self.state is RuntimeState.SAFE_STOP:
            self.lifecycle.transition("resume", "data valid")
        if not faults:
            self._ever_active = True
            if self._emcy_pending:
                self._emcy_pending = False
                self.hw.send_emcy(EmcyCode.ERROR_RESET)

    @staticmethod
    def _base_status_ok(hs: HardwareState) -> bool:
        """A valid base status is in (recovery asks for one: it says the wheel count is right)."""
        return hs.base_status is not None and hs.base_status.valid

    def _restart_drivers(self, reason: str) -> None:
        """The drivers made safe, configured (new E2E checkers) and activated again, their E2E
        counts carried into the lifetime totals, the controller reset; the pose and the goal are
        kept.  LOCISS first: its configure may fail (a UART that cannot be reopened), and the
        base then stays active, braking.

        :raises DriverError: a driver cannot be configured or activated.
        """
        totals = self.hw.e2e_totals()
        for driver in (self.hw.locis, self.hw.base):
            driver.error(reason)
            driver.configure()
        self.hw.activate()
        self._e2e_carried = _add_counts(self._e2e_carried, totals)
        self.controller.reset()

    def _restart_time_base(self) -> None:
        """Lock step, the SYNC clock followed a new sequence: the drivers are configured and
        activated again (new E2E deadlines, no LOCISS window, no encoder baseline), so that no
        decision is taken on data timed by the old clock; the pose and the goal are kept and the
        robot stands (SAFE_STOP) until its inputs are verified on the new clock."""
        if not self.hw.active:
            return
        try:
            self._restart_drivers("SYNC clock restarted")
        except DriverError as exc:
            self._event(logging.ERROR, "time_base_restart_failed", error=str(exc))
            self.lifecycle.transition("fault", f"time base restart failed: {exc}")
            return
        self._time_base_restarts += 1
        self._event(logging.WARNING, "time_base_restarted", now=self._now, restarts=self._time_base_restarts)

    def _recover(self, now: float) -> HardwareState:
        """Leave FAULT after ``fault_recovery_cycles`` cycles of valid inputs, as ros2_control's
        hardware components do (error -> configure -> activate): the drivers are made safe,
        configured (new E2E checkers) and activated again, the controller is reset; the pose and
        the goal are kept.  The data are then verified anew as at power-on (SAFE_STOP, no EMCY
        until they are) before the robot moves.  Returns the hardware's state afterwards."""
        latched = sorted(f.value for f in self.faults)
        self.lifecycle.transition("reconfigure", f"inputs valid for {self.recovery.streak} cycles")
        try:
            self._restart_drivers("reconfigure after FAULT")
        except DriverError as exc:  # e.g. a UART that cannot be reopened: FAULT again
            self.recovery.failed()
            self._event(logging.ERROR, "recovery_failed", error=str(exc), failures=self.recovery.failures)
            self.lifecycle.transition("fault", f"recovery failed: {exc}")
            if self.hw.base.is_active:
                self.hw.base.stop(now=now)  # this cycle's zero command; the drivers wait for a restart
            return self.hw.read(now)
        self.lifecycle.transition("activate", "recovered")
        self.recovery.recovered()
        self._event(logging.WARNING, "recovered", faults=latched, recoveries=self.recovery.recoveries)
        self._ever_active = False  # verified anew: the wait for data is not an error (no EMCY)
        hs = self.hw.read(now)
        self._apply_faults(self._check(hs), hs)
        return hs

    def _fault_detail(self, f: Fault, hs: HardwareState | None) -> dict[str, Any]:
        if hs is None:
            return {}
        if f in (Fault.LOCISS_SILENT, Fault.LOCISS_E2E):
            return {"locis_age_s": round(hs.locis_age, 6) if math.isfinite(hs.locis_age) else None}
        if f in (Fault.ENCODERS_STALE, Fault.ENCODERS_E2E):
            return {"encoder_age_s": round(hs.encoder_age, 6) if math.isfinite(hs.encoder_age) else None}
        if f is Fault.LINK_DOWN:
            return {"link": hs.link.value, "error": self.hw.supervisor.last_error}
        if f is Fault.BASE_FAULT:
            detail: dict[str, Any] = {"commands_rejected": hs.commands_rejected}
            if self._commands_refused(hs):
                detail["cause"] = "commands_refused"
            if hs.base_status is not None:
                st: StatusReading = hs.base_status
                detail.update(base_state=st.status.state.name, base_faults=int(st.status.faults))
            return detail
        return {}

    def _track_goal(self, now: float) -> Goal | None:
        goal = self.hw.goals.goal
        if goal is not self._goal:
            if goal is None:
                self._event(logging.INFO, "goal_cleared", goal_id=self._goal.goal_id if self._goal else None)
            else:
                self._event(logging.INFO, "goal_set", goal_id=goal.goal_id, x=goal.x, y=goal.y)
                if self.speed == 0:
                    self.motion_dir = self._aim(goal)
            self._goal = goal
            self._goal_reached_logged = False
            self.controller.reset()
        return goal

    def _aim(self, goal: Goal) -> int:
        """The motion direction a standing robot takes for a new goal: the goal's body sector
        from the dead-reckoned pose, as the power-on direction is for the config goal (the
        direct runner starts its robots so), whether the goal came from the config or over CAN.
        A moving robot keeps the direction it moves in: that is a fact its decisions build on."""
        pose = self.hw.base.pose
        dx, dy = goal.x - pose.x, goal.y - pose.y
        if math.hypot(dx, dy) <= 0:
            return self.motion_dir
        return enc.sector_of_angle(body_bearing(dx, dy, pose.theta))

    def _report_secoc(self) -> None:
        """Log frames SecOC refused since the last report (forged, replayed or malformed ones):
        they never reach a driver, so this is where someone sending without the key shows."""
        gate = self.hw.secoc_gate
        if gate is None:
            return
        c = gate.counters
        rejected = c.rejected()
        if rejected > self._secoc_reported:
            self._event(
                logging.WARNING,
                "secoc_rejected",
                new=rejected - self._secoc_reported,
                mac_failures=c.mac_failures,
                stale=c.stale,
                malformed=c.malformed,
                note="frames without a valid authenticator were dropped",
            )
            self._secoc_reported = rejected

    def _run_cycle(self, now: float, t_wall: float | None = None) -> CycleResult | None:
        if self.state not in (RuntimeState.ACTIVE, RuntimeState.SAFE_STOP, RuntimeState.FAULT):
            return None
        t0 = time.perf_counter()
        self._now = now
        self.cycle_count += 1
        self.stats.cycles += 1
        decision: Decision | None = None
        obs: Observation | None = None
        command: WheelCommand | None = None
        distance: float | None = None
        reached = False
        latency = math.nan
        hs: HardwareState | None = None
        try:
            hs = self.hw.read(now)
            self._report_secoc()
            if hs.locis_reports is None and math.isfinite(hs.locis_time):
                self.counters.old_window_cycles += 1  # a verified window, too old to decide on
            faults = self._check(hs)
            self._apply_faults(faults, hs)
            recovered = self.recovery.due(self.state, not faults and self._base_status_ok(hs))
            if recovered:
                hs = self._recover(now)
            self._log_new_emergencies()
            goal = self._track_goal(now)
            pose = hs.pose
            if goal is not None:
                distance = math.hypot(goal.x - pose.x, goal.y - pose.y)
            if self.state is not RuntimeState.ACTIVE:
                # SAFE_STOP or FAULT: never move on stale or unverified data
                self.speed, self.behaviour = 0, None
                setpoint = Setpoint(self.motion_dir, 0, brake=True)
                self.counters.safe_stop_cycles += 1
                if self._skip is not None:
                    self._skip()  # its consecutive-cycle counts must not bridge the gap
            elif goal is None:
                self.speed, self.behaviour = 0, None
                setpoint = Setpoint(self.motion_dir, 0)
            else:
                assert distance is not None  # measured above whenever there is a goal
                if self.hw.goals.reached or distance <= self.config.goal_tolerance:
                    reached = True
                    if not self.hw.goals.reached:
                        self.hw.goals.mark_reached()
                    if not self._goal_reached_logged:
                        self._goal_reached_logged = True
                        self._event(
                            logging.INFO,
                            "goal_reached",
                            goal_id=goal.goal_id,
                            distance=distance,
                            x=pose.x,
                            y=pose.y,
                            cycle=self.cycle_count,
                        )
                    self.speed, self.behaviour = 0, None
                    setpoint = Setpoint(self.motion_dir, 0)
                else:
                    assert hs.locis_reports is not None  # ACTIVE implies a verified window
                    obs = Observation(
                        hs.locis_reports,
                        self.motion_dir,
                        self.speed,
                        body_bearing(goal.x - pose.x, goal.y - pose.y, pose.theta),
                        distance,
                    )
                    decision = self.controller.decide(obs)
                    b = int(decision.behaviour)
                    self.motion_dir = int(enc.new_motion_direction(self.motion_dir, b))
                    self.speed = int(enc.behaviour_speed(b))
                    self.behaviour = b
                    v = SPEED_LEVELS[self.speed]
                    angle = self.motion_dir * enc.SECTOR
                    setpoint = Setpoint(self.motion_dir, self.speed, v * math.cos(angle), v * math.sin(angle))
            # a recovery's fault reaction (the drivers' error()) sent this cycle's zero command
            command = None if recovered else self.hw.write(setpoint, now)
            if command is not None and decision is not None and math.isfinite(hs.locis_time):
                latency = (now if self.lockstep else self._clock()) - hs.locis_time
                self.stats.latency.add(latency)
            if decision is not None:
                assert obs is not None  # a decision is made from an observation
                if self._settle is not None:
                    self._settle()  # work the controller put off until the command is out
                self.counters.count(decision, obs)  # after the command too: the counts may ask for work
            if t_wall is not None:
                self.stats.response.add(time.perf_counter() - t_wall)
            self._send_status(now)
            self._heartbeat()
            self.hw.poll(now)
        except Exception as exc:  # a bug must not leave the robot driving
            self._event(logging.CRITICAL, "cycle_failed", error=f"{type(exc).__name__}: {exc}", exc_info=True)
            self.speed, self.behaviour = 0, None
            try:
                if self.state is not RuntimeState.FAULT:
                    self.faults = self.faults | {Fault.INTERNAL}
                    self.counters.raised[Fault.INTERNAL.value] = self.counters.raised.get(Fault.INTERNAL.value, 0) + 1
                    self.lifecycle.transition("fault", f"{type(exc).__name__}: {exc}")
                    self.hw.send_emcy(FAULT_EMCY[Fault.INTERNAL])
                    self._emcy_pending = True
                command = self.hw.write(Setpoint(self.motion_dir, 0, brake=True), now)
                self._send_status(now)  # not if already sent this cycle (it is due no more)
                self._heartbeat()
            except Exception as exc2:  # noqa: BLE001
                self._event(logging.CRITICAL, "fault_reaction_failed", error=str(exc2))
        cost = time.perf_counter() - t0
        self.stats.cycle_cost.add(cost)
        name = self.state.name
        self.counters.state_cycles[name] = self.counters.state_cycles.get(name, 0) + 1
        pose = self.hw.base.pose
        result = CycleResult(
            self.cycle_count,
            now,
            self.state,
            self.faults,
            pose,
            self.motion_dir,
            self.speed,
            self.behaviour,
            decision,
            obs,
            command,
            distance,
            reached,
            cost,
            latency,
        )
        self.last = result
        if self.log.isEnabledFor(logging.DEBUG):
            self._event(
                logging.DEBUG,
                "cycle",
                cycle=self.cycle_count,
                state=name,
                behaviour=self.behaviour,
                motion_dir=self.motion_dir,
                speed=self.speed,
                x=pose.x,
                y=pose.y,
                faults=sorted(f.value for f in self.faults),
                cost_ms=round(cost * 1e3, 3),
            )
        self._log_telemetry(result)
        if now >= self._next_summary:
            self._next_summary = now + self.config.summary_period
            self._event(logging.INFO, "summary", **self.summary())
        if self.lifecycle.supervising:
            self.notify.watchdog()  # a healthy cycle (not FAULT, not raised): systemd's watchdog
        return result

    def _log_new_emergencies(self) -> None:
        counts = (len(self.hw.locis.emergencies), len(self.hw.base.emergencies))
        if counts == self._seen_emcy:
            return
        for node, items, seen in (
            ("LOCISS", self.hw.locis.emergencies, self._seen_emcy[0]),
            ("BASE", self.hw.base.emergencies, self._seen_emcy[1]),
        ):
            for e in items[seen:] if len(items) >= seen else items:
                self._event(
                    logging.WARNING,
                    "device_emcy",
                    node=node,
                    code=f"0x{e.error_code:04X}",
                    register=e.error_register,
                    detail=e.detail,
                )
        self._seen_emcy = counts

    def _neighbours(self, r: CycleResult) -> list[tuple[int, float, float, float]] | None:
        """The ranging's estimates of the robots around, in the odometry frame (telemetry)."""
        estimates = getattr(self.controller, "neighbour_estimates", None)
        goal = self.hw.goals.goal
        if estimates is None or goal is None or r.decision is None:
            return None
        c, s = math.cos(r.pose.theta), math.sin(r.pose.theta)
        return [(sid, goal.x + c * x - s * y, goal.y + s * x + c * y, spread) for sid, x, y, spread in estimates()]

    def _log_telemetry(self, r: CycleResult) -> None:
        tel = self._telemetry
        if tel is None or not getattr(tel, "enabled", False):
            return
        trace = r.decision.trace if r.decision is not None else None
        if isinstance(trace, Trace):
            single: list[int | None] | None = list(trace.single)
            if r.observation is not None:
                objs = sensor_objects(r.observation)
                single = [b if o >= 0 else None for b, o in zip(trace.single, objs)]
            behaviours = {
                "goal": trace.goal,
                "single": single,
                "groups": [b if on else None for b, on in zip(trace.groups, trace.group_active)],
                "final": r.behaviour,
                "stalled": trace.stalled,
                "shielded": trace.shielded,
                "sidestepped": trace.sidestepped,
                "following": trace.following,
            }
        else:
            behaviours = {
                "goal": None,
                "single": None,
                "groups": None,
                "final": r.behaviour,
                "stalled": None,
                "shielded": None,
                "sidestepped": None,
                "following": None,
            }
        totals = self.hw.e2e_totals()
        e2e = {f"{g}.{k}": v for g, d in totals.items() for k, v in d.items()}
        t = r.now - (0.0 if self.lockstep else self._t_origin)
        try:
            neighbours = self._neighbours(r)  # may run the controller's put-off update: inside the guard
            tel.log_daemon_cycle(
                t,
                self.config.robot_id,
                (r.pose.x, r.pose.y, r.pose.theta),
                r.state.name,
                behaviours,
                e2e,
                r.cost_s,
                r.latency_s,
                cycle=r.cycle,
                neighbours=neighbours,
            )
            link, c = self.hw.supervisor, self.counters
            counters = {
                # watchdog: cycles stopped by a watchdog, cycles in FAULT
                "safe_stop_cycles": c.safe_stop_cycles,
                "fault_cycles": c.state_cycles.get(RuntimeState.FAULT.name, 0),
                # E2E: every result but OK, and the frames lost, per stream group
                **{f"e2e.{g}": sum(v for k, v in d.items() if k != "ok") for g, d in totals.items()},
                # faults the drivers count
                "encoder_faults": self.hw.base.odometry.encoder_faults,
                "torn_windows": self.hw.locis.diagnostics.torn_windows,
                "sync_missed_steps": self.hw.sync.missed_steps,
                "link_reconnects": link.reconnects,
                "link_error_frames": link.error_frames + self.hw.error_frames,
            }
            tel.log_daemon_status(
                t,
                self.config.robot_id,
                faults=[f.value for f in r.faults],
                speed=SPEED_LEVELS[r.speed],
                counters=counters,
                cycle=r.cycle,
            )
        except Exception as exc:  # noqa: BLE001 - telemetry never stops the robot
            self._event(logging.ERROR, "telemetry_failed", error=f"{type(exc).__name__}: {exc}")
            self._telemetry = None

    # -- diagnostics -----------------------------------------------------------------------------

    def _fault_counters(self) -> tuple[dict[str, int], dict[str, dict[str, int]]]:
        """The summary's ``lifecycle`` (entries into SAFE_STOP and FAULT, recoveries) and ``e2e``
        (lifetime E2E results per stream group) counters; STATUS_RUNTIME carries them too."""
        lifecycle = {
            "safe_stops": self.lifecycle.entries.get(RuntimeState.SAFE_STOP, 0),
            "faults": self.lifecycle.entries.get(RuntimeState.FAULT, 0),
            **self.recovery.counters(),
        }
        return lifecycle, _add_counts(self._e2e_carried, self.hw.e2e_totals())

    def summary(self) -> dict[str, Any]:
        """Counters and timing so far (the periodic and the final log record)."""
        pose = self.hw.base.pose
        lifecycle, e2e = self._fault_counters()
        odo = self.hw.base.odometry
        return {
            "cycle": self.cycle_count,
            "state": self.state.name,
            "faults": sorted(f.value for f in self.faults),
            "pose": [round(pose.x, 4), round(pose.y, 4), round(pose.theta, 5)],
            "goal_state": self.hw.goal_state.name,
            "decisions": self.counters.decisions,
            "stalled_decisions": self.counters.stalled,
            "shielded_decisions": self.counters.shielded,
            "sidestepped_decisions": self.counters.sidestepped,
            "following_decisions": self.counters.following,
            "received_decisions": self.counters.received,
            "overridden_decisions": self.counters.overridden,
            "commands_rejected": self.hw.base.commands_rejected,
            "command_rejection_stops": self.counters.command_rejection_stops,
            "old_window_cycles": self.counters.old_window_cycles,
            "state_cycles": dict(self.counters.state_cycles),
            "timing": self.stats.summary(),
            "e2e": e2e,
            # entries into SAFE_STOP and FAULT, the recoveries from FAULT, each condition raised
            "lifecycle": lifecycle,
            "watchdog": dict(sorted(self.counters.raised.items())),
            "systemd": self.notify.counters(),
            "odometry": {
                "integrated": odo.integrated,
                "resyncs": odo.resyncs,
                "encoder_faults": odo.encoder_faults,
                "implausible": odo.implausible,
            },
            "locis": {
                "own_id_mismatch": self.hw.locis.diagnostics.own_id_mismatch,
                "duplicate_id": self.hw.locis.diagnostics.duplicate_id,
                "torn_windows": self.hw.locis.diagnostics.torn_windows,
            },
            "sync": {
                "missed_steps": self.hw.sync.missed_steps,
                "out_of_order": self.hw.sync.out_of_order,
                "jumps_refused": self.hw.sync.jumps_refused,
                "resyncs": self.hw.sync.resyncs,
                "time_base_restarts": self._time_base_restarts,
            },
            "secoc": None if self.hw.secoc_gate is None else self.hw.secoc_gate.counters.as_dict(),
            "log_write_errors": getattr(self._log_handler, "failed_records", 0),
            "link": self.hw.link_counters(),
            "unrouted": {f"0x{k:03X}" if k >= 0 else "non_std": v for k, v in self.hw.router.unrouted.items()},
        }


#: the trainer option that put a deployment rule into the tables' training
_TRAINER_OPTION = {"ranging": "shield_ranging"}


#: the E2E results that are not OK (``lost`` counts frames missing between two OK results)
_E2E_ERROR_RESULTS = ("repeated", "wrong_sequence", "error", "no_data")


def e2e_errors(e2e: dict[str, dict[str, int]]) -> int:
    """The E2E results other than OK in a summary's ``e2e`` counters, over every stream group
    (STATUS_RUNTIME.E2EErrors before its wrap)."""
    return sum(d.get(k, 0) for d in e2e.values() for k in _E2E_ERROR_RESULTS)


def _add_counts(a: dict[str, dict[str, int]], b: dict[str, dict[str, int]]) -> dict[str, dict[str, int]]:
    """Two sets of grouped counters, summed key by key."""
    out = {g: dict(d) for g, d in a.items()}
    for g, d in b.items():
        group = out.setdefault(g, {})
        for k, v in d.items():
            group[k] = group.get(k, 0) + v
    return out


# --- the command line ----------------------------------------------------------------------------


def run_daemon(config_path: str | Path) -> int:
    """``locirl run --config FILE``: run until SIGTERM/SIGINT; 0 after a clean stop.

    :raises RobotConfigError: the file, its tables or its bus string are unusable (exit 2).
    """
    from .config import load_config

    config = load_config(config_path)
    daemon = RobotDaemon(config, notifier=Notifier.from_env())
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        daemon.stop_reason = daemon.stop_reason or signal.Signals(signum).name
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            daemon.configure()
            daemon.activate()
        except BaseException:
            daemon.finish()  # a bus that cannot be configured: close what was opened, flush logs
            raise
        daemon.run(stop)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    return 0
