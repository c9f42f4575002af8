"""``locirl sim``: one scenario, on the direct runner or through the real stack on a CAN bus."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .common import (
    UsageError,
    add_rule_flags,
    controller_factory,
    format_summary,
    load_scenario,
    needs,
    rule_switches,
    rules_from_args,
)


def add_parser(sub: Any) -> None:
    s = sub.add_parser("sim", help="run one scenario (a file, or a shipped name such as fig16)")
    s.add_argument("scenario", help="SCENARIO.toml or a shipped scenario name")
    s.add_argument("--controller", choices=("layered", "rules"), default="layered")
    s.add_argument("--tables", help="table file for --controller layered (default: the shipped tables)")
    s.add_argument(
        "--roulette", action="store_true", help="select behaviours by roulette (the learning rule) instead of greedily"
    )
    add_rule_flags(s)
    s.add_argument("--json", action="store_true", help="print the summary object as the last line")
    s.add_argument("--out", help="write summary.json and the trajectory PNG to this directory")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--strict", action="store_true", help="exit 1 when the run is not a success")
    s.add_argument(
        "--bus",
        choices=("virtual", "socketcand", "socketcan"),
        help="run through the real stack: emulated devices and one daemon per robot on "
        "this kind of CAN bus (default: the direct runner, no bus)",
    )
    s.add_argument(
        "--processes",
        action="store_true",
        help="one 'locirl run' process per robot (needs --bus socketcand or socketcan)",
    )
    s.add_argument(
        "--time-mode",
        choices=("lockstep", "realtime"),
        help="with --bus: lock-step SYNC (default, deterministic) or wall-clock real time",
    )
    s.add_argument(
        "--telemetry", default="off", metavar="SPEC", help="with --bus: off | save:PATH | connect:URL | spawn (Rerun)"
    )
    s.add_argument(
        "--secoc",
        action="store_true",
        help="with --bus: authenticated frames (SecOC) on every robot bus, a fresh key per robot",
    )
    s.set_defaults(func=run)


def write_run_outputs(out: Path, scenario: Any, result: Any) -> list[Path]:
    """summary.json and the trajectory PNG of a finished direct run."""
    from sim_bus.outputs import write_summary_and_trajectories

    return write_summary_and_trajectories(out, scenario, result.summary, result.recording, result.summary["controller"])


def run(args: argparse.Namespace) -> int:
    needs("sim", "sim")
    scenario = load_scenario(args.scenario)
    if args.bus is not None:
        return run_on_bus(args, scenario)
    if args.processes or args.time_mode or args.telemetry != "off" or args.secoc:
        raise UsageError("--processes, --time-mode, --telemetry and --secoc need --bus (the CAN runner)")
    from sim_bus.runner import run_direct

    factory, name = controller_factory(
        args.controller,
        args.tables,
        greedy=not args.roulette,
        seed=args.seed,
        rules=rules_from_args(args),
        physical=scenario.params,
        other_ranges=True,
    )
    result = run_direct(scenario, factory, name, seed=args.seed)
    if args.out:
        for p in write_run_outputs(Path(args.out), scenario, result):
            print(f"wrote {p}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary(result.summary))
    return 1 if (args.strict and not result.summary["success"]) else 0


def run_on_bus(args: argparse.Namespace, scenario: Any, out: str | None = None) -> int:
    """``sim --bus ...`` and ``demo``: the scenario through emulated devices, CAN and daemons."""
    from sim_bus.hil import HilError, HilOptions, run_hil, write_outputs

    from ..runtime.config import RobotConfigError
    from ..telemetry import parse_spec

    switches = rule_switches(args)
    if args.controller == "layered":  # a missing/bad table file or a bad rule switch is a usage error
        controller_factory(
            "layered",
            args.tables,
            physical=scenario.params,
            rules=rules_from_args(args),
            params_hint=" (the CAN runner's daemons refuse tables learned for other "
            "parameters, as a robot does; without --bus the simulator runs "
            "tables learned for other sensing ranges, with a warning)",
        )
    if args.processes and args.bus == "virtual":
        raise UsageError("--processes: daemon processes need --bus socketcand or socketcan")
    try:
        parse_spec(args.telemetry)
    except ValueError as exc:
        raise UsageError(f"--telemetry: {exc}") from None
    if args.telemetry != "off":
        needs("telemetry", f"{args.command} --telemetry")
    out = out or args.out
    try:  # the deployment rules' switches reach every daemon's configuration, as on the direct runner
        result = run_hil(
            scenario,
            controller=args.controller,
            tables=args.tables,
            bus=args.bus,
            processes=args.processes,
            time_mode=args.time_mode or "lockstep",
            telemetry=args.telemetry,
            seed=args.seed,
            log_dir=out,
            greedy=not getattr(args, "roulette", False),
            config_overrides=switches or None,
            options=HilOptions(secoc=getattr(args, "secoc", False)),
        )
    except (HilError, RobotConfigError) as exc:  # e.g. a table file learned for other parameters
        raise UsageError(str(exc)) from None
    if out:
        written = write_outputs(Path(out), scenario, result) + result.logs
        if args.telemetry.startswith("save:"):
            written.append(Path(args.telemetry[5:]))
        for p in written:
            print(f"wrote {p}", file=sys.stderr)
    summary = {k: v for k, v in result.summary.items() if k != "daemons"}
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary({k: v for k, v in summary.items() if not isinstance(v, dict)}))
    return 1 if (args.strict and not result.summary["success"]) else 0
