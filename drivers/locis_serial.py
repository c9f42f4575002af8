"""LOCISS over a UART (pyserial): the same frames as on CAN, COBS-framed with CRC-16.

:class:`SerialFrameLink` is the link: it opens any pyserial URL (a device
such as ``/dev/ttyUSB0``, a pty, ``socket://host:port``, ``loop://``), writes
frames as :mod:`drivers.framing` packets and turns received bytes back into
``can.Message`` objects.  It is a :class:`~drivers.endpoint.FrameSink`, never
blocks (timeout 0 reads, bounded write timeout), and on any port error closes
the port and reopens it with exponential back-off, reporting its state instead
of raising into the loop.

:class:`LocissSerialDriver` is :class:`~drivers.locis_can.LocissDriver` on
such a link: ``poll(now)`` pumps the port, then does the driver's periodic
work, so the runtime uses it exactly like the CAN one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from enum import Enum
from typing import Any

import can
import serial

from .codec import Codec
from .errors import ConfigError, EncodeError, TransportError
from .framing import FrameDecoder, FramingCounters, encode_packet
from .locis_can import LocissDriver


class SerialLinkState(Enum):
    """Condition of the serial link."""

    CLOSED = "closed"  # not opened yet, or closed on purpose
    OPEN = "open"
    DOWN = "down"  # failed; reopening with back-off


class SerialFrameLink:
    """Robot-bus frames over a serial port.

    ``port`` is a pyserial URL or an already open ``serial.SerialBase`` (which
    the link then cannot reopen after a failure).  ``link_timeout``: the link
    counts as alive while a good packet arrived within this many seconds.
    """

    def __init__(
        self,
        port: str | serial.SerialBase,
        *,
        baudrate: int = 115200,
        clock: Callable[[], float] = time.monotonic,
        write_timeout: float = 0.05,
        partial_timeout: float = 0.05,
        link_timeout: float = 1.0,
        backoff_initial: float = 0.1,
        backoff_max: float = 5.0,
        max_read: int = 4096,
    ) -> None:
        if isinstance(port, str):
            if not port:
                raise ConfigError("serial port URL is empty")
            self.url: str | None = port
            self._port: serial.SerialBase | None = None
        else:
            self.url = None
            self._port = port
        if not 0 < backoff_initial <= backoff_max:
            raise ConfigError("need 0 < backoff_initial <= backoff_max")
        self.baudrate = baudrate
        self.clock = clock
        self.write_timeout = write_timeout
        self.link_timeout = link_timeout
        self.backoff_initial = backoff_initial
        self.backoff_max = backoff_max
        self.max_read = max_read
        self.decoder = FrameDecoder(partial_timeout)
        self.state = SerialLinkState.OPEN if self._port is not None else SerialLinkState.CLOSED
        self.last_error: str | None = None
        self.failures = 0
        self.reopens = 0
        self.sent = 0
        self.send_failures = 0
        self._backoff = backoff_initial
        self._retry_at = -math.inf
        self._last_packet_time: float | None = None

    # -- port management -------------------------------------------------------------------

    def open(self) -> bool:
        """Open the port now (True on success); on failure the link is DOWN and retries later."""
        if self._port is not None and self.state is SerialLinkState.OPEN:
            return True
        if self.url is None:
            return False  # a port object we were given cannot be reopened
        try:
            self._port = serial.serial_for_url(
                self.url, baudrate=self.baudrate, timeout=0, write_timeout=self.write_timeout
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self._fail(f"open {self.url}: {exc}", self.clock())
            return False
        self.decoder.reset()
        self.state = SerialLinkState.OPEN
        self._backoff = self.backoff_initial
        return True

    def close(self) -> None:
        """Close the port (idempotent); the link stays CLOSED until :meth:`open`."""
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
        self.state = SerialLinkState.CLOSED

    def _fail(self, reason: str, now: float) -> None:
        self.failures += 1
        self.last_error = reason
        port, self._port = self._port, None
        if port is not None and self.url is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
        self.state = SerialLinkState.DOWN
        self._retry_at = now + self._backoff
        self._backoff = min(self._backoff * 2, self.backoff_max)

    def poll(self, now: float | None = None) -> None:
        """Reopen a DOWN link when its back-off has elapsed."""
        now = self.clock() if now is None else now
        if self.state is SerialLinkState.DOWN and now >= self._retry_at and self.url is not None:
            self.reopens += 1
            self.open()

    def alive(self, now: float | None = None) -> bool:
        """True if the port is open and a good packet arrived within ``link_timeout``."""
        now = self.clock() if now is None else now
        return (
            self.state is SerialLinkState.OPEN
            and self._last_packet_time is not None
            and now - self._last_packet_time <= self.link_timeout
        )

    # -- frames -----------------------------------------------------------------------------

    def send(self, msg: can.Message) -> bool:
        """Write one frame; False (counted) if the link is not open or the write failed.

        :raises EncodeError: the frame cannot be framed (not 11-bit, more than 8 bytes).
        """
        if msg.is_extended_id:
            raise EncodeError("the LOCISS UART carries 11-bit frames only")
        packet = encode_packet(msg.arbitration_id, bytes(msg.data))
        port = self._port
        if port is None or self.state is not SerialLinkState.OPEN:
            self.send_failures += 1
            return False
        try:
            port.write(packet)
        except (serial.SerialException, OSError) as exc:  # includes SerialTimeoutException
            self.send_failures += 1
            self._fail(f"write: {exc}", self.clock())
            return False
        self.sent += 1
        return True

    def receive(self, now: float | None = None) -> list[can.Message]:
        """Every complete frame received so far (never blocks)."""
        now = self.clock() if now is None else now
        port = self._port
        if port is None or self.state is not SerialLinkState.OPEN:
            return []
        try:
            data = port.read(self.max_read)
        except (serial.SerialException, OSError) as exc:
            self._fail(f"read: {exc}", now)
            return []
        packets = self.decoder.feed(data, now)
        if packets:
            self._last_packet_time = now
        return [
            can.Message(
                arbitration_id=frame_id, data=payload, dlc=len(payload), is_extended_id=False, timestamp=now, is_rx=True
            )
            for frame_id, payload in packets
        ]

    @property
    def counters(self) -> FramingCounters:
        """Framing counters of the receive side."""
        return self.decoder.counters


class LocissSerialDriver(LocissDriver):
    """The LOCISS driver on a UART: same API as :class:`LocissDriver`, plus the link.

    ``configure()`` opens the port (raising TransportError if that fails, as
    ros2_control's ``on_configure`` fails when communication cannot be set up);
    afterwards port failures only show in :attr:`link` state and counters.
    """

    def __init__(
        self,
        link: SerialFrameLink,
        own_id: int,
        *,
        codec: Codec | None = None,
        clock: Callable[[], float] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(link, own_id, codec=codec, clock=clock or link.clock, **kwargs)
        self.link = link

    def _on_configure(self) -> None:
        if not self.link.open():
            raise TransportError(f"cannot open the LOCISS UART: {self.link.last_error}")
        super()._on_configure()

    def _on_shutdown(self) -> None:
        self.link.close()

    def pump(self, now: float | None = None) -> None:
        """Reopen the link if due and consume every received frame (no periodic work): a
        reader calls it before :meth:`read`, since on a UART nobody routes frames in."""
        now = self.clock() if now is None else now
        self.link.poll(now)
        for msg in self.link.receive(now):
            self.handle(msg, now)

    def poll(self, now: float | None = None, *, consume: bool = True) -> None:
        """Reopen the link if due, consume every received frame, then the periodic work.

        ``consume=False`` leaves the received frames in the port for the next :meth:`pump`:
        a lock-step reader's clock stands still between two steps, and frames that arrive
        after one step's cycle belong to the next step, so they must get its time.
        """
        now = self.clock() if now is None else now
        if consume:
            self.pump(now)
        else:
            self.link.poll(now)
        super().poll(now)
