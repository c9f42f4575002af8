"""SecOC through the whole stack: emulated devices, the simulator and the daemons share a key
per robot bus, and frames forged without it (valid CRC, next alive counter) are not obeyed."""

from __future__ import annotations

import math

import can
import pytest

from drivers.codec import Codec
from drivers.messages import GoalSet, Sync
from sim_bus.hil import HilOptions, run_hil
from sim_bus.scenario import load_scenario, resolve_scenario


@pytest.fixture(scope="module")
def fig16():
    return load_scenario(resolve_scenario("fig16"))


def _forging_run(scenario, secoc: bool, forge, cycles=(5,)) -> dict:
    """fig16 in lock step with a node on robot 1's bus that sends ``forge(codec, sim)`` frames
    after each world cycle in ``cycles``; returns the summary."""
    rogue: dict = {}
    codec = Codec()

    def on_started(sim, daemons):
        bus = can.Bus(interface="virtual", channel=sim.links[0].channel)
        rogue["bus"] = bus

        def on_cycle(sim, res):
            if sim.metrics.cycles in cycles:
                for msg in forge(codec, sim):
                    bus.send(msg)

        sim.on_cycle = on_cycle

    try:
        return run_hil(scenario, controller="layered", options=HilOptions(secoc=secoc), on_started=on_started).summary
    finally:
        if "bus" in rogue:
            rogue["bus"].shutdown()


def _goal_back_to_start(codec, sim):
    x, y = sim.scenario.robots[0].start
    # the simulator sent the real goal twice (alive counters 0 and 1): 2 is the next
    return [codec.encode(GoalSet(2, float(x), float(y)), 2)]


def test_a_forged_goal_is_obeyed_without_secoc_and_refused_and_reported_with_it(fig16):
    plain = _forging_run(fig16, False, _goal_back_to_start)
    assert not plain["success"]  # the stack without SecOC obeys it: robot 1 turns back
    secured = _forging_run(fig16, True, _goal_back_to_start)
    assert secured["success"] and secured["collisions"] == 0
    robot1 = secured["daemons"][0]
    assert robot1["secoc"]["unauthenticated"] >= 1 and robot1["secoc"]["verified"] > 0
    assert all(d["secoc"]["mac_failures"] == 0 for d in secured["daemons"])


def test_forged_syncs_do_not_move_a_secured_lockstep_clock(fig16):
    def jump(codec, sim):
        return [codec.encode(Sync(sim.steps + 100 + j, sim.params.cycle)) for j in range(3)]

    secured = _forging_run(fig16, True, jump)
    assert secured["success"] and secured["collisions"] == 0
    robot1 = secured["daemons"][0]
    assert robot1["sync"]["resyncs"] == 0 and robot1["sync"]["jumps_refused"] == 0
    assert robot1["secoc"]["unauthenticated"] >= 3
    assert math.isclose(secured["sim_time"], _forging_run(fig16, True, lambda c, s: [])["sim_time"])


def test_without_secoc_a_forged_sync_sequence_restarts_the_time_base_and_nothing_collides(fig16):
    """Three consecutive forged SYNCs a cycle look like a restarted producer and are followed:
    the clock jumps 20 s ahead, and back when the real SYNCs win again.  Data timed by the old
    clock would look fresh after the jump back: the daemon restarts its drivers instead."""

    def jump(codec, sim):
        return [codec.encode(Sync(sim.steps + 100 + j, sim.params.cycle)) for j in range(3)]

    plain = _forging_run(fig16, False, jump, cycles=range(20, 35))
    assert plain["collisions"] == 0
    robot1 = plain["daemons"][0]
    assert robot1["sync"]["resyncs"] >= 2 and robot1["sync"]["time_base_restarts"] == robot1["sync"]["resyncs"]
