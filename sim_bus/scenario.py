"""Scenario files: a strict TOML loader and the shipped paper scenarios.

Every mistake in a file - an unknown or misspelt key, a wrong type, a missing
field, a non-finite number, overlapping robots, a duplicated id, more control
cycles than a run can count - raises one
:class:`ScenarioError` naming the file and the key, so that a typo never runs
silently as a different experiment.  The tables' fields are described once
(:mod:`locirl_hw.toml_schema`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from drivers.messages import MAX_ROBOT_ID
from locirl_hw.geometry import point_segment_distance
from locirl_hw.params import PhysicalParams
from locirl_hw.toml_schema import Checker, Field, Kind, Schema, read_toml

__all__ = [
    "Wall",
    "Obstacle",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "resolve_scenario",
    "shipped_scenarios",
    "SCENARIO_DIR",
]

SCENARIO_DIR = Path(__file__).with_name("scenarios")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Wall:
    """A static wall: a line segment."""

    start: tuple[float, float]
    end: tuple[float, float]


@dataclass(frozen=True)
class Obstacle:
    """A static disc obstacle."""

    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class RobotSpec:
    """One robot: its IR identity, start, goal and constant body orientation (radians)."""

    id: int
    start: tuple[float, float]
    goal: tuple[float, float]
    heading: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A loaded, validated scenario."""

    name: str
    duration: float
    params: PhysicalParams
    robots: tuple[RobotSpec, ...]
    walls: tuple[Wall, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    source: str = "<memory>"
    extra: dict[str, Any] = field(default_factory=dict)


#: the longest scenario (s), the farthest coordinate from the origin (m) and the shortest wall (m)
#: a scenario may have: beyond them a value is a typo, and the world model's numbers lose meaning
MAX_DURATION = 86_400.0
MAX_EXTENT = 10_000.0
MIN_WALL = 1e-3
#: the most control cycles a scenario's duration may hold (a day of 10 ms cycles): a tiny
#: ``params.cycle`` would otherwise make a run of more cycles than an integer counts
MAX_CYCLES = 10_000_000

_TOP = Schema(
    (
        Field("name", Kind.STR, required=True, nonempty=True),
        Field("duration", Kind.FLOAT, required=True, minimum=0, min_exclusive=True, maximum=MAX_DURATION),
        Field("params", Kind.TABLE),
        Field("walls", Kind.TABLES, default=[]),
        Field("obstacles", Kind.TABLES, default=[]),
        Field("robots", Kind.TABLES, required=True),
        Field("description", Kind.ANY, default=""),
    )
)
#: every PhysicalParams field; their ranges are the dataclass's own checks
_PARAMS = Schema(Field(f.name, Kind.INT if f.name == "substeps" else Kind.FLOAT) for f in fields(PhysicalParams))
_WALL = Schema((Field("from", Kind.POINT, required=True), Field("to", Kind.POINT, required=True)))
_OBSTACLE = Schema(
    (
        Field("center", Kind.POINT, required=True),
        Field("radius", Kind.FLOAT, required=True, minimum=0, min_exclusive=True, maximum=MAX_EXTENT),
    )
)
_ROBOT = Schema(
    (
        Field("id", Kind.INT, required=True, minimum=1, maximum=MAX_ROBOT_ID),
        Field("start", Kind.POINT, required=True),
        Field("goal", Kind.POINT, required=True),
        Field("heading", Kind.FLOAT, default=0.0, minimum=-360.0, maximum=360.0),  # degrees in the file
    )
)


def parse_scenario(data: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Validate parsed TOML data into a :class:`Scenario` (raises :class:`ScenarioError`)."""
    ck = Checker(source, ScenarioError)
    ck.keys(data, _TOP)
    name = ck.get(data, _TOP["name"])
    duration = ck.get(data, _TOP["duration"])

    if "params" in data:
        table = ck.keys(ck.get(data, _TOP["params"]), _PARAMS, "params")
        overrides = {k: ck.check(_PARAMS[k], v, f"params.{k}") for k, v in table.items()}
        try:
            params = PhysicalParams().with_overrides(overrides)
        except ValueError as exc:
            raise ck.fail("params", str(exc).removeprefix("params.")) from None
    else:
        params = PhysicalParams()
    if duration / params.cycle > MAX_CYCLES:
        raise ck.fail(
            "duration",
            f"{duration:g} s is {duration / params.cycle:.3g} control cycles of {params.cycle:g} s; "
            f"a scenario runs at most {MAX_CYCLES:,}",
        )

    walls = []
    for i, w in enumerate(ck.get(data, _TOP["walls"])):
        where = f"walls[{i}]"
        ck.keys(w, _WALL, where)
        a, b = ck.get(w, _WALL["from"], where), ck.get(w, _WALL["to"], where)
        if a == b:
            raise ck.fail(where, "wall has zero length")
        walls.append(Wall(a, b))

    obstacles = []
    for i, o in enumerate(ck.get(data, _TOP["obstacles"])):
        where = f"obstacles[{i}]"
        ck.keys(o, _OBSTACLE, where)
        obstacles.append(Obstacle(ck.get(o, _OBSTACLE["center"], where), ck.get(o, _OBSTACLE["radius"], where)))

    robots = []
    seen_ids: dict[int, int] = {}
    raw_robots = ck.get(data, _TOP["robots"])
    if not raw_robots:
        raise ck.fail("robots", "at least one robot is needed")
    for i, r in enumerate(raw_robots):
        where = f"robots[{i}]"
        ck.keys(r, _ROBOT, where)
        rid = ck.get(r, _ROBOT["id"], where)
        if rid in seen_ids:
            raise ck.fail(f"{where}.id", f"robot id {rid} is used twice (robots[{seen_ids[rid]}] too)")
        seen_ids[rid] = i
        heading = math.radians(ck.get(r, _ROBOT["heading"], where))
        robots.append(RobotSpec(rid, ck.get(r, _ROBOT["start"], where), ck.get(r, _ROBOT["goal"], where), heading))

    _check_geometry(ck, params, robots, walls, obstacles)
    return Scenario(
        name=name,
        duration=duration,
        params=params,
        robots=tuple(robots),
        walls=tuple(walls),
        obstacles=tuple(obstacles),
        source=source,
        extra={"description": ck.get(data, _TOP["description"])},
    )


def _check_geometry(
    ck: Checker, params: PhysicalParams, robots: list[RobotSpec], walls: list[Wall], obstacles: list[Obstacle]
) -> None:
    r = params.robot_radius
    reach = r - params.goal_tolerance  # a goal nearer than this to a wall cannot be reached
    for k, w in enumerate(walls):
        for end, p in (("from", w.start), ("to", w.end)):
            if max(abs(p[0]), abs(p[1])) > MAX_EXTENT:
                raise ck.fail(f"walls[{k}].{end}", f"must lie within {MAX_EXTENT:g} m of the origin, got {p}")
        if math.dist(w.start, w.end) < MIN_WALL:
            raise ck.fail(
                f"walls[{k}]",
                f"is {math.dist(w.start, w.end):.3g} m long; a wall is at least "
                f"{MIN_WALL:g} m (a point obstacle is an [[obstacles]] disc)",
            )
    for k, o in enumerate(obstacles):
        if max(abs(o.center[0]), abs(o.center[1])) > MAX_EXTENT:
            raise ck.fail(f"obstacles[{k}].center", f"must lie within {MAX_EXTENT:g} m of the origin")
    for i, a in enumerate(robots):
        for end, p in (("start", a.start), ("goal", a.goal)):
            if max(abs(p[0]), abs(p[1])) > MAX_EXTENT:
                raise ck.fail(f"robots[{i}].{end}", f"must lie within {MAX_EXTENT:g} m of the origin, got {p}")
        for k, w in enumerate(walls):
            if point_segment_distance(a.goal, w.start, w.end) < reach:
                raise ck.fail(
                    f"robots[{i}].goal",
                    f"robot {a.id}'s goal lies in walls[{k}]: no robot of radius "
                    f"{r:g} m gets within {params.goal_tolerance:g} m of it",
                )
        for k, o in enumerate(obstacles):
            if math.dist(a.goal, o.center) < o.radius + reach:
                raise ck.fail(
                    f"robots[{i}].goal",
                    f"robot {a.id}'s goal lies in obstacles[{k}]: no robot of "
                    f"radius {r:g} m gets within {params.goal_tolerance:g} m of it",
                )
    for i, a in enumerate(robots):
        for j in range(i):
            b = robots[j]
            gap = math.dist(a.start, b.start)
            if gap < 2 * r:
                raise ck.fail(
                    f"robots[{i}].start", f"robot {a.id} overlaps robot {b.id} at start ({gap:.3f} m < {2 * r:.2f} m)"
                )
        for k, w in enumerate(walls):
            if point_segment_distance(a.start, w.start, w.end) < r:
                raise ck.fail(f"robots[{i}].start", f"robot {a.id} starts inside walls[{k}]")
        for k, o in enumerate(obstacles):
            if math.dist(a.start, o.center) < r + o.radius:
                raise ck.fail(f"robots[{i}].start", f"robot {a.id} starts inside obstacles[{k}]")


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate one scenario file (raises :class:`ScenarioError`)."""
    return parse_scenario(read_toml(path, ScenarioError), str(Path(path)))


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped with the project (the paper's figures)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def resolve_scenario(name_or_path: str) -> Path:
    """A path as given, or a shipped scenario by name (``fig16``)."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    raise ScenarioError(
        f"{name_or_path}: no such file and no shipped scenario of that name (shipped: {', '.join(shipped_scenarios())})"
    )
