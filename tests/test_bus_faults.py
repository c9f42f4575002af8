"""Bus faults the daemon must detect and survive, in lock step against scripted devices.

* a second producer of wheel commands: a node that sends BASE_WheelCmd frames with a right
  CRC, one alive counter ahead of the runtime's, so that the base would take the forged
  frames and refuse every frame of the runtime as repeated;
* a flood on one robot's bus in the simulator: the other robots' frames are handled in
  the coordinator's next turn, and its work per turn is bounded.
"""

from __future__ import annotations

import json
import threading
import time

import can
import pytest
from daemon_fakes import (
    FakeRobot,
    no_leaked_channels,  # noqa: F401 - fixture (pytestmark)
)

from drivers.messages import BaseFault, BaseState, EmcyCode, RuntimeState, WheelCommand, WheelMode
from locirl_hw.runtime import Fault

pytestmark = [pytest.mark.usefixtures("no_leaked_channels"), pytest.mark.timeout(60)]


class Forger:
    """Another node on the robot's bus sending wheel commands on the runtime's identifier:
    valid CRC, the alive counter one ahead of the runtime's last frame (it read that frame),
    its own wheel speeds."""

    def __init__(self, fake: FakeRobot, speeds: tuple[float, ...]) -> None:
        self.fake = fake
        self.speeds = speeds
        self.layout = fake.codec.protocol.spec("BASE_WheelCmd").layout
        self.sent = 0

    def frame(self) -> can.Message:
        last = self.fake.last_command_frame
        assert last is not None, "the forger reads the runtime's last command first"
        counter = (self.layout.counter_of(last.data) + 1) % 15
        self.sent += 1
        return self.fake.codec.encode(WheelCommand(self.speeds, WheelMode.VELOCITY), counter)


def _records(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


# --- a second producer of wheel commands ----------------------------------------------------------


def test_a_forger_on_the_command_id_brakes_the_base_and_stops_the_runtime(rigs, tmp_path):
    log = tmp_path / "r1.jsonl"
    rig = rigs("forger", emulated_base=True, goal=(10.0, 0.0), log=str(log)).start()
    fake, base = rig.fake, rig.fake.base
    for _ in range(3):
        s = fake.step()
    assert s.heartbeat.state is RuntimeState.ACTIVE and tuple(s.command.speeds) == rig.wheels(0.3, 0.0)
    assert base.state is BaseState.ENABLED and base.counters.commands_rejected == 0
    backwards = tuple(-v for v in rig.wheels(0.3, 0.0)[:3])  # full speed into what is behind
    forger = Forger(fake, backwards)
    states, applied = [], []
    for _ in range(8):
        s = fake.step(extra=[forger.frame()])
        states.append(s.heartbeat.state)
        applied.append(tuple(base.target))
    # the base: the first forged frame cannot be told from the runtime's, the runtime's next
    # frame repeating its counter with other content gives the second producer away
    assert base.command_fault and base.state is BaseState.FAULT
    assert base.faults & BaseFault.COMMAND_E2E and base.counters.command_faults == 1
    assert all(v == 0.0 for v in applied[-1]) and all(v == 0.0 for v in base.speed)
    assert sum(any(v != 0.0 for v in a) for a in applied) <= 1  # never drove on a forged command after
    assert base.counters.commands_rejected >= 7  # the runtime's frames: repeated, one by one
    # the runtime: SAFE_STOP with a zero command from the first status that says so, and stays
    assert states[0] is RuntimeState.ACTIVE and set(states[1:]) == {RuntimeState.SAFE_STOP}
    assert s.zero and s.command.mode is WheelMode.BRAKE
    assert rig.daemon.faults == frozenset({Fault.BASE_FAULT})
    emcys = [e.error_code for e in fake.emcys]
    assert emcys.count(EmcyCode.E2E_ERROR) == 1 and EmcyCode.HARDWARE not in emcys
    summary = rig.daemon.summary()
    assert summary["command_rejection_stops"] == 1 and summary["commands_rejected"] >= 6
    # the forger goes: one stream again, the base clears the fault and the robot drives on
    for _ in range(12):
        s = fake.step()
        if s.heartbeat.state is RuntimeState.ACTIVE:
            break
    assert s.heartbeat.state is RuntimeState.ACTIVE and tuple(s.command.speeds) == rig.wheels(0.3, 0.0)
    assert not base.command_fault and base.state is BaseState.ENABLED
    rig.daemon.stop()
    raised = [r for r in _records(log) if r["event"] == "fault_raised" and r["t"] > 0.4]  # after power-on
    assert len(raised) == 1, raised  # one event for the whole episode
    assert raised[0]["fault"] == "base_fault" and raised[0]["cause"] == "commands_refused"


def test_commands_the_base_keeps_refusing_stop_the_runtime(rigs):
    """A base that does not detect the second producer but counts the refused frames
    (BASE_Status.RejectedCmds, modulo 256): the runtime stops on its own count."""
    rig = rigs("refused", goal=(10.0, 0.0))
    fake = rig.fake
    fake.rejected = 254  # what the base refused before this runtime started: the baseline
    rig.start()
    for _ in range(3):
        s = fake.step()
    assert s.heartbeat.state is RuntimeState.ACTIVE
    fake.rejected += 1  # one refusal (what a restart of the runtime costs): tolerated
    for _ in range(4):  # and forgotten after the look-back window
        s = fake.step()
        assert s.heartbeat.state is RuntimeState.ACTIVE and not s.zero
    emcy_before = len(fake.emcys)
    fake.rejected += 1  # 256: the field wraps to 0
    s = fake.step()
    assert s.heartbeat.state is RuntimeState.ACTIVE
    fake.rejected += 1  # the second within the window
    s = fake.step()
    assert s.heartbeat.state is RuntimeState.SAFE_STOP and s.zero and s.command.mode is WheelMode.BRAKE
    assert Fault.BASE_FAULT in rig.daemon.faults
    emcy = fake.emcys[emcy_before:]
    assert [e.error_code for e in emcy] == [EmcyCode.E2E_ERROR] and emcy[0].detail == fake.command_id
    assert rig.daemon.summary()["commands_rejected"] == 3
    # the refusals stop: after the look-back window the robot drives again by itself
    for _ in range(8):
        s = fake.step()
        if s.heartbeat.state is RuntimeState.ACTIVE:
            break
    assert s.heartbeat.state is RuntimeState.ACTIVE and not s.zero
    assert rig.daemon.summary()["command_rejection_stops"] == 1


# --- a flood on one robot's bus in the simulator ------------------------------------------------


def _wait(predicate, limit: float = 10.0) -> None:
    """Wait for the reader threads (a bound on a hang, not a timing requirement)."""
    deadline = time.monotonic() + limit
    while not predicate():
        assert time.monotonic() < deadline, "the reader threads did not deliver"
        time.sleep(0.005)


def test_a_flooded_bus_neither_delays_another_robots_frames_nor_the_coordinator():
    from drivers.codec import Codec
    from drivers.endpoint import FrameSender
    from drivers.messages import LocissConfig
    from sim_bus.hil import HilSimulator
    from sim_bus.scenario import load_scenario, resolve_scenario

    sim = HilSimulator(load_scenario(resolve_scenario("fig16"))).open()
    flood_bus = can.Bus(interface="virtual", channel=sim.links[0].channel)
    other = can.Bus(interface="virtual", channel=sim.links[1].channel)
    stop = threading.Event()
    junk = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False)
    try:
        a, b = sim.links[0], sim.links[1]
        unhandled_a = lambda: a.devices.counters.frames_unhandled[0x555]  # noqa: E731
        for _ in range(2 * sim.RX_QUEUE_FRAMES):
            flood_bus.send(junk)
        _wait(lambda: a.rx_overruns > 0)  # robot 1's queue is full: the rest is dropped, counted
        assert len(a.rx) == sim.RX_QUEUE_FRAMES
        FrameSender(Codec(), other).send(LocissConfig(2, 4, 3, True))  # robot 2's runtime speaks
        _wait(lambda: len(b.rx) == 1)
        sim._pump(0.0)  # one turn: robot 2's frame is not queued behind robot 1's flood
        assert b.devices.counters.configs_ok == 1 and b.got_cfg
        assert unhandled_a() == sim.RX_BATCH

        # a flood that goes on while the coordinator drains: it handles what was queued, and stops
        def flood() -> None:
            while not stop.is_set():
                flood_bus.send(junk)

        flooder = threading.Thread(target=flood)
        flooder.start()
        before = unhandled_a()
        sim._drain()
        assert unhandled_a() - before <= sim.RX_QUEUE_FRAMES
        assert all(link.rx_overruns == 0 for link in sim.links[1:])
    finally:
        stop.set()
        if "flooder" in locals():
            flooder.join()
        sim.close()
        flood_bus.shutdown()
        other.shutdown()
