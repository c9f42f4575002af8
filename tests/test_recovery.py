"""Recovery from FAULT without a restart: valid inputs for ``fault_recovery_cycles`` cycles ->
reconfigure (INACTIVE) -> activate -> the data verified anew -> ACTIVE, and the robot moves;
invalid inputs keep FAULT and the robot never moves.

The daemon runs its real loop thread in lock step against the scripted devices of
``daemon_fakes`` (as in ``test_daemon_lockstep.py``).
"""

from __future__ import annotations

import logging

import daemon_fakes
import pytest
from daemon_fakes import (
    no_leaked_channels,  # noqa: F401 - fixture (pytestmark)
)

from drivers.messages import EmcyCode, RuntimeState, WheelMode
from locirl_hw.runtime import Fault
from locirl_hw.runtime.lifecycle import FaultRecovery

pytestmark = [pytest.mark.usefixtures("no_leaked_channels"), pytest.mark.timeout(60)]

N = 3  # fault_recovery_cycles of these tests (the default is 10: the same path, longer)


class Records(logging.Handler):
    """The daemon's structured log records (its logger has no handler of its own: log=None)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def events(self, name: str) -> list[logging.LogRecord]:
        return [r for r in self.records if getattr(r, "event", None) == name]


class Rig(daemon_fakes.Rig):
    """A started lock-step rig heading for (10, 0), recovering after ``N`` valid cycles, with
    the daemon's log records kept."""

    def __init__(self, name: str, **overrides) -> None:
        super().__init__(name, **{"goal": (10.0, 0.0), "fault_recovery_cycles": N, **overrides})
        self.log = Records()
        self.daemon.log.addHandler(self.log)
        self.start()

    def close(self) -> None:
        super().close()
        self.daemon.log.removeHandler(self.log)

    def drive_until_active(self, limit: int = 5):
        """Steps with valid inputs until the heartbeat says ACTIVE; every command before is zero."""
        for _ in range(limit):
            s = self.fake.step()
            if s.heartbeat.state is RuntimeState.ACTIVE:
                return s
            assert s.zero, s
        raise AssertionError(f"not ACTIVE after {limit} valid steps: {self.daemon.faults}")

    def wheel_count_fault(self):
        """The base reports 4 wheels (the config has 3): FAULT, a zero command."""
        self.fake.wheel_count = 4
        s = self.fake.step()
        assert s.heartbeat.state is RuntimeState.FAULT and s.zero and s.command.mode is WheelMode.BRAKE
        assert Fault.CONFIG_MISMATCH in self.daemon.faults
        self.fake.wheel_count = 3
        return s


@pytest.fixture
def rigs():
    yield from daemon_fakes.closing_rigs(Rig)


def moving(step) -> bool:
    return step.command is not None and step.command.mode is WheelMode.VELOCITY and not step.zero


def test_valid_inputs_for_n_cycles_leave_fault_through_reconfigure_and_the_robot_moves(rigs):
    rig = rigs("recover")
    assert moving(rig.drive_until_active())
    fault_step = rig.wheel_count_fault()
    assert EmcyCode.CONFIG_MISMATCH in [e.error_code for e in fault_step.emcy]
    for _ in range(N - 1):  # valid again, not yet for N cycles
        s = rig.fake.step()
        assert s.heartbeat.state is RuntimeState.FAULT and s.zero
    s = rig.fake.step()  # the N-th valid cycle: reconfigured and re-activated
    assert s.heartbeat.state is RuntimeState.SAFE_STOP and s.zero  # the data are verified anew first
    assert s.emcy == []  # the wait for verified data is no error
    s = rig.drive_until_active()
    assert moving(s) and rig.daemon.faults == frozenset()
    assert [e.error_code for e in s.emcy] == [EmcyCode.ERROR_RESET]
    assert moving(rig.fake.step())

    lc = rig.daemon.lifecycle
    assert lc.entries[RuntimeState.INACTIVE] == 2  # configure, then the reconfigure
    assert lc.entries[RuntimeState.FAULT] == 1
    summary = rig.daemon.summary()
    assert summary["lifecycle"]["recoveries"] == 1 and summary["lifecycle"]["faults"] == 1
    assert summary["lifecycle"]["recovery_failures"] == 0
    assert summary["watchdog"] == {"config_mismatch": 1}  # the wait for data is not counted
    changes = [(r.old, r.new) for r in rig.log.events("state_change")]
    i = changes.index(("FAULT", "INACTIVE"))
    assert changes[i + 1] == ("INACTIVE", "ACTIVE")
    (rec,) = rig.log.events("recovered")
    assert rec.faults == ["config_mismatch"] and rec.recoveries == 1


def test_the_pose_and_the_lifetime_e2e_counters_survive_a_recovery(rigs):
    rig = rigs("keep")
    rig.drive_until_active()
    for _ in range(3):
        rig.fake.step()
    x = rig.daemon.pose.x
    assert x > 0.1
    before = rig.daemon.summary()["e2e"]
    rig.wheel_count_fault()
    for _ in range(N):
        rig.fake.step()
    assert rig.daemon.summary()["lifecycle"]["recoveries"] == 1
    assert rig.daemon.pose.x >= x  # dead reckoning is not restarted from the configured start
    after = rig.daemon.summary()["e2e"]
    for group in ("locis", "encoders", "status"):
        assert after[group]["ok"] > before[group]["ok"], group
    rig.drive_until_active()
    assert rig.daemon.pose.x > x


def test_a_fault_that_recurs_is_recovered_the_same_way(rigs):
    rig = rigs("recur")
    rig.drive_until_active()
    for k in (1, 2, 3):
        rig.wheel_count_fault()
        for _ in range(N):
            rig.fake.step()
        assert moving(rig.drive_until_active())
        assert rig.daemon.summary()["lifecycle"]["recoveries"] == k
    summary = rig.daemon.summary()
    assert summary["lifecycle"]["faults"] == 3 and summary["watchdog"]["config_mismatch"] == 3


class ExplodesOnce:
    """Rules decisions, but the first one raises (a bug in the cycle: FAULT)."""

    name = "explodes-once"

    def __init__(self) -> None:
        from locirl_hw.controllers.rules import RuleController

        self.inner = RuleController()
        self.exploded = False
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1
        self.inner.reset()

    def decide(self, obs):
        if not self.exploded:
            self.exploded = True
            raise ZeroDivisionError("boom")
        return self.inner.decide(obs)


def test_an_exception_in_the_cycle_is_recovered_and_the_controller_reset(rigs):
    ctl = ExplodesOnce()
    rig = rigs("boom", daemon_controller=ctl)
    rig.fake.step()
    s = rig.fake.step()  # the first decision raises
    assert s.heartbeat.state is RuntimeState.FAULT and s.zero and rig.daemon.faults == {Fault.INTERNAL}
    resets = ctl.resets
    for _ in range(N):
        s = rig.fake.step()
        assert s.zero
    assert ctl.resets == resets + 1
    assert moving(rig.drive_until_active())
    assert rig.daemon.summary()["watchdog"] == {"internal": 1}


def test_a_recovery_the_drivers_refuse_is_fault_again_and_the_robot_stays_braked(rigs):
    from drivers.errors import TransportError

    rig = rigs("refused")
    rig.drive_until_active()
    rig.wheel_count_fault()

    def refuse():
        raise TransportError("cannot open the LOCISS UART: gone")

    rig.daemon.hw.locis.configure = refuse  # the LOCISS driver cannot be configured again
    for _ in range(N):  # the last one tries, fails, and sends its cycle's zero command
        s = rig.fake.step()
        assert s.heartbeat.state is RuntimeState.FAULT and s.zero and s.command.mode is WheelMode.BRAKE
    # from now on without a LOCISS driver: the base driver keeps re-sending its BRAKE (after
    # the heartbeat), nothing else moves it; a restart (systemd's watchdog: no pings in FAULT)
    # brings the daemon back
    fake, n_cmd, n_hb = rig.fake, len(rig.fake.commands), len(rig.fake.heartbeats)
    for _ in range(2 * N):
        fake.send_encoders(4, 0.05)
        fake.send_window()
        fake.send_status()
        fake.t += 0.2
        fake.sync.send()
        fake.wait_for(lambda rx: rx.name == "HEARTBEAT_RUNTIME")
    fake.drain(0.05)
    assert {hb.state for hb in fake.heartbeats[n_hb:]} == {RuntimeState.FAULT}
    later = fake.commands[n_cmd:]
    assert later and all(c.mode is WheelMode.BRAKE and not any(c.speeds) for c in later)
    lc = rig.daemon.summary()["lifecycle"]
    assert lc["recovery_failures"] == 1 and lc["recoveries"] == 0  # no valid LOCISS data since
    (rec,) = rig.log.events("recovery_failed")
    assert "cannot open the LOCISS UART" in rec.error


def _no_locis(rig):
    return rig.fake.step(locis=False)


def _no_status(rig):
    return rig.fake.step(status=False)


def _no_encoders(rig):
    return rig.fake.step(encoders=False)


def _wrong_wheels(rig):
    rig.fake.wheel_count = 4
    return rig.fake.step()


def _flickering(rig):
    """Valid for N - 1 cycles, then a step without a base status: never N valid cycles in a row
    (a single lost LOCISS window would not do: the LOCISS watchdog tolerates one)."""
    rig.flicker = getattr(rig, "flicker", 0) + 1
    return rig.fake.step(status=rig.flicker % N != 0)


@pytest.mark.parametrize(
    "invalid", [_no_locis, _no_status, _no_encoders, _wrong_wheels, _flickering], ids=lambda f: f.__name__[1:]
)
def test_invalid_inputs_keep_fault_and_the_robot_never_moves(rigs, invalid):
    rig = rigs(f"stay-{invalid.__name__}")
    rig.drive_until_active()
    rig.wheel_count_fault()
    for _ in range(4 * N):
        s = invalid(rig)
        assert s.heartbeat.state is RuntimeState.FAULT and s.zero and s.command.mode is WheelMode.BRAKE
    assert rig.daemon.summary()["lifecycle"]["recoveries"] == 0


def test_zero_disables_recovery(rigs):
    rig = rigs("never", fault_recovery_cycles=0)
    rig.drive_until_active()
    rig.wheel_count_fault()
    for _ in range(4 * N):
        s = rig.fake.step()
        assert s.heartbeat.state is RuntimeState.FAULT and s.zero
    assert rig.daemon.summary()["lifecycle"]["recoveries"] == 0


# --- the counter alone ---------------------------------------------------------------------------


def test_fault_recovery_counts_consecutive_valid_fault_cycles_only():
    r = FaultRecovery(3)
    assert [r.due(RuntimeState.FAULT, True) for _ in range(3)] == [False, False, True]
    r.recovered()
    assert r.recoveries == 1 and r.streak == 0
    seq = [True, True, False, True, True, True]
    assert [r.due(RuntimeState.FAULT, v) for v in seq] == [False, False, False, False, False, True]
    r.failed()
    assert r.failures == 1 and r.streak == 0
    r.due(RuntimeState.FAULT, True)
    r.due(RuntimeState.SAFE_STOP, True)  # out of FAULT: the count starts again
    assert r.streak == 0
    never = FaultRecovery(0)
    assert not any(never.due(RuntimeState.FAULT, True) for _ in range(100))
    with pytest.raises(ValueError):
        FaultRecovery(-1)
