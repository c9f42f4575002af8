"""The simulator side of a run: the world, the devices and one bus per robot, stepped in a time mode."""

from __future__ import annotations

import itertools
import math
import os
import secrets
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from drivers.codec import Codec
from drivers.messages import RuntimeState
from drivers.secoc import KEY_BYTES
from locirl_hw import encoding as enc
from locirl_hw.observation import ChannelReport, Reception
from locirl_hw.params import SPEED_LEVELS

from ..emulators import RobotDevices
from ..metrics import RunMetrics
from ..runner import Recording, world_from_scenario
from ..scenario import Scenario
from .links import RobotLink, open_bus
from .lockstep import run_lockstep
from .options import TICK, HilOptions
from .realtime import run_realtime
from .results import HilResult, TimingStats

if TYPE_CHECKING:
    from ..socketcand_gateway import SocketcandGateway

_instance_counter = itertools.count()


class HilSimulator:
    """The simulator side of one hardware-in-the-loop run (see the module doc).

    Each robot's bus has a reader thread of its own that fills that bus's queue
    (:attr:`RobotLink.rx`); the coordinator takes the queues in turn, at most
    :attr:`RX_BATCH` frames of one bus before the next bus's, so that a flood on one bus
    (python-can's ``virtual`` interface has no bit rate to limit it) neither delays the
    other robots' frames nor the simulator's ticks: a queue holds at most
    :attr:`RX_QUEUE_FRAMES` frames and the frames beyond are dropped and counted per bus
    (``rx_overruns``), as a CAN controller's receive FIFO overruns.

    Use: ``sim = HilSimulator(scenario, options); sim.open()``, start the daemons
    on ``sim.daemon_bus(i)``, ``result = sim.run()``, ``sim.close()`` (or use it as
    a context manager around everything).
    """

    #: frames one bus's queue holds: more than a saturated 1 Mbit/s bus carries in a 50 ms tick
    RX_QUEUE_FRAMES = 1024
    #: frames of one bus handled in a turn before the next bus's
    RX_BATCH = 32

    def __init__(self, scenario: Scenario, options: HilOptions | None = None) -> None:
        self.scenario = scenario
        self.options = options or HilOptions()
        self.params = scenario.params
        self.world = world_from_scenario(scenario, seed=self.options.seed)
        self._rng_state: Mapping[str, Any] | None = None
        self.n = len(scenario.robots)
        self.codec = Codec()
        self.links: list[RobotLink] = []
        self.gateway: SocketcandGateway | None = None
        #: set by a reader thread when its bus's queue gets a frame (the coordinator waits on it)
        self._arrived = threading.Event()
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
        self.on_cycle: Callable[[HilSimulator, Any], None] | None = None
        prefix = f"locirl-{os.getpid()}-{next(_instance_counter)}"
        self._channels = [f"{prefix}-r{r.id}" for r in scenario.robots]
        if self.options.bus == "socketcan":
            chans = self.options.socketcan_channels or tuple(f"vcan{i}" for i in range(self.n))
            if len(chans) < self.n:
                raise ValueError(f"{self.n} robots need {self.n} SocketCAN channels, got {list(chans)}")
            self._channels = list(chans[: self.n])

    # --- buses -----------------------------------------------------------------------

    def open(self) -> HilSimulator:
        """Open every robot's bus, the emulators, the gateway (socketcand) and the readers."""
        if self._opened:
            return self
        opt = self.options
        iface = "socketcan" if opt.bus == "socketcan" else "virtual"
        rngs = np.random.default_rng(opt.seed + 7919).spawn(self.n)
        model = opt.base_model.for_command_period(self.params.cycle) if opt.time_mode == "lockstep" else opt.base_model
        try:
            for i, (spec, chan) in enumerate(zip(self.scenario.robots, self._channels)):
                bus = open_bus(iface, chan)
                sniffer = None
                if opt.log_dir is not None:
                    sniffer = open_bus(iface, chan)
                # SecOC: one fresh key per robot bus, for its devices, its daemon and this simulator
                # (the lock-step SYNC master and the operator that sends goals)
                key = secrets.token_bytes(KEY_BYTES) if opt.secoc else None
                devices = RobotDevices(
                    bus, self.params, model, codec=Codec(self.codec.protocol), rng=rngs[i], secoc_key=key
                )
                link = RobotLink(i, spec.id, chan, bus, sniffer, devices, Codec(self.codec.protocol), secoc_key=key)
                if sniffer is not None:
                    assert opt.log_dir is not None  # a sniffer is opened only with a log directory
                    Path(opt.log_dir).mkdir(parents=True, exist_ok=True)
                    path = Path(opt.log_dir) / f"{self.scenario.name}_r{spec.id}.log"
                    link.logger = can.Logger(str(path))
                    self._log_paths.append(path)
                self.links.append(link)
            if opt.bus == "socketcand":
                from ..socketcand_gateway import SocketcandGateway

                self.gateway = SocketcandGateway(channels=self._channels).start()
        except Exception:
            self.close()
            raise
        if opt.time_mode == "realtime":
            # the world's compiled kernels load on their first call (a few hundred ms of file
            # reads and imports): here, before any thread competes for the interpreter and before
            # the wall clock runs, on a world of its own (the run's generator draws nothing)
            world_from_scenario(self.scenario, seed=opt.seed).sense()
        for link in self.links:
            t = threading.Thread(target=self._reader, args=(link,), daemon=True, name=f"hil-reader-r{link.robot_id}")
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

    def _reader(self, link: RobotLink) -> None:
        bus, rx, stop, arrived = link.bus, link.rx, self._stop, self._arrived
        limit = self.RX_QUEUE_FRAMES
        while not stop.is_set():
            try:
                msg = bus.recv(timeout=0.1)
            except (can.CanError, OSError, ValueError):
                if stop.is_set():
                    return
                time.sleep(0.01)
                continue
            if msg is None:
                continue
            if len(rx) >= limit:
                link.rx_overruns += 1  # only this thread writes it
                continue
            rx.append((msg, time.monotonic()))
            arrived.set()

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

    def __enter__(self) -> HilSimulator:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def log_paths(self) -> list[Path]:
        return list(self._log_paths)

    # --- frames in ---------------------------------------------------------------------

    def _handle(self, link: RobotLink, msg: can.Message, wall: float) -> None:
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
                if link.heartbeat_wall is not None and self._started and self.options.time_mode == "realtime":
                    dt = wall - link.heartbeat_wall
                    self.timing.daemon_cycles += 1
                    self.timing.period_jitter.add(abs(dt - self.params.cycle))
                    if dt > 1.5 * self.params.cycle:
                        self.timing.missed_cycles += 1
                link.heartbeat = rx.record  # type: ignore[assignment]
                link.heartbeat_wall = wall
                link.got_hb = True

    def _turn(self, budget: int) -> int:
        """Hand at most ``budget`` queued frames of each bus to its devices, bus after bus, in
        each bus's arrival order; returns how many were handled."""
        handled = 0
        for link in self.links:
            rx = link.rx
            for _ in range(min(budget, len(rx))):
                msg, wall = rx.popleft()
                self._handle(link, msg, wall)
                handled += 1
        return handled

    def _pump(self, timeout: float) -> bool:
        """One turn over the buses' queues (:attr:`RX_BATCH` frames of each at most), waiting up
        to ``timeout`` s for a frame if all are empty; False if none came."""
        if self._turn(self.RX_BATCH):
            return True
        if timeout <= 0:
            return False
        self._arrived.clear()
        if not any(link.rx for link in self.links):  # a frame that came before the clear
            self._arrived.wait(timeout)
        return self._turn(self.RX_BATCH) > 0

    def _drain(self) -> None:
        """Handle what the queues hold now, not what a flooded bus keeps adding meanwhile."""
        for link in self.links:
            rx = link.rx
            for _ in range(len(rx)):
                msg, wall = rx.popleft()
                self._handle(link, msg, wall)

    def _drain_sniffer(self, link: RobotLink) -> None:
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
            link.window = tuple(
                ChannelReport(Reception(kind[i][k]), sid[i][k], code[i][k], spd[i][k])
                if kind[i][k]
                else ChannelReport()
                for k in range(enc.N_DIRECTIONS)
            )
        return sensing.sender_id[0].copy()

    def _send_window(self, link: RobotLink) -> None:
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
            pts = np.stack(
                [
                    np.stack([np.interp(x, np.arange(T + 1), cum[:, i, a]) for a in range(2)], axis=-1)
                    for i in range(self.n)
                ],
                axis=1,
            )
            vel = (np.diff(pts, axis=0) * (T / S))[:, None]
        return w.step_velocity(vel)

    def _stall_blocked(self, before: np.ndarray, tick_vel: list[np.ndarray], counted: list[list[np.ndarray]]) -> None:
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
        beh = np.array(
            [
                lk.heartbeat.behaviour if lk.heartbeat is not None and lk.heartbeat.behaviour is not None else enc.STOP
                for lk in self.links
            ],
            dtype=np.int64,
        )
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
        if (
            any(lk.heartbeat is not None and lk.heartbeat.state == RuntimeState.ACTIVE for lk in self.links)
            or self.warmup_steps >= self.options.max_warmup_steps
        ):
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
            tel.log_robots(0.0, ids, self.world.pos[0], self.params.robot_radius, self.world.goal[0], cycle=0)
        self.recording.add(
            0.0, self.world.pos[0], np.zeros(self.n, np.int64), np.zeros((self.n, enc.N_DIRECTIONS), np.int64)
        )
        t0 = time.perf_counter()
        if self.options.time_mode == "lockstep":
            run_lockstep(self)
        else:
            run_realtime(self)
        wall = time.perf_counter() - t0
        for link in self.links:
            self._drain_sniffer(link)
        summary = self.metrics.summary(wall)
        summary["bus"] = self.options.bus
        summary["time_mode"] = self.options.time_mode
        summary["hil"] = {
            "steps": self.steps,
            "warmup_steps": self.warmup_steps,
            "timeouts": self.timing.timeouts,
            "watchdog_trips": sum(lk.devices.counters.watchdog_trips for lk in self.links),
            "commands_rejected": sum(lk.devices.counters.commands_rejected for lk in self.links),
            "configs_rejected": sum(lk.devices.counters.configs_rejected for lk in self.links),
            "rx_overruns": sum(lk.rx_overruns for lk in self.links),
            "speedup": round(self.metrics.sim_time / wall, 2) if wall > 0 else None,
        }
        return HilResult(
            summary, self.recording, self.timing, self.device_report(), self.steps, self.warmup_steps, self.log_paths
        )

    def device_report(self) -> list[dict]:
        out = []
        for link in self.links:
            c = link.devices.counters
            base = link.devices.base
            out.append(
                {
                    "robot": link.robot_id,
                    "configs_ok": c.configs_ok,
                    "configs_rejected": c.configs_rejected,
                    "commands_ok": c.commands_ok,
                    "commands_rejected": c.commands_rejected,
                    "watchdog_trips": c.watchdog_trips,
                    "emcy_sent": c.emcy_sent,
                    "rx_overruns": link.rx_overruns,
                    "base_state": base.state.name,
                    "heartbeat_goal_id": None if link.heartbeat is None else link.heartbeat.goal_id,
                    "heartbeat_state": None if link.heartbeat is None else link.heartbeat.state.name,
                    "heartbeat_goal_state": None if link.heartbeat is None else link.heartbeat.goal_state.name,
                    "frames_unhandled": {f"0x{k:03X}": v for k, v in c.frames_unhandled.items()},
                }
            )
        return out

    def _n_cycles(self) -> int:
        return int(math.ceil(self.scenario.duration / self.params.cycle - 1e-9))

    def _initial_device_frames(self) -> tuple[list[list], list[list]]:
        """Before step 0: one cycle of standstill samples and status (a full E2E window)."""
        enc_ = [[lk.devices.base.encoder_sample()] * self._ticks_per_cycle for lk in self.links]
        st = [[lk.devices.base.status()] * max(1, self._ticks_per_cycle // 2) for lk in self.links]
        return enc_, st

    def _world_cycle_due(self) -> bool:
        return (
            not self.stop_requested.is_set()
            and self.metrics.cycles < self._n_cycles()
            and not (self._started and self.world.reached[0, : self.n].all())
        )
