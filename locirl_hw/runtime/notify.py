"""systemd's service notification protocol (``sd_notify``), for a ``Type=notify`` unit.

systemd gives a ``Type=notify`` service the path of a datagram socket in
``NOTIFY_SOCKET`` (a file path, or ``@name`` for Linux's abstract namespace).
The service sends newline-separated ``KEY=VALUE`` assignments to it:
``READY=1`` when start-up is complete, ``STATUS=...`` (shown by ``systemctl
status``), ``STOPPING=1`` when it begins to shut down and, with ``WatchdogSec``,
``WATCHDOG=1`` at least once every ``WATCHDOG_USEC`` microseconds, else systemd
kills and (``Restart=``) restarts it.  ``WATCHDOG_PID``, when set, names the
process the watchdog belongs to; any other process does not ping.

The protocol is one ``sendto`` per message, so it is written here instead of
adding a dependency.  :class:`Notifier` is a no-op without ``NOTIFY_SOCKET``
(not under systemd, in the simulator, in tests), and a send never blocks and a
failed one is counted, never raised: systemd's socket must not stall or stop the
robot's control loop.
The daemon pings the watchdog at half the interval systemd asks for (as
``sd_watchdog_enabled(3)`` advises), from healthy control cycles only.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Mapping

__all__ = ["Notifier"]


class Notifier:
    """Sends ``sd_notify`` messages to ``address`` (None: does nothing).

    :param address: the ``NOTIFY_SOCKET`` value: an absolute path or ``@`` + an abstract name.
    :param watchdog_usec: systemd's watchdog timeout (``WATCHDOG_USEC``); None or 0: no watchdog.
    :param clock: monotonic seconds, for the watchdog's pace.
    """

    def __init__(
        self,
        address: str | None = None,
        watchdog_usec: int | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.address: str | None = address if address and address[0] in "/@" else None
        #: seconds between two WATCHDOG=1 pings (half of systemd's timeout); None: no watchdog
        self.watchdog_interval: float | None = (
            watchdog_usec / 2e6 if self.address is not None and watchdog_usec and watchdog_usec > 0 else None
        )
        self._clock = clock
        self._socket: socket.socket | None = None
        self._last_ping: float | None = None
        self.sent = 0
        self.failures = 0
        self.watchdog_pings = 0
        self.ready_sent = False
        self.last_error: str | None = None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, pid: int | None = None) -> Notifier:
        """The notifier systemd's environment asks for (``NOTIFY_SOCKET``, ``WATCHDOG_USEC``,
        ``WATCHDOG_PID``); a disabled one outside systemd."""
        env = os.environ if environ is None else environ
        usec: int | None
        try:
            usec = int(env.get("WATCHDOG_USEC", ""))
        except ValueError:
            usec = None
        watchdog_pid = env.get("WATCHDOG_PID")
        if watchdog_pid and watchdog_pid != str(os.getpid() if pid is None else pid):
            usec = None  # the watchdog is another process's
        return cls(env.get("NOTIFY_SOCKET"), usec)

    @property
    def enabled(self) -> bool:
        return self.address is not None

    @property
    def watchdog_enabled(self) -> bool:
        return self.watchdog_interval is not None

    def send(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` assignments as one datagram; True if it was sent."""
        if self.address is None or not assignments:
            return False
        target = "\0" + self.address[1:] if self.address[0] == "@" else self.address
        try:
            if self._socket is None:
                self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            # never blocks: a receiver that does not read fills its queue (a few datagrams), and
            # the control loop must not wait for it; the message is then lost and counted
            self._socket.sendto("\n".join(assignments).encode("utf-8"), socket.MSG_DONTWAIT, target)
        except OSError as exc:
            self.failures += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.sent += 1
        return True

    def ready(self, status: str) -> None:
        """Start-up complete: ``READY=1`` with a ``STATUS=`` line."""
        self.ready_sent = self.send("READY=1", _status(status)) or self.ready_sent

    def status(self, status: str) -> None:
        self.send(_status(status))

    def stopping(self, status: str) -> None:
        """Shutdown begins: ``STOPPING=1`` (systemd no longer expects pings)."""
        self.send("STOPPING=1", _status(status))

    def watchdog(self) -> bool:
        """``WATCHDOG=1`` if half of systemd's watchdog timeout has passed since the last ping
        (call it every healthy cycle); True if a ping was sent."""
        if self.watchdog_interval is None:
            return False
        now = self._clock()
        if self._last_ping is not None and now - self._last_ping < self.watchdog_interval:
            return False
        if not self.send("WATCHDOG=1"):
            return False
        self._last_ping = now
        self.watchdog_pings += 1
        return True

    def counters(self) -> dict[str, object]:
        """For the daemon's summary."""
        return {
            "enabled": self.enabled,
            "watchdog_s": None if self.watchdog_interval is None else round(2 * self.watchdog_interval, 6),
            "ready": self.ready_sent,
            "sent": self.sent,
            "watchdog_pings": self.watchdog_pings,
            "failures": self.failures,
        }

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


def _status(text: str) -> str:
    # one assignment per line: a newline in the text would start another
    return "STATUS=" + " ".join(text.split())
