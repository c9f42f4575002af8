"""What several subcommands share: errors, the controller factory, scenarios, the rules' flags."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..extras import require
from ..pipeline.config import DeploymentRules
from ..resources import default_tables


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def needs(extra: str, command: str) -> None:
    """The command needs an extra: one message naming it if it is missing."""
    require(extra, f"'locirl {command}'")


def controller_factory(
    name: str,
    tables: str | None,
    greedy: bool = True,
    seed: int = 0,
    rules: DeploymentRules | None = None,
    physical: Any = None,
    other_ranges: bool = False,
    params_hint: str = "",
    layers: int = 4,
) -> tuple[Callable[[Any], Any], str]:
    """(factory(robot_spec) -> controller, description) for ``--controller``.

    ``physical``: the scenario's parameters, checked against the table file's; with
    ``other_ranges`` (the direct simulator) tables learned for other sensing ranges run with a
    warning on stderr (the daemons, like a robot, refuse them); ``params_hint`` is added to
    the message when the file was learned for other parameters; ``layers``: the trained layers
    looked up (the ones above pass their inputs through, as untrained)."""
    if name == "rules":
        from ..controllers.rules import RuleController

        return (lambda spec: RuleController()), "rules"
    if name == "layered":
        from ..controllers.layered import LayeredController, robot_seed
        from ..tables.format import (
            COMPATIBILITY_KEYS,
            SENSING_KEYS,
            TableFileError,
            TableParamsError,
            load_tables,
            param_mismatches,
        )

        path = Path(tables) if tables else default_tables()
        check = tuple(k for k in COMPATIBILITY_KEYS if not (other_ranges and k in SENSING_KEYS))
        try:
            tbl = load_tables(path, physical, check)  # physical: the scenario's, checked against the file's
        except TableParamsError as exc:
            raise UsageError(f"{exc}{params_hint}") from None
        except TableFileError as exc:
            raise UsageError(str(exc)) from None
        if physical is not None and other_ranges:
            for key, (have, want) in param_mismatches(path, physical, SENSING_KEYS).items():
                print(
                    f"warning: {path}: learned for {key}={have!r}, the scenario has {key}={want!r}; "
                    "the tables run as learned, the ranging uses the scenario's value",
                    file=sys.stderr,
                )
        chosen = rules if rules is not None else DeploymentRules()
        tbl = tbl.only_layers(layers)
        return (
            lambda spec: LayeredController(tbl, greedy=greedy, seed=robot_seed(seed, spec.id), rules=chosen)
        ), "layered"
    raise UsageError(f"--controller: unknown controller {name!r} (layered, rules)")


def load_scenario(name: str) -> Any:
    from sim_bus.scenario import ScenarioError, resolve_scenario
    from sim_bus.scenario import load_scenario as load

    try:
        return load(resolve_scenario(name))
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def format_summary(summary: dict[str, Any]) -> str:
    """A two-column text table of a summary object."""
    width = max(len(k) for k in summary)
    lines = []
    for k, v in summary.items():
        if isinstance(v, float):
            v = f"{v:.3f}"
        lines.append(f"{k:<{width}}  {v}")
    return "\n".join(lines)


def physical_overrides(pairs: list[str]) -> Any:
    """PhysicalParams with ``KEY=VALUE`` overrides (``locirl train --param``), as a scenario's
    ``[params]`` would give them."""
    from ..params import PhysicalParams, parse_overrides

    try:
        return PhysicalParams().with_overrides(parse_overrides(pairs))
    except ValueError as exc:
        raise UsageError(f"--param: {exc}") from None


def learning_overrides(pairs: list[str]) -> Any:
    """LearningParams with ``KEY=VALUE`` overrides (``locirl train --learning``): the weights
    alpha, beta and gamma of the learning signal E."""
    from ..params import LearningParams, parse_overrides

    try:
        return LearningParams().with_overrides(parse_overrides(pairs, LearningParams))
    except ValueError as exc:
        raise UsageError(f"--learning: {exc}") from None


#: the rules with a ``--no-RULE`` flag
_OFF_FLAGS = ("shield", "ranging", "sidestep", "wall_follow")


def rule_switches(args: argparse.Namespace) -> dict[str, Any]:
    """The deployment rules' switches given on the command line, by the names the robot config
    uses; absent ones keep their defaults (``--tables-only``: every rule off)."""
    if getattr(args, "tables_only", False):
        if (
            getattr(args, "unstick_after", None) is not None
            or any(getattr(args, f"no_{r}", False) for r in _OFF_FLAGS)
            or getattr(args, "common_heading", False)
        ):
            raise UsageError("--tables-only turns every deployment rule off: give no other rule switch")
        return DeploymentRules.tables_only().switches()  # by the robot config's names
    switches: dict[str, Any] = {}
    if getattr(args, "unstick_after", None) is not None:
        if args.unstick_after < 0:
            raise UsageError(f"--unstick-after must be >= 0 (0: never), got {args.unstick_after}")
        switches["unstick_after"] = args.unstick_after
    for rule in _OFF_FLAGS:
        if getattr(args, f"no_{rule}", False):
            switches[rule] = False
    if getattr(args, "common_heading", False):
        switches["common_heading"] = True
    return switches


def rules_from_args(args: argparse.Namespace) -> DeploymentRules:
    """The :class:`DeploymentRules` the command line asks for."""
    try:
        return DeploymentRules.from_mapping(rule_switches(args))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def add_rule_flags(parser: argparse.ArgumentParser) -> None:
    """The switches of the layered controller's deployment rules (``sim`` and ``eval``)."""
    parser.add_argument(
        "--tables-only",
        action="store_true",
        help="every deployment rule off: the tables' choice goes to the wheels as it is",
    )
    parser.add_argument(
        "--unstick-after",
        type=int,
        default=None,
        metavar="N",
        help="cycles a robot stands short of its goal before it draws among its best moves (0: never)",
    )
    parser.add_argument(
        "--no-shield",
        action="store_true",
        help="no shield between the tables and the wheels (locirl_hw.controllers.shield)",
    )
    parser.add_argument(
        "--no-sidestep",
        action="store_true",
        help="the shield does not turn a move away from a parallel robot right beside it",
    )
    parser.add_argument(
        "--no-ranging",
        action="store_true",
        help="the shield and the restarts judge standing robots by sectors only, without "
        "ranging (locirl_hw.controllers.ranging)",
    )
    parser.add_argument(
        "--common-heading",
        action="store_true",
        help="the robots share one body orientation: the shield judges moving robots by the "
        "ranging's tracks of them, not by their sectors (locirl_hw.controllers.ranging)",
    )
    parser.add_argument(
        "--no-wall-follow",
        action="store_true",
        help="a stalled robot whose way to the goal reflects does not follow the obstacle "
        "(locirl_hw.controllers.wall_follow)",
    )
