"""Codec: only documented errors escape; unknown IDs are ignored and counted; fuzzing."""

from __future__ import annotations

import math

import can
import drivers_strategies as strat
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.codec import Codec
from drivers.e2e import E2EResult, E2EState, crc8
from drivers.endpoint import FrameReceiver, FrameSender
from drivers.errors import DecodeError, EncodeError
from drivers.messages import (
    BaseFault,
    BaseState,
    BaseStatus,
    Emergency,
    EncoderSample,
    GoalSet,
    Heartbeat,
    LocissConfig,
    LocissReport,
    RuntimeFault,
    RuntimeState,
    RuntimeStatus,
    Sync,
    WheelCommand,
)
from locirl_hw.observation import ChannelReport, Reception

ALL_MESSAGES = (
    "SYNC",
    "EMCY_RUNTIME",
    "EMCY_LOCISS",
    "EMCY_BASE",
    "LOCISS_ReportA",
    "LOCISS_ReportB",
    "LOCISS_Config",
    "BASE_WheelCmd",
    "BASE_Encoders",
    "BASE_Status",
    "HEARTBEAT_RUNTIME",
    "STATUS_RUNTIME",
    "GOAL_Set",
    "GOAL_Clear",
)


def msg(frame_id: int, data: bytes, **kw) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=kw.pop("ext", False), **kw)


def test_unknown_ids_are_ignored_and_counted(codec: Codec):
    assert codec.decode(msg(0x123, bytes(8))) is None
    assert codec.decode(msg(0x123, bytes(3))) is None
    assert codec.decode(msg(0x203, bytes(8), ext=True)) is None  # extended: not ours
    assert codec.decode(can.Message(arbitration_id=0x203, is_remote_frame=True, is_extended_id=False)) is None
    assert codec.decode(can.Message(arbitration_id=0x40, is_error_frame=True)) is None
    assert codec.unknown_ids[0x123] == 2
    assert codec.ignored == {"unknown_id": 2, "extended_id": 1, "remote": 1, "error_frame": 1}


def test_wrong_dlc_and_fd_are_decode_errors(codec: Codec):
    with pytest.raises(DecodeError, match="DLC 7"):
        codec.decode(msg(0x203, bytes(7)))
    with pytest.raises(DecodeError, match="CAN FD"):
        codec.decode(can.Message(arbitration_id=0x203, data=bytes(8), is_fd=True, is_extended_id=False))


def test_values_outside_the_dbc_range_are_decode_errors(codec: Codec):
    data = bytearray(codec.encode(WheelCommand((0.0, 0.0, 0.0))).data)
    data[2], data[3] = 0x00, 0x08  # wheel 0 raw -2048 = -20.48 rad/s: outside [-20.47, 20.47]
    with pytest.raises(DecodeError, match="Wheel0_Speed"):
        codec.decode(msg(0x203, bytes(data)))
    status = bytearray(codec.encode(BaseStatus(BaseState.ENABLED)).data)
    status[1] = (status[1] & 0x0F) | 0x90  # State 9: no such state
    with pytest.raises(DecodeError):
        codec.decode(msg(0x283, bytes(status)))


def test_unnamed_enum_values_are_decode_errors(codec: Codec):
    heartbeat = bytearray(codec.encode(Heartbeat(RuntimeState.ACTIVE, 1)).data)
    heartbeat[0] = 3  # NmtState 3 is not a CANopen state
    with pytest.raises(DecodeError):
        codec.decode(msg(0x701, bytes(heartbeat)))
    heartbeat[0] = 5
    heartbeat[3] = 40  # behaviour 40: neither 0..31 nor NONE
    with pytest.raises(DecodeError):
        codec.decode(msg(0x701, bytes(heartbeat)))


def test_channel_without_sender_must_be_empty(codec: Codec):
    report = bytearray(codec.encode(LocissReport(0, 0)).data)
    report[2] = 0x40  # Ch0: Sender 0 but Reflected 1
    with pytest.raises(DecodeError):
        codec.decode(msg(0x182, bytes(report)))


@pytest.mark.parametrize(
    "record",
    [
        WheelCommand((21.0, 0.0, 0.0)),
        WheelCommand((math.nan, 0.0, 0.0)),
        WheelCommand((0.0,) * 5),
        LocissConfig(64, 0, 0),
        LocissConfig(1, 8, 0),
        LocissConfig(1, 0, "fast"),
        Heartbeat(RuntimeState.ACTIVE, 1, behaviour=32),
        Heartbeat(RuntimeState.ACTIVE, 70000),
        GoalSet(16, 0.0, 0.0),
        GoalSet(1, 9000.0, 0.0),
        GoalSet(1, math.inf, 0.0),
        EncoderSample((4096, 0, 0)),
        EncoderSample((0, 0, 0), 16),
        BaseStatus(BaseState.ENABLED, BaseFault(0), 3, -1.0),
        Sync(2**32),
        RuntimeStatus(safe_stops=256),
        RuntimeStatus(e2e_errors=4096),
        RuntimeStatus(valid_streak=-1),
        Emergency(2, 0x10000),
        LocissReport(2, 0),
        LocissReport(0, 0, (ChannelReport(),) * 3),
        LocissReport(0, 0, (ChannelReport(Reception.NONE, 5),) * 4),
        LocissReport(0, 0, (ChannelReport(Reception.ROBOT, 0, 1, 1),) * 4),
        LocissReport(0, 0, (ChannelReport(Reception.ROBOT, 64),) * 4),
        "not a record",
        None,
        42,
    ],
)
def test_bad_records_are_encode_errors(codec: Codec, record):
    with pytest.raises(EncodeError):
        codec.encode(record)


def test_counter_must_be_valid(codec: Codec):
    with pytest.raises(EncodeError):
        codec.encode(LocissConfig(1, 0, 0), counter=15)


def test_encode_sets_classic_11_bit_frames(codec: Codec):
    m = codec.encode(Sync(7))
    assert (m.is_extended_id, m.is_fd, m.dlc, m.arbitration_id) == (False, False, 8, 0x080)
    assert m.data[0] == 8  # CANopen counter = step mod 240 + 1


# --- fuzzing ---------------------------------------------------------------------------------

frame_ids = st.one_of(
    st.sampled_from([0x080, 0x081, 0x082, 0x083, 0x181, 0x182, 0x183, 0x201, 0x202, 0x203, 0x282, 0x283, 0x301, 0x701]),
    st.integers(0, 0x7FF),
)


@settings(max_examples=10_000, deadline=None)
@given(frame_ids, st.binary(max_size=12), st.booleans(), st.booleans())
def test_fuzz_decoders_then_good_frame_still_decodes(frame_id: int, data: bytes, extended: bool, fd: bool):
    """Random ID, DLC and data through the codec and the E2E receiver, then a good frame.

    The codec returns a record or None, or raises DecodeError, nothing else;
    the receiver never raises; and the good frame that follows the garbage
    (into the same receiver, whose state carries over from example to
    example) still decodes.
    """
    m = can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended, is_fd=fd)
    try:
        _FUZZ_CODEC.decode(m)
    except DecodeError:
        pass
    _FUZZ_STATE["t"] += 0.01
    t = _FUZZ_STATE["t"]
    rx = _FUZZ_RECEIVER.receive(m, t)
    assert rx is None or rx.result in (None, *E2EResult)
    good = _FUZZ_SENDER.frame(EncoderSample((frame_id % 4096, len(data), 7)))
    rx = _FUZZ_RECEIVER.receive(good, t + 0.005)
    assert rx is not None and rx.record == EncoderSample((frame_id % 4096, len(data), 7))
    # only a forged frame with a right CRC (1 in 256 random ones) can disturb the sequence
    assert rx.result in (E2EResult.OK, E2EResult.WRONG_SEQUENCE, E2EResult.REPEATED)


@settings(max_examples=1000, deadline=None)
@given(st.lists(st.tuples(frame_ids, st.binary(max_size=9)), min_size=1, max_size=6))
def test_fuzz_receiver_garbage_bursts_then_a_valid_stream(garbage):
    """Bursts of garbage, then three good frames: the stream is OK again at once."""
    receiver = _FUZZ_RECEIVER
    t = 0.0
    receiver.reset(t)  # a fresh stream per example, without rebuilding 12 checkers
    for frame_id, data in garbage:
        t += 0.01
        rx = receiver.receive(msg(frame_id, data), t)
        assert rx is None or rx.result in (None, *E2EResult)
    sender = _FUZZ_SENDER
    for _ in range(3):
        t += 0.05
        good = sender.frame(EncoderSample((1, 2, 3)))
        rx = receiver.receive(good, t)
        assert rx is not None and rx.record is not None
    # the checker re-synchronises on the sender's counter: at most one WRONG_SEQUENCE
    assert receiver.checkers["BASE_Encoders"].last_result is E2EResult.OK


class _NullSink:
    def send(self, msg, timeout=None):
        pass


_FUZZ_CODEC = Codec()
_FUZZ_RECEIVER = FrameReceiver(_FUZZ_CODEC, ALL_MESSAGES)
_FUZZ_SENDER = FrameSender(_FUZZ_CODEC, _NullSink())
_FUZZ_STATE = {"t": 0.0}


@settings(max_examples=2000, deadline=None)
@given(strat.any_record, st.integers(0, 14))
def test_receiver_accepts_what_the_codec_encodes(record, counter):
    codec = _FUZZ_CODEC
    m = codec.encode(record, counter)
    name = codec.protocol.spec(m.arbitration_id).name
    receiver = FrameReceiver(codec, (name,))
    rx = receiver.receive(m, 0.0)
    assert rx is not None and rx.fresh and strat.records_close(rx.record, record)


def test_receiver_stream_becomes_valid_and_counts(codec: Codec, sink):
    sender = FrameSender(codec, sink)
    receiver = FrameReceiver(codec, ("BASE_Status",))
    for i in range(5):
        rx = receiver.receive(sender.send(BaseStatus(BaseState.ENABLED)), 0.1 * i)
        assert rx.result is E2EResult.OK
    assert receiver.state("BASE_Status") is E2EState.VALID
    assert receiver.usable("BASE_Status", 0.45)
    assert not receiver.usable("BASE_Status", 0.4 + 0.16)
    assert receiver.counters()["BASE_Status"].ok == 5
    # a frame of a message this receiver does not consume is not its business
    assert receiver.receive(codec.encode(Sync(1)), 0.5) is None


def test_runtime_status_round_trips_with_e2e(codec: Codec, sink):
    """STATUS_RUNTIME through the runtime's sender and an operator's receiver: once a second,
    OK and VALID, the record unchanged; its CRC covers the data ID 0x181, so a changed bit, a
    repeated frame or the same payload under another identifier is refused."""
    sender = FrameSender(codec, sink)
    receiver = FrameReceiver(codec, ("STATUS_RUNTIME",))
    records = [
        RuntimeStatus.of_counts(
            RuntimeFault.ENCODERS_STALE | RuntimeFault.INTERNAL,
            safe_stops=300,
            fault_entries=2,
            recoveries=1,
            e2e_errors=5000,
            valid_streak=400,
        ),
        RuntimeStatus(RuntimeFault.NONE, 44, 2, 1, 904, 0),
        RuntimeStatus(RuntimeFault(0xFF), 255, 255, 255, 4095, 255),
    ]
    assert records[0] == RuntimeStatus(RuntimeFault(0x84), 44, 2, 1, 904, 255)  # wrapped, saturated
    frames = []
    for i, record in enumerate(records):
        frame = sender.send(record)
        assert frame is not None and frame.arbitration_id == 0x181 and frame.dlc == 8
        rx = receiver.receive(frame, 1.0 * i)
        assert rx.result is E2EResult.OK and rx.record == record
        frames.append(frame)
    assert receiver.state("STATUS_RUNTIME") is E2EState.VALID
    layout = codec.protocol.spec("STATUS_RUNTIME").layout
    data = bytes(frames[-1].data)
    assert data[0] == crc8(bytes((0x81, 0x01)) + data[1:])  # data ID low, high; then the payload
    assert receiver.receive(frames[-1], 3.0).result is E2EResult.REPEATED
    flipped = bytearray(codec.encode(records[1], counter=3).data)
    flipped[5] ^= 0x01
    assert receiver.receive(msg(0x181, bytes(flipped)), 3.5).result is E2EResult.ERROR
    # the heartbeat's CRC over the same payload differs: the data ID is the identifier
    other = type(layout)(data_id=0x701, crc_byte=0, counter_byte=1, length=8, max_delta_counter=2)
    assert other.compute_crc(data) != data[0]


def test_right_crc_wrong_content_is_an_error(codec: Codec):
    """A broken sender (valid CRC over invalid content) is treated like corruption."""
    receiver = FrameReceiver(codec, ("HEARTBEAT_RUNTIME",))
    data = bytearray(codec.encode(Heartbeat(RuntimeState.ACTIVE, 1)).data)
    data[3] = 99  # behaviour 99
    layout = codec.protocol.spec("HEARTBEAT_RUNTIME").layout
    data[layout.crc_byte] = layout.compute_crc(data)
    rx = receiver.receive(msg(0x701, bytes(data)), 0.0)
    assert rx.result is E2EResult.ERROR and rx.record is None and receiver.decode_errors == 1
