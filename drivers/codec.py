"""Records <-> ``can.Message`` through ``robot.dbc`` and cantools.

The codec is symmetric: the same :class:`Codec` encodes and decodes every
message, so the runtime (host side) and the simulator's device emulators
(device side) speak one implementation of the protocol.

* :meth:`Codec.encode` turns a record into a protected ``can.Message`` (11-bit
  ID, DLC 8, alive counter and CRC filled for protected messages);
* :meth:`Codec.decode` turns a ``can.Message`` into a record, or ``None`` for
  frames that are not ours (unknown ID, extended ID, remote or error frame),
  which are counted in :attr:`Codec.ignored`; it does *not* judge E2E fields
  (that is the receiver's job, :mod:`drivers.endpoint`);
* errors are :class:`~drivers.errors.EncodeError` / :class:`~drivers.errors.DecodeError`
  only; cantools' and python's exceptions are wrapped.

Range checks are done here, from the DBC's ``[min|max]``, instead of by
cantools' ``strict`` mode: the same check in one tight loop costs a fraction of
cantools' and lets decoding be as strict as encoding (cantools does not check
ranges when decoding).

The loaded DBC and the per-message bindings form a :class:`Protocol`, which is
immutable and can be shared by any number of codecs (one per robot in a
simulation); a codec adds only its counters.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, cast

import can
import cantools
from cantools.database.can.message import Message as DbcMessage

from .e2e import E2ELayout
from .errors import ConfigError, DecodeError, EncodeError
from .messages import (
    CHANNELS_PER_REPORT,
    MAX_ROBOT_ID,
    MAX_WHEELS,
    NO_BEHAVIOUR_RAW,
    Authenticator,
    BaseFault,
    BaseState,
    BaseStatus,
    Emergency,
    EncoderSample,
    GoalClear,
    GoalSet,
    GoalState,
    Heartbeat,
    LocissConfig,
    LocissReport,
    NmtState,
    NodeId,
    Record,
    RuntimeFault,
    RuntimeState,
    RuntimeStatus,
    Sync,
    WheelCommand,
    WheelMode,
)
from .records import ChannelReport, Reception

#: every frame on the robot bus has this length (classic CAN, DLC 8)
FRAME_LENGTH = 8
E2E_CRC_SIGNAL = "E2E_CRC"
E2E_COUNTER_SIGNAL = "E2E_Counter"


def default_dbc_path() -> Path:
    """Path of the shipped ``robot.dbc``: package data of ``drivers``, found by importlib.resources."""
    return Path(str(resources.files("drivers") / "robot.dbc"))


@dataclass(frozen=True)
class MessageSpec:
    """What the protocol says about one message (from the DBC)."""

    name: str
    frame_id: int
    sender: str
    period: float | None  # seconds (GenMsgCycleTime); None = event-driven
    layout: E2ELayout | None  # None = not E2E-protected
    comment: str


# --- field mappings, one pair per message --------------------------------------------
# Each binding turns a record into the dict of signal values cantools encodes
# and back.  They are written out per message rather than derived by
# reflection: the mapping *is* the protocol, and it should read like it.

_FAULT_SIGNALS = (
    ("Fault_Watchdog", BaseFault.WATCHDOG_EXPIRED),
    ("Fault_Overcurrent", BaseFault.OVERCURRENT),
    ("Fault_Estop", BaseFault.ESTOP),
    ("Fault_Overtemp", BaseFault.OVERTEMPERATURE),
    ("Fault_Undervoltage", BaseFault.UNDERVOLTAGE),
    ("Fault_Encoder", BaseFault.ENCODER),
    ("Fault_Motor", BaseFault.MOTOR),
    ("Fault_CommandE2E", BaseFault.COMMAND_E2E),
)
_WHEEL_SPEED = tuple(f"Wheel{i}_Speed" for i in range(MAX_WHEELS))
_WHEEL_TICKS = tuple(f"Wheel{i}_Ticks" for i in range(MAX_WHEELS))
_WHEEL_ENC_FAULT = tuple(f"Wheel{i}_EncFault" for i in range(MAX_WHEELS))


def _sync_out(r: Sync) -> dict[str, Any]:
    return {"Counter": r.counter, "Step": r.step, "StepPeriod": r.step_period}


def _sync_in(d: dict[str, Any]) -> Sync:
    return Sync(d["Step"], d["StepPeriod"])


def _emcy_out(r: Emergency) -> dict[str, Any]:
    return {"ErrorCode": r.error_code, "ErrorRegister": r.error_register, "Detail": r.detail}


def _emcy_in_for(node: NodeId) -> Callable[[dict[str, Any]], Emergency]:
    def _emcy_in(d: dict[str, Any]) -> Emergency:
        return Emergency(node, d["ErrorCode"], d["ErrorRegister"], d["Detail"])

    return _emcy_in


def _config_out(r: LocissConfig) -> dict[str, Any]:
    return {"OwnId": r.own_id, "MotionDir": r.motion_dir, "SpeedLevel": r.speed, "TxEnable": 1 if r.transmit else 0}


def _config_in(d: dict[str, Any]) -> LocissConfig:
    return LocissConfig(d["OwnId"], d["MotionDir"], d["SpeedLevel"], bool(d["TxEnable"]))


def _wheel_cmd_out(r: WheelCommand) -> dict[str, Any]:
    speeds = r.speeds
    if len(speeds) != MAX_WHEELS:
        raise EncodeError(f"WheelCommand has {len(speeds)} speeds, at most {MAX_WHEELS} fit")
    d: dict[str, Any] = {"Mode": int(r.mode)}
    for name, value in zip(_WHEEL_SPEED, speeds):
        d[name] = value
    return d


def _wheel_cmd_in(d: dict[str, Any]) -> WheelCommand:
    return WheelCommand(tuple(d[n] for n in _WHEEL_SPEED), WheelMode(d["Mode"]))


def _encoders_out(r: EncoderSample) -> dict[str, Any]:
    if len(r.ticks) != MAX_WHEELS:
        raise EncodeError(f"EncoderSample has {len(r.ticks)} counters, at most {MAX_WHEELS} fit")
    mask = r.fault_mask
    if not 0 <= mask < 1 << MAX_WHEELS:
        raise EncodeError(f"encoder fault mask {mask!r} not in 0..15")
    d: dict[str, Any] = {}
    for i, (name, value) in enumerate(zip(_WHEEL_TICKS, r.ticks)):
        d[name] = value
        d[_WHEEL_ENC_FAULT[i]] = (mask >> i) & 1
    return d


def _encoders_in(d: dict[str, Any]) -> EncoderSample:
    mask = 0
    for i, name in enumerate(_WHEEL_ENC_FAULT):
        mask |= d[name] << i
    return EncoderSample(tuple(d[n] for n in _WHEEL_TICKS), mask)


def _status_out(r: BaseStatus) -> dict[str, Any]:
    faults = int(r.faults)
    if not 0 <= faults <= 0xFF:
        raise EncodeError(f"base fault bits {faults!r} not in 0..255")
    d: dict[str, Any] = {
        "State": int(r.state),
        "WheelCount": r.wheel_count,
        "SupplyVoltage": r.supply_voltage,
        "Temperature": r.temperature,
        "RejectedCmds": r.rejected_commands,
    }
    for name, bit in _FAULT_SIGNALS:
        d[name] = 1 if faults & bit else 0
    return d


def _status_in(d: dict[str, Any]) -> BaseStatus:
    faults = 0
    for name, bit in _FAULT_SIGNALS:
        if d[name]:
            faults |= bit
    return BaseStatus(
        BaseState(d["State"]),
        BaseFault(faults),
        d["WheelCount"],
        d["SupplyVoltage"],
        d["Temperature"],
        d["RejectedCmds"],
    )


def _heartbeat_out(r: Heartbeat) -> dict[str, Any]:
    b = r.behaviour
    if b is None:
        b = NO_BEHAVIOUR_RAW
    elif not 0 <= b <= 31:
        raise EncodeError(f"behaviour {b!r} not in 0..31 (or None)")
    assert r.nmt is not None  # Heartbeat.__post_init__ fills it in from the state
    return {
        "NmtState": int(r.nmt),
        "RuntimeState": int(r.state),
        "Behaviour": b,
        "MotionDir": r.motion_dir,
        "SpeedLevel": r.speed,
        "GoalState": int(r.goal_state),
        "GoalId": r.goal_id,
        "Cycle": r.cycle,
    }


def _heartbeat_in(d: dict[str, Any]) -> Heartbeat:
    b = d["Behaviour"]
    if b == NO_BEHAVIOUR_RAW:
        behaviour = None
    elif b <= 31:
        behaviour = b
    else:
        raise ValueError(f"behaviour {b} is neither 0..31 nor 255")
    return Heartbeat(
        RuntimeState(d["RuntimeState"]),
        d["Cycle"],
        behaviour,
        d["MotionDir"],
        d["SpeedLevel"],
        GoalState(d["GoalState"]),
        d["GoalId"],
        NmtState(d["NmtState"]),
    )


def _runtime_status_out(r: RuntimeStatus) -> dict[str, Any]:
    return {
        "Faults": int(r.faults),
        "SafeStops": r.safe_stops,
        "FaultEntries": r.fault_entries,
        "Recoveries": r.recoveries,
        "E2EErrors": r.e2e_errors,
        "ValidStreak": r.valid_streak,
    }


def _runtime_status_in(d: dict[str, Any]) -> RuntimeStatus:
    return RuntimeStatus(
        RuntimeFault(d["Faults"]),
        d["SafeStops"],
        d["FaultEntries"],
        d["Recoveries"],
        d["E2EErrors"],
        d["ValidStreak"],
    )


def _goal_set_out(r: GoalSet) -> dict[str, Any]:
    return {"GoalId": r.goal_id, "X": r.x, "Y": r.y}


def _goal_set_in(d: dict[str, Any]) -> GoalSet:
    return GoalSet(d["GoalId"], d["X"], d["Y"])


def _goal_clear_out(r: GoalClear) -> dict[str, Any]:
    return {"GoalId": r.goal_id}


def _goal_clear_in(d: dict[str, Any]) -> GoalClear:
    return GoalClear(d["GoalId"])


def _auth_out(r: Authenticator) -> dict[str, Any]:
    return {"Freshness": r.freshness, "Mac": r.mac}


def _auth_in(d: dict[str, Any]) -> Authenticator:
    return Authenticator(int(d["Freshness"]), int(d["Mac"]))


def _channel_wire(report: ChannelReport) -> tuple[int, int, int, int]:
    """(Sender, Reflected, Code, Speed) of one channel report; raises EncodeError."""
    kind = report.kind
    if kind == Reception.NONE:
        if report.sender_id or report.code or report.speed:
            raise EncodeError(f"a NONE channel report carries no sender, code or speed: {report}")
        return 0, 0, 0, 0
    if kind != Reception.OBSTACLE and kind != Reception.ROBOT:
        raise EncodeError(f"unknown reception kind {kind!r}")
    if not (isinstance(report.sender_id, int) and 1 <= report.sender_id <= MAX_ROBOT_ID):
        raise EncodeError(f"sender id {report.sender_id!r} not in 1..{MAX_ROBOT_ID}")
    return report.sender_id, 1 if kind == Reception.OBSTACLE else 0, report.code, report.speed


def _channel_table() -> dict[tuple[int, int, int, int], ChannelReport]:
    """Every valid (Sender, Reflected, Code, Speed) -> its (shared, immutable) ChannelReport.

    4033 entries; decoding a report then costs a dict lookup per channel
    instead of constructing and validating four dataclasses.
    """
    table = {(0, 0, 0, 0): ChannelReport()}
    for sender in range(1, MAX_ROBOT_ID + 1):
        for code in range(8):
            for speed in range(4):
                table[(sender, 0, code, speed)] = ChannelReport(Reception.ROBOT, sender, code, speed)
                table[(sender, 1, code, speed)] = ChannelReport(Reception.OBSTACLE, sender, code, speed)
    return table


def _report_binding(
    group: int, table: dict[tuple[int, int, int, int], ChannelReport]
) -> tuple[Callable[[LocissReport], dict[str, Any]], Callable[[dict[str, Any]], LocissReport]]:
    first = group * CHANNELS_PER_REPORT
    names = tuple(
        (f"Ch{k}_Sender", f"Ch{k}_Reflected", f"Ch{k}_Code", f"Ch{k}_Speed")
        for k in range(first, first + CHANNELS_PER_REPORT)
    )

    def report_out(r: LocissReport) -> dict[str, Any]:
        if len(r.channels) != CHANNELS_PER_REPORT:
            raise EncodeError(f"a LOCISS report frame carries {CHANNELS_PER_REPORT} channels, got {len(r.channels)}")
        d: dict[str, Any] = {"Cycle": r.cycle}
        for (n_sender, n_reflected, n_code, n_speed), report in zip(names, r.channels):
            d[n_sender], d[n_reflected], d[n_code], d[n_speed] = _channel_wire(report)
        return d

    def report_in(d: dict[str, Any]) -> LocissReport:
        channels = []
        for n_sender, n_reflected, n_code, n_speed in names:
            key = (d[n_sender], d[n_reflected], d[n_code], d[n_speed])
            report = table.get(key)
            if report is None:
                raise ValueError(
                    f"channel {n_sender[:3]} {key}: nothing received must have code, speed and Reflected 0"
                )
            channels.append(report)
        return LocissReport(group, d["Cycle"], tuple(channels))

    return report_out, report_in


# --- bindings ----------------------------------------------------------------------


class _Binding:
    """One DBC message with its record mapping and precomputed checks."""

    __slots__ = ("spec", "dbc", "record_out", "record_in", "encode_limits", "decode_limits", "e2e_defaults")

    def __init__(
        self,
        spec: MessageSpec,
        dbc: DbcMessage,
        record_out: Callable[[Any], dict[str, Any]],
        record_in: Callable[[dict[str, Any]], Record],
    ) -> None:
        self.spec = spec
        self.dbc = dbc
        self.record_out = record_out
        self.record_in = record_in
        encode_limits = []
        decode_limits = []
        for signal in dbc.signals:
            if signal.name in (E2E_CRC_SIGNAL, E2E_COUNTER_SIGNAL):
                continue  # the E2E layer owns these
            lo, hi = signal.minimum, signal.maximum
            if lo is None or hi is None:
                raise ConfigError(f"{dbc.name}.{signal.name}: every signal needs a [min|max] range")
            encode_limits.append((signal.name, lo, hi))
            scale, offset = float(signal.scale), float(signal.offset)
            raw_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
            raw_hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
            wire_lo, wire_hi = sorted((raw_lo * scale + offset, raw_hi * scale + offset))
            half_step = abs(scale) / 2  # decoded values sit on the grid: compare with slack
            if wire_lo < lo - half_step or wire_hi > hi + half_step:
                decode_limits.append((signal.name, lo - half_step, hi + half_step))
        self.encode_limits = tuple(encode_limits)
        self.decode_limits = tuple(decode_limits)
        self.e2e_defaults = {E2E_CRC_SIGNAL: 0, E2E_COUNTER_SIGNAL: 0} if spec.layout is not None else {}

    def encode(self, record: Any, counter: int) -> bytearray:
        try:
            values = self.record_out(record)
            for name, lo, hi in self.encode_limits:
                value = values[name]
                if not lo <= value <= hi:  # also rejects NaN
                    raise EncodeError(f"{self.spec.name}.{name} = {value!r} outside [{lo}, {hi}]")
            values.update(self.e2e_defaults)
            data = bytearray(self.dbc.encode(values, scaling=True, padding=False, strict=False))
        except EncodeError:
            raise
        except (
            cantools.database.errors.EncodeError,
            KeyError,
            TypeError,
            ValueError,
            OverflowError,
            AttributeError,
        ) as exc:
            raise EncodeError(f"cannot encode {record!r} as {self.spec.name}: {exc}") from exc
        layout = self.spec.layout
        if layout is not None:
            try:
                layout.protect(data, counter)
            except ValueError as exc:
                raise EncodeError(str(exc)) from exc
        return data

    def decode(self, data: bytes | bytearray) -> Record:
        if len(data) != FRAME_LENGTH:
            raise DecodeError(f"{self.spec.name}: DLC {len(data)}, expected {FRAME_LENGTH}")
        try:
            # cantools annotates ``data: bytes`` (it reads any buffer) and one result for every flag:
            # unless asked for containers and choices it is a dict of numbers
            values = cast("dict[str, float]", self.dbc.decode(cast(bytes, data), decode_choices=False, scaling=True))
            for name, lo, hi in self.decode_limits:
                value = values[name]
                if not lo <= value <= hi:
                    raise DecodeError(f"{self.spec.name}.{name} = {value!r} outside the DBC range")
            return self.record_in(values)
        except DecodeError:
            raise
        except (cantools.database.errors.DecodeError, KeyError, TypeError, ValueError) as exc:
            raise DecodeError(f"{self.spec.name}: {exc}") from exc


def _message_period(message: DbcMessage) -> float | None:
    attributes = message.dbc.attributes if message.dbc is not None else {}
    send_type = attributes.get("GenMsgSendType")
    if send_type is not None and send_type.value in (1, "Event"):
        return None
    if message.cycle_time:
        return message.cycle_time / 1000.0
    return None


def _message_layout(message: DbcMessage) -> E2ELayout | None:
    attributes = message.dbc.attributes if message.dbc is not None else {}
    data_id = attributes.get("E2E_DataID")
    if data_id is None or data_id.value == 0:
        return None
    signals = {s.name: s for s in message.signals}
    crc_signal = signals.get(E2E_CRC_SIGNAL)
    counter_signal = signals.get(E2E_COUNTER_SIGNAL)
    if crc_signal is None or counter_signal is None:
        raise ConfigError(f"{message.name} has an E2E_DataID but no {E2E_CRC_SIGNAL} and {E2E_COUNTER_SIGNAL} signals")
    if (
        crc_signal.start % 8
        or crc_signal.length != 8
        or counter_signal.start % 8
        or counter_signal.length != 4
        or crc_signal.byte_order != "little_endian"
    ):
        raise ConfigError(
            f"{message.name}: the E2E CRC must be a whole byte and the counter the low nibble of a byte (profile 1)"
        )
    max_delta = attributes.get("E2E_MaxDeltaCounter")
    # a DBC may leave the attribute at its default; cantools then omits it
    default_max_delta = 2
    return E2ELayout(
        data_id=int(data_id.value),
        crc_byte=crc_signal.start // 8,
        counter_byte=counter_signal.start // 8,
        length=message.length,
        max_delta_counter=int(max_delta.value) if max_delta else default_max_delta,
    )


class Protocol:
    """The robot bus protocol: the loaded DBC plus one binding per message.

    Immutable once built; share one instance between codecs and threads.
    """

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        try:
            database = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        except (
            OSError,
            cantools.database.errors.ParseError,
            cantools.database.UnsupportedDatabaseFormatError,
            ValueError,
        ) as exc:
            raise ConfigError(f"cannot load the robot DBC {path}: {exc}") from exc
        # the DBC format loads as a CAN database (a diagnostics database is only ever a CDD file)
        assert isinstance(database, cantools.database.can.Database)
        self.database = database
        channel_table = _channel_table()
        report_a = _report_binding(0, channel_table)
        report_b = _report_binding(1, channel_table)
        mappings: dict[str, tuple[Callable[[Any], dict[str, Any]], Callable[[dict[str, Any]], Record]]] = {
            "SYNC": (_sync_out, _sync_in),
            "EMCY_RUNTIME": (_emcy_out, _emcy_in_for(NodeId.RUNTIME)),
            "EMCY_LOCISS": (_emcy_out, _emcy_in_for(NodeId.LOCISS)),
            "EMCY_BASE": (_emcy_out, _emcy_in_for(NodeId.BASE)),
            "LOCISS_ReportA": report_a,
            "LOCISS_ReportB": report_b,
            "LOCISS_Config": (_config_out, _config_in),
            "BASE_WheelCmd": (_wheel_cmd_out, _wheel_cmd_in),
            "BASE_Encoders": (_encoders_out, _encoders_in),
            "BASE_Status": (_status_out, _status_in),
            "HEARTBEAT_RUNTIME": (_heartbeat_out, _heartbeat_in),
            "STATUS_RUNTIME": (_runtime_status_out, _runtime_status_in),
            "GOAL_Set": (_goal_set_out, _goal_set_in),
            "GOAL_Clear": (_goal_clear_out, _goal_clear_in),
        }
        # SecOC authenticators (drivers.secoc): one per secured message, all alike
        mappings.update({m.name: (_auth_out, _auth_in) for m in self.database.messages if m.name.startswith("SECOC_")})
        names = {m.name for m in self.database.messages}
        if names != set(mappings):
            raise ConfigError(
                f"DBC messages {sorted(names ^ set(mappings))} have no record mapping (or the mapping no message)"
            )
        self._by_name: dict[str, _Binding] = {}
        self._by_id: dict[int, _Binding] = {}
        for message in self.database.messages:
            if message.is_extended_frame or message.frame_id > 0x7FF:
                raise ConfigError(f"{message.name}: the robot bus uses 11-bit identifiers only")
            if message.length != FRAME_LENGTH:
                raise ConfigError(f"{message.name}: every frame has DLC {FRAME_LENGTH}")
            spec = MessageSpec(
                name=message.name,
                frame_id=message.frame_id,
                sender=message.senders[0] if message.senders else "",
                period=_message_period(message),
                layout=_message_layout(message),
                comment=message.comment or "",
            )
            binding = _Binding(spec, message, *mappings[message.name])
            self._by_name[spec.name] = binding
            self._by_id[spec.frame_id] = binding

    # -- lookup ------------------------------------------------------------------

    @property
    def specs(self) -> tuple[MessageSpec, ...]:
        """Every message, in identifier order."""
        return tuple(b.spec for _, b in sorted(self._by_id.items()))

    def spec(self, name_or_id: str | int) -> MessageSpec:
        """The spec of one message by DBC name or frame ID (KeyError if unknown)."""
        return self.binding(name_or_id).spec

    def binding(self, name_or_id: str | int) -> _Binding:
        """Internal: the binding of a message (KeyError if unknown)."""
        if isinstance(name_or_id, str):
            return self._by_name[name_or_id]
        return self._by_id[name_or_id]

    def binding_for_id(self, frame_id: int) -> _Binding | None:
        """Internal: the binding of a frame ID, or None."""
        return self._by_id.get(frame_id)

    def message_name(self, record: Record) -> str:
        """The DBC message that carries ``record``."""
        kind = type(record)
        name = _NAME_OF_TYPE.get(kind)
        if name is not None:
            return name
        if type(record) is LocissReport:  # ``kind is``, spelt so that mypy narrows ``record``
            if record.group == 0:
                return "LOCISS_ReportA"
            if record.group == 1:
                return "LOCISS_ReportB"
            raise EncodeError(f"LOCISS report group {record.group!r} is not 0 or 1")
        if type(record) is Emergency:
            try:
                return f"EMCY_{NodeId(record.node).name}"
            except ValueError:
                raise EncodeError(f"no EMCY message for node {record.node!r}") from None
        if type(record) is Authenticator:
            raise EncodeError("an authenticator belongs to the frame it follows: drivers.secoc builds it")
        raise EncodeError(f"{kind.__name__} is not a record of the robot bus")


_NAME_OF_TYPE: dict[type, str] = {
    Sync: "SYNC",
    LocissConfig: "LOCISS_Config",
    WheelCommand: "BASE_WheelCmd",
    EncoderSample: "BASE_Encoders",
    BaseStatus: "BASE_Status",
    Heartbeat: "HEARTBEAT_RUNTIME",
    RuntimeStatus: "STATUS_RUNTIME",
    GoalSet: "GOAL_Set",
    GoalClear: "GOAL_Clear",
}


class Codec:
    """Encode records to frames and decode frames to records (both directions, all messages).

    Not thread-safe only in its counters; give each thread (or robot) its own
    codec over a shared :class:`Protocol`.
    """

    def __init__(self, protocol: Protocol | None = None) -> None:
        self.protocol = protocol if protocol is not None else Protocol()
        #: frames decode() ignored, by reason: "unknown_id", "extended_id", "remote", "error_frame"
        self.ignored: Counter[str] = Counter()
        #: unknown 11-bit frame IDs seen, with counts
        self.unknown_ids: Counter[int] = Counter()

    # -- encoding ------------------------------------------------------------------

    def encode(self, record: Record, counter: int = 0) -> can.Message:
        """The frame carrying ``record``; protected messages get ``counter`` (0..14) and their CRC.

        :raises EncodeError: a value is out of its DBC range or of the wrong type.
        """
        binding = self.protocol.binding(self.protocol.message_name(record))
        data = binding.encode(record, counter)
        return can.Message(arbitration_id=binding.spec.frame_id, data=data, is_extended_id=False, dlc=FRAME_LENGTH)

    def encode_data(self, record: Record, counter: int = 0) -> tuple[int, bytes]:
        """``(frame_id, payload)`` of ``record``, for links that are not a python-can bus."""
        binding = self.protocol.binding(self.protocol.message_name(record))
        return binding.spec.frame_id, bytes(binding.encode(record, counter))

    # -- decoding ------------------------------------------------------------------

    def decode(self, msg: can.Message) -> Record | None:
        """The record in ``msg``, or None for a frame that is not part of the protocol.

        Ignores (and counts) unknown IDs, extended IDs, remote and error frames.
        Does not check the E2E fields.

        :raises DecodeError: the ID is ours but the frame is not valid (length,
            CAN FD, value outside its range, unnamed enum value).
        """
        reason = self.classify(msg)
        if reason is not None:
            self.ignored[reason] += 1
            if reason == "unknown_id":
                self.unknown_ids[msg.arbitration_id] += 1
            return None
        if msg.is_fd:
            raise DecodeError(f"frame 0x{msg.arbitration_id:03X} is CAN FD; the robot bus is classic CAN")
        return self.protocol.binding(msg.arbitration_id).decode(msg.data)

    def decode_data(self, frame_id: int, data: bytes | bytearray) -> Record | None:
        """Decode a payload received on a non-CAN link; None (and counted) for unknown IDs."""
        binding = self.protocol.binding_for_id(frame_id)
        if binding is None:
            self.ignored["unknown_id"] += 1
            self.unknown_ids[frame_id] += 1
            return None
        return binding.decode(data)

    def classify(self, msg: can.Message) -> str | None:
        """Why ``msg`` is not ours (one of the :attr:`ignored` reasons), or None if it is."""
        if msg.is_error_frame:
            return "error_frame"
        if msg.is_extended_id:
            return "extended_id"
        if msg.is_remote_frame:
            return "remote"
        if self.protocol.binding_for_id(msg.arbitration_id) is None:
            return "unknown_id"
        return None
