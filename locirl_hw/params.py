"""Physical and learning parameters (the paper's sections 1 and 3, docs/paper.md), one record each.

Every part of the stack (world model, controllers, trainer, table files, daemon)
takes its numbers from these records, so a table file can be checked against the
parameters of the runtime that loads it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

__all__ = ["PhysicalParams", "LearningParams", "SPEED_LEVELS", "N_CHANNELS"]

#: Number of LOCISS channels (and of motion directions).
N_CHANNELS = 8
#: Speed of each speed level, m/s.
SPEED_LEVELS = (0.0, 0.10, 0.20, 0.30)


#: the range each physical parameter must lie in (a wider value is a typo or breaks the model:
#: the sensing, the ranging and the collision test rely on them); (0, hi] or [0, hi]
SAFE_RANGES: dict[str, tuple[float, float]] = {
    "robot_radius": (0.0, 2.0),
    "cycle": (0.0, 2.0),
    "comm_range": (0.0, 10.0),
    "obstacle_range": (0.0, 10.0),
    "goal_tolerance": (0.0, 1.0),
    "max_wheel_speed": (0.0, 10.0),
    "ir_loss": (0.0, 1.0),
    "wheel_slip": (0.0, 1.0),
    "odom_noise": (0.0, 1.0),
}


@dataclass(frozen=True)
class PhysicalParams:
    """The physical model (SI units; docs/paper.md).

    Attributes beyond the paper's model are the optional realism knobs a
    scenario's ``[params]`` table may set.
    """

    robot_radius: float = 0.20
    cycle: float = 0.200
    comm_range: float = 1.2
    obstacle_range: float = 0.60
    goal_tolerance: float = 0.10
    substeps: int = 4
    #: probability that one channel's reception is lost in one cycle
    ir_loss: float = 0.0
    #: relative std-dev of wheel odometry noise (per encoder sample)
    odom_noise: float = 0.0
    #: fraction of commanded wheel travel lost to slip (0 = none)
    wheel_slip: float = 0.0
    #: wheel speed limit of the base, m/s at the wheel rim
    max_wheel_speed: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "substeps":
                if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100:
                    raise ValueError(f"params.substeps must be an integer in 1..100, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"params.{f.name} must be a finite number, got {v!r}")
        for name, (lo, hi) in SAFE_RANGES.items():
            v = getattr(self, name)
            if name in ("ir_loss", "wheel_slip", "odom_noise") and not lo <= v <= hi:
                raise ValueError(f"params.{name} must be in [{lo:g}, {hi:g}], got {v!r}")
            if name not in ("ir_loss", "wheel_slip", "odom_noise") and not lo < v <= hi:
                if v <= 0:
                    raise ValueError(f"params.{name} must be > 0, got {v!r}")
                raise ValueError(f"params.{name} must be in (0, {hi:g}], got {v!r}")

    @property
    def max_speed(self) -> float:
        """Top speed level, m/s."""
        return SPEED_LEVELS[-1]

    def with_overrides(self, overrides: dict[str, Any]) -> PhysicalParams:
        """A copy with some fields replaced; unknown names raise ``KeyError``."""
        return _replaced(self, overrides)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def parse_overrides(pairs: list[str], params: type = PhysicalParams) -> dict[str, float | int]:
    """``KEY=VALUE`` strings (command-line ``--param``, ``--learning``) as ``params``'s
    ``with_overrides`` takes them (PhysicalParams or LearningParams; a field whose default is an
    integer takes an integer); raises ``ValueError`` naming the bad pair."""
    known = [f.name for f in fields(params)]
    defaults = params()
    out: dict[str, float | int] = {}
    for kv in pairs:
        key, sep, value = kv.partition("=")
        if not sep or key not in known:
            raise ValueError(f"expected KEY=VALUE with KEY one of {', '.join(known)}, got {kv!r}")
        try:
            out[key] = int(value) if isinstance(getattr(defaults, key), int) else float(value)
        except ValueError:
            raise ValueError(f"{key}: expected a number, got {value!r}") from None
    return out


@dataclass(frozen=True)
class LearningParams:
    """The score-learning rule of the paper's section 3."""

    alpha: float = 50.0  # per metre of obstacle-distance change
    beta: float = 50.0  # per metre of robot-distance change
    gamma: float = 100.0  # per metre of goal-distance change

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"learning.{f.name} must be a finite number >= 0, got {v!r}")

    def with_overrides(self, overrides: dict[str, Any]) -> LearningParams:
        """A copy with some fields replaced; unknown names raise ``KeyError``."""
        return _replaced(self, overrides)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _replaced(params: Any, overrides: dict[str, Any]) -> Any:
    """A copy of the dataclass ``params`` with the fields ``overrides`` names replaced (its checks
    run again); a name that is not a field raises ``KeyError``."""
    known = {f.name for f in fields(params)}
    for k in overrides:
        if k not in known:
            raise KeyError(k)
    return replace(params, **overrides)
