"""The deployment rules' switches: one frozen object, parsed once wherever they come from.

A robot config's ``[controller]`` table, the CLI's flags and a table file's metadata all
become a :class:`DeploymentRules`; every decision path reads its switches from it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

#: default number of consecutive standing cycles (2 s) after which a robot counts as stalled
UNSTICK_AFTER = 10
#: cycles (10 s) a robot must be received standing without a break to count as parked: wall
#: following then goes round it like a reflection
PARKED_CYCLES = 50


#: the rules' switches, as a robot config and the command line name them (``parked_cycles`` is
#: wall following's tuning, not a switch)
SWITCHES = ("unstick_after", "wall_follow", "shield", "sidestep", "ranging", "common_heading")


@dataclass(frozen=True)
class DeploymentRules:
    """Which deployment rules act behind the tables (all on by default, as deployed).

    ``unstick_after``: standing cycles after which a robot counts as stalled and draws among
    its rows' best moving behaviours (0: never); ``wall_follow``: stalled robots slide along a
    reflection and make a slow final approach near a goal by a wall; ``shield``: no move
    towards a moving robot or into a standing one, detours, slowing beside reflections;
    ``sidestep``: the shield turns away from a parallel robot right beside; ``ranging``: the
    shield and the restarts judge standing robots by their ranged places (else by sectors);
    ``common_heading``: the fleet's robots share one body orientation, so the ring reports
    every sender's motion exactly and, with ``ranging``, the shield judges moving robots by
    their tracks too (off: a mixed fleet, moving robots by sectors);
    ``parked_cycles``: cycles a robot must stand in view to count as parked for wall following.
    """

    unstick_after: int = UNSTICK_AFTER
    wall_follow: bool = True
    shield: bool = True
    sidestep: bool = True
    ranging: bool = True
    common_heading: bool = False
    parked_cycles: int = PARKED_CYCLES

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in (bool, "bool"):
                if not isinstance(value, bool):
                    raise ValueError(f"{f.name} must be true or false, got {value!r}")
            elif isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{f.name} must be an integer, got {value!r}")
        if self.unstick_after < 0:
            raise ValueError(f"unstick_after must be >= 0 (0 = never), got {self.unstick_after}")
        if self.parked_cycles < 1:
            raise ValueError(f"parked_cycles must be >= 1, got {self.parked_cycles}")

    @classmethod
    def tables_only(cls) -> DeploymentRules:
        """Every rule off: the tables' choice goes to the wheels as it is."""
        return cls(
            unstick_after=0, wall_follow=False, shield=False, sidestep=False, ranging=False, common_heading=False
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, object], base: DeploymentRules | None = None) -> DeploymentRules:
        """``base`` (default: all on) with the switches in ``data`` (unknown keys refused)."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"unknown deployment rule {unknown[0]!r} (known: {', '.join(names)})")
        # the values are objects from a file: __post_init__ checks their types
        return dataclasses.replace(base or cls(), **data)  # type: ignore[arg-type]

    def replace(self, **changes: object) -> DeploymentRules:
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]  # __post_init__ checks the types

    def as_dict(self) -> dict[str, int | bool]:
        return dataclasses.asdict(self)

    def switches(self) -> dict[str, int | bool]:
        """The :data:`SWITCHES` of these rules, by name."""
        return {name: getattr(self, name) for name in SWITCHES}

    @property
    def any(self) -> bool:
        """Some rule can change the tables' choice."""
        return self.unstick_after > 0 or self.wall_follow or self.shield
