"""robot.dbc: loads cleanly, matches the protocol's promises, and every message round-trips."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import drivers_strategies as strat
import pytest
from hypothesis import given, settings

from drivers.codec import Codec, Protocol, default_dbc_path
from drivers.messages import (
    BaseState,
    EmcyCode,
    GoalState,
    NmtState,
    NodeId,
    RuntimeFault,
    RuntimeState,
    WheelMode,
)

EXPECTED_FRAMES = {
    # name: (id, sender, period in s or None for events, E2E protected)
    "SYNC": (0x080, "RUNTIME", 0.05, False),
    "EMCY_RUNTIME": (0x081, "RUNTIME", None, True),
    "EMCY_LOCISS": (0x082, "LOCISS", None, True),
    "EMCY_BASE": (0x083, "BASE", None, True),
    "STATUS_RUNTIME": (0x181, "RUNTIME", 1.0, True),
    "LOCISS_ReportA": (0x182, "LOCISS", 0.2, True),
    "BASE_Encoders": (0x183, "BASE", 0.05, True),
    "GOAL_Set": (0x201, "OPERATOR", None, True),
    "LOCISS_Config": (0x202, "RUNTIME", 0.2, True),
    "BASE_WheelCmd": (0x203, "RUNTIME", 0.1, True),
    "LOCISS_ReportB": (0x282, "LOCISS", 0.2, True),
    "BASE_Status": (0x283, "BASE", 0.1, True),
    "GOAL_Clear": (0x301, "OPERATOR", None, True),
    "HEARTBEAT_RUNTIME": (0x701, "RUNTIME", 0.2, True),
    # SecOC authenticators (drivers.secoc): sent right after each frame of their message
    "SECOC_SYNC": (0x090, "RUNTIME", None, False),
    "SECOC_LOCISS_ReportA": (0x192, "LOCISS", None, False),
    "SECOC_BASE_Encoders": (0x193, "BASE", None, False),
    "SECOC_GOAL_Set": (0x211, "OPERATOR", None, False),
    "SECOC_LOCISS_Config": (0x212, "RUNTIME", None, False),
    "SECOC_BASE_WheelCmd": (0x213, "RUNTIME", None, False),
    "SECOC_LOCISS_ReportB": (0x292, "LOCISS", None, False),
    "SECOC_BASE_Status": (0x293, "BASE", None, False),
    "SECOC_GOAL_Clear": (0x311, "OPERATOR", None, False),
}


def test_dbc_loads_strictly():
    db = cantools.database.load_file(str(default_dbc_path()), strict=True)
    assert {m.name for m in db.messages} == set(EXPECTED_FRAMES)
    assert [n.name for n in db.nodes] == ["RUNTIME", "LOCISS", "BASE", "OPERATOR"]


def test_cantools_dump_is_clean():
    cli = Path(sys.executable).with_name("cantools")
    command = [str(cli)] if cli.exists() else [sys.executable, "-m", "cantools"]
    out = subprocess.run([*command, "dump", str(default_dbc_path())], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""
    for name in EXPECTED_FRAMES:
        assert f"Name:           {name}" in out.stdout


def test_frame_map(protocol: Protocol):
    for name, (frame_id, sender, period, protected) in EXPECTED_FRAMES.items():
        spec = protocol.spec(name)
        assert (spec.frame_id, spec.sender, spec.period, spec.layout is not None) == (
            frame_id,
            sender,
            period,
            protected,
        ), name
        if spec.layout is not None:
            assert spec.layout.data_id == frame_id  # data ID = CAN ID (masquerade check)
    ids = [m.frame_id for m in protocol.database.messages]
    assert len(ids) == len(set(ids))  # one message per identifier


def test_canopen_identifiers(protocol: Protocol):
    assert protocol.spec("SYNC").frame_id == 0x080
    assert protocol.spec("HEARTBEAT_RUNTIME").frame_id == 0x700 + NodeId.RUNTIME
    assert protocol.spec("STATUS_RUNTIME").frame_id == 0x180 + NodeId.RUNTIME  # TPDO1
    for node in NodeId:
        assert protocol.spec(f"EMCY_{node.name}").frame_id == 0x080 + node
    # CANopen heartbeat consumers read the NMT state from byte 0
    nmt = protocol.database.get_message_by_name("HEARTBEAT_RUNTIME").get_signal_by_name("NmtState")
    assert (nmt.start, nmt.length) == (0, 8)
    layout = protocol.spec("EMCY_BASE").layout
    assert layout is not None and (layout.crc_byte, layout.counter_byte) == (3, 4)


def test_classic_can_everywhere(protocol: Protocol):
    for message in protocol.database.messages:
        assert not message.is_extended_frame and message.frame_id <= 0x7FF
        assert message.length == 8 and not message.is_fd
        for signal in message.signals:
            assert signal.minimum is not None and signal.maximum is not None, signal.name


def test_physical_signals_have_units(protocol: Protocol):
    db = protocol.database
    expected = {
        ("BASE_WheelCmd", "Wheel0_Speed"): "rad/s",
        ("BASE_Encoders", "Wheel0_Ticks"): "tick",
        ("BASE_Status", "SupplyVoltage"): "V",
        ("BASE_Status", "Temperature"): "degC",
        ("GOAL_Set", "X"): "m",
        ("GOAL_Set", "Y"): "m",
        ("SYNC", "StepPeriod"): "s",
        ("LOCISS_Config", "MotionDir"): "sector",
    }
    for (message, signal), unit in expected.items():
        assert db.get_message_by_name(message).get_signal_by_name(signal).unit == unit


def test_watchdog_is_documented(protocol: Protocol):
    from sim_bus.emulators import BaseModel  # the emulated base keeps what the DBC says

    comment = protocol.spec("BASE_WheelCmd").comment
    assert f"{round(BaseModel().watchdog_timeout * 1000)} ms" in comment and "watchdog" in comment


@pytest.mark.parametrize(
    "message, signal, enum",
    [
        ("BASE_WheelCmd", "Mode", WheelMode),
        ("BASE_Status", "State", BaseState),
        ("HEARTBEAT_RUNTIME", "NmtState", NmtState),
        ("HEARTBEAT_RUNTIME", "RuntimeState", RuntimeState),
        ("HEARTBEAT_RUNTIME", "GoalState", GoalState),
        ("EMCY_BASE", "ErrorCode", EmcyCode),
    ],
)
def test_named_values_match_enums(protocol: Protocol, message: str, signal: str, enum):
    choices = protocol.database.get_message_by_name(message).get_signal_by_name(signal).choices
    assert {int(k): str(v) for k, v in choices.items()} == {m.value: m.name for m in enum}


def test_signals_fit_the_frame_without_overlap(protocol: Protocol):
    for message in protocol.database.messages:
        used = 0
        for signal in message.signals:
            assert signal.byte_order == "little_endian", (message.name, signal.name)  # Intel, as documented
            bits = ((1 << signal.length) - 1) << signal.start
            assert bits < 1 << 64 and not bits & used, (message.name, signal.name)
            used |= bits


def test_status_runtime_layout_and_fault_bits(protocol: Protocol):
    message = protocol.database.get_message_by_name("STATUS_RUNTIME")
    layout = {s.name: (s.start, s.length) for s in message.signals}
    assert layout == {
        "E2E_CRC": (0, 8),
        "E2E_Counter": (8, 4),
        "Faults": (12, 8),
        "SafeStops": (20, 8),
        "FaultEntries": (28, 8),
        "Recoveries": (36, 8),
        "E2EErrors": (44, 12),
        "ValidStreak": (56, 8),
    }
    assert protocol.spec("STATUS_RUNTIME").layout.max_delta_counter == 2
    # the signal's comment names every bit as RuntimeFault numbers it, and the flag fills the signal
    comment = message.get_signal_by_name("Faults").comment
    bits = [m for m in RuntimeFault if m]
    for member in bits:
        assert f"bit{member.value.bit_length() - 1} {member.name.lower().replace('lociss', 'locis')}" in comment
    assert sum(bits) == (1 << message.get_signal_by_name("Faults").length) - 1


def _round_trip(codec: Codec, record) -> None:
    for counter in (0, 14):
        msg = codec.encode(record, counter)
        assert msg.is_extended_id is False and msg.dlc == 8 and len(msg.data) == 8
        decoded = codec.decode(msg)
        assert strat.records_close(decoded, record), (record, decoded)
        # the DBC alone (what `cantools decode` does with a log) reads the frame too
        codec.protocol.database.decode_message(msg.arbitration_id, msg.data)


@pytest.mark.parametrize("kind", sorted(strat.RECORDS))
def test_every_message_round_trips(protocol: Protocol, kind: str):
    codec = Codec(protocol)

    @settings(max_examples=300, deadline=None)
    @given(strat.RECORDS[kind])
    def check(record):
        _round_trip(codec, record)

    check()
