"""Scenario files (SPEC section 7): a strict TOML loader and the shipped paper scenarios.

Every mistake in a file - an unknown or misspelt key, a wrong type, a missing
field, a non-finite number, overlapping robots, a duplicated id - raises one
:class:`ScenarioError` naming the file and the key, so that a typo never runs
silently as a different experiment.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from locirl_hw.params import PhysicalParams

__all__ = ["Wall", "Obstacle", "RobotSpec", "Scenario", "ScenarioError", "load_scenario",
           "parse_scenario", "resolve_scenario", "shipped_scenarios", "SCENARIO_DIR"]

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


_TOP_KEYS = {"name", "duration", "params", "walls", "obstacles", "robots", "description"}
_WALL_KEYS = {"from", "to"}
_OBSTACLE_KEYS = {"center", "radius"}
_ROBOT_KEYS = {"id", "start", "goal", "heading"}
_PARAM_KEYS = {f.name for f in fields(PhysicalParams)}


class _Checker:
    """Type checks that prefix every message with the file name and the key path."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {key}: {msg}")

    def keys(self, table: Any, allowed: set[str], required: set[str], where: str) -> dict:
        if not isinstance(table, dict):
            raise self.fail(where, f"expected a table, got {type(table).__name__}")
        for k in table:
            if k not in allowed:
                hint = difflib.get_close_matches(k, sorted(allowed), n=1)
                extra = f" (did you mean '{hint[0]}'?)" if hint else ""
                name = f"{where}.{k}" if where else k
                raise self.fail(name, f"unknown key{extra}; allowed: {', '.join(sorted(allowed))}")
        for k in sorted(required):
            if k not in table:
                raise self.fail(f"{where}.{k}" if where else k, "missing required key")
        return table

    def number(self, value: Any, key: str, *, positive: bool = False, minimum: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {type(value).__name__} {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and v <= 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if minimum is not None and v < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value!r}")
        return v

    def point(self, value: Any, key: str) -> tuple[float, float]:
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(key, f"expected a point [x, y], got {value!r}")
        return (self.number(value[0], f"{key}[0]"), self.number(value[1], f"{key}[1]"))

    def array_of_tables(self, value: Any, key: str) -> list:
        if not isinstance(value, list):
            raise self.fail(key, f"expected an array of tables ([[{key}]]), got {type(value).__name__}")
        return value


def parse_scenario(data: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Validate parsed TOML data into a :class:`Scenario` (raises :class:`ScenarioError`)."""
    ck = _Checker(source)
    ck.keys(data, _TOP_KEYS, {"name", "duration", "robots"}, "")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ck.fail("name", f"expected a non-empty string, got {name!r}")
    duration = ck.number(data["duration"], "duration", positive=True)

    overrides: dict[str, Any] = {}
    if "params" in data:
        ck.keys(data["params"], _PARAM_KEYS, set(), "params")
        defaults = PhysicalParams()
        for k, v in data["params"].items():
            if k == "substeps":
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ck.fail("params.substeps", f"expected an integer, got {v!r}")
                overrides[k] = v
            else:
                overrides[k] = ck.number(v, f"params.{k}")
        try:
            params = defaults.with_overrides(overrides)
        except ValueError as exc:
            raise ck.fail("params", str(exc).removeprefix("params.")) from None
    else:
        params = PhysicalParams()

    walls = []
    for i, w in enumerate(ck.array_of_tables(data.get("walls", []), "walls")):
        where = f"walls[{i}]"
        ck.keys(w, _WALL_KEYS, _WALL_KEYS, where)
        a, b = ck.point(w["from"], f"{where}.from"), ck.point(w["to"], f"{where}.to")
        if a == b:
            raise ck.fail(where, "wall has zero length")
        walls.append(Wall(a, b))

    obstacles = []
    for i, o in enumerate(ck.array_of_tables(data.get("obstacles", []), "obstacles")):
        where = f"obstacles[{i}]"
        ck.keys(o, _OBSTACLE_KEYS, _OBSTACLE_KEYS, where)
        obstacles.append(Obstacle(ck.point(o["center"], f"{where}.center"),
                                  ck.number(o["radius"], f"{where}.radius", positive=True)))

    robots = []
    seen_ids: dict[int, int] = {}
    raw_robots = ck.array_of_tables(data["robots"], "robots")
    if not raw_robots:
        raise ck.fail("robots", "at least one robot is needed")
    for i, r in enumerate(raw_robots):
        where = f"robots[{i}]"
        ck.keys(r, _ROBOT_KEYS, {"id", "start", "goal"}, where)
        rid = r["id"]
        if isinstance(rid, bool) or not isinstance(rid, int) or not 1 <= rid <= 63:
            raise ck.fail(f"{where}.id", f"expected an integer robot id in 1..63, got {rid!r}")
        if rid in seen_ids:
            raise ck.fail(f"{where}.id", f"robot id {rid} is used twice (robots[{seen_ids[rid]}] too)")
        seen_ids[rid] = i
        heading = math.radians(ck.number(r.get("heading", 0.0), f"{where}.heading"))
        robots.append(RobotSpec(rid, ck.point(r["start"], f"{where}.start"),
                                ck.point(r["goal"], f"{where}.goal"), heading))

    _check_geometry(ck, params, robots, walls, obstacles)
    return Scenario(name=name, duration=duration, params=params, robots=tuple(robots),
                    walls=tuple(walls), obstacles=tuple(obstacles), source=source,
                    extra={"description": data.get("description", "")})


def _segment_distance(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    t = ((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy)
    t = min(1.0, max(0.0, t))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)


def _check_geometry(ck: _Checker, params: PhysicalParams, robots: list[RobotSpec],
                    walls: list[Wall], obstacles: list[Obstacle]) -> None:
    r = params.robot_radius
    for i, a in enumerate(robots):
        for j in range(i):
            b = robots[j]
            gap = math.dist(a.start, b.start)
            if gap < 2 * r:
                raise ck.fail(f"robots[{i}].start",
                              f"robot {a.id} overlaps robot {b.id} at start ({gap:.3f} m < {2 * r:.2f} m)")
        for k, w in enumerate(walls):
            if _segment_distance(a.start, w.start, w.end) < r:
                raise ck.fail(f"robots[{i}].start", f"robot {a.id} starts inside walls[{k}]")
        for k, o in enumerate(obstacles):
            if math.dist(a.start, o.center) < r + o.radius:
                raise ck.fail(f"robots[{i}].start", f"robot {a.id} starts inside obstacles[{k}]")


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate one scenario file (raises :class:`ScenarioError`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    return parse_scenario(data, str(p))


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
    raise ScenarioError(f"{name_or_path}: no such file and no shipped scenario of that name "
                        f"(shipped: {', '.join(shipped_scenarios())})")
