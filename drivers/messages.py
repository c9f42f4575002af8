"""Typed records of every frame on the robot bus, and their named values.

One record class per kind of frame (the two LOCISS report halves share one
class, told apart by ``group``; the three EMCY producers share one, told apart
by ``node``).  Records hold physical values in SI units (m, s, rad/s, V) and
the enums below; :mod:`drivers.codec` maps them to and from ``can.Message``
through ``robot.dbc``.  E2E fields (CRC, alive counter) are not part of the
records: they belong to the transmission, not to the content, and are handled
by :mod:`drivers.e2e`.

The enum values are the DBC's named values (``VAL_``); tests check that both
agree.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Final

from .records import NOTHING, ChannelReport

#: channels per LOCISS report frame (two frames cover the 8-channel ring)
CHANNELS_PER_REPORT: Final = 4
N_CHANNELS: Final = 8
#: wheel slots in the command and encoder frames (3-wheel bases leave slot 3 at 0)
MAX_WHEELS: Final = 4
#: encoder counters wrap modulo this value (12-bit fields)
ENCODER_MODULUS: Final = 4096
#: the CANopen SYNC counter runs 1..240
SYNC_COUNTER_OVERFLOW: Final = 240
#: robot IDs are 6 bits; 0 means "nothing" / "unassigned"
MAX_ROBOT_ID: Final = 63
#: behaviour value sent while none has been chosen yet
NO_BEHAVIOUR_RAW: Final = 255


class NodeId(IntEnum):
    """CANopen node IDs on the robot bus (COB-ID = function code + node ID)."""

    RUNTIME = 1
    LOCISS = 2
    BASE = 3


class NmtState(IntEnum):
    """CANopen NMT state as carried in byte 0 of a heartbeat."""

    BOOTUP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


class RuntimeState(IntEnum):
    """The runtime's own lifecycle state, announced in its heartbeat."""

    UNCONFIGURED = 0
    INACTIVE = 1  # configured, not driving
    ACTIVE = 2
    SAFE_STOP = 3  # stopped on purpose (stale data, lost device) and still supervising
    FAULT = 4
    FINALIZED = 5


#: the CANopen view of a runtime state: PDOs flow while ACTIVE or SAFE_STOP (brake commands)
NMT_OF_RUNTIME_STATE: Final[dict[RuntimeState, NmtState]] = {
    RuntimeState.UNCONFIGURED: NmtState.PRE_OPERATIONAL,
    RuntimeState.INACTIVE: NmtState.PRE_OPERATIONAL,
    RuntimeState.ACTIVE: NmtState.OPERATIONAL,
    RuntimeState.SAFE_STOP: NmtState.OPERATIONAL,
    RuntimeState.FAULT: NmtState.STOPPED,
    RuntimeState.FINALIZED: NmtState.STOPPED,
}


class GoalState(IntEnum):
    """Goal status in the heartbeat."""

    NONE = 0
    ACTIVE = 1
    REACHED = 2


class WheelMode(IntEnum):
    """What the base does with a wheel command."""

    DISABLE = 0  # power stage off, wheels coast
    VELOCITY = 1  # follow the set-points
    BRAKE = 2  # hold zero speed
    FAULT_RESET = 3  # clear latched faults, hold zero speed


class BaseState(IntEnum):
    """State of the base's motor controller."""

    INIT = 0
    DISABLED = 1
    ENABLED = 2
    WATCHDOG_STOP = 3
    FAULT = 4
    ESTOP = 5


class BaseFault(IntFlag):
    """Fault bits of the base (one DBC signal each)."""

    NONE = 0
    WATCHDOG_EXPIRED = 0x01
    OVERCURRENT = 0x02
    ESTOP = 0x04
    OVERTEMPERATURE = 0x08
    UNDERVOLTAGE = 0x10
    ENCODER = 0x20
    MOTOR = 0x40
    COMMAND_E2E = 0x80


class RuntimeFault(IntFlag):
    """The runtime's current faults as bits of ``STATUS_RUNTIME.Faults`` (one per reason the
    runtime does not drive; ``locirl_hw.runtime.lifecycle.FAULT_BIT`` maps its faults here)."""

    NONE = 0
    LOCISS_SILENT = 0x01
    LOCISS_E2E = 0x02
    ENCODERS_STALE = 0x04
    ENCODERS_E2E = 0x08
    LINK_DOWN = 0x10
    BASE_FAULT = 0x20
    CONFIG_MISMATCH = 0x40
    INTERNAL = 0x80


class ErrorRegister(IntFlag):
    """CANopen error register (object 0x1001) carried in EMCY frames."""

    NONE = 0
    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


class EmcyCode(IntEnum):
    """Emergency error codes used on this bus (CiA 301 / 402, 0xFFxx manufacturer)."""

    ERROR_RESET = 0x0000
    GENERIC = 0x1000
    OVERCURRENT = 0x2310
    UNDERVOLTAGE = 0x3220
    OVERTEMPERATURE = 0x4310
    HARDWARE = 0x5000
    SOFTWARE = 0x6100
    SENSOR = 0x7300
    ENCODER = 0x7305
    CAN_OVERRUN = 0x8110
    CAN_ERROR_PASSIVE = 0x8120
    HEARTBEAT_TIMEOUT = 0x8130
    BUS_OFF_RECOVERED = 0x8140
    PROTOCOL_ERROR = 0x8200
    RPDO_TIMEOUT = 0x8250
    E2E_ERROR = 0xFF01
    EMERGENCY_STOP = 0xFF10
    LOCISS_CHANNEL_FAULT = 0xFF20
    CONFIG_MISMATCH = 0xFF30


# --- records -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Sync:
    """SYNC: one system tick.  ``step_period`` in seconds (0 = unspecified)."""

    step: int
    step_period: float = 0.05

    @property
    def counter(self) -> int:
        """The CANopen SYNC counter (1..240) that goes with ``step``."""
        return self.step % SYNC_COUNTER_OVERFLOW + 1


@dataclass(frozen=True, slots=True)
class Emergency:
    """EMCY of one node: CANopen error code, error register and a 24-bit detail."""

    node: NodeId
    error_code: int
    error_register: int = 0
    detail: int = 0


@dataclass(frozen=True, slots=True)
class LocissReport:
    """One LOCISS report frame: 4 physical channels of one 200 ms reception window.

    ``group`` 0 carries channels 0..3 (LOCISS_ReportA), group 1 channels 4..7
    (LOCISS_ReportB); ``cycle`` is the window number modulo 16.  ``channels``
    are :class:`~drivers.records.ChannelReport` records; for an OBSTACLE the
    sender is the robot's own ID.
    """

    group: int
    cycle: int
    channels: tuple[ChannelReport, ...] = (NOTHING,) * CHANNELS_PER_REPORT

    @property
    def first_channel(self) -> int:
        """Physical channel of ``channels[0]``."""
        return self.group * CHANNELS_PER_REPORT

    @staticmethod
    def split(
        cycle: int, channels: tuple[ChannelReport, ...] | list[ChannelReport]
    ) -> tuple[LocissReport, LocissReport]:
        """The two frames of one window from its 8 channel reports (device side)."""
        if len(channels) != N_CHANNELS:
            raise ValueError(f"a LOCISS window has {N_CHANNELS} channels, got {len(channels)}")
        return (
            LocissReport(0, cycle, tuple(channels[:CHANNELS_PER_REPORT])),
            LocissReport(1, cycle, tuple(channels[CHANNELS_PER_REPORT:])),
        )


@dataclass(frozen=True, slots=True)
class LocissConfig:
    """Transmit configuration of the LOCISS ring (runtime -> LOCISS)."""

    own_id: int
    motion_dir: int
    speed: int
    transmit: bool = True


@dataclass(frozen=True, slots=True)
class WheelCommand:
    """Wheel angular-velocity set-points in rad/s (runtime -> base).

    ``speeds`` has one entry per wheel (3 or 4); it is padded with zeros to the
    frame's 4 slots, so decoding always yields 4 values.
    """

    speeds: tuple[float, ...]
    mode: WheelMode = WheelMode.VELOCITY

    def __post_init__(self) -> None:
        if len(self.speeds) < MAX_WHEELS:
            object.__setattr__(self, "speeds", tuple(self.speeds) + (0.0,) * (MAX_WHEELS - len(self.speeds)))


@dataclass(frozen=True, slots=True)
class EncoderSample:
    """Cumulative encoder counts modulo 4096 per wheel slot, and per-wheel fault bits."""

    ticks: tuple[int, ...]
    fault_mask: int = 0  # bit i = encoder of wheel i faulty

    def __post_init__(self) -> None:
        if len(self.ticks) < MAX_WHEELS:
            object.__setattr__(self, "ticks", tuple(self.ticks) + (0,) * (MAX_WHEELS - len(self.ticks)))


@dataclass(frozen=True, slots=True)
class BaseStatus:
    """State and faults of the base."""

    state: BaseState
    faults: BaseFault = BaseFault.NONE
    wheel_count: int = 3
    supply_voltage: float = 0.0  # V
    temperature: int = 0  # degrees Celsius
    rejected_commands: int = 0  # modulo 256


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """The runtime's heartbeat; ``nmt`` defaults to the CANopen view of ``state``."""

    state: RuntimeState
    cycle: int
    behaviour: int | None = None
    motion_dir: int = 0
    speed: int = 0
    goal_state: GoalState = GoalState.NONE
    goal_id: int = 0
    nmt: NmtState | None = None

    def __post_init__(self) -> None:
        if self.nmt is None:
            object.__setattr__(self, "nmt", NMT_OF_RUNTIME_STATE[RuntimeState(self.state)])


#: STATUS_RUNTIME's counters wrap modulo these (8- and 12-bit fields); ValidStreak saturates
STATUS_COUNT_MODULUS: Final = 256
STATUS_E2E_MODULUS: Final = 4096
STATUS_STREAK_MAX: Final = 255


@dataclass(frozen=True, slots=True)
class RuntimeStatus:
    """The runtime's fault counters as they are on the wire (STATUS_RUNTIME, once a second).

    The counts are already wrapped (or, ``valid_streak``, saturated); :meth:`of_counts`
    builds one from the runtime's unbounded totals.
    """

    faults: RuntimeFault = RuntimeFault.NONE
    safe_stops: int = 0  # entries into SAFE_STOP, modulo 256
    fault_entries: int = 0  # entries into FAULT, modulo 256
    recoveries: int = 0  # FAULTs left by reconfiguring, modulo 256
    e2e_errors: int = 0  # E2E results other than OK, modulo 4096
    valid_streak: int = 0  # consecutive valid FAULT cycles, saturating at 255

    @classmethod
    def of_counts(
        cls,
        faults: RuntimeFault,
        *,
        safe_stops: int,
        fault_entries: int,
        recoveries: int,
        e2e_errors: int,
        valid_streak: int,
    ) -> RuntimeStatus:
        """The record of the runtime's totals: counts wrapped, the streak saturated."""
        return cls(
            RuntimeFault(faults),
            safe_stops % STATUS_COUNT_MODULUS,
            fault_entries % STATUS_COUNT_MODULUS,
            recoveries % STATUS_COUNT_MODULUS,
            e2e_errors % STATUS_E2E_MODULUS,
            min(valid_streak, STATUS_STREAK_MAX),
        )


@dataclass(frozen=True, slots=True)
class GoalSet:
    """Set or replace the goal: position in metres in the odometry frame, tagged ``goal_id``."""

    goal_id: int
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class GoalClear:
    """Clear the goal tagged ``goal_id`` (ignored if another goal is active)."""

    goal_id: int


@dataclass(frozen=True, slots=True)
class Authenticator:
    """A SecOC authenticator frame (``SECOC_<message>``): freshness value and truncated MAC.

    Built and checked by :mod:`drivers.secoc`; decoded here so that logs read as every other frame.
    """

    freshness: int
    mac: int


Record = (
    Sync
    | Emergency
    | LocissReport
    | LocissConfig
    | WheelCommand
    | EncoderSample
    | BaseStatus
    | Heartbeat
    | RuntimeStatus
    | GoalSet
    | GoalClear
    | Authenticator
)
