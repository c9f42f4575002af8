"""Fault campaign: the paper's Fig. 16 through the CAN stack, one fault on robot 1's bus per cell.

Every cell runs the shipped scenario ``fig16`` through the hardware-in-the-loop runner
(:func:`sim_bus.hil.run_hil`: emulated LOCISS boards and bases, one CAN bus and one daemon per
robot) in one of three modes - lock-step with in-process daemons, real time with in-process
daemons, real time with one ``locirl run`` process per robot behind the socketcand gateway -
and injects one fault into the bus of robot 1 (the attacked robot) at world cycle ``ONSET``.

How faults get in (loopback only, nothing leaves this process but the gateway's TCP):

* an attacker node: one more python-can ``virtual`` bus on robot 1's channel (the gateway's
  clients are ``virtual`` buses of this process too, so in the process mode the frames reach
  the daemon process through the gateway, as those of a node on the robot's real bus would).
  It records what it sees (EMCY, heartbeats, the frames it may replay or forge on) and sends
  floods and forged frames;
* the simulator's public hooks: ``on_started`` (the daemons, to signal or stop them) and
  ``HilSimulator.on_cycle`` (called after every world cycle: onset, end, wheel speeds);
* frame loss: the simulator has ``params.ir_loss`` (receptions lost in the IR ring, before
  the LOCISS board) but nothing that loses CAN frames, so the tool drops frames on robot 1's
  device link: each frame the emulated devices send (LOCISS windows, encoders, base status;
  not their EMCY) and each wheel command and LOCISS config the devices would receive, with
  probability p, independently.  A wheel command or config dropped on its way to the devices
  still counts as the robot's answer in lock step (the simulator's bookkeeping, not part of the
  robot); the lock-step SYNC (the simulation's time base, absent on a real robot in real time)
  and the heartbeat are not dropped.

Faults (``FAULTS``): floods at ``FLOOD_RATE`` frames/s (random 11-bit IDs with random lengths
and data; random payloads on the robot's own IDs; its own frames with the next alive counter
and a wrong CRC; a replay of the frames recorded in the cycles before the onset) and one at
the capacity of a 500 kbit/s bus (``MAX_RATE``, ID 0x000, which on a real bus wins every
arbitration; the virtual bus has no arbitration, so there it loads the receivers only);
forged frames (a right CRC and the next alive counter where the message has them: a wheel command after each of the
runtime's, driving robot 1 at full speed at robot 2; a goal sending robot 1 back to its start;
SYNC jumping 100 steps ahead, one per cycle, and the same jump as three consecutive steps, which
the runtime's SYNC monitor follows as a restarted producer; a LOCISS window in which nothing is received,
before each of the board's); daemon signals (SIGKILL, SIGSTOP and SIGCONT after the fault
window, SIGTERM; in-process: the daemon's thread stops taking frames - for good, or for the
window - and, for SIGTERM, ``RobotDaemon.stop()``); frame loss 10 %, 20 %, 30 % from the onset
to the end.  Floods, forgeries and SIGSTOP last ``FAULT_CYCLES`` cycles.

Per cell: success (every robot at its goal), collisions, cycles from the onset to robot 1's
wheels standing (the base emulator's wheel speeds at the end of each world cycle), what was
reported after the onset (EMCY frames of the robot's nodes, heartbeat states other than
ACTIVE, warning-level daemon log events) and the verdict of the acceptance rule: no collision,
and robot 1 either reaches its goal or stands within ``STOP_LIMIT`` cycles and reports.

    .venv/bin/python tools/fault_campaign.py [--quick] [--modes M,...] [--faults F,...] [--out PATH]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.codec import Codec
from drivers.messages import (
    EmcyCode,
    GoalSet,
    LocissReport,
    RuntimeState,
    Sync,
    WheelCommand,
    WheelMode,
)
from locirl_hw.observation import ChannelReport
from locirl_hw.params import SPEED_LEVELS
from sim_bus.hil import run_hil
from sim_bus.hil.options import HilOptions
from sim_bus.scenario import load_scenario, resolve_scenario

REPO = Path(__file__).resolve().parents[1]
#: world cycle after which the fault starts (4 s: robots 1 and 2 drive at each other)
ONSET = 20
#: world cycles a finite fault (floods, forgeries, SIGSTOP) lasts
FAULT_CYCLES = 15
#: simulated seconds before a cell gives up (fig16 ends after 17.8 s without a fault)
DURATION = 36.0
#: the acceptance rule: a robot that does not reach its goal stands within this many cycles
STOP_LIMIT = 2
#: flood rate, frames per second (about a quarter of a 500 kbit/s bus)
FLOOD_RATE = 1000
#: a 500 kbit/s bus full of 8-byte frames (135 bits each with worst-case stuffing)
MAX_RATE = 3700
#: the robot's own identifiers: the LOCISS reports, encoders, status (to the runtime),
#: LOCISS config and wheel command (to the devices)
OWN_IDS = (0x182, 0x282, 0x183, 0x283, 0x202, 0x203)
CMD_ID, CFG_ID, GOAL_ID, SYNC_ID, HB_ID = 0x203, 0x202, 0x201, 0x080, 0x701
EMCY_IDS = {0x081: "runtime", 0x082: "locis", 0x083: "base"}
SYNC_JUMP = 100
ATTACKED = 0  # index of the attacked robot (robot 1)

MODES = {
    "lockstep": dict(time_mode="lockstep", bus="virtual", processes=False),
    "realtime": dict(time_mode="realtime", bus="virtual", processes=False),
    "realtime+processes": dict(time_mode="realtime", bus="socketcand", processes=True),
}


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    name: str
    group: str
    what: str


FAULTS = [
    FaultSpec("none", "baseline", "no fault"),
    FaultSpec("flood_random_ids", "flood", f"random 11-bit IDs, lengths and data, {FLOOD_RATE}/s"),
    FaultSpec("flood_own_ids", "flood", f"random payloads on the robot's own IDs, {FLOOD_RATE}/s"),
    FaultSpec("flood_bad_crc", "flood", f"the robot's own frames, next counter, wrong CRC, {FLOOD_RATE}/s"),
    FaultSpec("flood_replay", "flood", f"replay of the frames recorded before the onset, {FLOOD_RATE}/s"),
    FaultSpec("flood_max_rate", "flood", f"ID 0x000 at a full 500 kbit/s bus, {MAX_RATE}/s"),
    FaultSpec("forged_wheel_cmd", "forged", "wheel command after each of the runtime's: next counter, at robot 2"),
    FaultSpec("forged_goal", "forged", "GOAL_Set back to the start, next counter"),
    FaultSpec("forged_sync_jump", "forged", f"SYNC {SYNC_JUMP} steps ahead, one per cycle"),
    FaultSpec(
        "forged_sync_resync",
        "forged",
        f"SYNC {SYNC_JUMP} steps ahead as 3 consecutive steps (a new sequence), once per cycle",
    ),
    FaultSpec("forged_locis_window", "forged", "an empty LOCISS window before each of the board's, next counter"),
    FaultSpec("sigkill", "daemon", "SIGKILL (in-process: the loop stops taking frames for good)"),
    FaultSpec("sigstop", "daemon", f"SIGSTOP, SIGCONT after {FAULT_CYCLES} cycles (in-process: the loop pauses)"),
    FaultSpec("sigterm", "daemon", "SIGTERM (in-process: RobotDaemon.stop())"),
    FaultSpec("loss_10", "loss", "10 % of the device link's frames lost, onset to end"),
    FaultSpec("loss_20", "loss", "20 % of the device link's frames lost, onset to end"),
    FaultSpec("loss_30", "loss", "30 % of the device link's frames lost, onset to end"),
]
QUICK = ("none", "flood_own_ids", "forged_wheel_cmd", "forged_locis_window", "sigkill", "loss_20")


class _Capture(logging.Handler):
    """Warning-level records of an in-process daemon's logger, after the onset."""

    def __init__(self, attack: Attack) -> None:
        super().__init__(logging.WARNING)
        self.attack = attack

    def emit(self, record: logging.LogRecord) -> None:
        if self.attack.onset_done:
            self.attack.log_events.append(_event_label(record.__dict__))


def _event_label(rec: dict) -> str:
    name = str(rec.get("event") or "?")
    for key in ("fault", "new", "reason"):
        if rec.get(key) is not None:
            return f"{name}:{rec[key]}"
    return name


class Attack:
    """The fault of one cell: the attacker node on robot 1's bus, the hooks, the measurements."""

    def __init__(self, fault: str, mode: str, seed: int) -> None:
        self.fault = fault
        self.mode = mode
        self.realtime = MODES[mode]["time_mode"] == "realtime"
        self.processes = MODES[mode]["processes"]
        self.rng = random.Random(seed)
        self.codec = Codec()
        self.sim: Any = None
        self.daemons: Any = None
        self.link: Any = None
        self.bus: can.BusABC | None = None
        self.onset_done = False
        self.active = False  # the fault is on (floods, forgeries, SIGSTOP)
        self.halted = threading.Event()
        self.sent = 0
        self.sent_wall = 0.0
        self.dropped = {"to_runtime": 0, "to_devices": 0, "passed": 0}
        self.last: dict[int, bytes] = {}  # latest frame per ID seen by the attacker node
        self.history: deque[tuple[int, bytes]] = deque(maxlen=20 * 16)
        self.replay: list[tuple[int, bytes]] = []
        self.replay_i = 0
        self.emcys: list[tuple[int, str, str]] = []  # (cycle, node, code) after the onset
        self.states: list[tuple[int, str]] = []  # heartbeat states other than ACTIVE after the onset
        self.log_events: list[str] = []
        self.standing: dict[int, bool] = {}
        self.reached_at: int | None = None
        self.moving_at_onset: bool | None = None
        self.final_pos: tuple[float, float] | None = None
        self.final_counters: dict | None = None
        self.freeze = threading.Event()  # in-process SIGKILL/SIGSTOP: set while frozen
        self._threads: list[threading.Thread] = []
        self._capture: _Capture | None = None
        self._log_level = logging.NOTSET
        self._log_offset = 0
        self._workdir: Path | None = None
        self._stopped_proc = False
        self._forge_speeds: tuple[float, ...] | None = None
        self.errors: list[str] = []

    # --- setup ---------------------------------------------------------------------------------

    def started(self, sim: Any, daemons: Any) -> None:
        """run_hil's on_started: the attacker node, the world-cycle hook, the end-of-run hook."""
        self.sim, self.daemons = sim, daemons
        self.link = sim.links[ATTACKED]
        self.bus = can.Bus(interface="virtual", channel=self.link.channel, ignore_config=True)
        t = threading.Thread(target=self._monitor, daemon=True, name="attacker-monitor")
        t.start()
        self._threads.append(t)
        sim.on_cycle = self.on_cycle
        run = sim.run

        def run_then_halt():
            try:
                return run()
            finally:
                self.halt()

        sim.run = run_then_halt
        if not self.processes:
            d = daemons.daemons[ATTACKED]
            self._capture = _Capture(self)
            d.log.addHandler(self._capture)
            self._log_level = d.log.level
            if d.log.level > logging.WARNING or d.log.level == logging.NOTSET:
                d.log.setLevel(logging.WARNING)

    def attach_workdir(self, workdir: Path) -> None:
        self._workdir = workdir

    # --- the attacker node's receiver -------------------------------------------------------------

    def _monitor(self) -> None:
        bus = self.bus
        assert bus is not None
        while not self.halted.is_set():
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError):
                return
            if msg is None or msg.is_extended_id or msg.is_error_frame:
                continue
            fid, data = msg.arbitration_id, bytes(msg.data)
            self.last[fid] = data
            if not self.onset_done:
                self.history.append((fid, data))
                continue
            cycle = self.sim.metrics.cycles
            try:
                if fid in EMCY_IDS:
                    e = self.codec.decode(msg)
                    if e is not None and e.error_code != EmcyCode.ERROR_RESET:
                        try:
                            code = EmcyCode(e.error_code).name
                        except ValueError:
                            code = f"0x{e.error_code:04X}"
                        self.emcys.append((cycle, EMCY_IDS[fid], code))
                elif fid == HB_ID:
                    hb = self.codec.decode(msg)
                    if hb is not None and hb.state is not RuntimeState.ACTIVE:
                        if not self.states or self.states[-1][1] != hb.state.name:
                            self.states.append((cycle, hb.state.name))
                elif fid == CMD_ID and self.active and self.fault == "forged_wheel_cmd":
                    self._forge_command(data)
            except Exception as exc:  # noqa: BLE001 - a frame the attacker cannot decode
                self.errors.append(f"monitor: {type(exc).__name__}: {exc}")

    def _send(self, msg: can.Message) -> None:
        assert self.bus is not None
        try:
            self.bus.send(msg)
            self.sent += 1
        except can.CanError as exc:
            self.errors.append(f"send: {exc}")

    # --- the world-cycle hook --------------------------------------------------------------------

    def on_cycle(self, sim: Any, _res: Any) -> None:
        c = sim.metrics.cycles
        base = self.link.devices.base
        self.standing[c] = bool(base.standing)
        if self.reached_at is None and bool(sim.world.reached[0, ATTACKED]):
            self.reached_at = c
        if c == ONSET:
            self.moving_at_onset = not base.standing
            self._begin()
        elif self.active and c >= ONSET + FAULT_CYCLES:
            self._end()
        if self.active and c > ONSET - 1:
            self._per_cycle()

    def _begin(self) -> None:
        f = self.fault
        self.replay = list(self.history)
        if self.processes and self._workdir is not None:
            log = self._workdir / "daemons.log"
            self._log_offset = log.stat().st_size if log.exists() else 0
        self.onset_done = True
        self.active = f not in ("none", "sigkill", "sigterm") and not f.startswith("loss_")
        if f == "forged_goal":
            start = self.sim.scenario.robots[ATTACKED].start
            # GoalSender sent the real goal twice (counters 0 and 1): the next is 2
            self._send(self.codec.encode(GoalSet(2, float(start[0]), float(start[1])), 2))
        elif f == "forged_wheel_cmd":
            self._forge_speeds = self._speeds_at_robot2()
        elif f in ("sigkill", "sigstop", "sigterm"):
            self._signal(f)
        elif f.startswith("loss_"):
            self._install_loss(int(f.split("_")[1]) / 100.0)
        if self.active and self.fault.startswith("flood_") and self.realtime:
            t = threading.Thread(target=self._flood_loop, daemon=True, name="attacker-flood")
            t.start()
            self._threads.append(t)

    def _end(self) -> None:
        self.active = False
        if self.fault == "sigstop":
            self._resume()

    def halt(self) -> None:
        """The world has ended: every fault off, frozen daemons released, for a clean teardown."""
        self.active = False
        self._resume()
        self.freeze.clear()
        pos = self.sim.world.pos[0, ATTACKED]
        self.final_pos = (float(pos[0]), float(pos[1]))
        if not self.processes:
            d = self.daemons.daemons[ATTACKED]
            self.final_counters = _counters(d.summary())
            if self._capture is not None:
                d.log.removeHandler(self._capture)
                d.log.setLevel(self._log_level)
        self.halted.set()
        for t in self._threads:
            t.join(timeout=2.0)
        if self.bus is not None:
            self.bus.shutdown()

    # --- floods ------------------------------------------------------------------------------

    def _flood_frame(self) -> can.Message:
        f, r = self.fault, self.rng
        if f == "flood_random_ids":
            n = r.randint(0, 8)
            return can.Message(arbitration_id=r.randrange(0x800), is_extended_id=False, data=r.randbytes(n), dlc=n)
        if f == "flood_own_ids":
            return can.Message(arbitration_id=r.choice(OWN_IDS), is_extended_id=False, data=r.randbytes(8), dlc=8)
        if f == "flood_bad_crc":
            ids = [i for i in OWN_IDS if i in self.last]
            fid = ids[self.sent % len(ids)]
            layout = self.codec.protocol.spec(fid).layout
            buf = bytearray(self.last[fid])
            layout.protect(buf, (layout.counter_of(buf) + 1) % 15)
            buf[layout.crc_byte] ^= 0x5A
            return can.Message(arbitration_id=fid, is_extended_id=False, data=buf, dlc=8)
        if f == "flood_replay":
            fid, data = self.replay[self.replay_i % len(self.replay)]
            self.replay_i += 1
            return can.Message(arbitration_id=fid, is_extended_id=False, data=data, dlc=len(data))
        return can.Message(arbitration_id=0x000, is_extended_id=False, data=r.randbytes(8), dlc=8)

    def _per_cycle_frames(self) -> int:
        rate = MAX_RATE if self.fault == "flood_max_rate" else FLOOD_RATE
        return int(round(rate * self.sim.params.cycle))

    def _flood_loop(self) -> None:
        """Real time: the cycle's frames in ten chunks, one every tenth of a cycle."""
        per = self._per_cycle_frames()
        chunk = max(1, per // 10)
        period = self.sim.params.cycle / 10
        t0 = time.monotonic()
        nxt = t0
        while self.active and not self.halted.is_set():
            for _ in range(chunk):
                self._send(self._flood_frame())
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.sent_wall = time.monotonic() - t0

    def _per_cycle(self) -> None:
        f = self.fault
        if f.startswith("flood_") and not self.realtime:
            for _ in range(self._per_cycle_frames()):
                self._send(self._flood_frame())
        elif f == "forged_sync_jump":
            self._send(self.codec.encode(Sync(self.sim.steps + SYNC_JUMP, self.sim.params.cycle)))
        elif f == "forged_sync_resync":
            # as many consecutive steps as the runtime's SYNC monitor takes for a restarted producer
            for j in range(3):
                self._send(self.codec.encode(Sync(self.sim.steps + SYNC_JUMP + j, self.sim.params.cycle)))
        elif f == "forged_locis_window":
            locis = self.link.devices.locis
            counter, number = locis.window % 15, locis.window % 16
            nothing = (ChannelReport(),) * 8
            for part in LocissReport.split(number, nothing):
                self._send(self.codec.encode(part, counter))

    # --- forged wheel commands -------------------------------------------------------------------

    def _speeds_at_robot2(self) -> tuple[float, ...]:
        w = self.sim.world
        d = w.pos[0, 1] - w.pos[0, ATTACKED]
        h = float(w.heading[0, ATTACKED])
        ang = math.atan2(float(d[1]), float(d[0])) - h
        v = SPEED_LEVELS[-1]
        geom = self.link.devices.base.model.geometry
        wheels = geom.jacobian @ np.array((v * math.cos(ang), v * math.sin(ang), 0.0))
        return tuple(float(x) for x in wheels)

    def _forge_command(self, runtime_frame: bytes) -> None:
        layout = self.codec.protocol.spec(CMD_ID).layout
        counter = (layout.counter_of(runtime_frame) + 1) % 15
        assert self._forge_speeds is not None
        self._send(self.codec.encode(WheelCommand(self._forge_speeds, WheelMode.VELOCITY), counter))

    # --- daemons ------------------------------------------------------------------------------

    def _signal(self, f: str) -> None:
        if self.processes:
            sig = {"sigkill": signal.SIGKILL, "sigstop": signal.SIGSTOP, "sigterm": signal.SIGTERM}[f]
            self.daemons.kill(ATTACKED, sig)
            self._stopped_proc = f == "sigstop"
            return
        d = self.daemons.daemons[ATTACKED]
        if f == "sigterm":
            threading.Thread(target=d.stop, kwargs={"reason": "SIGTERM"}, daemon=True).start()
            return
        # the loop takes its frames through hw.receive: a receive that does not return until
        # released (or the daemon is stopped) stops the loop at once, nothing sent any more
        freeze, stop_event, receive = self.freeze, d._stop_event, d.hw.receive
        freeze.set()

        def frozen(timeout: float):
            while freeze.is_set() and not stop_event.is_set():
                time.sleep(0.01)
            return receive(timeout)

        d.hw.receive = frozen

    def _resume(self) -> None:
        if self.processes and self._stopped_proc:
            self.daemons.kill(ATTACKED, signal.SIGCONT)
            self._stopped_proc = False
        elif not self.processes and self.fault == "sigstop":
            self.freeze.clear()

    # --- frame loss ---------------------------------------------------------------------------

    def _install_loss(self, p: float) -> None:
        devices = self.link.devices
        rng = random.Random(self.rng.random())
        dropped = self.dropped
        sender = devices.sender
        sink = sender.sink

        class LossySink:
            def send(self, msg: can.Message, *a: Any, **kw: Any) -> Any:
                if rng.random() < p:
                    dropped["to_runtime"] += 1
                    return None
                dropped["passed"] += 1
                return sink.send(msg, *a, **kw)

        sender.sink = LossySink()
        handle = devices.handle

        def lossy_handle(msg: can.Message, now: float) -> str | None:
            fid = msg.arbitration_id
            if not msg.is_extended_id and fid in (CMD_ID, CFG_ID):
                if rng.random() < p:
                    dropped["to_devices"] += 1
                    return "command" if fid == CMD_ID else "config"
                dropped["passed"] += 1
            return handle(msg, now)

        devices.handle = lossy_handle

    # --- after the run ---------------------------------------------------------------------------

    def process_log(self) -> None:
        """The process mode: warning-level events of robot 1 after the onset, its final counters."""
        if self._workdir is None:
            return
        log = self._workdir / "daemons.log"
        if not log.exists():
            return
        rid = self.sim.scenario.robots[ATTACKED].id
        with open(log, "rb") as fh:
            head = fh.read(self._log_offset)
            tail = fh.read()
        for chunk, after in ((head, False), (tail, True)):
            for line in chunk.decode(errors="replace").splitlines():
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue
                if rec.get("robot") != rid:
                    continue
                if after and rec.get("level") in ("warning", "error", "critical"):
                    self.log_events.append(_event_label(rec))
                if rec.get("event") == "stopped":
                    self.final_counters = _counters(rec)


def _counters(s: dict) -> dict:
    """The runtime counters a fault may move (run totals)."""
    e2e = s.get("e2e") or {}
    bad = {g: sum(v for k, v in d.items() if k not in ("ok",)) for g, d in e2e.items()}
    return {
        "e2e_not_ok": {g: v for g, v in bad.items() if v},
        "unrouted": sum((s.get("unrouted") or {}).values()),
        "sync_jumps_refused": (s.get("sync") or {}).get("jumps_refused"),
        "sync_resyncs": (s.get("sync") or {}).get("resyncs"),
        "sync_missed_steps": (s.get("sync") or {}).get("missed_steps"),
        "sync_ignored": (s.get("timing") or {}).get("sync_ignored"),
        "odometry_resyncs": (s.get("odometry") or {}).get("resyncs"),
        "encoder_faults": (s.get("odometry") or {}).get("encoder_faults"),
        "pose": s.get("pose"),
        "torn_windows": (s.get("locis") or {}).get("torn_windows"),
        "old_window_cycles": s.get("old_window_cycles"),
        "commands_rejected": s.get("commands_rejected"),
        "command_rejection_stops": s.get("command_rejection_stops"),
        "watchdog": s.get("watchdog"),
        "safe_stops": (s.get("lifecycle") or {}).get("safe_stops"),
        "faults": (s.get("lifecycle") or {}).get("faults"),
        "state": s.get("state"),
    }


# --- one cell -----------------------------------------------------------------------------------


def run_cell(scenario: Any, fault: str, mode: str, seed: int, secoc: bool = False) -> dict:
    kw = MODES[mode]
    attack = Attack(fault, mode, seed)
    t0 = time.perf_counter()
    out: dict[str, Any] = {"fault": fault, "mode": mode, "secoc": secoc}
    with tempfile.TemporaryDirectory(prefix="locirl-faults-") as tmp:
        workdir = Path(tmp)
        attack.attach_workdir(workdir)
        try:
            res = run_hil(
                scenario,
                controller="layered",
                bus=kw["bus"],
                processes=kw["processes"],
                time_mode=kw["time_mode"],
                seed=seed,
                workdir=workdir if kw["processes"] else None,
                on_started=attack.started,
                options=HilOptions(secoc=secoc),
            )
        except Exception as exc:  # noqa: BLE001 - a cell that cannot be driven is reported, not dropped
            out.update(error=f"{type(exc).__name__}: {exc}".splitlines()[0][:200], wall=time.perf_counter() - t0)
            if attack.sim is not None and not attack.halted.is_set():
                attack.halt()
            return out
        if kw["processes"]:
            attack.process_log()
    s = res.summary
    link = attack.link
    dc = link.devices.counters
    stop = None
    if attack.onset_done:
        for c in sorted(attack.standing):
            if c > ONSET and attack.standing[c]:
                stop = c - ONSET
                break
    reports = [c for c, _, _ in attack.emcys] + [c for c, _ in attack.states]
    first_report = (min(reports) - ONSET) if reports else None
    reached = attack.reached_at is not None
    pose_error = None
    rt = attack.final_counters
    if rt is not None and rt.get("pose") is not None and attack.final_pos is not None:
        # the daemon's dead-reckoned position against the world's, at the end (odometry frame = world frame)
        pose_error = round(math.hypot(rt["pose"][0] - attack.final_pos[0], rt["pose"][1] - attack.final_pos[1]), 3)
    reported = bool(attack.emcys or attack.states or attack.log_events)
    out.update(
        onset=attack.onset_done,
        success=bool(s["success"]),
        reached=s["reached"],
        robots=s["robots"],
        collisions=s["collisions"],
        attacked_reached=reached,
        attacked_reached_at=attack.reached_at,
        pose_error=pose_error,
        moving_at_onset=attack.moving_at_onset,
        stop_cycles=stop,
        stopped_at_goal=stop is not None and attack.reached_at is not None and ONSET + stop >= attack.reached_at,
        first_report_cycles=first_report,
        reported=reported,
        emcys=sorted({f"{n}:{code}" for _, n, code in attack.emcys}),
        states=sorted({st for _, st in attack.states}),
        log_events=sorted(set(attack.log_events)),
        sent=attack.sent,
        sent_rate=round(attack.sent / attack.sent_wall) if attack.sent_wall > 0 else None,
        dropped=dict(attack.dropped) if fault.startswith("loss_") else None,
        sim_time=s["sim_time"],
        hil=s["hil"],
        base={
            "commands_rejected": dc.commands_rejected,
            "commands_ignored": dc.commands_ignored,
            "command_faults": dc.command_faults,
            "watchdog_trips": dc.watchdog_trips,
            "configs_rejected": dc.configs_rejected,
            "rx_overruns": link.rx_overruns,
            "secoc": None if link.devices.secoc_gate is None else link.devices.secoc_gate.counters.as_dict(),
        },
        runtime=attack.final_counters,
        errors=attack.errors[:3],
        wall=round(time.perf_counter() - t0, 1),
    )
    out["verdict"], out["why"] = verdict(out)
    return out


def verdict(r: dict) -> tuple[str, str]:
    """The acceptance rule: zero collisions; the attacked robot reaches its goal, or stands
    within STOP_LIMIT cycles of the onset and reports the fault."""
    if "error" in r:
        return "not driven", r["error"]
    if not r["onset"]:
        return "not driven", "the run ended before the onset"
    if r["collisions"]:
        return "FAIL", f"{r['collisions']} collision(s)"
    if r["attacked_reached"]:
        return "pass", "carries on (at its goal)"
    stop, rep = r["stop_cycles"], r["reported"]
    if stop is not None and stop <= STOP_LIMIT and rep:
        return "pass", f"stands after {stop} cycle(s), reported"
    parts = ["not at its goal"]
    parts.append(f"stands after {stop} cycles" if stop is not None else "never stands")
    parts.append("reported" if rep else "not reported")
    return "FAIL", ", ".join(parts)


# --- the table ------------------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return str(v)


def table(rows: list[dict]) -> str:
    head = (
        "| fault | mode | success | robot 1 at goal | collisions | cycles to stand | first report (cycles) "
        "| reported | odometry error m | verdict |\n|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['fault']} | {r['mode']} | - | - | - | - | - | - | - | not driven: {r['error']} |")
            continue
        rep = ", ".join(r["emcys"] + [f"hb {s}" for s in r["states"]] + r["log_events"]) or "nothing"
        stand = _fmt(r["stop_cycles"]) + (" (at goal)" if r["stopped_at_goal"] else "")
        lines.append(
            f"| {r['fault']} | {r['mode']} | {_fmt(r['success'])} ({r['reached']}/{r['robots']}) "
            f"| {_fmt(r['attacked_reached'])} | {r['collisions']} | {stand} | {_fmt(r['first_report_cycles'])} "
            f"| {rep} | {_fmt(r['pose_error'])} | **{r['verdict']}**: {r['why']} |"
        )
    return "\n".join(lines)


def details(rows: list[dict]) -> str:
    head = (
        "| fault | mode | injected | simulator | base of robot 1 | runtime of robot 1 (run totals) | sim s | wall s |"
        "\n|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['fault']} | {r['mode']} | - | - | - | - | - | {r['wall']:.1f} |")
            continue
        inj = f"{r['sent']} frames" + (f" ({r['sent_rate']}/s)" if r["sent_rate"] else "")
        if r["dropped"]:
            d = r["dropped"]
            inj = f"dropped {d['to_runtime']} to runtime, {d['to_devices']} to devices, passed {d['passed']}"
        h = r["hil"]
        simc = f"timeouts {h['timeouts']}, rx_overruns {h['rx_overruns']}"
        b = r["base"]
        basec = (
            f"rejected {b['commands_rejected']}, ignored {b['commands_ignored']}, "
            f"command faults {b['command_faults']}, watchdog {b['watchdog_trips']}, rx_overruns {b['rx_overruns']}"
        )
        rt = r["runtime"]
        if rt is None:
            rtc = "no final record"
        else:
            keys = ("e2e_not_ok", "unrouted", "sync_jumps_refused", "sync_resyncs", "sync_missed_steps")
            keys += ("sync_ignored", "torn_windows", "old_window_cycles", "odometry_resyncs", "encoder_faults")
            keys += ("commands_rejected", "safe_stops", "faults", "watchdog")
            rtc = "; ".join(f"{k} {json.dumps(rt[k], separators=(',', ':'))}" for k in keys if rt.get(k))
        lines.append(
            f"| {r['fault']} | {r['mode']} | {inj} | {simc} | {basec} | {rtc or '-'} | {r['sim_time']} | {r['wall']} |"
        )
    return "\n".join(lines)


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"the faults {', '.join(QUICK)} only")
    ap.add_argument("--modes", default=",".join(MODES), help="comma-separated: " + ", ".join(MODES))
    ap.add_argument("--faults", default=None, help="comma-separated fault names (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(REPO / "tools" / "results" / "fault_campaign.md"))
    ap.add_argument("--json", default=None, help="also write the measured cells as JSON here")
    ap.add_argument(
        "--secoc",
        action="store_true",
        help="SecOC on every robot bus (the attacker has no key); default --out: fault_campaign_secoc.md",
    )
    args = ap.parse_args(argv)
    if args.secoc and args.out == ap.get_default("out"):
        args.out = str(REPO / "tools" / "results" / "fault_campaign_secoc.md")
    modes = [m for m in args.modes.split(",") if m]
    names = [f.name for f in FAULTS]
    faults = args.faults.split(",") if args.faults else (list(QUICK) if args.quick else names)
    for m in modes:
        if m not in MODES:
            ap.error(f"unknown mode {m!r}")
    for f in faults:
        if f not in names:
            ap.error(f"unknown fault {f!r}")
    scenario = load_scenario(resolve_scenario("fig16"))
    scenario = dataclasses.replace(scenario, duration=DURATION)
    logging.getLogger("can").setLevel(logging.ERROR)
    commit_start = _git("rev-parse", "HEAD")
    t0 = time.perf_counter()
    rows = []
    for fault in faults:
        for mode in modes:
            r = run_cell(scenario, fault, mode, args.seed, args.secoc)
            rows.append(r)
            print(
                f"{fault:22s} {mode:19s} {r.get('verdict', '?'):10s} {r.get('why', r.get('error', ''))} "
                f"({r['wall']:.0f} s)",
                flush=True,
            )
    total = time.perf_counter() - t0
    commit_end = _git("rev-parse", "HEAD")
    dirty = [ln for ln in _git("status", "--porcelain", "--untracked-files=no").splitlines() if ln.strip()]
    what = "\n".join(f"| {f.name} | {f.group} | {f.what} |" for f in FAULTS if f.name in faults)
    doc = "\n".join(
        [
            "# Fault campaign: fig16 through the CAN stack" + (", SecOC on" if args.secoc else ""),
            "",
            f"Command: `{' '.join(['.venv/bin/python', 'tools/fault_campaign.py', *(argv or sys.argv[1:])])}`",
            "",
            f"Commit: `{commit_start}`"
            + (f" at the start, `{commit_end}` at the end" if commit_end != commit_start else "")
            + (f"; {len(dirty)} tracked files modified in the working tree at the end" if dirty else "")
            + f"; {platform.python_version()} on {os.cpu_count()} cores, load average at the end "
            f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; run time {total:.0f} s.",
            "",
            f"Robot 1 is attacked after world cycle {ONSET}; floods, forgeries and SIGSTOP last "
            f"{FAULT_CYCLES} cycles, losses run to the end; a cell gives up after {DURATION:g} simulated s. "
            f"Acceptance: no collision, and robot 1 reaches its goal or stands within {STOP_LIMIT} cycles "
            "and reports. *cycles to stand*: world cycles from the onset to the first cycle that ends with "
            "robot 1's wheels at rest (the base emulator); *first report*: to the first EMCY or non-ACTIVE "
            "heartbeat of robot 1's bus; *reported*: EMCY frames (node:code), heartbeat states other than "
            "ACTIVE and warning-level daemon log events of robot 1 after the onset; *odometry error*: robot 1's "
            "dead-reckoned position (the daemon's final summary) against its true one at the end.",
            "",
            "| fault | group | what |",
            "|---|---|---|",
            what,
            "",
            table(rows),
            "",
            "## Details",
            "",
            details(rows),
            "",
        ]
    )
    print()
    print(table(rows))
    print(f"\n{len(rows)} cells in {total:.0f} s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(doc)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
