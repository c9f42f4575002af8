"""The ``locirl`` command line: every subcommand is a thin shell over the library.

Exit status: 0 on success, 1 when a run ends without success (``sim``/``demo``
only when asked with ``--strict``), 2 on bad input (a scenario, a config, a
table file or an argument), with one clear message on stderr.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


# --- helpers -------------------------------------------------------------------

def _default_tables() -> Path:
    return Path(__file__).resolve().parent.parent / "tables" / "default.lcrt"


def _controller_factory(name: str, tables: str | None, greedy: bool = True, seed: int = 0):
    """(factory(robot_spec) -> controller, description) for ``--controller``."""
    if name == "rules":
        from .controllers.rules import RuleController

        return (lambda spec: RuleController()), "rules"
    if name == "layered":
        from .controllers.layered import LayeredController
        from .tables.format import TableFileError, load_tables

        path = Path(tables) if tables else _default_tables()
        try:
            tbl = load_tables(path)
        except TableFileError as exc:
            raise UsageError(str(exc)) from None
        return (lambda spec: LayeredController(tbl, greedy=greedy, seed=seed + spec.id)), "layered"
    raise UsageError(f"--controller: unknown controller {name!r} (layered, rules)")


def _load_scenario(name: str):
    from sim_bus.scenario import ScenarioError, load_scenario, resolve_scenario

    try:
        return load_scenario(resolve_scenario(name))
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def format_summary(summary: dict) -> str:
    """A two-column text table of a summary object."""
    width = max(len(k) for k in summary)
    lines = []
    for k, v in summary.items():
        if isinstance(v, float):
            v = f"{v:.3f}"
        lines.append(f"{k:<{width}}  {v}")
    return "\n".join(lines)


def write_run_outputs(out: Path, scenario, result) -> list[Path]:
    """summary.json and the trajectory PNG of a finished run."""
    from .plots import plot_trajectories

    out.mkdir(parents=True, exist_ok=True)
    written = [out / "summary.json"]
    written[0].write_text(json.dumps(result.summary, indent=2) + "\n")
    rec = result.recording
    written.append(plot_trajectories(
        out / f"{scenario.name}_trajectories.png", f"{scenario.name} ({result.summary['controller']})",
        rec.robot_ids, rec.times, rec.positions,
        [r.start for r in scenario.robots], [r.goal for r in scenario.robots],
        walls=[(w.start, w.end) for w in scenario.walls],
        obstacles=[(o.center, o.radius) for o in scenario.obstacles],
        radius=scenario.params.robot_radius))
    return written


# --- subcommands -------------------------------------------------------------

def cmd_sim(args: argparse.Namespace) -> int:
    scenario = _load_scenario(args.scenario)
    from sim_bus.runner import run_direct

    factory, name = _controller_factory(args.controller, args.tables, greedy=not args.roulette,
                                        seed=args.seed)
    result = run_direct(scenario, factory, name, seed=args.seed)
    if args.out:
        for p in write_run_outputs(Path(args.out), scenario, result):
            print(f"wrote {p}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary(result.summary))
    return 1 if (args.strict and not result.summary["success"]) else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="locirl", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="run one scenario (a file, or a shipped name such as fig16)")
    s.add_argument("scenario", help="SCENARIO.toml or a shipped scenario name")
    s.add_argument("--controller", choices=("layered", "rules"), default="layered")
    s.add_argument("--tables", help="table file for --controller layered (default: tables/default.lcrt)")
    s.add_argument("--roulette", action="store_true",
                   help="select behaviours by roulette (the learning rule) instead of greedily")
    s.add_argument("--json", action="store_true", help="print the summary object as the last line")
    s.add_argument("--out", help="write summary.json and the trajectory PNG to this directory")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--strict", action="store_true", help="exit 1 when the run is not a success")
    s.set_defaults(func=cmd_sim)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"locirl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
