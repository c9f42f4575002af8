"""Fuzzing the files a user gives the stack: scenario files, robot configs, table files.

Each campaign feeds bytes through the loader a user's command calls (``load_scenario``,
``load_config``, ``load_tables`` and ``table_info``) and holds that every input is either
accepted or refused with the loader's own error (``ScenarioError``, ``RobotConfigError``,
``TableFileError``): no other exception, and every case ends (sizes are bounded; the
deadline catches a hang). An accepted scenario must also run: a few control cycles of the
batched world with the deployed tables, with numpy's overflow and invalid-operation errors
raised, every position finite and the runners' cycle count an integer.

Each campaign runs a few hundred cases in the default run and 10,000 in the ``slow`` run
(tests/conftest.py marks the ``*_campaign`` tests slow; docs/evaluation.md, "Fuzzing the inputs").
"""

from __future__ import annotations

import atexit
import functools
import math
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzz_strategies import (
    Raw,
    TableCase,
    deep,
    files_from,
    mutated,
    numbers,
    table_files,
    toml_document,
    typo,
    wrong_values,
)
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from locirl_hw.params import SAFE_RANGES, PhysicalParams
from locirl_hw.pipeline.config import DeploymentRules
from locirl_hw.resources import default_tables
from locirl_hw.runtime import config as robot_config
from locirl_hw.runtime.config import RobotConfigError, load_config
from locirl_hw.tables.format import TableFileError, TableMeta, load_tables, save_tables, table_info
from locirl_hw.tables.policy import BatchPolicy
from locirl_hw.tables.scores import N_SITUATIONS, ScoreTables
from locirl_hw.toml_schema import Kind, Schema
from sim_bus import scenario as scen
from sim_bus.rollout import greedy_rollout
from sim_bus.runner import world_from_scenario
from sim_bus.scenario import ScenarioError, load_scenario

#: cases per campaign in the default run and in the slow run
QUICK = 200
CAMPAIGN = 10_000
#: a campaign's time limit (s): minutes of cases, beyond the suite's per-test limit
CAMPAIGN_TIMEOUT = 3600
#: cycles an accepted scenario is run for
CYCLES = 3
#: the most a case may take before it counts as a hang (ms); a case takes milliseconds
HANG = 10_000

_SETTINGS = {
    "deadline": HANG,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    "database": None,  # the campaigns explore; regressions are the @example()s
}


@functools.cache
def workdir() -> Path:
    """One directory for the files of all cases (each case overwrites its file), removed at exit."""
    path = Path(tempfile.mkdtemp(prefix="locirl-fuzz-"))
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


def fed(data: bytes, name: str) -> Path:
    path = workdir() / name
    path.write_bytes(data)
    return path


def refused(exc: Exception) -> None:
    """Count a refusal in the statistics by the first word of what it is about."""
    _, _, text = str(exc).partition(": ")  # the file's name, then what is wrong
    what = "unknown key" if ": unknown key" in text else text.split(":")[0].split(" (")[0][:40]
    event(f"refused: {what}")


# --- values near the validators' bounds ------------------------------------------------------------


def schema_values(schema: Schema, valid: bool = False) -> dict[str, st.SearchStrategy[Any]]:
    """For each number, point, boolean or choice field of ``schema``: values near its bounds
    (``valid``: within them)."""
    out: dict[str, st.SearchStrategy[Any]] = {}
    for f in schema:
        if f.kind in (Kind.INT, Kind.NUMBER, Kind.FLOAT):
            bounds = {"lo_open": f.min_exclusive, "hi_open": f.max_exclusive, "valid": valid}
            out[f.name] = numbers(f.minimum, f.maximum, integer=f.kind is Kind.INT, **bounds)
        elif f.kind is Kind.POINT:
            out[f.name] = st.tuples(numbers(-20.0, 20.0, valid=valid), numbers(-20.0, 20.0, valid=valid)).map(list)
        elif f.kind is Kind.BOOL:
            out[f.name] = st.booleans()
        elif f.kind is Kind.STR and f.choices:
            out[f.name] = st.sampled_from(f.choices)
    return out


def param_values(valid: bool) -> dict[str, st.SearchStrategy[Any]]:
    """The physical parameters near their safe ranges (params.SAFE_RANGES; ``valid``: within)."""
    closed = ("ir_loss", "wheel_slip", "odom_noise")  # [0, hi]; the others (0, hi]
    out = {name: numbers(lo, hi, lo_open=name not in closed, valid=valid) for name, (lo, hi) in SAFE_RANGES.items()}
    return out | {"substeps": numbers(1, 100, integer=True, valid=valid)}


def points(extent: float, valid: bool) -> st.SearchStrategy[list[Any]]:
    return st.tuples(numbers(-extent, extent, valid=valid), numbers(-extent, extent, valid=valid)).map(list)


def scenario_values(valid: bool) -> dict[str, st.SearchStrategy[Any]]:
    point = points(50.0, valid)
    return (
        schema_values(scen._TOP, valid)
        | schema_values(scen._ROBOT, valid)
        | schema_values(scen._OBSTACLE, valid)
        | param_values(valid)
        | {
            "start": point,
            "goal": st.one_of(point, points(scen.MAX_EXTENT, valid)),
            "center": point,
            "from": point,
            "to": point,
        }
    )


#: values of the scenario fields within their bounds (a file's first draft) and near them (mutations)
SCENARIO_VALID = scenario_values(valid=True)
SCENARIO_NEAR = scenario_values(valid=False)


# --- scenario files ---------------------------------------------------------------------------------


def shifted(p: list[Any], y: float) -> list[Any]:
    """The point ``p`` moved by ``y`` along y (as it is if it holds no float)."""
    try:
        return [p[0], p[1] + y]
    except OverflowError:
        return p


@st.composite
def scenario_docs(draw: st.DrawFn) -> dict[str, Any]:
    """A scenario file's contents: physical parameters within their ranges (often at their
    ends), one to six robots in a row spaced about their diameter (so some overlap), near the
    origin or the extent's edge, walls and discs (some in the way), then mutated field by field."""
    v = SCENARIO_VALID
    params = {name: draw(v[name]) for name in draw(st.lists(st.sampled_from(sorted(param_values(True))), unique=True))}
    r = params.get("robot_radius", PhysicalParams.robot_radius)
    n = draw(st.integers(1, 6))
    spacing = 2 * r * draw(st.sampled_from((0.99, 1.0, 1.001, 1.5, 3.0, 10.0)))
    y = draw(st.sampled_from((0.0, 0.0, -scen.MAX_EXTENT + 5, scen.MAX_EXTENT - 20)))
    robots = []
    for i in range(n):
        robot: dict[str, Any] = {
            "id": i + 1,
            "start": [i * spacing, y],
            "goal": draw(st.one_of(st.just([i * spacing + 4.0, y + 3.0]), v["goal"].map(lambda p: shifted(p, y)))),
        }
        if draw(st.booleans()):
            robot["heading"] = draw(v["heading"])
        robots.append(robot)
    doc: dict[str, Any] = {"name": draw(st.text(min_size=1, max_size=10)), "duration": draw(v["duration"])}
    if draw(st.booleans()):
        doc["description"] = draw(st.one_of(st.text(max_size=20), wrong_values()))
    if params or draw(st.booleans()):
        doc["params"] = params
    walls = draw(st.lists(st.tuples(v["from"], v["to"]), max_size=3))
    if walls:
        doc["walls"] = [{"from": shifted(a, y), "to": shifted(b, y)} for a, b in walls]
    radius = st.one_of(st.floats(1e-3, 3.0), v["radius"])  # mostly a disc that leaves room
    obstacles = draw(st.lists(st.tuples(v["center"], radius), max_size=3))
    if obstacles:
        doc["obstacles"] = [{"center": shifted(c, y), "radius": rad} for c, rad in obstacles]
    doc["robots"] = robots
    return draw(mutated(doc, SCENARIO_NEAR))


@functools.cache
def policy() -> BatchPolicy:
    """The shipped tables behind all deployment rules, as the batched evaluation runs them."""
    q = load_tables(default_tables()).quantised()
    return BatchPolicy(q.scores.astype(np.float32), q.visited, rules=DeploymentRules())


def run_a_few_cycles(s: scen.Scenario) -> None:
    """A few control cycles of ``s`` in the batched world: no overflow, no invalid operation,
    every position finite; the whole run's cycle count (as the runners compute it) an integer."""
    with np.errstate(over="raise", invalid="raise"):
        n_cycles = int(math.ceil(s.duration / s.params.cycle - 1e-9))
        assert n_cycles >= 0
        world = world_from_scenario(s, seed=0)
        greedy_rollout(world, policy(), np.array([min(n_cycles, CYCLES)]), np.random.default_rng(0))
    assert np.isfinite(world.pos).all() and np.isfinite(world.time).all()


GOOD_SCENARIO = (scen.SCENARIO_DIR / "fig16.toml").read_bytes()


@pytest.fixture(scope="module")
def compiled() -> None:
    """The world's compiled kernels built before the first case (compiling is not a hang)."""
    run_a_few_cycles(load_scenario(fed(GOOD_SCENARIO, "warm.toml")))


def check_scenario_file(data: bytes) -> None:
    try:
        s = load_scenario(fed(data, "scenario.toml"))
    except ScenarioError as exc:
        refused(exc)
        return
    event("accepted")
    run_a_few_cycles(s)


scenario_files = files_from(scenario_docs(), GOOD_SCENARIO)


def scenario_examples(test: Callable) -> Callable:
    """Inputs that once escaped the loader or broke the simulator, and the shipped file."""
    for data in (
        GOOD_SCENARIO,
        b"a = " + deep(5000).encode(),  # nesting beyond the parser's recursion
        b"a = " + deep(3000, "{a = ", "}").encode(),
        b'name = "x"\nduration = ' + b"1" * 5000,  # beyond the int-string conversion limit
        b'name = "x"\nduration = 1' + b"0" * 400 + b"\nrobots = [{id = 1, start = [0, 0], goal = [1, 1]}]",
        b'name = "x"\nduration = 1\nrobots = [{id = 1, start = [0, 1' + b"0" * 400 + b"], goal = [1, 1]}]",
        b'name = "x"\nduration = 1\nparams = {cycle = 1'
        + b"0" * 400
        + b"}\nrobots = [{id = 1, start = [0, 0], goal = [1, 1]}]",
        # a cycle so short that the run's cycle count is infinite
        b'name = "0"\nduration = 1.0\nparams = {cycle = 5e-324}\nrobots = [{id = 1, start = [0, 0], goal = [4, 3]}]',
    ):
        test = example(data)(test)
    return test


@scenario_examples
@given(scenario_files)
@settings(max_examples=QUICK, **_SETTINGS)
def test_scenario_files_are_accepted_and_run_or_refused(compiled: None, data: bytes) -> None:
    check_scenario_file(data)


@pytest.mark.timeout(CAMPAIGN_TIMEOUT)
@scenario_examples
@given(scenario_files)
@settings(max_examples=CAMPAIGN, **_SETTINGS)
def test_scenario_files_campaign(compiled: None, data: bytes) -> None:
    check_scenario_file(data)


# --- table files -------------------------------------------------------------------------------------


@functools.cache
def sound_tables() -> list[bytes]:
    """The shipped table file and a small-headered one of fresh tables (as a new training starts)."""
    fresh = save_tables(
        workdir() / "fresh.lcrt",
        ScoreTables.fresh(),
        TableMeta(physical=PhysicalParams().to_dict(), learning={}, seed=0, steps_per_layer=[]),
    )
    return [default_tables().read_bytes(), fresh.read_bytes()]


TABLE_VALUES = param_values(valid=False) | {
    "format_version": numbers(0, 2, integer=True),
    "situations": numbers(N_SITUATIONS - 1, N_SITUATIONS + 1, integer=True),
    "behaviours": numbers(31, 33, integer=True),
    "seed": numbers(None, None, integer=True),
}


def check_table_file(case: TableCase | bytes) -> None:
    path = fed(case if isinstance(case, bytes) else case.build(sound_tables()), "t.lcrt")
    for load in (load_tables, table_info):
        try:
            out = load(path)
        except TableFileError as exc:
            refused(exc)
            continue
        event(f"accepted by {load.__name__}")
        tables = out if isinstance(out, ScoreTables) else load_tables(path, None, check=())
        assert tables.scores.shape == (N_SITUATIONS, 32) and tables.visited.shape == (N_SITUATIONS,)


def table_cases() -> st.SearchStrategy[TableCase | bytes]:
    """Table files: recipes built into bytes in the test (see :class:`TableCase`), and garbage."""
    recipes = st.deferred(lambda: table_files(sound_tables(), TABLE_VALUES))
    return st.one_of(recipes, recipes, recipes, st.binary(max_size=64).map(lambda b: b"LOCIRLT\x00" + b))


def table_examples(test: Callable) -> Callable:
    """Inputs that once escaped the loader."""
    header = b'{"physical": {"cycle": 1' + b"0" * 400 + b"}}"
    for data in (
        b"LOCIRLT\x00" + len(header).to_bytes(4, "little") + header,  # a number no float holds
        b"LOCIRLT\x00\x10\x27\x00\x00" + b"[" * 10_000,  # nesting beyond the parser's recursion
        b"LOCIRLT\x00\x88\x13\x00\x00" + b"1" * 5000,  # beyond the int-string conversion limit
    ):
        test = example(data)(test)
    return test


@table_examples
@given(table_cases())
@settings(max_examples=QUICK, **_SETTINGS)
def test_table_files_are_accepted_or_refused(data: TableCase | bytes) -> None:
    check_table_file(data)


@pytest.mark.timeout(CAMPAIGN_TIMEOUT)
@table_examples
@given(table_cases())
@settings(max_examples=CAMPAIGN, **_SETTINGS)
def test_table_files_campaign(data: TableCase | bytes) -> None:
    check_table_file(data)


def test_the_sound_files_are_accepted() -> None:
    """The campaigns start from files the loaders accept (or most mutations test nothing)."""
    for data in sound_tables():
        assert load_tables(fed(data, "sound.lcrt")).scores.shape == (N_SITUATIONS, 32)
    run_a_few_cycles(load_scenario(fed(GOOD_SCENARIO, "good.toml")))
    doc = {"name": "x", "duration": 1.0, "robots": [{"id": 1, "start": [0, 0], "goal": [1, 1]}]}
    assert load_scenario(fed(toml_document(doc, True).encode(), "doc.toml")).robots[0].goal == (1.0, 1.0)


# --- robot configs -----------------------------------------------------------------------------------


def config_values(valid: bool) -> dict[str, st.SearchStrategy[Any]]:
    """Values of the robot config's fields within their bounds (``valid``) or near them; strings
    of the forms the bus, telemetry, path and port fields take, sound or (without ``valid``) not."""

    def strings(good: tuple[str, ...], bad: tuple[str, ...]) -> st.SearchStrategy[str]:
        return st.sampled_from(good if valid else good + bad)

    return (
        schema_values(robot_config._FIELDS, valid)
        | schema_values(robot_config._BASE, valid)
        | {
            "bus": strings(
                ("virtual:robot1", "socketcan:can0", "slcan:/dev/ttyACM0@500000", "socketcand:127.0.0.1:29536/r1"),
                ("socketcand:[::1]:99999/x", "slcan:/dev/ttyACM0@", "virtual:", "", ":", "socketcand:h:x/y"),
            ),
            "telemetry": strings(
                ("off", "save:run.rrd", "save:/tmp/x.rrd", " off "),
                (
                    "connect:http://[::1",
                    "connect:rerun+http://h:0/proxy",
                    "connect:",
                    "save:",
                    "offf",
                    "save:~no-such-user/r",
                ),
            ),
            "tables": strings(
                ("t.lcrt", "/abs/t.lcrt", "~/t.lcrt", "../" * 50 + "t"), ("", " ", "a\x00b", "~no-such-user/t")
            ),
            "log": strings(("-", "", "log.jsonl", "/dev/null", "~/log.jsonl"), (" ", "\x00", "~no-such-user/log")),
            "mount_angles": st.lists(numbers(-720.0, 720.0, valid=valid), min_size=3, max_size=4)
            if valid
            else st.lists(numbers(-720.0, 720.0), max_size=5),
            "locis_uart": strings(("/dev/ttyUSB0", "socket://h:1"), ("", "  ")),
            "recording_id": st.text(min_size=1, max_size=8) if valid else st.text(max_size=8),
            "secoc_key": strings(
                ("00112233445566778899aabbccddeeff", "0x" + "AB" * 16), ("", "00" * 16, "ab" * 15, "zz")
            ),
            "secoc_freshness_file": strings(("fv.json", "/tmp/fv.json"), ("", "~no-such-user/fv")),
        }
    )


CONFIG_VALID = config_values(valid=True)
CONFIG_NEAR = config_values(valid=False)

GOOD_CONFIG = (Path(__file__).parents[1] / "deploy" / "robot.sample.toml").read_bytes()


@st.composite
def config_docs(draw: st.DrawFn) -> dict[str, Any]:
    """A robot config: the required keys and some optional ones (top level, [base],
    [watchdog], [secoc]) with values near their bounds, then mutated field by field."""
    v = CONFIG_VALID
    doc: dict[str, Any] = {"robot_id": draw(v["robot_id"]), "bus": draw(v["bus"])}
    top = [f.name for f in robot_config._FIELDS if f.name in v and f.name not in doc]
    secoc = {field: key for key, field in robot_config._SECOC_KEYS.items()}  # [secoc] key = ...
    for name in draw(st.lists(st.sampled_from(top), max_size=8, unique=True)):
        if name in secoc:
            doc.setdefault("secoc", {})[secoc[name]] = draw(v[name])
            continue
        where = doc.setdefault("watchdog", {}) if name in robot_config._WATCHDOG else doc
        where[name] = draw(v[name])
    if draw(st.booleans()):
        base = sorted(f.name for f in robot_config._BASE if f.name in v)
        doc["base"] = {name: draw(v[name]) for name in draw(st.lists(st.sampled_from(base), unique=True))}
        if "wheels" in doc["base"] and draw(st.booleans()):
            doc["base"]["wheels"] = draw(st.sampled_from((3, 4)))
    return draw(mutated(doc, CONFIG_NEAR))


def check_config_file(data: bytes) -> None:
    try:
        with np.errstate(over="raise", invalid="raise"):  # the base's geometry is computed on loading
            load_config(fed(data, "robot.toml"))
    except RobotConfigError as exc:
        refused(exc)
        return
    event("accepted")


config_files = files_from(config_docs(), GOOD_CONFIG)


def config_examples(test: Callable) -> Callable:
    """Inputs that once escaped the loader, and the shipped sample."""
    for data in (
        GOOD_CONFIG,
        b'robot_id = 1\nbus = "virtual:x"\nheading = 1' + b"0" * 400,  # a number no float holds
        b'robot_id = 1\nbus = "virtual:x"\n[base]\nmount_angles = [1' + b"0" * 400 + b", 1, 2]",
        b'robot_id = 1\nbus = "virtual:x"\nseed = ' + Raw(deep(5000)).encode(),
        # a wheel radius so small that the base's Jacobian overflows
        b'robot_id = 1\nbus = "virtual:robot1"\nbase = {wheel_radius = 5e-324}\n',
        # a path that names another user's home directory, which does not exist
        b'robot_id = 1\nbus = "virtual:robot1"\nlog = "~no-such-user/log"\n',
    ):
        test = example(data)(test)
    return test


@config_examples
@given(config_files)
@settings(max_examples=QUICK, **_SETTINGS)
def test_robot_configs_are_accepted_or_refused(data: bytes) -> None:
    check_config_file(data)


@pytest.mark.timeout(CAMPAIGN_TIMEOUT)
@config_examples
@given(config_files)
@settings(max_examples=CAMPAIGN, **_SETTINGS)
def test_robot_configs_campaign(data: bytes) -> None:
    check_config_file(data)


def test_the_sample_config_is_accepted() -> None:
    """The config campaign starts from a file the loader accepts."""
    assert load_config(fed(GOOD_CONFIG, "good.toml")).robot_id == 1


@settings(max_examples=50, deadline=None)
@given(st.sampled_from(("", "x", "key", "freshness_file")).flatmap(lambda w: st.tuples(st.just(w), typo(w))))
def test_a_typo_of_any_key_is_a_string(pair: tuple[str, str]) -> None:
    """The mutator misspells every key it meets, an empty one (an earlier mutation's) too."""
    word, spelt = pair
    assert isinstance(spelt, str) and (spelt or word)
