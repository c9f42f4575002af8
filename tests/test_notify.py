"""systemd notifications (``Type=notify``, ``WatchdogSec``) over a real AF_UNIX datagram socket.

The test plays systemd: it binds a datagram socket in a temporary directory and hands its
path to the daemon as ``NOTIFY_SOCKET``.  The daemon must say READY=1, STATUS= with its
lifecycle state, WATCHDOG=1 from healthy cycles only (none while it is in FAULT) and
STOPPING=1 at shutdown.
"""

from __future__ import annotations

import configparser
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from daemon_fakes import (
    FakeRobot,
    no_leaked_channels,  # noqa: F401 - fixture (pytestmark)
    unique_channel,
)

from drivers.messages import RuntimeState
from locirl_hw.runtime import RobotConfig, RobotDaemon
from locirl_hw.runtime.notify import Notifier

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.timeout(60)


class Systemd:
    """The receiving end of NOTIFY_SOCKET: a bound AF_UNIX datagram socket.  Its queue holds
    a few datagrams only (``net.unix.max_dgram_qlen``), so a test reads it as it goes
    (:meth:`collect`), as systemd does."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + address[1:] if address.startswith("@") else address)
        self.log: list[dict[str, str]] = []

    def collect(self) -> None:
        self.log += self.messages()

    def messages(self, timeout: float = 0.0) -> list[dict[str, str]]:
        """Every datagram waiting (after up to ``timeout`` s for the first), parsed."""
        out = []
        self.sock.settimeout(timeout if timeout > 0 else None)
        self.sock.setblocking(timeout > 0)
        while True:
            try:
                data = self.sock.recv(4096)
            except (BlockingIOError, TimeoutError):
                return out
            out.append(dict(line.split("=", 1) for line in data.decode().split("\n")))
            self.sock.setblocking(False)

    def wait_for(self, key: str, timeout: float = 20.0) -> list[dict[str, str]]:
        """Messages until one carrying ``key`` (and it), or fail after ``timeout`` s."""
        got: list[dict[str, str]] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got += self.messages(timeout=max(0.01, deadline - time.monotonic()))
            if any(key in m for m in got):
                return got
        raise AssertionError(f"no {key} from the daemon; got {got}")

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def systemd(tmp_path):
    s = Systemd(str(tmp_path / "notify.sock"))
    yield s
    s.close()


class Ticks:
    """A clock that moves one second per reading: the watchdog's pace allows a ping each cycle."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


# --- the protocol ----------------------------------------------------------------------------------


def test_assignments_arrive_as_one_datagram(systemd):
    n = Notifier(systemd.address)
    assert n.enabled and not n.watchdog_enabled
    n.ready("SAFE_STOP")
    n.status("ACTIVE: data\nvalid")  # a newline must not start another assignment
    n.stopping("stopping: SIGTERM")
    assert systemd.messages() == [
        {"READY": "1", "STATUS": "SAFE_STOP"},
        {"STATUS": "ACTIVE: data valid"},
        {"STOPPING": "1", "STATUS": "stopping: SIGTERM"},
    ]
    assert n.sent == 3 and n.ready_sent and n.failures == 0
    n.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the abstract socket namespace is Linux's")
def test_abstract_namespace_address():
    s = Systemd(f"@locirl-test-{os.getpid()}-{time.monotonic_ns()}")
    try:
        n = Notifier(s.address)
        n.ready("ACTIVE")
        assert s.messages() == [{"READY": "1", "STATUS": "ACTIVE"}]
        n.close()
    finally:
        s.close()


def test_without_notify_socket_nothing_is_sent():
    n = Notifier.from_env({})
    assert not n.enabled and not n.watchdog_enabled
    n.ready("ACTIVE")
    assert not n.send("STATUS=x") and not n.watchdog() and n.sent == 0 and not n.ready_sent
    assert not Notifier.from_env({"NOTIFY_SOCKET": "relative/path"}).enabled


def test_watchdog_settings_from_the_environment(systemd):
    env = {"NOTIFY_SOCKET": systemd.address, "WATCHDOG_USEC": "3000000"}
    n = Notifier.from_env(env)
    assert n.watchdog_interval == pytest.approx(1.5)  # half of systemd's timeout
    assert Notifier.from_env(dict(env, WATCHDOG_PID=str(os.getpid()))).watchdog_enabled
    assert not Notifier.from_env(dict(env, WATCHDOG_PID="1")).watchdog_enabled  # another process's
    assert not Notifier.from_env(dict(env, WATCHDOG_USEC="zero")).watchdog_enabled
    assert not Notifier.from_env(dict(env, WATCHDOG_USEC="0")).watchdog_enabled
    assert not Notifier.from_env({"WATCHDOG_USEC": "3000000"}).watchdog_enabled  # nowhere to send


def test_watchdog_pings_at_half_the_timeout(systemd):
    now = [100.0]
    n = Notifier(systemd.address, 2_000_000, clock=lambda: now[0])  # a ping at most every 1 s
    sent = []
    for _ in range(10):  # healthy cycles every 0.25 s
        sent.append(n.watchdog())
        now[0] += 0.25
    assert sent == [True, False, False, False] * 2 + [True, False]
    assert systemd.messages() == [{"WATCHDOG": "1"}] * 3 and n.watchdog_pings == 3


def test_a_receiver_that_does_not_read_never_blocks_the_sender(systemd):
    n = Notifier(systemd.address)
    for _ in range(200):  # far more than the queue holds: a blocking send would hang here
        n.status("ACTIVE")
    assert n.failures > 0 and n.sent + n.failures == 200
    assert systemd.messages()[0] == {"STATUS": "ACTIVE"}
    n.close()


def test_a_lost_socket_is_counted_never_raised(tmp_path):
    n = Notifier(str(tmp_path / "gone.sock"), 1_000_000)
    n.ready("ACTIVE")
    assert not n.watchdog()
    assert n.failures == 2 and n.sent == 0 and not n.ready_sent and n.last_error


# --- the daemon --------------------------------------------------------------------------------------


class ReadingFake(FakeRobot):
    """The devices, and systemd reading its socket after every lock-step step."""

    systemd: Systemd

    def step(self, **kw):
        s = super().step(**kw)
        self.systemd.collect()
        return s


def daemon_with(systemd, name: str, **overrides):
    channel = unique_channel(name)
    kw = dict(robot_id=1, bus=f"virtual:{channel}", time_mode="lockstep", controller="rules", log=None)
    kw.update(overrides)
    config = RobotConfig(goal=(10.0, 0.0), **kw)
    fake = ReadingFake(channel, robot_id=1)
    fake.systemd = systemd
    daemon = RobotDaemon(config, notifier=Notifier(systemd.address, 1_000_000, clock=Ticks()))
    return daemon, fake


def states_between_pings(messages: list[dict[str, str]]) -> list[tuple[str, int]]:
    """The STATUS states in order, each with the WATCHDOG pings that followed it."""
    out: list[tuple[str, int]] = []
    for m in messages:
        if "STATUS" in m:
            out.append((m["STATUS"].split(":")[0], 0))
        if "WATCHDOG" in m:
            assert out, "a ping before READY"
            out[-1] = (out[-1][0], out[-1][1] + 1)
    return out


@pytest.mark.usefixtures("no_leaked_channels")
def test_ready_status_and_watchdog_only_on_healthy_cycles(systemd):
    daemon, fake = daemon_with(systemd, "notify-stay", fault_recovery_cycles=0)
    try:
        daemon.start()
        fake.step()  # power-on: SAFE_STOP, supervising: a healthy cycle
        assert fake.step().heartbeat.state is RuntimeState.ACTIVE
        fake.step()
        fake.wheel_count = 4  # FAULT: the pings stop, so that systemd restarts the daemon
        for _ in range(5):
            assert fake.step().heartbeat.state is RuntimeState.FAULT
        fake.wheel_count = 3
        for _ in range(3):
            fake.step()
    finally:
        daemon.stop()
        fake.drain(0.05)
        fake.close()
    systemd.collect()
    messages = systemd.log
    assert {"READY": "1", "STATUS": "SAFE_STOP"} in messages
    assert states_between_pings(messages) == [
        ("INACTIVE", 0),  # configure, activate and the wait for data: before the loop runs
        ("ACTIVE", 0),
        ("SAFE_STOP", 0),
        ("SAFE_STOP", 1),  # READY: the loop runs; its first cycle (power-on) is healthy
        ("ACTIVE", 2),
        ("FAULT", 0),  # 8 cycles in FAULT, valid inputs or not: no ping
        ("stopping", 0),
        ("FINALIZED", 0),  # FAULT -> FINALIZED: it was not supervising
    ]
    assert {"STOPPING": "1", "STATUS": "stopping: stop"} in messages
    assert daemon.summary()["systemd"]["watchdog_pings"] == 3


@pytest.mark.usefixtures("no_leaked_channels")
def test_the_pings_resume_after_a_recovery(systemd):
    daemon, fake = daemon_with(systemd, "notify-recover", fault_recovery_cycles=2)
    try:
        daemon.start()
        fake.step()
        fake.step()
        fake.wheel_count = 4
        fake.step()
        fake.wheel_count = 3
        fake.step()  # valid inputs, FAULT
        fake.step()  # the second: reconfigured, re-activated, SAFE_STOP until verified
        for _ in range(3):
            last = fake.step()
        assert last.heartbeat.state is RuntimeState.ACTIVE
    finally:
        daemon.stop()
        fake.drain(0.05)
        fake.close()
    systemd.collect()
    states = states_between_pings(systemd.log)
    i = [s for s, _ in states].index("FAULT")
    assert states[i] == ("FAULT", 0) and states[i + 1] == ("INACTIVE", 0)
    assert [s for s, _ in states[i + 2 : i + 5]] == ["ACTIVE", "SAFE_STOP", "ACTIVE"]
    assert sum(n for _, n in states[i + 2 :]) == 4  # one per healthy cycle after the recovery


@pytest.mark.usefixtures("no_leaked_channels")
@pytest.mark.parametrize("watchdog_s, warned", [(1.0, True), (2.0, True), (3.0, False)])
def test_a_watchdog_shorter_than_the_recovery_is_warned_of(systemd, watchdog_s, warned):
    import logging

    channel = unique_channel("notify-warn")
    config = RobotConfig(robot_id=1, bus=f"virtual:{channel}", time_mode="lockstep", controller="rules", log=None)
    fake = FakeRobot(channel, robot_id=1)
    daemon = RobotDaemon(config, notifier=Notifier(systemd.address, int(watchdog_s * 1e6)))
    seen: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = seen.append  # type: ignore[method-assign]
    daemon.log.addHandler(handler)
    try:
        daemon.start()
        fake.step()
    finally:
        daemon.stop()
        daemon.log.removeHandler(handler)
        fake.drain(0.05)
        fake.close()
    warnings = [r for r in seen if getattr(r, "event", None) == "watchdog_shorter_than_recovery"]
    assert bool(warnings) is warned  # the default recovery takes 10 cycles = 2 s
    if warned:
        assert warnings[0].recovery_s == pytest.approx(2.0) and warnings[0].watchdog_s == pytest.approx(watchdog_s)


def test_locirl_run_notifies_systemd(systemd, tmp_path):
    """``locirl run`` under Type=notify: READY, watchdog pings while supervising, STOPPING at SIGTERM."""
    cfg = tmp_path / "robot.toml"
    cfg.write_text(f'robot_id = 2\nbus = "virtual:{unique_channel("notify-run")}"\ncontroller = "rules"\nlog = ""\n')
    env = dict(os.environ, PYTHONPATH=str(ROOT), NOTIFY_SOCKET=systemd.address, WATCHDOG_USEC="400000")
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "locirl_hw.cli", "run", "--config", str(cfg)],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        got = systemd.wait_for("READY")
        # no LOCISS board on this bus: SAFE_STOP, still a healthy, supervising loop
        assert {"READY": "1", "STATUS": "SAFE_STOP"} in got
        systemd.wait_for("WATCHDOG")
        proc.send_signal(signal.SIGTERM)
        got = systemd.wait_for("STOPPING")
        assert {"STOPPING": "1", "STATUS": "stopping: SIGTERM"} in got
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err.decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_the_unit_is_type_notify_with_a_watchdog_longer_than_the_recovery():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # type: ignore[assignment,method-assign]
    unit.read(ROOT / "deploy" / "locirl-robot.service")
    service = unit["Service"]
    assert service["Type"] == "notify" and service["NotifyAccess"] == "main"
    watchdog = float(service["WatchdogSec"].removesuffix("s"))
    defaults = RobotConfig(robot_id=1, bus="virtual:x")
    recovery = defaults.fault_recovery_cycles * defaults.cycle
    assert recovery < watchdog <= 10 * recovery
    assert "AF_UNIX" in service["RestrictAddressFamilies"].split()  # the notification socket
