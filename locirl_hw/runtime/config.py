"""The daemon's configuration: a dataclass for code, a strict TOML loader for files.

:class:`RobotConfig` is what a simulator builds in code (one per in-process
daemon) and what :func:`load_config` returns for ``locirl run --config FILE``.
Every mistake raises one :class:`RobotConfigError` whose message names the
file (or ``<RobotConfig>`` for a config built in code) and the key: an unknown
or misspelt key (with a did-you-mean), a wrong type, a missing field, a
non-finite or out-of-range number, an invalid bus or telemetry string.
Each field's type and range is written once (``_FIELDS``, :mod:`locirl_hw.toml_schema`)
and holds for a file and for a config built in code alike.

File layout (all keys but ``robot_id`` and ``bus`` are optional; see
``deploy/robot.sample.toml`` for a commented example)::

    robot_id = 1                    # IR identity 1..63
    node_id = 1                     # CANopen node id of the runtime (the DBC fixes 1)
    bus = "socketcan:can0"          # drivers.transport config string
    locis_uart = "/dev/ttyUSB0"     # optional: the LOCISS board on a UART (a pyserial URL), not on the bus
    locis_baudrate = 115200
    time_mode = "realtime"          # realtime | lockstep
    controller = "layered"          # layered | rules
    tables = "tables/default.lcrt"  # relative paths are relative to this file
    layout = "table1"               # the table file's layout: table1 | standing-range
    greedy = true
    unstick_after = 10              # cycles standing short of the goal before drawing a move (0: never)
    shield = true                   # no move towards a moving robot, none that could touch a standing one
    ranging = true                  # the shield judges standing robots by ranging (false: sectors only)
    seed = 0
    start = [0.0, 0.0]              # m, odometry frame
    heading = 0.0                   # degrees, constant body orientation
    goal = [4.0, 0.0]               # optional initial goal
    goal_tolerance = 0.10
    comm_range = 1.2                # m, how far the LOCISS ring receives (the ranging relies on it)
    robot_radius = 0.20             # m, the robot's disc (the tables and the ranging rely on it)
    ir_loss = 0.0                   # expected per-channel frame loss; > 0: the shield holds a vanished robot a cycle
    cycle = 0.2
    sync_producer = true            # realtime only: send SYNC every sync_period
    sync_period = 0.05
    align_to_locis = true           # realtime only: run each cycle right after a LOCISS window
    telemetry = "off"               # off | save:PATH | connect:URL | spawn
    recording_id = "..."            # optional, shared by all processes of one run
    log = "-"                       # "-" = stderr, a path, or "" = no handler of its own
    log_level = "info"
    summary_period = 10.0           # s between periodic summary records

    [base]                          # drivers.base.BaseConfig / OmniGeometry
    wheels = 3
    mount_angles = [60, 180, 300]   # degrees (default: regular layout)
    wheel_distance = 0.15
    wheel_radius = 0.03
    ticks_per_rev = 4096
    wheel_speed_limit = 15.0
    command_period = 0.1
    command_timeout = 0.5

    [watchdog]
    locis_silent_cycles = 2
    encoder_stale_s = 0.3
    fault_recovery_cycles = 10      # valid cycles in FAULT before reconfigure + activate (0: never)

    [secoc]                         # optional: authenticated frames (drivers.secoc); every node needs the key
    key = "32 hex digits"           # AES-128 key of this robot's bus
    freshness_file = "freshness.json"  # the sender's freshness values across restarts
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from drivers.base import BaseConfig
from drivers.errors import ConfigError as DriverConfigError
from drivers.kinematics import OmniGeometry
from drivers.messages import MAX_ROBOT_ID, NodeId
from drivers.transport import parse_bus_config

from ..encoding import LAYOUTS
from ..pipeline.config import SWITCHES, UNSTICK_AFTER, DeploymentRules
from ..resources import default_tables
from ..toml_schema import POSITIVE, Checker, Field, Kind, Schema, read_toml

__all__ = [
    "RobotConfig",
    "RobotConfigError",
    "load_config",
    "parse_config",
    "default_tables",
    "TIME_MODES",
    "CONTROLLERS",
    "LOG_LEVELS",
]

TIME_MODES = ("realtime", "lockstep")
CONTROLLERS = ("layered", "rules")
LOG_LEVELS = ("debug", "info", "warning", "error")
IN_CODE = "<RobotConfig>"


class RobotConfigError(ValueError):
    """A daemon configuration that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class RobotConfig:
    """Everything one robot's daemon needs.  SI units, except ``heading`` in degrees
    (as in scenario files and the TOML config).

    Construct it in code (a simulator does) or with :func:`load_config`; either
    way it is validated on construction and raises :class:`RobotConfigError`.
    """

    robot_id: int
    bus: str
    node_id: int = int(NodeId.RUNTIME)
    #: the LOCISS board on a UART (a pyserial URL such as "/dev/ttyUSB0"; drivers.locis_serial)
    #: instead of on the CAN bus; None: on the bus
    locis_uart: str | None = None
    locis_baudrate: int = 115200
    time_mode: str = "realtime"
    controller: str = "layered"
    tables: str | None = None  # None: default_tables()
    #: the layout the table file must have (locirl_hw.encoding.LAYOUTS): a file of another
    #: layout is refused
    layout: str = "table1"
    greedy: bool = True
    #: consecutive standing cycles after which a stalled robot draws among its best moves (0: never)
    unstick_after: int = UNSTICK_AFTER
    #: the shield between the tables and the wheels (locirl_hw.controllers.shield)
    shield: bool = True
    #: the shield turns a move 45 degrees away from a parallel robot right beside it
    sidestep: bool = True
    #: a stalled robot whose way to the goal reflects follows the obstacle (controllers.wall_follow)
    wall_follow: bool = True
    #: the shield and the restarts judge standing robots by ranging (locirl_hw.controllers.ranging)
    ranging: bool = True
    #: every robot of the fleet has this body orientation: the shield judges moving robots by
    #: the ranging's tracks of them (locirl_hw.controllers.ranging.moving_hazard)
    common_heading: bool = False
    seed: int = 0
    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0  # degrees
    goal: tuple[float, float] | None = None
    goal_tolerance: float = 0.10
    #: how far the LOCISS ring receives another robot (m); the ranging of the shield relies on it
    comm_range: float = 1.2
    #: the robot's radius (m); the table file must have been learned for it
    robot_radius: float = 0.20
    #: the ring's expected per-channel frame loss (0..1); > 0 makes the shield hold a robot that
    #: vanished for a cycle (locirl_hw.controllers.shield.held_receptions)
    ir_loss: float = 0.0
    cycle: float = 0.2
    base: BaseConfig = field(default_factory=BaseConfig)
    locis_silent_cycles: int = 2
    encoder_stale_s: float = 0.3
    #: consecutive cycles of valid inputs after which the daemon leaves FAULT by reconfiguring
    #: and re-activating its drivers (lifecycle.FaultRecovery); 0: FAULT lasts until a restart
    fault_recovery_cycles: int = 10
    sync_producer: bool = True
    sync_period: float = 0.05
    align_to_locis: bool = True
    telemetry: str = "off"
    recording_id: str | None = None
    log: str | None = "-"
    log_level: str = "info"
    summary_period: float = 10.0
    #: SecOC (drivers.secoc): the robot bus's AES-128 key as 32 hex digits; None: off
    secoc_key: str | None = field(default=None, repr=False)
    #: where the runtime keeps its SecOC freshness values across restarts (None: in memory, so a
    #: restarted daemon's frames are refused by receivers that saw its earlier ones)
    secoc_freshness_file: str | None = None
    #: where the config came from (error messages, logs)
    source: str = field(default=IN_CODE, compare=False)

    def __post_init__(self) -> None:
        _validate(self)
        object.__setattr__(self, "start", (float(self.start[0]), float(self.start[1])))
        if self.goal is not None:
            object.__setattr__(self, "goal", (float(self.goal[0]), float(self.goal[1])))

    # -- derived values ---------------------------------------------------------------

    @property
    def heading_rad(self) -> float:
        return math.radians(self.heading)

    @property
    def rules(self) -> DeploymentRules:
        """The deployment rules this config switches on."""
        return DeploymentRules.from_mapping({name: getattr(self, name) for name in SWITCHES})

    @property
    def tables_path(self) -> Path:
        return Path(self.tables) if self.tables else default_tables()

    @property
    def name(self) -> str:
        """``robot<id>``: the daemon's name in logs, telemetry files and threads."""
        return f"robot{self.robot_id}"

    def as_dict(self) -> dict[str, Any]:
        """A JSON-friendly view (the startup log record)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, BaseConfig):
                g = v.geometry
                v = {
                    "wheels": g.n_wheels,
                    "mount_angles": [round(math.degrees(a), 6) for a in g.mount_angles],
                    "wheel_distance": g.wheel_distance,
                    "wheel_radius": g.wheel_radius,
                    "ticks_per_rev": v.ticks_per_rev,
                    "wheel_speed_limit": v.wheel_speed_limit,
                    "command_period": v.command_period,
                    "command_timeout": v.command_timeout,
                    "hold_heading": v.hold_heading,
                }
            elif isinstance(v, tuple):
                v = list(v)
            elif f.name == "secoc_key" and v is not None:
                v = "<set>"  # a key is never logged
            out[f.name] = v
        return out


# --- the fields (shared by code and files) -----------------------------------------------

#: every field of RobotConfig but ``source``, in the order they are checked; bounds and choices
#: hold for a config built in code as for a file
_FIELDS = Schema(
    (
        Field("robot_id", Kind.INT, required=True, minimum=1, maximum=MAX_ROBOT_ID),
        Field("node_id", Kind.INT, minimum=1, maximum=127),
        Field("bus", Kind.STR, required=True),
        Field("locis_uart", Kind.STR, nullable=True, nonempty=True, expect="a serial port URL such as '/dev/ttyUSB0'"),
        Field("locis_baudrate", Kind.INT, minimum=1200, maximum=4_000_000),
        Field("time_mode", Kind.STR, choices=TIME_MODES),
        Field("controller", Kind.STR, choices=CONTROLLERS),
        Field("tables", Kind.STR, nullable=True, nonempty=True, expect="a path"),
        Field("layout", Kind.STR, choices=LAYOUTS),
        Field("greedy", Kind.BOOL),
        Field("unstick_after", Kind.INT, minimum=0, maximum=10_000),
        Field("shield", Kind.BOOL),
        Field("sidestep", Kind.BOOL),
        Field("wall_follow", Kind.BOOL),
        Field("ranging", Kind.BOOL),
        Field("common_heading", Kind.BOOL),
        Field("seed", Kind.INT),
        Field("start", Kind.POINT),
        Field("heading", Kind.NUMBER, minimum=-360.0, maximum=360.0),
        Field("goal", Kind.POINT, nullable=True),
        Field("goal_tolerance", Kind.NUMBER, **POSITIVE, maximum=1.0),
        Field("comm_range", Kind.NUMBER, **POSITIVE, maximum=10.0),
        Field("robot_radius", Kind.NUMBER, **POSITIVE, maximum=2.0),
        Field("ir_loss", Kind.NUMBER, minimum=0.0, maximum=1, max_exclusive=True),
        Field("cycle", Kind.NUMBER, minimum=0.02, maximum=2.0),
        Field("base", Kind.ANY),  # a BaseConfig (_check_base); in a file the [base] table
        Field("locis_silent_cycles", Kind.INT, minimum=1, maximum=100),
        Field("encoder_stale_s", Kind.NUMBER, **POSITIVE, maximum=2.0),
        Field("fault_recovery_cycles", Kind.INT, minimum=0, maximum=1000),
        Field("sync_producer", Kind.BOOL),
        Field("align_to_locis", Kind.BOOL),
        Field("sync_period", Kind.NUMBER, minimum=0.01, maximum=1.0),
        Field("telemetry", Kind.STR),
        Field("recording_id", Kind.STR, nullable=True, nonempty=True),
        Field("log", Kind.STR, nullable=True),
        Field("log_level", Kind.STR, choices=LOG_LEVELS),
        Field("summary_period", Kind.NUMBER, minimum=0.1, maximum=86_400.0),
        Field("secoc_key", Kind.STR, nullable=True, expect="32 hex digits"),
        Field("secoc_freshness_file", Kind.STR, nullable=True, nonempty=True, expect="a path"),
    )
)
#: the fields a file keeps in its [watchdog] table
_WATCHDOG = Schema(_FIELDS[name] for name in ("locis_silent_cycles", "encoder_stale_s", "fault_recovery_cycles"))
#: a file's [secoc] table: its keys and the fields they fill
_SECOC_KEYS = {"key": "secoc_key", "freshness_file": "secoc_freshness_file"}
_SECOC = Schema(
    (
        Field("key", Kind.STR, required=True, expect="32 hex digits"),
        Field("freshness_file", Kind.STR, nonempty=True, expect="a path"),
    )
)
#: the keys of a file's top level
_FILE = Schema(
    [f for f in _FIELDS if f.name != "base" and f.name not in _WATCHDOG and f.name not in _SECOC_KEYS.values()]
    + [Field("base", Kind.TABLE), Field("watchdog", Kind.TABLE), Field("secoc", Kind.TABLE)]
)
#: a file's [base] table (drivers.base.BaseConfig and its OmniGeometry check the rest)
_BASE = Schema(
    (
        # lower bounds: the kinematics divide by the radius; no omni base is built smaller
        Field("wheel_distance", Kind.NUMBER, minimum=0.02, maximum=2.0),
        Field("wheel_radius", Kind.NUMBER, minimum=0.005, maximum=0.5),
        Field("wheel_speed_limit", Kind.NUMBER, **POSITIVE, maximum=200.0),  # rad/s
        Field("command_period", Kind.NUMBER, minimum=0.005, maximum=1.0),
        Field("command_timeout", Kind.NUMBER, **POSITIVE, maximum=2.0),
        Field("wheels", Kind.INT),
        Field("ticks_per_rev", Kind.INT),
        Field("hold_heading", Kind.BOOL),
        Field("mount_angles", Kind.ANY),  # an array of degrees (_base_config)
    )
)
_MOUNT_ANGLE = Field("mount_angles", Kind.NUMBER)


# --- semantic checks (shared by code and files) -----------------------------------------


def _check_node_id(ck: Checker, c: RobotConfig) -> None:
    if c.node_id != NodeId.RUNTIME:
        raise ck.fail(
            "node_id",
            f"the robot DBC fixes the runtime's node id at {int(NodeId.RUNTIME)} "
            f"(heartbeat 0x{0x700 + NodeId.RUNTIME:03X}), got {c.node_id}",
        )


def _check_bus(ck: Checker, c: RobotConfig) -> None:
    try:
        parse_bus_config(c.bus)
    except DriverConfigError as exc:
        raise ck.fail("bus", str(exc)) from None


def _check_locis_uart(ck: Checker, c: RobotConfig) -> None:
    if c.locis_uart is not None and not c.locis_uart.strip():
        raise ck.fail("locis_uart", f"expected a serial port URL such as '/dev/ttyUSB0', got {c.locis_uart!r}")


def _check_base(ck: Checker, c: RobotConfig) -> None:
    if not isinstance(c.base, BaseConfig):
        raise ck.fail("base", f"expected a drivers.base.BaseConfig, got {type(c.base).__name__}")


def _check_secoc(ck: Checker, c: RobotConfig) -> None:
    if c.secoc_key is not None:
        from drivers.secoc import parse_key

        try:
            parse_key(c.secoc_key)
        except DriverConfigError as exc:
            raise ck.fail("secoc_key", str(exc)) from None
    elif c.secoc_freshness_file is not None:
        raise ck.fail("secoc_freshness_file", "set without secoc_key: SecOC is off without a key")


def _check_telemetry(ck: Checker, c: RobotConfig) -> None:
    from locirl_hw.extras import MissingExtra, require
    from locirl_hw.telemetry import parse_spec  # no Rerun import: parsing only

    try:
        if parse_spec(c.telemetry).enabled:
            require("telemetry", "telemetry")
    except (ValueError, MissingExtra) as exc:
        raise ck.fail("telemetry", str(exc)) from None


#: checks beyond a field's own, run right after it
_AFTER: dict[str, Callable[[Checker, RobotConfig], None]] = {
    "node_id": _check_node_id,
    "bus": _check_bus,
    "locis_uart": _check_locis_uart,
    "base": _check_base,
    "telemetry": _check_telemetry,
    "secoc_freshness_file": _check_secoc,
}


def _validate(c: RobotConfig) -> None:
    ck = Checker(c.source, RobotConfigError)
    for f in _FIELDS:
        ck.check(f, getattr(c, f.name))
        after = _AFTER.get(f.name)
        if after is not None:
            after(ck, c)


# --- files --------------------------------------------------------------------------------


def _resolve(base_dir: Path | None, path: str, key: str) -> str:
    if base_dir is None or not path:
        return path
    try:
        p = Path(path).expanduser()
    except RuntimeError as exc:  # "~user" of no such user, or no home directory
        raise RobotConfigError(f"{key}: cannot expand {path!r}: {exc}") from None
    return str(p if p.is_absolute() else base_dir / p)


def _base_config(ck: Checker, table: Any) -> BaseConfig:
    t = ck.keys(ck.check(_FILE["base"], table, "base"), _BASE, "base")
    for f in _BASE:
        if f.name in t:
            ck.check(f, t[f.name], f"base.{f.name}")
    defaults = BaseConfig()
    g0 = defaults.geometry
    wheel_distance = float(t.get("wheel_distance", g0.wheel_distance))
    wheel_radius = float(t.get("wheel_radius", g0.wheel_radius))
    try:
        if "mount_angles" in t:
            angles = t["mount_angles"]
            if not isinstance(angles, list) or not angles:
                raise ck.fail("base.mount_angles", f"expected an array of degrees, got {angles!r}")
            for i, a in enumerate(angles):
                ck.check(_MOUNT_ANGLE, a, f"base.mount_angles[{i}]")
            if "wheels" in t and t["wheels"] != len(angles):
                raise ck.fail("base.wheels", f"{t['wheels']} wheels but {len(angles)} mount_angles")
            geometry = OmniGeometry(tuple(math.radians(a) for a in angles), wheel_distance, wheel_radius)
        else:
            n = t.get("wheels", g0.n_wheels)
            if not 3 <= n <= 4:
                raise ck.fail("base.wheels", f"expected 3 or 4 wheels, got {n!r}")
            geometry = OmniGeometry.regular(n, wheel_distance, wheel_radius)
    except DriverConfigError as exc:
        raise ck.fail("base", str(exc)) from None
    try:
        return BaseConfig(
            geometry=geometry,
            ticks_per_rev=t.get("ticks_per_rev", defaults.ticks_per_rev),
            wheel_speed_limit=float(t.get("wheel_speed_limit", defaults.wheel_speed_limit)),
            command_period=float(t.get("command_period", defaults.command_period)),
            command_timeout=float(t.get("command_timeout", defaults.command_timeout)),
            hold_heading=t.get("hold_heading", defaults.hold_heading),
        )
    except DriverConfigError as exc:
        raise ck.fail("base", str(exc)) from None


def parse_config(data: dict[str, Any], source: str = IN_CODE, base_dir: Path | None = None) -> RobotConfig:
    """Validate parsed TOML ``data`` into a :class:`RobotConfig` (raises :class:`RobotConfigError`).

    Relative paths (``tables``, ``log``, ``telemetry = "save:PATH"``) are taken
    relative to ``base_dir`` (the config file's directory).  The values' types
    are checked here, their ranges by :class:`RobotConfig` as for one built in code.
    """
    ck = Checker(source, RobotConfigError)
    ck.keys(data, _FILE)
    kwargs: dict[str, Any] = {"source": source}
    for key, value in data.items():
        if key in ("base", "watchdog", "secoc"):
            continue
        value = ck.check(_FILE[key], value, key, bounds=False)
        if key == "tables":
            value = _resolve(base_dir, value, key)
        elif key == "log" and value not in ("-", ""):
            value = _resolve(base_dir, value, key)
        elif key == "telemetry" and value.startswith("save:"):
            value = "save:" + _resolve(base_dir, value[len("save:") :].strip(), key)
        kwargs[key] = value
    if kwargs.get("log") == "":
        kwargs["log"] = None
    if "base" in data:
        kwargs["base"] = _base_config(ck, data["base"])
    if "watchdog" in data:
        w = ck.keys(ck.check(_FILE["watchdog"], data["watchdog"], "watchdog"), _WATCHDOG, "watchdog")
        for f in _WATCHDOG:
            if f.name in w:
                kwargs[f.name] = ck.check(f, w[f.name], f"watchdog.{f.name}", bounds=False)
    if "secoc" in data:
        s = ck.keys(ck.check(_FILE["secoc"], data["secoc"], "secoc"), _SECOC, "secoc")
        for f in _SECOC:
            if f.name in s:
                value = ck.check(f, s[f.name], f"secoc.{f.name}", bounds=False)
                kwargs[_SECOC_KEYS[f.name]] = _resolve(base_dir, value, f"secoc.{f.name}") if f.name != "key" else value
    try:
        return RobotConfig(**kwargs)
    except RobotConfigError as exc:
        # the dataclass names its own fields; in a file the watchdog limits live in [watchdog]
        text = str(exc)
        for name in _WATCHDOG.names:
            text = text.replace(f"{source}: {name}:", f"{source}: watchdog.{name}:")
        for key, name in _SECOC_KEYS.items():
            text = text.replace(f"{source}: {name}:", f"{source}: secoc.{key}:")
        raise RobotConfigError(text) from None


def load_config(path: str | Path) -> RobotConfig:
    """Load and validate one daemon config file (raises :class:`RobotConfigError`)."""
    p = Path(path)
    return parse_config(read_toml(p, RobotConfigError), str(p), p.resolve().parent)
