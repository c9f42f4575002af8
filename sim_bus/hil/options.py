"""How a hardware-in-the-loop run is set up: buses, time modes, the ideal drive."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..emulators import BaseModel

BUS_KINDS = ("virtual", "socketcand", "socketcan")
TIME_MODES = ("lockstep", "realtime")
TICK = 0.05  # s: base ticks, encoder period


@dataclass
class HilOptions:
    """How a hardware-in-the-loop run is set up (see the module doc)."""

    bus: str = "virtual"
    time_mode: str = "lockstep"
    seed: int = 0
    base_model: BaseModel = field(default_factory=BaseModel)
    ideal_drive: bool = False
    #: lock-step: wall seconds to wait for a robot's answer to SYNC
    step_timeout: float = 2.0
    #: lock-step: ... for a robot that has missed two steps in a row
    absent_timeout: float = 0.002
    #: power-on steps after which the world starts even if no daemon is ACTIVE
    max_warmup_steps: int = 50
    socketcan_channels: tuple[str, ...] | None = None
    #: directory for one candump-format log per robot (``<scenario>_r<id>.log``)
    log_dir: Path | None = None
    #: a :class:`locirl_hw.telemetry.Telemetry` for the ground truth (None: off)
    telemetry: Any = None
    #: real time: the interpreter's thread switch interval during the run, at most (s)
    switch_interval: float = 0.005
    #: real time: the LOCISS boards' clocks are not in phase: robot i's board sends its window
    #: in tick (i mod 4) of each cycle (False: every board at the cycle boundary)
    spread_locis: bool = True
    #: SecOC on every robot bus (drivers.secoc): a fresh key per robot, given to its devices, its
    #: daemon and the simulator's SYNC and goal senders
    secoc: bool = False

    def __post_init__(self) -> None:
        if self.bus not in BUS_KINDS:
            raise ValueError(f"bus must be one of {', '.join(BUS_KINDS)}, got {self.bus!r}")
        if self.time_mode not in TIME_MODES:
            raise ValueError(f"time_mode must be one of {', '.join(TIME_MODES)}, got {self.time_mode!r}")


def ideal_options(**kw: Any) -> HilOptions:
    """Options of the ideal drive (see the module doc): wheels follow commands at once and
    execute behaviours exactly; the world moves them by the direct runner's code."""
    return HilOptions(base_model=BaseModel(max_wheel_accel=None, snap_to_behaviours=True), ideal_drive=True, **kw)


class HilError(RuntimeError):
    """The hardware-in-the-loop run could not be set up (a bus, the gateway, a daemon)."""
