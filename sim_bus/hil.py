"""Hardware in the loop: the world model, the device emulators, one CAN bus per robot, two time modes.

:class:`HilSimulator` is the simulator side of a hardware-in-the-loop run.  For
every robot of a scenario it opens one CAN bus, puts the robot's emulated
LOCISS board and base on it (:mod:`sim_bus.emulators`), and acts as the
operator node (it sends each robot its goal, ``GOAL_Set``) and, in lock-step,
as the SYNC producer.  The robots' runtimes (``locirl_hw.runtime`` daemons,
in this process or one ``locirl run`` process each) are ordinary CAN nodes on
those buses; the simulator never calls into them.

Buses (``bus=``)
----------------
* ``virtual``: python-can's in-process ``virtual`` interface, one channel per
  robot (``locirl-<pid>-<n>-r<id>``); only daemons in this process can join.
* ``socketcand``: the same virtual channels, served to other processes by a
  :class:`~sim_bus.socketcand_gateway.SocketcandGateway` on 127.0.0.1; a
  daemon's bus string is ``socketcand:127.0.0.1:PORT/CHANNEL;tcp_tune=true``.
* ``socketcan``: Linux SocketCAN, ``vcan0``, ``vcan1``, ... (one per robot,
  ``socketcan_channels`` to choose others).

Whatever the bus, the simulator reads each robot's bus through one
connection (a reader thread per bus feeds one queue, so the coordinator works
single-threaded and in arrival order), and a second, silent connection per bus
sees every frame for the candump log (:attr:`HilOptions.log_dir`).

Time modes
----------
*Lock-step* (``time_mode="lockstep"``), the protocol agreed with the runtime:
for step k the simulator first sends the device frames of step k (the encoder
samples and base status of the cycle that just ended, then the LOCISS window
sensed now), then ``SYNC(step=k, StepPeriod=cycle)``.  The daemon, on SYNC(k),
sets its clock to ``k * cycle``, handles everything received so far, runs one
cycle and sends the LOCISS config, the wheel command and its heartbeat.  Every
frame the simulator receives is handed to the devices at device time
``k * cycle``.  The simulator advances - integrates the world over one cycle,
50 ms base ticks, with the commanded wheel speeds - when every robot has
answered SYNC(k): its heartbeat and, if that heartbeat says ACTIVE or
SAFE_STOP, its wheel command and LOCISS config.  A robot that does not answer
within ``step_timeout`` (wall seconds; ``absent_timeout`` once it has missed
two steps in a row) is left behind: its base keeps the last command and its
500 ms watchdog, counted in device (simulated) time, stops it.  Nothing
depends on wall time, so a run is deterministic for a seed, and it runs as
fast as the daemons answer.

*Real time* (``time_mode="realtime"``): wall clock.  The simulator ticks every
50 ms on absolute deadlines: base dynamics and watchdogs, an encoder frame per
robot every tick, base status every second tick, and every fourth tick (one
cycle) the world integrates the cycle and each LOCISS board sends its window.
Frames are handed to the devices as they arrive (device time = wall seconds
since the start).  The daemons run on their own 200 ms timers; no SYNC.  The LOCISS boards
report on clocks of their own, as unsynchronised hardware does: the world is
sensed at every cycle boundary and robot i's board sends that window in tick
(i mod 4) of the cycle (``spread_locis``; the runtime aligns its timer to its
board's windows, ``RobotConfig.align_to_locis``).  For
the run the interpreter's thread switch interval is set to at most ``switch_interval``
(5 ms, Python's default): a shorter one lets the simulator loop interrupt a daemon in the
middle of its cycle more often (``tools/bench_switch_interval.py``: frame-to-command latency
p99 1.84 ms at 5 ms, 2.06 ms at 1 ms, 2.20 ms at 0.5 ms, with the same jitter).

Both modes: the world clock (``world.time``, the metrics, the recording)
starts at the first step in which some daemon's heartbeat says ACTIVE; the
steps before are the power-on phase (daemons configuring and filling their E2E
windows), in which nothing can move.  The run then lasts at most
``ceil(duration / cycle)`` world cycles and ends early when every robot has
reached its goal - as :func:`sim_bus.runner.run_direct`, whose
:class:`~sim_bus.metrics.RunMetrics` and :class:`~sim_bus.runner.Recording` it
reuses, so both runners' summaries mean the same.

``ideal_drive=True`` (with ``BaseModel(max_wheel_accel=None,
snap_to_behaviours=True)``, no slip and no noise: :func:`ideal_options`) moves a
robot whose wheels run at a behaviour's velocity by exactly that behaviour
through :meth:`~sim_bus.world.World.step`, the direct runner's code, and the
base counts exactly that motion on its encoders: the configuration in which a
lock-step run must equal the direct run.  It does so as long as the daemons'
dead reckoning (encoder ticks of 0.05 mm) does not tip a decision the true pose
would not (a goal bearing within a hair of a sector boundary).
"""
from __future__ import annotations

import itertools
import math
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can
import numpy as np

from drivers.codec import Codec
from drivers.endpoint import FrameReceiver
from drivers.messages import Heartbeat, RuntimeState
from drivers.node import GoalSender, SyncProducer
from locirl_hw import encoding as enc
from locirl_hw.observation import ChannelReport, Reception
from locirl_hw.params import SPEED_LEVELS

from .emulators import BaseModel, RobotDevices
from .metrics import RunMetrics
from .runner import Recording, world_from_scenario
from .scenario import Scenario

__all__ = ["HilError", "HilOptions", "ideal_options", "HilSimulator", "HilResult", "TimingStats", "BUS_KINDS", "TIME_MODES"]

BUS_KINDS = ("virtual", "socketcand", "socketcan")
TIME_MODES = ("lockstep", "realtime")
TICK = 0.05  # s: base ticks, encoder period
_instance_counter = itertools.count()
_HB_NAME = "HEARTBEAT_RUNTIME"


@dataclass
class HilOptions:
    """How a hardware-in-the-loop run is set up (see the module doc)."""

    bus: str = "virtual"
    time_mode: str = "lockstep"
    seed: int = 0
    base_model: BaseModel = field(default_factory=BaseModel)
    ideal_drive: bool = False
    #: lock-step: wall seconds to wait for a robot's answer to SYNC
    step_timeout: float = 2.0
    #: lock-step: ... for a robot that has missed two steps in a row
    absent_timeout: float = 0.002
    #: power-on steps after which the world starts even if no daemon is ACTIVE
    max_warmup_steps: int = 50
    socketcan_channels: tuple[str, ...] | None = None
    #: directory for one candump-format log per robot (``<scenario>_r<id>.log``)
    log_dir: Path | None = None
    #: a :class:`locirl_hw.telemetry.Telemetry` for the ground truth (None: off)
    telemetry: Any = None
    #: real time: the interpreter's thread switch interval during the run, at most (s)
    switch_interval: float = 0.005
    #: real time: the LOCISS boards' clocks are not in phase: robot i's board sends its window
    #: in tick (i mod 4) of each cycle (False: every board at the cycle boundary)
    spread_locis: bool = True

    def __post_init__(self) -> None:
        if self.bus not in BUS_KINDS:
            raise ValueError(f"bus must be one of {', '.join(BUS_KINDS)}, got {self.bus!r}")
        if self.time_mode not in TIME_MODES:
            raise ValueError(f"time_mode must be one of {', '.join(TIME_MODES)}, got {self.time_mode!r}")


def ideal_options(**kw: Any) -> HilOptions:
    """Options of the ideal drive (see the module doc): wheels follow commands at once and
    execute behaviours exactly; the world moves them by the direct runner's code."""
    return HilOptions(base_model=BaseModel(max_wheel_accel=None, snap_to_behaviours=True),
                      ideal_drive=True, **kw)


class HilError(RuntimeError):
    """The hardware-in-the-loop run could not be set up (a bus, the gateway, a daemon)."""


class _Stat:
    """Samples of one quantity (seconds); summarised in ms."""

    def __init__(self) -> None:
        self.values: list[float] = []

    def add(self, v: float) -> None:
        self.values.append(v)

    def summary(self) -> dict[str, float | int | None]:
        if not self.values:
            return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
        a = np.asarray(self.values) * 1e3
        return {"n": int(a.size), "p50_ms": round(float(np.median(a)), 3),
                "p99_ms": round(float(np.percentile(a, 99)), 3), "max_ms": round(float(a.max()), 3)}


@dataclass
class TimingStats:
    """What the simulator measured of the loop (wall clock)."""

    #: real time: |interval between a robot's heartbeats - cycle| (the daemon's period jitter)
    period_jitter: _Stat = field(default_factory=_Stat)
    #: real time: a robot's LOCISS window sent -> its next wheel command received (once the
    #: world has started)
    report_to_command: _Stat = field(default_factory=_Stat)
    #: lock-step: SYNC sent -> the last robot's answer received
    step_response: _Stat = field(default_factory=_Stat)
    #: real time: simulator tick start - its deadline
    tick_lateness: _Stat = field(default_factory=_Stat)
    daemon_cycles: int = 0
    #: daemon cycles whose heartbeat came more than 1.5 cycles after the previous one
    missed_cycles: int = 0
    #: simulator ticks that started a whole tick or more late
    late_ticks: int = 0
    ticks: int = 0
    timeouts: int = 0  # lock-step: robot-steps that timed out

    def as_dict(self) -> dict[str, Any]:
        return {"period_jitter": self.period_jitter.summary(),
                "report_to_command": self.report_to_command.summary(),
                "step_response": self.step_response.summary(),
                "tick_lateness": self.tick_lateness.summary(),
                "daemon_cycles": self.daemon_cycles, "missed_cycles": self.missed_cycles,
                "late_ticks": self.late_ticks, "ticks": self.ticks, "timeouts": self.timeouts}


@dataclass
class HilResult:
    """A finished hardware-in-the-loop run."""

    summary: dict
    recording: Recording
    timing: TimingStats
    devices: list[dict]
    steps: int
    warmup_steps: int
    logs: list[Path] = field(default_factory=list)


def _open(interface: str, channel: str) -> can.BusABC:
    try:
        return can.Bus(interface=interface, channel=channel, ignore_config=True)
    except (OSError, can.CanError, ValueError) as exc:
        hint = (" (this kernel has no SocketCAN vcan interfaces: use bus 'virtual' or 'socketcand', "
                "or run inside ../shared/tools/vcan-uml)" if interface == "socketcan" else "")
        raise HilError(f"cannot open {interface} channel {channel}: {exc}{hint}") from exc


class _Link:
    """One robot's bus as the simulator holds it: devices, SYNC, goal sender, answer state."""

    def __init__(self, index: int, robot_id: int, channel: str, bus: can.BusABC,
                 sniffer: can.BusABC | None, devices: RobotDevices, codec: Codec) -> None:
        self.index = index
        self.robot_id = robot_id
        self.channel = channel
        self.bus = bus
        self.sniffer = sniffer
        self.devices = devices
        self.sync = SyncProducer(bus, codec=codec)
        self.goals = GoalSender(bus, codec=codec)
        self.hb_rx = FrameReceiver(codec, (_HB_NAME,))
        self.hb_id = codec.protocol.spec(_HB_NAME).frame_id
        self.heartbeat: Heartbeat | None = None
        self.heartbeat_wall: float | None = None
        self.logger: can.Listener | None = None
        self.misses = 0
        self.got_hb = self.got_cmd = self.got_cfg = False
        self.report_wall: float | None = None  # real time: last LOCISS window sent (wall)
        self.waiting_command = False
        self.window: tuple[ChannelReport, ...] | None = None  # the latest sensed window

    def reset_step(self) -> None:
        self.got_hb = self.got_cmd = self.got_cfg = False

    def answered(self) -> bool:
        """Lock-step: this robot has answered the current SYNC."""
        if not self.got_hb:
            return False
        hb = self.heartbeat
        if hb is not None and hb.state in (RuntimeState.ACTIVE, RuntimeState.SAFE_STOP):
            return self.got_cmd and self.got_cfg
        return True


class HilSimulator:
    """The simulator side of one hardware-in-the-loop run (see the module doc).

    Use: ``sim = HilSimulator(scenario, options); sim.open()``, start the daemons
    on ``sim.daemon_bus(i)``, ``result = sim.run()``, ``sim.close()`` (or use it as
    a context manager around everything).
    """

    def __init__(self, scenario: Scenario, options: HilOptions | None = None) -> None:
        self.scenario = scenario
        self.options = options or HilOptions()
        self.params = scenario.params
        self.world = world_from_scenario(scenario, seed=self.options.seed)
        self._rng_state: dict | None = None
        self.n = len(scenario.robots)
        self.codec = Codec()
        self.links: list[_Link] = []
        self.gateway = None
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._readers: list[threading.Thread] = []
        self._opened = False
        self._log_paths: list[Path] = []
        self.timing = TimingStats()
        self.metrics = RunMetrics(scenario, "hil")
        self.recording = Recording([r.id for r in scenario.robots])
        self._ticks_per_cycle = max(1, int(round(self.params.cycle / TICK)))
        self._dev_time = 0.0
        self.steps = 0
        self.warmup_steps = 0
        self._started = False
        self.stop_requested = threading.Event()
        #: called after every world cycle with (simulator, step result): tests inject faults here
        self.on_cycle: Callable[["HilSimulator", Any], None] | None = None
        prefix = f"locirl-{os.getpid()}-{next(_instance_counter)}"
        self._channels = [f"{prefix}-r{r.id}" for r in scenario.robots]
        if self.options.bus == "socketcan":
            chans = self.options.socketcan_channels or tuple(f"vcan{i}" for i in range(self.n))
            if len(chans) < self.n:
                raise ValueError(f"{self.n} robots need {self.n} SocketCAN channels, got {list(chans)}")
            self._channels = list(chans[:self.n])

    # --- buses -----------------------------------------------------------------------

    def open(self) -> "HilSimulator":
        """Open every robot's bus, the emulators, the gateway (socketcand) and the readers."""
        if self._opened:
            return self
        opt = self.options
        iface = "socketcan" if opt.bus == "socketcan" else "virtual"
        rngs = np.random.default_rng(opt.seed + 7919).spawn(self.n)
        try:
            for i, (spec, chan) in enumerate(zip(self.scenario.robots, self._channels)):
                bus = _open(iface, chan)
                sniffer = None
                if opt.log_dir is not None:
                    sniffer = _open(iface, chan)
                devices = RobotDevices(bus, self.params, opt.base_model, codec=Codec(self.codec.protocol),
                                       rng=rngs[i])
                link = _Link(i, spec.id, chan, bus, sniffer, devices, Codec(self.codec.protocol))
                if sniffer is not None:
                    Path(opt.log_dir).mkdir(parents=True, exist_ok=True)
                    path = Path(opt.log_dir) / f"{self.scenario.name}_r{spec.id}.log"
                    link.logger = can.Logger(str(path))
                    self._log_paths.append(path)
                self.links.append(link)
            if opt.bus == "socketcand":
                from .socketcand_gateway import SocketcandGateway

                self.gateway = SocketcandGateway(channels=self._channels).start()
        except Exception:
            self.close()
            raise
        for link in self.links:
            t = threading.Thread(target=self._reader, args=(link,), daemon=True,
                                 name=f"hil-reader-r{link.robot_id}")
            t.start()
            self._readers.append(t)
        self._opened = True
        return self

    def daemon_bus(self, i: int) -> str:
        """The ``drivers.transport`` bus string with which robot ``i``'s daemon joins its bus."""
        chan = self._channels[i]
        if self.options.bus == "socketcand":
            assert self.gateway is not None, "open() first"
            return f"socketcand:127.0.0.1:{self.gateway.port}/{chan};tcp_tune=true"
        if self.options.bus == "socketcan":
            return f"socketcan:{chan}"
        return f"virtual:{chan}"

    def _reader(self, link: _Link) -> None:
        bus, q, stop = link.bus, self._q, self._stop
        while not stop.is_set():
            try:
                msg = bus.recv(timeout=0.1)
            except (can.CanError, OSError, ValueError):
                if stop.is_set():
                    return
                time.sleep(0.01)
                continue
            if msg is not None:
                q.put((link, msg, time.monotonic()))

    def close(self) -> None:
        """Stop the readers, close the gateway, the logs and every bus (idempotent)."""
        self._stop.set()
        for t in self._readers:
            t.join(timeout=2.0)
        self._readers = []
        if self.gateway is not None:
            self.gateway.stop()
            self.gateway = None
        for link in self.links:
            self._drain_sniffer(link)
            if link.logger is not None:
                link.logger.stop()
                link.logger = None
            for b in (link.bus, link.sniffer):
                if b is not None:
                    try:
                        b.shutdown()
                    except (can.CanError, OSError):
                        pass
        self.links = []

    def __enter__(self) -> "HilSimulator":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def log_paths(self) -> list[Path]:
        return list(self._log_paths)

    # --- frames in ---------------------------------------------------------------------

    def _handle(self, link: _Link, msg: can.Message, wall: float) -> None:
        now = self._dev_time
        what = link.devices.handle(msg, now)
        if what == "command":
            link.got_cmd = True
            if link.waiting_command and link.report_wall is not None and self._started:
                self.timing.report_to_command.add(wall - link.report_wall)
                link.waiting_command = False
        elif what == "config":
            link.got_cfg = True
        elif msg.arbitration_id == link.hb_id and not msg.is_extended_id:
            rx = link.hb_rx.receive(msg, now)
            if rx is not None and rx.fresh:
                if (link.heartbeat_wall is not None and self._started
                        and self.options.time_mode == "realtime"):
                    dt = wall - link.heartbeat_wall
                    self.timing.daemon_cycles += 1
                    self.timing.period_jitter.add(abs(dt - self.params.cycle))
                    if dt > 1.5 * self.params.cycle:
                        self.timing.missed_cycles += 1
                link.heartbeat = rx.record  # type: ignore[assignment]
                link.heartbeat_wall = wall
                link.got_hb = True

    def _pump(self, timeout: float) -> bool:
        """Handle one queued frame, waiting up to ``timeout`` s; False if none came."""
        try:
            link, msg, wall = self._q.get(timeout=timeout) if timeout > 0 else self._q.get_nowait()
        except queue.Empty:
            return False
        self._handle(link, msg, wall)
        return True

    def _drain(self) -> None:
        while self._pump(0.0):
            pass

    def _drain_sniffer(self, link: _Link) -> None:
        if link.sniffer is None or link.logger is None:
            return
        stamp = self._dev_time
        while True:
            try:
                msg = link.sniffer.recv(timeout=0)
            except (can.CanError, OSError, ValueError):
                return
            if msg is None:
                return
            msg.timestamp = stamp
            msg.channel = f"r{link.robot_id}"
            link.logger.on_message_received(msg)

    # --- start-up ---------------------------------------------------------------------------

    def wait_ready(self, timeout: float = 30.0, alive: Callable[[], bool] | None = None) -> None:
        """Wait until every robot's daemon has sent a heartbeat (it is on its bus).

        ``alive`` (optional) is polled meanwhile; when it returns False (a daemon
        process died) the wait ends with :class:`RuntimeError`.

        :raises TimeoutError: if some daemon stays silent for ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        while True:
            self._pump(0.05)
            silent = [lk.robot_id for lk in self.links if lk.heartbeat is None]
            if not silent:
                return
            if alive is not None and not alive():
                raise RuntimeError("a daemon exited before it joined its bus")
            if time.monotonic() > deadline:
                raise TimeoutError(f"no heartbeat from robot(s) {silent} within {timeout} s")

    def send_goals(self) -> None:
        """Send each robot its goal (the odometry frame is the world frame: start = spec start)."""
        for link, spec in zip(self.links, self.scenario.robots):
            link.goals.set_goal(spec.goal[0], spec.goal[1])

    # --- the world side -------------------------------------------------------------------------

    def _apply_broadcast(self) -> None:
        """What each LOCISS board transmits (its last valid config) into the world's sensing state."""
        w = self.world
        now = self._dev_time
        for link in self.links:
            on, own_id, m, s = link.devices.locis.broadcast(now)
            i = link.index
            w.transmitting[0, i] = on
            if on:
                w.robot_id[0, i] = own_id
            w.motion_dir[0, i] = m
            w.speed[0, i] = 0 if w.reached[0, i] else s

    def _sense(self) -> np.ndarray:
        """Sense the world now (each link keeps its window to send); returns sender ids (R, 8)."""
        self._apply_broadcast()
        w = self.world
        # power-on phase: remember the generator, so that a step that turns out not to be the
        # world's first cycle can take its IR-loss draw back (_rewind_warmup): the world's
        # draws (params.ir_loss) then start with its first cycle, as in the direct runner
        self._rng_state = None if self._started else w.rng.bit_generator.state
        sensing = w.sense()
        kind = sensing.kind[0].tolist()
        sid = sensing.sender_id[0].tolist()
        code = sensing.code[0].tolist()
        spd = sensing.speed[0].tolist()
        for link in self.links:
            i = link.index
            link.window = tuple(ChannelReport(Reception(kind[i][k]), sid[i][k], code[i][k], spd[i][k])
                                if kind[i][k] else ChannelReport() for k in range(enc.N_DIRECTIONS))
        return sensing.sender_id[0].copy()

    def _send_window(self, link: _Link) -> None:
        if link.window is None:
            return
        link.devices.locis.send_window(link.window)
        link.report_wall = time.monotonic()
        link.waiting_command = True

    def _sense_and_send(self) -> np.ndarray:
        """Sense the world, send every robot's LOCISS window; returns sender ids (R, 8)."""
        sender_ids = self._sense()
        for link in self.links:
            self._send_window(link)
        return sender_ids

    def _base_tick(self, t: float) -> np.ndarray:
        """One 50 ms tick of every base starting at device time ``t``; world-frame velocities (R, 2)."""
        vel = np.zeros((self.n, 2))
        heading = self.world.heading[0]
        for link in self.links:
            base = link.devices.base
            base.check_watchdog(t)
            vx, vy = base.body_velocity(base.advance(TICK))
            h = heading[link.index]
            c, s = math.cos(h), math.sin(h)
            vel[link.index] = (c * vx - s * vy, s * vx + c * vy)
        return vel

    def _snap(self, vel: np.ndarray) -> np.ndarray | None:
        """Ideal drive: the behaviours (1, R) whose velocities ``vel`` (R, 2) are, or None."""
        w = self.world
        b = np.zeros((1, self.n), np.int64)
        for i in range(self.n):
            v = complex(vel[i, 0], vel[i, 1])
            speed = abs(v)
            levels = np.abs(np.asarray(SPEED_LEVELS) - speed)
            s = int(levels.argmin())
            if levels[s] > 2e-3:
                return None
            if s == 0:
                b[0, i] = enc.STOP
                continue
            body = math.atan2(v.imag, v.real) - w.heading[0, i]
            d = enc.sector_of_angle(body)
            if abs(math.remainder(body - d * enc.SECTOR, 2 * math.pi)) > 0.02:
                return None
            b[0, i] = enc.behaviour_towards(int(w.motion_dir[0, i]), d, s)
        return b

    def _move_world(self, tick_vel: list[np.ndarray]):
        """Integrate one world cycle from the ticks' velocities; returns the StepResult."""
        w = self.world
        S = self.params.substeps
        if self.options.ideal_drive and all(np.array_equal(v, tick_vel[0]) for v in tick_vel):
            b = self._snap(tick_vel[0])
            if b is not None:
                m, s = w.motion_dir.copy(), w.speed.copy()
                res = w.step(b)
                # sensing keeps following the LOCISS config, not the world's bookkeeping
                live = ~w.reached
                w.motion_dir = np.where(live, m, w.motion_dir)
                w.speed = np.where(live, s, 0)
                return res
        tv = np.stack(tick_vel)  # (T, R, 2)
        if len(tick_vel) == S:
            vel = tv[:, None]
        else:  # resample the piecewise-constant tick velocities onto the substeps
            T = len(tick_vel)
            cum = np.concatenate([np.zeros((1, self.n, 2)), np.cumsum(tv, axis=0)], axis=0)
            x = np.linspace(0.0, T, S + 1)
            pts = np.stack([np.stack([np.interp(x, np.arange(T + 1), cum[:, i, a])
                                      for a in range(2)], axis=-1) for i in range(self.n)], axis=1)
            vel = (np.diff(pts, axis=0) * (T / S))[:, None]
        return w.step_velocity(vel)

    def _stall_blocked(self, before: np.ndarray, tick_vel: list[np.ndarray],
                       counted: list[list[np.ndarray]]) -> None:
        """Ideal drive: a base whose body the world blocked stalls (see BaseModel.snap_to_behaviours);
        the correction goes into the cycle's last encoder sample."""
        if not self.options.base_model.snap_to_behaviours:
            return
        w = self.world
        driven = np.sum(tick_vel, axis=0) * TICK  # (R, 2) world frame
        short = w.pos[0] - before - driven
        for link in self.links:
            i = link.index
            dx, dy = short[i]
            if abs(dx) < 1e-12 and abs(dy) < 1e-12:
                continue
            h = w.heading[0, i]
            c, s = math.cos(h), math.sin(h)
            corr = link.devices.base.stall(-(c * dx + s * dy), -(-s * dx + c * dy))
            counted[i][-1] = counted[i][-1] + corr

    def _after_cycle(self, res, sender_ids: np.ndarray) -> None:
        w = self.world
        self.metrics.update(w, res)
        beh = np.array([lk.heartbeat.behaviour if lk.heartbeat is not None
                        and lk.heartbeat.behaviour is not None else enc.STOP for lk in self.links],
                       dtype=np.int64)
        t = float(w.time[0])
        self.recording.add(t, w.pos[0], beh, sender_ids)
        tel = self.options.telemetry
        if tel is not None and tel.enabled:
            ids = [r.id for r in self.scenario.robots]
            cyc = self.metrics.cycles
            tel.log_robots(t, ids, w.pos[0], self.params.robot_radius, w.goal[0], cycle=cyc)
            tel.log_receptions(t, ids, w.pos[0], sender_ids, headings=w.heading[0], cycle=cyc)
            pairs = np.argwhere(np.triu(res.new_robot_contacts[0], 1))
            for i, j in pairs:
                tel.log_collision(t, [ids[i], ids[j]], (w.pos[0, i] + w.pos[0, j]) / 2, cycle=cyc)
            for i in np.flatnonzero(res.new_static_contacts[0]):
                tel.log_collision(t, [ids[i]], w.pos[0, i], cycle=cyc)
        if self.on_cycle is not None:
            self.on_cycle(self, res)

    def _check_start(self) -> None:
        if self._started:
            return
        if any(lk.heartbeat is not None and lk.heartbeat.state == RuntimeState.ACTIVE
               for lk in self.links) or self.warmup_steps >= self.options.max_warmup_steps:
            self._started = True
        elif self._rng_state is not None:
            self.world.rng.bit_generator.state = self._rng_state  # see _sense

    def _send_device_status(self, encoders: list[list], statuses: list[list]) -> None:
        for link in self.links:
            for sample in encoders[link.index]:
                link.devices.sender.send(sample)
            for st in statuses[link.index]:
                link.devices.sender.send(st)

    # --- runs ------------------------------------------------------------------------------------

    def run(self) -> HilResult:
        """Run the scenario to its end in the configured time mode (daemons must be up)."""
        if not self._opened:
            raise RuntimeError("open() the simulator (and start the daemons) first")
        tel = self.options.telemetry
        if tel is not None and tel.enabled:
            tel.log_world_static(self.scenario.walls, self.scenario.obstacles)
            ids = [r.id for r in self.scenario.robots]
            tel.log_robots(0.0, ids, self.world.pos[0], self.params.robot_radius,
                           self.world.goal[0], cycle=0)
        self.recording.add(0.0, self.world.pos[0], np.zeros(self.n, np.int64),
                           np.zeros((self.n, enc.N_DIRECTIONS), np.int64))
        t0 = time.perf_counter()
        if self.options.time_mode == "lockstep":
            self._run_lockstep()
        else:
            self._run_realtime()
        wall = time.perf_counter() - t0
        for link in self.links:
            self._drain_sniffer(link)
        summary = self.metrics.summary(wall)
        summary["bus"] = self.options.bus
        summary["time_mode"] = self.options.time_mode
        summary["hil"] = {"steps": self.steps, "warmup_steps": self.warmup_steps,
                          "timeouts": self.timing.timeouts,
                          "watchdog_trips": sum(lk.devices.counters.watchdog_trips for lk in self.links),
                          "commands_rejected": sum(lk.devices.counters.commands_rejected
                                                   for lk in self.links),
                          "configs_rejected": sum(lk.devices.counters.configs_rejected
                                                  for lk in self.links),
                          "speedup": round(self.metrics.sim_time / wall, 2) if wall > 0 else None}
        return HilResult(summary, self.recording, self.timing, self.device_report(), self.steps,
                         self.warmup_steps, self.log_paths)

    def device_report(self) -> list[dict]:
        out = []
        for link in self.links:
            c = link.devices.counters
            base = link.devices.base
            out.append({"robot": link.robot_id, "configs_ok": c.configs_ok,
                        "configs_rejected": c.configs_rejected, "commands_ok": c.commands_ok,
                        "commands_rejected": c.commands_rejected, "watchdog_trips": c.watchdog_trips,
                        "emcy_sent": c.emcy_sent, "base_state": base.state.name,
                        "heartbeat_goal_id": None if link.heartbeat is None else link.heartbeat.goal_id,
                        "heartbeat_state": None if link.heartbeat is None else link.heartbeat.state.name,
                        "heartbeat_goal_state": None if link.heartbeat is None
                        else link.heartbeat.goal_state.name,
                        "frames_unhandled": {f"0x{k:03X}": v for k, v in c.frames_unhandled.items()}})
        return out

    def _n_cycles(self) -> int:
        return int(math.ceil(self.scenario.duration / self.params.cycle - 1e-9))

    def _initial_device_frames(self) -> tuple[list[list], list[list]]:
        """Before step 0: one cycle of standstill samples and status (a full E2E window)."""
        enc_ = [[lk.devices.base.encoder_sample()] * self._ticks_per_cycle for lk in self.links]
        st = [[lk.devices.base.status()] * max(1, self._ticks_per_cycle // 2) for lk in self.links]
        return enc_, st

    def _world_cycle_due(self) -> bool:
        return (not self.stop_requested.is_set() and self.metrics.cycles < self._n_cycles()
                and not (self._started and self.world.reached[0, :self.n].all()))

    def _run_lockstep(self) -> None:
        T = self.params.cycle
        opt = self.options
        for link in self.links:
            link.sync.step_period = T
        encoders, statuses = self._initial_device_frames()
        k = 0
        while self._world_cycle_due():
            self._dev_time = k * T
            # 1. the device frames of step k, then SYNC(k)
            self._drain()
            self._send_device_status(encoders, statuses)
            sender_ids = self._sense_and_send()
            for link in self.links:
                link.reset_step()
            t_sync = time.monotonic()
            for link in self.links:
                link.sync.send(k)
            # 2. every robot's answer (or a timeout)
            pending = set(range(self.n))
            deadline_all = t_sync + opt.step_timeout
            deadline_absent = t_sync + opt.absent_timeout
            while pending:
                pending = {i for i in pending if not self.links[i].answered()}
                if not pending:
                    break
                now = time.monotonic()
                absent_only = all(self.links[i].misses >= 2 for i in pending)
                deadline = deadline_absent if absent_only else deadline_all
                if now >= deadline:
                    break
                self._pump(deadline - now)
            self.timing.step_response.add(time.monotonic() - t_sync)
            for link in self.links:
                if link.index in pending:
                    link.misses += 1
                    self.timing.timeouts += 1
                else:
                    link.misses = 0
            for link in self.links:
                self._drain_sniffer(link)
            # 3. advance: one cycle of base ticks; the world moves once it has started
            self._check_start()
            counted: list[list[np.ndarray]] = [[] for _ in self.links]
            statuses = [[] for _ in self.links]
            tick_vel = []
            for j in range(self._ticks_per_cycle):
                self._dev_time = k * T + j * TICK
                tick_vel.append(self._base_tick(self._dev_time))
                for link in self.links:
                    counted[link.index].append(link.devices.base.counted.copy())
                    if j % 2 == 1:
                        statuses[link.index].append(link.devices.base.status())
            self.steps += 1
            if self._started:
                before = self.world.pos[0].copy()
                res = self._move_world(tick_vel)
                self._stall_blocked(before, tick_vel, counted)
                self._after_cycle(res, sender_ids)
            else:
                self.warmup_steps += 1
            encoders = [[lk.devices.base.encoder_sample(c) for c in counted[lk.index]]
                        for lk in self.links]
            k += 1
        self._dev_time = k * T

    def _run_realtime(self) -> None:
        # in-process daemons and this loop share the GIL: how often a running thread hands it
        # over (restored afterwards); shorter than 5 ms interrupts daemons mid-cycle more often
        import sys

        previous = sys.getswitchinterval()
        sys.setswitchinterval(min(previous, self.options.switch_interval))
        try:
            self._realtime_loop()
        finally:
            sys.setswitchinterval(previous)

    def _realtime_loop(self) -> None:
        tpc = self._ticks_per_cycle
        t0 = time.monotonic() + 0.02
        tick = 0
        tick_vel: list[np.ndarray] = []
        sender_ids = np.zeros((self.n, enc.N_DIRECTIONS), np.int64)
        while True:
            deadline = t0 + tick * TICK
            while True:
                now = time.monotonic()
                rem = deadline - now
                if rem <= 0:
                    break
                self._dev_time = now - t0
                self._pump(rem)
            start = time.monotonic()
            late = start - deadline
            self.timing.ticks += 1
            self.timing.tick_lateness.add(late)
            if late >= TICK:
                self.timing.late_ticks += 1
            self._dev_time = tick * TICK
            # each LOCISS board reports on its own clock: robot i's in tick (i mod 4) of a
            # cycle; off the cycle boundary its window (sensed at the boundary) goes out first,
            # so that the board's timing does not depend on how much else this tick has to do
            phase = tick % tpc
            due = [lk for lk in self.links
                   if (lk.index % tpc if self.options.spread_locis else 0) == phase]
            if phase != 0:
                for link in due:
                    self._send_window(link)
            self._drain()
            if tick > 0:
                tick_vel.append(self._base_tick((tick - 1) * TICK))
            if phase == 0:
                if tick > 0:
                    self.steps += 1
                    self._check_start()  # a runtime that went ACTIVE in this cycle moved already
                    if self._started:
                        res = self._move_world(tick_vel)
                        self._after_cycle(res, sender_ids)
                    else:
                        self.warmup_steps += 1
                tick_vel = []
                self._check_start()
                if not self._world_cycle_due():
                    break
                sender_ids = self._sense()
                for link in due:
                    self._send_window(link)
            for link in self.links:
                link.devices.base.send_encoders()
                if tick % 2 == 0:
                    link.devices.base.send_status()
            for link in self.links:
                self._drain_sniffer(link)
            tick += 1
        self._dev_time = tick * TICK


# --- the CAN runner: simulator + daemons ------------------------------------------------------------

def robot_configs(scenario: Scenario, sim: HilSimulator, *, controller: str = "layered",
                  tables: str | Path | None = None, seed: int = 0, telemetry: str = "off",
                  recording_id: str | None = None, log: str | None = None,
                  greedy: bool = True) -> list:
    """One :class:`locirl_hw.runtime.RobotConfig` per robot, on the simulator's buses.

    The odometry frame is the world frame (``start`` = the scenario start).  The
    goal is sent over CAN at start (:meth:`HilSimulator.send_goals`, goal id 1,
    which the heartbeats then echo); it is also in the config, only because the
    daemon takes its power-on motion direction from the config goal (towards it,
    as the direct runner starts), and a goal that arrives later does not change
    it: without it, the first decision would see another goal sector.  The
    devices do not need the runtime's SYNC in real time, so ``sync_producer`` is
    off.
    """
    from locirl_hw.runtime import RobotConfig

    out = []
    for i, spec in enumerate(scenario.robots):
        out.append(RobotConfig(
            robot_id=spec.id, bus=sim.daemon_bus(i), time_mode=sim.options.time_mode,
            controller=controller, tables=None if tables is None else str(Path(tables).resolve()),
            greedy=greedy,
            seed=seed, start=(float(spec.start[0]), float(spec.start[1])),
            heading=math.degrees(spec.heading),
            goal=(float(spec.goal[0]), float(spec.goal[1])), goal_tolerance=scenario.params.goal_tolerance,
            comm_range=scenario.params.comm_range, robot_radius=scenario.params.robot_radius,
            ir_loss=scenario.params.ir_loss, cycle=scenario.params.cycle, sync_producer=False, telemetry=telemetry,
            recording_id=recording_id, log=log, log_level="error" if log is None else "warning"))
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def config_toml(config) -> str:
    """The TOML file ``locirl run --config`` reads for ``config`` (a RobotConfig)."""
    d = config.as_dict()
    lines = []
    for key in ("robot_id", "bus", "time_mode", "controller", "tables", "greedy", "unstick_after", "shield",
                "sidestep", "wall_follow", "ranging", "seed", "start", "heading", "goal", "goal_tolerance", "comm_range", "robot_radius",
                "ir_loss",
                "cycle", "sync_producer", "sync_period",
                "align_to_locis", "telemetry", "recording_id", "log", "log_level", "summary_period"):
        v = d.get(key)
        if key == "log" and v is None:
            v = ""
        if v is None:
            continue
        lines.append(f"{key} = {_toml_value(v)}")
    b = d["base"]
    lines.append("")
    lines.append("[base]")
    for key in ("wheels", "mount_angles", "wheel_distance", "wheel_radius", "ticks_per_rev", "hold_heading",
                "wheel_speed_limit", "command_period", "command_timeout"):
        lines.append(f"{key} = {_toml_value(b[key])}")
    lines.append("")
    lines.append("[watchdog]")
    lines.append(f"locis_silent_cycles = {config.locis_silent_cycles}")
    lines.append(f"encoder_stale_s = {_toml_value(config.encoder_stale_s)}")
    return "\n".join(lines) + "\n"


class InProcessDaemons:
    """The robots' daemons as :class:`locirl_hw.runtime.RobotDaemon` objects in this process."""

    def __init__(self, configs: list, telemetry: Any = None) -> None:
        from locirl_hw.runtime import RobotDaemon

        self.daemons = [RobotDaemon(c, telemetry=telemetry) for c in configs]

    def start(self) -> None:
        for d in self.daemons:
            d.start()

    def alive(self) -> bool:
        return all(d.running for d in self.daemons)

    def stop(self) -> None:
        for d in self.daemons:
            try:
                d.stop()
            except Exception:  # noqa: BLE001 - stop the others anyway
                pass

    def summaries(self) -> list[dict]:
        return [d.summary() for d in self.daemons]


def _cli_has_run() -> bool:
    from locirl_hw.cli import build_parser

    parser = build_parser()
    for action in parser._subparsers._group_actions:  # type: ignore[union-attr]
        if "run" in getattr(action, "choices", {}):
            return True
    return False


class ProcessDaemons:
    """One ``locirl run --config FILE`` process per robot; configs and logs in ``workdir``."""

    def __init__(self, configs: list, workdir: str | Path) -> None:
        import sys

        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.configs = configs
        self.paths = []
        for c in configs:
            p = self.workdir / f"{c.name}.toml"
            p.write_text(config_toml(c))
            self.paths.append(p)
        self.procs: list = []
        self._python = sys.executable

    def command(self, path: Path) -> list[str]:
        """``locirl run --config PATH`` (as ``python -m locirl_hw.cli``, so no PATH lookup)."""
        if _cli_has_run():
            return [self._python, "-m", "locirl_hw.cli", "run", "--config", str(path)]
        # the CLI without its run subcommand (yet): the same entry point it calls
        return [self._python, "-c", "import sys; from locirl_hw.runtime import run_daemon; "
                "sys.exit(run_daemon(sys.argv[1]))", str(path)]

    def start(self) -> None:
        import subprocess

        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        for c, p in zip(self.configs, self.paths):
            err = open(self.workdir / f"{c.name}.stderr", "wb")
            self.procs.append(subprocess.Popen(self.command(p), stdin=subprocess.DEVNULL,
                                               stdout=err, stderr=subprocess.STDOUT, env=env))
            err.close()

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs)

    def kill(self, i: int, sig: int) -> None:
        self.procs[i].send_signal(sig)

    def stop(self, timeout: float = 10.0) -> list[int | None]:
        import signal
        import subprocess

        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes = []
        deadline = time.monotonic() + timeout
        for p in self.procs:
            try:
                codes.append(p.wait(timeout=max(0.1, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                p.kill()
                codes.append(p.wait())
        return codes

    def stderr(self, i: int) -> str:
        return (self.workdir / f"{self.configs[i].name}.stderr").read_text(errors="replace")


def _override(configs: list, overrides: dict[str, Any] | None) -> list:
    import dataclasses

    return configs if not overrides else [dataclasses.replace(c, **overrides) for c in configs]


def run_hil(scenario: Scenario, *, controller: str = "layered", tables: str | Path | None = None,
            bus: str = "virtual", processes: bool = False, time_mode: str = "lockstep",
            telemetry: str = "off", seed: int = 0, log_dir: str | Path | None = None,
            workdir: str | Path | None = None, options: HilOptions | None = None,
            ready_timeout: float = 60.0, greedy: bool = True,
            config_overrides: dict[str, Any] | None = None,
            on_started: Callable[[HilSimulator, Any], None] | None = None) -> HilResult:
    """Run ``scenario`` end to end through the real stack: emulated devices, one CAN bus per
    robot, one daemon per robot (in this process, or ``processes=True``: one ``locirl run``
    process each, over the socketcand gateway or SocketCAN).

    ``telemetry`` is a spec string (:func:`locirl_hw.telemetry.parse_spec`); the simulator
    logs the ground truth, every daemon its own view, all under one recording id.  With
    ``save:PATH`` in-process daemons log into the simulator's file, processes write
    ``PATH.robot<id>.rrd`` files beside it.  ``on_started(sim, daemons)`` is called once the
    daemons are up (tests use it to inject faults).  ``config_overrides`` replaces fields
    of every robot's :class:`~locirl_hw.runtime.RobotConfig` (e.g. ``align_to_locis``).  The summary gets a ``controller`` entry
    and, under ``daemons``, each daemon's final counters (in-process runs).
    """
    import tempfile

    from locirl_hw.telemetry import new_recording_id, open_telemetry, parse_spec

    if processes and bus == "virtual":
        raise ValueError("daemon processes cannot join in-process virtual buses: use "
                         "bus='socketcand' (or 'socketcan')")
    import dataclasses

    opts = dataclasses.replace(options or HilOptions(), bus=bus, time_mode=time_mode, seed=seed,
                               **({} if log_dir is None else {"log_dir": Path(log_dir)}))
    spec = parse_spec(telemetry)
    if spec.kind == "save":  # the daemons' config files live elsewhere: no relative paths
        spec = parse_spec(f"save:{Path(spec.target).resolve()}")
    recording_id = new_recording_id()
    tel = open_telemetry(spec, recording_id=recording_id) if spec.enabled else None
    opts.telemetry = tel
    tmp = None
    try:
        with HilSimulator(scenario, opts) as sim:
            sim.metrics.controller = controller
            if processes:
                if workdir is None:
                    tmp = tempfile.TemporaryDirectory(prefix="locirl-hil-")
                    workdir = tmp.name
                configs = robot_configs(scenario, sim, controller=controller, tables=tables,
                                        seed=seed, telemetry=str(spec), recording_id=recording_id,
                                        log=str(Path(workdir) / "daemons.log"), greedy=greedy)
                configs = _override(configs, config_overrides)
                daemons = ProcessDaemons(configs, workdir)
            else:
                configs = robot_configs(scenario, sim, controller=controller, tables=tables,
                                        seed=seed, recording_id=recording_id, log=None,
                                        greedy=greedy)
                configs = _override(configs, config_overrides)
                daemons = InProcessDaemons(configs, telemetry=tel)
            try:
                daemons.start()
                try:
                    sim.wait_ready(ready_timeout, alive=daemons.alive)
                except (RuntimeError, TimeoutError) as exc:
                    if isinstance(daemons, ProcessDaemons):
                        tails = "\n".join(f"--- robot {c.robot_id}:\n{daemons.stderr(i)[-2000:]}"
                                          for i, c in enumerate(daemons.configs))
                        raise HilError(f"{exc}; daemon output:\n{tails}") from exc
                    raise HilError(str(exc)) from exc
                sim.send_goals()
                if on_started is not None:
                    on_started(sim, daemons)
                result = sim.run()
                if isinstance(daemons, InProcessDaemons):
                    result.summary["daemons"] = [
                        {"robot": d.config.robot_id, "state": s["state"], "decisions": s["decisions"],
                         "stalled_decisions": s["stalled_decisions"],
                         "shielded_decisions": s["shielded_decisions"],
                         "sidestepped_decisions": s["sidestepped_decisions"],
                         "following_decisions": s["following_decisions"],
                         "timing": s["timing"], "odometry": s["odometry"]}
                        for d, s in zip(daemons.daemons, daemons.summaries())]
                return result
            finally:
                daemons.stop()  # while their buses are still there
    finally:
        if tel is not None:
            tel.close()
        if tmp is not None:
            tmp.cleanup()


def write_outputs(out: str | Path, scenario: Scenario, result: HilResult) -> list[Path]:
    """summary.json, the trajectory PNG (Fig. 17 style) and the communication log (Fig. 18
    style: ``<name>_commlog.png``, ``.csv`` and ``.txt``) of a finished run; the CAN logs and
    the .rrd were written during the run.  Returns every file of the run in ``out``."""
    import json

    from locirl_hw.plots import plot_trajectories

    from . import commlog

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec = result.recording
    written = [out / "summary.json"]
    written[0].write_text(json.dumps(result.summary, indent=2) + "\n")
    written.append(plot_trajectories(
        out / f"{scenario.name}_trajectories.png",
        f"{scenario.name} ({result.summary['controller']}, HIL {result.summary['time_mode']})",
        rec.robot_ids, rec.times, rec.positions,
        [r.start for r in scenario.robots], [r.goal for r in scenario.robots],
        walls=[(w.start, w.end) for w in scenario.walls],
        obstacles=[(o.center, o.radius) for o in scenario.obstacles],
        radius=scenario.params.robot_radius))
    spans = commlog.reception_spans(rec, scenario.params.cycle)
    written.append(commlog.write_csv(out / f"{scenario.name}_commlog.csv", spans))
    txt = out / f"{scenario.name}_commlog.txt"
    txt.write_text(commlog.format_spans(spans, rec.robot_ids) + "\n")
    written.append(txt)
    written.append(commlog.plot_timeline(out / f"{scenario.name}_commlog.png", spans, rec.robot_ids,
                                         rec.times[-1] if rec.times else 0.0,
                                         title=f"{scenario.name} communication log"))
    return written
