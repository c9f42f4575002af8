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


def _controller_factory(name: str, tables: str | None, greedy: bool = True, seed: int = 0,
                        unstick_after: int | None = None, shield: bool = True, ranging: bool = True,
                        physical=None, sidestep: bool = True, wall_follow: bool = True,
                        other_ranges: bool = False,
                        params_hint: str = ""):
    """(factory(robot_spec) -> controller, description) for ``--controller``.

    ``physical``: the scenario's parameters, checked against the table file's; with
    ``other_ranges`` (the direct simulator) tables learned for other sensing ranges run with a
    warning on stderr (the daemons, like a robot, refuse them); ``params_hint`` is added to
    the message when the file was learned for other parameters."""
    if name == "rules":
        from .controllers.rules import RuleController

        return (lambda spec: RuleController()), "rules"
    if name == "layered":
        from .controllers.layered import UNSTICK_AFTER, LayeredController, robot_seed
        from .tables.format import TableFileError, load_tables

        unstick = UNSTICK_AFTER if unstick_after is None else unstick_after
        if unstick < 0:
            raise UsageError(f"--unstick-after must be >= 0 (0: never), got {unstick}")
        path = Path(tables) if tables else _default_tables()
        from .tables.format import COMPATIBILITY_KEYS, SENSING_KEYS, TableParamsError, param_mismatches

        check = tuple(k for k in COMPATIBILITY_KEYS if not (other_ranges and k in SENSING_KEYS))
        try:
            tbl = load_tables(path, physical, check)  # physical: the scenario's, checked against the file's
        except TableParamsError as exc:
            raise UsageError(f"{exc}{params_hint}") from None
        except TableFileError as exc:
            raise UsageError(str(exc)) from None
        if physical is not None and other_ranges:
            for key, (have, want) in param_mismatches(path, physical, SENSING_KEYS).items():
                print(f"warning: {path}: learned for {key}={have!r}, the scenario has {key}={want!r}; "
                      "the tables run as learned, the ranging uses the scenario's value", file=sys.stderr)
        return (lambda spec: LayeredController(tbl, greedy=greedy, seed=robot_seed(seed, spec.id),
                                               unstick_after=unstick, shield=shield, ranging=ranging,
                                               sidestep=sidestep, wall_follow=wall_follow)), "layered"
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
    if args.bus is not None:
        return _run_hil(args, scenario)
    if args.processes or args.time_mode or args.telemetry != "off":
        raise UsageError("--processes, --time-mode and --telemetry need --bus (the CAN runner)")
    from sim_bus.runner import run_direct

    factory, name = _controller_factory(args.controller, args.tables, greedy=not args.roulette,
                                        seed=args.seed, physical=scenario.params, other_ranges=True,
                                        **_rule_switches(args))
    result = run_direct(scenario, factory, name, seed=args.seed)
    if args.out:
        for p in write_run_outputs(Path(args.out), scenario, result):
            print(f"wrote {p}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary(result.summary))
    return 1 if (args.strict and not result.summary["success"]) else 0


def _run_hil(args: argparse.Namespace, scenario, out: str | None = None) -> int:
    """``sim --bus ...`` and ``demo``: the scenario through emulated devices, CAN and daemons."""
    from sim_bus.hil import run_hil, write_outputs
    from .telemetry import parse_spec

    rules = _rule_switches(args)
    if args.controller == "layered":  # a missing/bad table file or a bad rule switch is a usage error
        _controller_factory("layered", args.tables, physical=scenario.params, **rules,
                            params_hint=" (the CAN runner's daemons refuse tables learned for other "
                                        "parameters, as a robot does; without --bus the simulator runs "
                                        "tables learned for other sensing ranges, with a warning)")
    if args.processes and args.bus == "virtual":
        raise UsageError("--processes: daemon processes need --bus socketcand or socketcan")
    try:
        parse_spec(args.telemetry)
    except ValueError as exc:
        raise UsageError(f"--telemetry: {exc}") from None
    from sim_bus.hil import HilError

    from .runtime.config import RobotConfigError

    out = out or args.out
    try:  # the deployment rules' switches reach every daemon's configuration, as on the direct runner
        result = run_hil(scenario, controller=args.controller, tables=args.tables, bus=args.bus,
                         processes=args.processes, time_mode=args.time_mode or "lockstep",
                         telemetry=args.telemetry, seed=args.seed, log_dir=out,
                         greedy=not getattr(args, "roulette", False), config_overrides=rules or None)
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


def cmd_demo(args: argparse.Namespace) -> int:
    """SPEC 6: Fig. 16 end to end through the real stack, every output in --out."""
    scenario = _load_scenario("fig16")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    args.telemetry = f"save:{out / (scenario.name + '.rrd')}" if not args.no_rerun else "off"
    return _run_hil(args, scenario, out=str(out))


def cmd_train(args: argparse.Namespace) -> int:
    from .tables.format import TableMeta, save_tables
    from .tables.learn import DEFAULT_STEPS, TrainConfig, no_progress, tqdm_progress, train

    steps = tuple(args.steps_per_layer) if args.steps_per_layer else DEFAULT_STEPS
    if len(steps) == 1:
        steps = steps * 4
    if len(steps) != 4 or any(s <= 0 for s in steps):
        raise UsageError("--steps-per-layer: give one positive number, or four (one per layer)")
    if args.worlds <= 0:
        raise UsageError("--worlds must be positive")
    if args.window < 1 or args.candidates < 1 or args.validation_episodes < 1 or args.checkpoints < 0 \
            or args.stall_cycles < 0 or args.restarts < 1:
        raise UsageError("--window, --candidates, --validation-episodes and --restarts must be >= 1, "
                         "--checkpoints and --stall-cycles >= 0")
    for name in ("baseline_rate", "epsilon", "polish", "average"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise UsageError(f"--{name.replace('_', '-')} must be in [0, 1]")
    physical = _physical_overrides(args.param)
    cfg = TrainConfig(steps_per_layer=steps, seed=args.seed, n_worlds=args.worlds, physical=physical,
                      baseline_rate=args.baseline_rate, window=args.window,
                      robot_credit=args.robot_credit, epsilon=args.epsilon, min_visits=args.min_visits,
                      polish=args.polish, checkpoints=args.checkpoints, candidates=args.candidates,
                      average=args.average, validation_episodes=args.validation_episodes,
                      stall_cycles=args.stall_cycles, shield=args.shield, restarts=args.restarts,
                      sidestep=not args.no_sidestep, wall_follow=not args.no_wall_follow,
                      compiled=not args.numpy)
    tables, stats = train(cfg, progress=no_progress if args.quiet else tqdm_progress)
    meta = TableMeta(physical=cfg.physical.to_dict(), learning=cfg.learning.to_dict(), seed=cfg.seed,
                     steps_per_layer=list(steps), trainer={"layers": [s.as_dict() for s in stats],
                                                          "n_worlds": cfg.n_worlds,
                                                          "config": cfg.options()})
    out = save_tables(args.out, tables, meta)
    for st in stats:
        print(json.dumps(st.as_dict()))
    print(f"wrote {out} ({out.stat().st_size:,} bytes)")
    return 0


def _physical_overrides(pairs: list[str]):
    """PhysicalParams with ``KEY=VALUE`` overrides (``locirl train --param``), as a scenario's
    ``[params]`` would give them."""
    from .params import PhysicalParams, parse_overrides

    try:
        return PhysicalParams().with_overrides(parse_overrides(pairs))
    except ValueError as exc:
        raise UsageError(f"--param: {exc}") from None


def _rule_switches(args: argparse.Namespace) -> dict:
    """The deployment rules' switches given on the command line (``sim``, ``eval``, ``demo``),
    by the names both the controller factory and the robot config use; absent ones keep
    their defaults."""
    rules: dict = {}
    if getattr(args, "unstick_after", None) is not None:
        rules["unstick_after"] = args.unstick_after
    for rule in ("shield", "ranging", "sidestep", "wall_follow"):
        if getattr(args, f"no_{rule}", False):
            rules[rule] = False
    return rules


def cmd_tables_info(args: argparse.Namespace) -> int:
    from .tables.format import TableFileError, table_info

    try:
        info = table_info(args.path)
    except TableFileError as exc:
        raise UsageError(str(exc)) from None
    print(format_table1(info))
    return 0


def format_table1(info: dict) -> str:
    """The paper's Table 1 computed from the encoding, with a table file's metadata."""
    from . import encoding as enc

    rows = []
    total_sit = 0
    for name, ctrls, per in enc.layer_sizes():
        sit = ctrls * per
        total_sit += sit
        rows.append(f"{name:<15} {ctrls:>11} {per:>16,} {sit:>12,} {sit * enc.N_BEHAVIOURS:>12,} {sit * enc.N_BEHAVIOURS:>12,}")
    flat = enc.flat_situations()
    h = info["header"]
    lines = [f"{'layer':<15} {'controllers':>11} {'situations/ctrl':>16} {'situations':>12} {'scores':>12} {'bytes':>12}",
             *rows,
             f"{'total':<15} {'':>11} {'':>16} {total_sit:>12,} {total_sit * 32:>12,} {total_sit * 32:>12,}",
             f"{'flat (1 table)':<15} {1:>11} {flat:>16.3e} {flat:>12.3e} {flat * 32:>12.3e} {flat * 32:>12.3e}",
             f"layered / flat: {total_sit * 32 / (flat * 32):.2e} of the memory",
             "",
             f"format version {h.get('format_version')}, created {h.get('created')}, seed {h.get('seed')}, "
             f"steps per layer {h.get('steps_per_layer')}",
             f"visited situations: {info['visited']:,} of {total_sit:,}; deployed in memory: {info['bytes_in_memory']:,} bytes "
             f"(a byte per score, a bit per situation)",
             f"sha256 {h.get('sha256')}"]
    return "\n".join(lines)


def cmd_eval(args: argparse.Namespace) -> int:
    from sim_bus.evaluate import evaluate, format_table
    from sim_bus.families import families

    factory, name = _controller_factory(args.controller, args.tables, greedy=not args.roulette, seed=args.seed,
                                        **_rule_switches(args))
    fams = families(random_count=args.random, circles=tuple(args.circles), random_seed0=args.random_seed0)
    results = evaluate(factory, name, fams, seed=args.seed)
    print(format_table(results, name))
    if args.verbose:
        for fr in results:
            for r in fr.runs:
                print(json.dumps(r))
    if args.json:
        print(json.dumps([fr.row for fr in results]))
    return 0


def cmd_fig10(args: argparse.Namespace) -> int:
    from .tables.fig10 import format_top3, learn_fig10, write_fig10

    if args.steps <= 0:
        raise UsageError("--steps must be positive")
    res = learn_fig10(steps=args.steps, seed=args.seed)
    for p in write_fig10(res, Path(args.out)):
        print(f"wrote {p}", file=sys.stderr)
    print(f"top three after {args.steps} steps: {format_top3(res)}; on top from step {res.stable_from}; "
          f"collisions during learning: {res.collisions}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from .runtime import RobotConfigError, run_daemon

    try:
        return run_daemon(args.config)
    except RobotConfigError as exc:
        raise UsageError(str(exc)) from None


def _add_deployment_rules(parser: argparse.ArgumentParser) -> None:
    """The switches of the layered controller's deployment rules (``sim`` and ``eval``)."""
    parser.add_argument("--unstick-after", type=int, default=None, metavar="N",
                        help="cycles a robot stands short of its goal before it draws among its best "
                             "moves (0: never)")
    parser.add_argument("--no-shield", action="store_true",
                        help="no shield between the tables and the wheels (locirl_hw.controllers.shield)")
    parser.add_argument("--no-sidestep", action="store_true",
                        help="the shield does not turn a move away from a parallel robot right beside it")
    parser.add_argument("--no-ranging", action="store_true",
                        help="the shield and the restarts judge standing robots by sectors only, without "
                             "ranging (locirl_hw.controllers.ranging)")
    parser.add_argument("--no-wall-follow", action="store_true",
                        help="a stalled robot whose way to the goal reflects does not follow the obstacle "
                             "(locirl_hw.controllers.wall_follow)")


def build_parser() -> argparse.ArgumentParser:
    from .tables.learn import TrainConfig

    train_defaults = TrainConfig()
    p = argparse.ArgumentParser(prog="locirl", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="run one scenario (a file, or a shipped name such as fig16)")
    s.add_argument("scenario", help="SCENARIO.toml or a shipped scenario name")
    s.add_argument("--controller", choices=("layered", "rules"), default="layered")
    s.add_argument("--tables", help="table file for --controller layered (default: tables/default.lcrt)")
    s.add_argument("--roulette", action="store_true",
                   help="select behaviours by roulette (the learning rule) instead of greedily")
    _add_deployment_rules(s)
    s.add_argument("--json", action="store_true", help="print the summary object as the last line")
    s.add_argument("--out", help="write summary.json and the trajectory PNG to this directory")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--strict", action="store_true", help="exit 1 when the run is not a success")
    s.add_argument("--bus", choices=("virtual", "socketcand", "socketcan"),
                   help="run through the real stack: emulated devices and one daemon per robot on "
                        "this kind of CAN bus (default: the direct runner, no bus)")
    s.add_argument("--processes", action="store_true",
                   help="one 'locirl run' process per robot (needs --bus socketcand or socketcan)")
    s.add_argument("--time-mode", choices=("lockstep", "realtime"),
                   help="with --bus: lock-step SYNC (default, deterministic) or wall-clock real time")
    s.add_argument("--telemetry", default="off", metavar="SPEC",
                   help="with --bus: off | save:PATH | connect:URL | spawn (Rerun)")
    s.set_defaults(func=cmd_sim)

    d = sub.add_parser("demo", help="paper Fig. 16 end to end through the real stack (SPEC 6)")
    d.add_argument("--out", default="locirl-demo", help="output directory (default ./locirl-demo/)")
    d.add_argument("--controller", choices=("layered", "rules"), default="layered")
    d.add_argument("--tables", help="table file (default: tables/default.lcrt)")
    d.add_argument("--bus", choices=("virtual", "socketcand", "socketcan"), default="virtual")
    d.add_argument("--processes", action="store_true", help="one 'locirl run' process per robot")
    d.add_argument("--time-mode", choices=("lockstep", "realtime"), default="lockstep")
    d.add_argument("--no-rerun", action="store_true", help="skip the Rerun recording")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--json", action="store_true", help="print the summary object as the last line")
    d.add_argument("--strict", action="store_true", help="exit 1 when the run is not a success")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("train", help="build score tables with the four-layer curriculum")
    t.add_argument("--out", default=str(_default_tables()), help="table file to write")
    t.add_argument("--steps-per-layer", type=int, nargs="+", metavar="N",
                   help="learning steps per layer: one number for all, or four (paper: 1000)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--worlds", type=int, default=512, help="worlds simulated side by side")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a physical parameter to learn for, as a scenario's [params] gives it "
                        "(e.g. comm_range=1.5; repeatable); the table file records them")
    t.add_argument("--baseline-rate", type=float, default=train_defaults.baseline_rate,
                   help="reinforcement comparison: rate of the per-situation running mean of E (0: the paper's rule)")
    t.add_argument("--window", type=int, default=train_defaults.window,
                   help="evaluation interval in cycles: E over this many cycles, a collision within it "
                        "disables the behaviour (1: one cycle, the SPEC's literal reading)")
    t.add_argument("--epsilon", type=float, default=train_defaults.epsilon,
                   help="probability of trying a random behaviour while learning (0: pure roulette)")
    t.add_argument("--polish", type=float, default=train_defaults.polish,
                   help="last fraction of each layer's steps selected greedily (0: roulette throughout)")
    t.add_argument("--checkpoints", type=int, default=train_defaults.checkpoints,
                   help="validation checkpoints per layer, the best is kept (0: keep the last scores)")
    t.add_argument("--candidates", type=int, default=train_defaults.candidates,
                   help="independent runs of each layer 2-4, the best on held-out episodes is kept")
    t.add_argument("--validation-episodes", type=int, default=train_defaults.validation_episodes,
                   help="held-out curriculum episodes that judge candidates and checkpoints")
    t.add_argument("--average", type=float, default=train_defaults.average,
                   help="last fraction of each layer's steps over which selecting ratios are averaged")
    t.add_argument("--min-visits", type=int, default=train_defaults.min_visits,
                   help="updates before a situation is trusted by the deployed controller")
    t.add_argument("--stall-cycles", type=int, default=train_defaults.stall_cycles,
                   help="standing this many cycles short of the goal disables the behaviours like a "
                        "collision (0: off)")
    t.add_argument("--restarts", type=int, default=train_defaults.restarts,
                   help="whole runs (seeds S, S+1000, ...); the best on held-out scattered crowds is kept")
    t.add_argument("--no-sidestep", action="store_true",
                   help="the shield of --shield training and of every validation without its sidestep "
                        "(the table file records it)")
    t.add_argument("--no-wall-follow", action="store_true",
                   help="every validation without wall following (the table file records it)")
    t.add_argument("--shield", action="store_true",
                   help="train behind the deployed shield: a move it forbids is executed as a stop")
    t.add_argument("--robot-credit", choices=("own", "total"), default=train_defaults.robot_credit,
                   help="dd_r from the robot's own move only, or the whole change (SPEC 3 literally)")
    t.add_argument("--numpy", action="store_true",
                   help="numpy only, without the compiled kernels (the same tables bit for bit, ~3x slower)")
    t.set_defaults(func=cmd_train)

    tb = sub.add_parser("tables", help="inspect table files")
    tsub = tb.add_subparsers(dest="tables_command", required=True)
    ti = tsub.add_parser("info", help="Table 1 figures and metadata of a table file")
    ti.add_argument("path", nargs="?", default=str(_default_tables()))
    ti.set_defaults(func=cmd_tables_info)

    e = sub.add_parser("eval", help="evaluate a controller on the paper scenarios and generated families")
    e.add_argument("--controller", choices=("layered", "rules"), default="layered")
    e.add_argument("--tables")
    e.add_argument("--random", type=int, default=20, help="random 6-robot instances")
    e.add_argument("--random-seed0", type=int, default=0, help="first seed of the random instances")
    e.add_argument("--circles", type=int, nargs="*", default=[4, 8, 16], help="circle swap sizes")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--roulette", action="store_true", help="roulette selection instead of greedy")
    _add_deployment_rules(e)
    e.add_argument("--json", action="store_true")
    e.add_argument("--verbose", action="store_true", help="print every run's summary")
    e.set_defaults(func=cmd_eval)

    f = sub.add_parser("fig10", help="the paper's Fig. 10 learning experiment (one table, head-on)")
    f.add_argument("--steps", type=int, default=1000)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--out", default="locirl-fig10")
    f.set_defaults(func=cmd_fig10)

    r = sub.add_parser("run", help="the on-robot daemon (runtime) of one robot, until SIGTERM/SIGINT")
    r.add_argument("--config", required=True, help="the robot's TOML config (deploy/robot.sample.toml)")
    r.set_defaults(func=cmd_run)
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
