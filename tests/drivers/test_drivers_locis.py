"""LOCISS drivers: over CAN frames (bus back-to-back in test_drivers_backtoback.py) and over a
UART (loop:// and a pty), with garbage, loss, torn windows and ID mismatches."""

from __future__ import annotations

import os
import random
import time

import can
import pytest
import serial

from drivers.codec import Codec
from drivers.endpoint import FrameSender
from drivers.errors import ConfigError, EncodeError, LifecycleError
from drivers.framing import FrameDecoder, encode_packet
from drivers.locis_can import LocissDriver
from drivers.locis_serial import LocissSerialDriver, SerialFrameLink, SerialLinkState
from drivers.messages import LocissConfig, LocissReport
from locirl_hw.observation import NOTHING, ChannelReport, Reception

OWN_ID = 7
WINDOW = (
    ChannelReport(Reception.ROBOT, 3, 7, 2),
    NOTHING,
    ChannelReport(Reception.OBSTACLE, OWN_ID, 2, 1),
    NOTHING,
    NOTHING,
    ChannelReport(Reception.ROBOT, 63, 0, 3),
    NOTHING,
    NOTHING,
)


def window_frames(sender: FrameSender, cycle: int, channels=WINDOW) -> list[can.Message]:
    a, b = LocissReport.split(cycle % 16, list(channels))
    return [sender.frame(a), sender.frame(b)]


def test_reading_ages_and_goes_invalid_on_timeout(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    driver.activate()
    device = FrameSender(codec, sink)
    for cycle in range(2):
        clock.advance(0.2)
        for frame in window_frames(device, cycle):
            driver.handle(frame)
    assert driver.read().valid
    clock.advance(0.25)
    reading = driver.read()
    assert reading.valid and reading.channels[0].age == pytest.approx(0.25)
    clock.advance(0.1)  # 1.75 periods since the last window: stale
    reading = driver.read()
    assert not reading.valid and reading.reports_if_valid() is None
    assert reading.reports() == WINDOW  # still inspectable, but flagged


def test_before_any_report_nothing_is_valid(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    reading = driver.read()
    assert not reading.valid and all(c.age == float("inf") for c in reading.channels)


def test_between_the_two_halves_the_previous_window_is_read(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    driver.activate()
    device = FrameSender(codec, sink)
    for cycle in range(2):
        clock.advance(0.2)
        for frame in window_frames(device, cycle):
            driver.handle(frame)
    clock.advance(0.2)
    newer = (ChannelReport(Reception.ROBOT, 9, 1, 1),) * 8
    a, b = window_frames(device, 2, newer)
    driver.handle(a)  # B of window 2 still on its way
    reading = driver.read()
    assert reading.valid and reading.cycle == 1 and reading.reports() == WINDOW
    driver.handle(b)
    reading = driver.read()
    assert reading.valid and reading.cycle == 2 and reading.reports() == newer
    assert driver.diagnostics.torn_windows == 0


def test_lost_half_window_is_not_mixed(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    driver.activate()
    device = FrameSender(codec, sink)
    for cycle in range(3):
        clock.advance(0.2)
        a, b = window_frames(device, cycle)
        driver.handle(a)
        if cycle != 2:
            driver.handle(b)
    clock.advance(0.2)
    a, b = window_frames(device, 3)
    driver.handle(b)  # A of window 3 lost, B of 2 lost before: B(3) pairs with nothing
    reading = driver.read()
    # the newest complete window is 1, two cycles old: shown, but not valid
    assert reading.cycle == 1 and not reading.valid
    assert reading.channels[0].age == pytest.approx(0.4)


def test_obstacle_echo_with_foreign_id_is_flagged(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    device = FrameSender(codec, sink)
    wrong = list(WINDOW)
    wrong[2] = ChannelReport(Reception.OBSTACLE, 12, 2, 1)  # the board thinks it is robot 12
    wrong[4] = ChannelReport(Reception.ROBOT, OWN_ID, 0, 1)  # somebody else claims our ID
    for frame in window_frames(device, 0, wrong):
        driver.handle(frame)
    assert driver.diagnostics.own_id_mismatch == 1
    assert driver.diagnostics.duplicate_id == 1


def test_config_is_repeated_every_cycle_and_speed_drops_on_deactivate(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    with pytest.raises(LifecycleError):
        driver.write_config(0, 1)
    driver.activate()
    driver.write_config(5, 3)
    for _ in range(10):
        clock.advance(0.1)
        driver.poll()
    driver.deactivate()
    configs = [codec.decode(m) for m in sink.frames]
    assert len(configs) == 1 + 5 + 1
    assert configs[-1] == LocissConfig(OWN_ID, 5, 0, True)  # still visible to others, standing
    with pytest.raises(ConfigError):
        LocissDriver(sink, 64, codec=codec)


def test_write_config_validates(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    driver.activate()
    for bad in ((8, 0), (0, 4), (-1, 0), (1.5, 1)):
        with pytest.raises(EncodeError):
            driver.write_config(*bad)


def test_garbage_frames_on_the_bus_do_not_disturb(codec, sink, clock):
    driver = LocissDriver(sink, OWN_ID, codec=codec, clock=clock)
    driver.configure()
    driver.activate()
    device = FrameSender(codec, sink)
    for cycle in range(4):
        clock.advance(0.2)
        # fixed garbage on report A's ID: fresh random bytes pass the 8-bit CRC one time in 256
        # and are then taken (a wrong sequence) for the device's frame, failing the run by chance
        garbage = random.Random(cycle).randbytes(8)
        junk = [
            can.Message(arbitration_id=0x182, data=garbage, is_extended_id=False),
            can.Message(arbitration_id=0x282, data=b"\x01", is_extended_id=False),
            can.Message(arbitration_id=0x182, data=bytes(8), is_extended_id=True),
        ]
        for frame in junk + window_frames(device, cycle):
            driver.handle(frame)
    counters = driver.e2e_counters()
    assert counters["LOCISS_ReportA"].ok == 4 and counters["LOCISS_ReportA"].error >= 1
    assert driver.read().valid is False  # errors in every window: the stream is not trusted
    for cycle in range(4, 9):
        clock.advance(0.2)
        for frame in window_frames(device, cycle):
            driver.handle(frame)
    assert driver.read().valid  # clean windows again: valid again


# --- serial ------------------------------------------------------------------------------------


def test_serial_over_loopback(codec, clock):
    link = SerialFrameLink("loop://", clock=clock)
    driver = LocissSerialDriver(link, OWN_ID, codec=codec)
    driver.configure()
    driver.activate()
    # on loop:// what we write comes back: write device frames plus garbage
    device = FrameSender(codec, link)
    port = link._port
    for cycle in range(3):
        clock.advance(0.2)
        port.write(b"\x42\x99garbage\x00\x13")  # garbage, a delimiter, a stray byte
        for frame in window_frames(device, cycle):
            link.send(frame)
        driver.poll()
    reading = driver.read()
    assert reading.valid and reading.reports() == WINDOW
    assert link.counters.bad_packets >= 3 and link.alive()
    driver.shutdown()
    assert link.state is SerialLinkState.CLOSED


def test_serial_over_a_pty_with_truncation(codec, clock):
    master, slave = os.openpty()
    try:
        link = SerialFrameLink(os.ttyname(slave), clock=clock)
        driver = LocissSerialDriver(link, OWN_ID, codec=codec)
        driver.configure()
        driver.activate()
        device = FrameSender(Codec(codec.protocol), _Null())
        decoder = FrameDecoder()
        for cycle in range(3):
            clock.advance(0.2)
            a, b = window_frames(device, cycle)
            wire_a = encode_packet(a.arbitration_id, bytes(a.data))
            wire_b = encode_packet(b.arbitration_id, bytes(b.data))
            os.write(master, wire_a[:6] + wire_a + wire_b)  # a truncated copy first
            _wait_readable(link)
            driver.poll()
        assert driver.read().valid and driver.read().reports() == WINDOW
        driver.write_config(2, 1)
        out = _read_until(master, decoder)
        assert codec.decode_data(*out[0]) == LocissConfig(OWN_ID, 2, 1, True)
        driver.shutdown()
    finally:
        os.close(master)
        os.close(slave)


def _wait_readable(link: SerialFrameLink, timeout: float = 2.0) -> None:
    deadline = time.monotonic() + timeout
    while link._port.in_waiting == 0 and time.monotonic() < deadline:
        time.sleep(0.001)
    time.sleep(0.005)


def _read_until(fd: int, decoder: FrameDecoder, timeout: float = 2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        out = decoder.feed(os.read(fd, 256))
        if out:
            return out
    raise AssertionError("nothing received on the pty")


class _Null:
    def send(self, msg, timeout=None):
        pass


def test_serial_link_failure_goes_down_and_reopens_with_backoff(clock):
    link = SerialFrameLink("loop://", clock=clock, backoff_initial=0.1, backoff_max=0.4)
    assert link.open()

    class Exploding:
        def read(self, n):
            raise serial.SerialException("device unplugged")

        def write(self, data):
            raise serial.SerialTimeoutException("write timeout")

        def close(self):
            pass

    link._port = Exploding()
    assert link.receive() == []
    assert link.state is SerialLinkState.DOWN and "unplugged" in link.last_error
    assert not link.send(can.Message(arbitration_id=0x202, data=bytes(8), is_extended_id=False))
    link.poll(clock.now + 0.05)
    assert link.state is SerialLinkState.DOWN  # back-off not over
    link.poll(clock.now + 0.11)
    assert link.state is SerialLinkState.OPEN and link.reopens == 1


def test_serial_open_failure_is_a_configure_error(codec, clock):
    link = SerialFrameLink("/dev/does-not-exist-locirl", clock=clock)
    driver = LocissSerialDriver(link, OWN_ID, codec=codec)
    from drivers.errors import TransportError

    with pytest.raises(TransportError):
        driver.configure()
    assert link.state is SerialLinkState.DOWN
