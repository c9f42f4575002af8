"""``locirl train``: build score tables with the four-layer curriculum."""

from __future__ import annotations

import argparse
import json
from typing import Any

from .common import UsageError, learning_overrides, needs, physical_overrides


def add_parser(sub: Any) -> None:
    from ..learning.config import TrainConfig

    d = TrainConfig()
    t = sub.add_parser("train", help="build score tables with the four-layer curriculum")
    t.add_argument(
        "--out",
        default="tables/default.lcrt",
        help="table file to write (default: tables/default.lcrt, the shipped tables' source in a checkout)",
    )
    t.add_argument(
        "--steps-per-layer",
        type=int,
        nargs="+",
        metavar="N",
        help="learning steps per layer: one number for all, or four (paper: 1000)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--worlds", type=int, default=512, help="worlds simulated side by side")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a physical parameter to learn for, as a scenario's [params] gives it "
        "(e.g. comm_range=1.5; repeatable); the table file records them",
    )
    t.add_argument(
        "--learning",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a weight of the learning signal E = alpha*dd_w + beta*dd_r - gamma*dd_g "
        "(alpha, beta or gamma, a finite number >= 0; e.g. beta=25; repeatable; "
        "default the paper's 50, 50, 100); the table file records them",
    )
    t.add_argument(
        "--baseline-rate",
        type=float,
        default=d.baseline_rate,
        help="reinforcement comparison: rate of the per-situation running mean of E (0: the paper's rule)",
    )
    t.add_argument(
        "--window",
        type=int,
        default=d.window,
        help="evaluation interval in cycles: E over this many cycles, a collision within it "
        "disables the behaviour (1: one cycle, the literal reading)",
    )
    t.add_argument(
        "--epsilon",
        type=float,
        default=d.epsilon,
        help="probability of trying a random behaviour while learning (0: pure roulette)",
    )
    t.add_argument(
        "--polish",
        type=float,
        default=d.polish,
        help="last fraction of each layer's steps selected greedily (0: roulette throughout)",
    )
    t.add_argument(
        "--checkpoints",
        type=int,
        default=d.checkpoints,
        help="validation checkpoints per layer, the best is kept (0: keep the last scores)",
    )
    t.add_argument(
        "--candidates",
        type=int,
        default=d.candidates,
        help="independent runs of each layer 2-4, the best on held-out episodes is kept",
    )
    t.add_argument(
        "--validation-episodes",
        type=int,
        default=d.validation_episodes,
        help="held-out curriculum episodes that judge candidates and checkpoints",
    )
    t.add_argument(
        "--average",
        type=float,
        default=d.average,
        help="last fraction of each layer's steps over which selecting ratios are averaged",
    )
    t.add_argument(
        "--min-visits",
        type=int,
        default=d.min_visits,
        help="updates before a situation is trusted by the deployed controller",
    )
    t.add_argument(
        "--stall-cycles",
        type=int,
        default=d.stall_cycles,
        help="standing this many cycles short of the goal disables the behaviours like a collision (0: off)",
    )
    t.add_argument(
        "--restarts",
        type=int,
        default=d.restarts,
        help="whole runs (seeds S, S+1000, ...); the best on held-out scattered crowds is kept",
    )
    t.add_argument(
        "--no-sidestep",
        action="store_true",
        help="the shield of --shield training and of every validation without its sidestep (the table file records it)",
    )
    t.add_argument(
        "--common-heading",
        action="store_true",
        help="the shield of --shield-ranging training and every validation judge moving robots by "
        "their tracks, as in a fleet of one body orientation (the table file records it)",
    )
    t.add_argument(
        "--no-wall-follow",
        action="store_true",
        help="every validation without wall following (the table file records it)",
    )
    t.add_argument(
        "--shield",
        action="store_true",
        help="train behind the deployed shield: a move it forbids is executed as a stop",
    )
    t.add_argument(
        "--override-penalty",
        type=float,
        default=d.override_penalty,
        help="with --shield: a choice the shield replaced loses this much score (0: none)",
    )
    t.add_argument(
        "--shield-critic",
        action="store_true",
        help="with --shield: the shield only judges (for --override-penalty); the tables' own choice is executed",
    )
    t.add_argument(
        "--shield-ranging",
        action="store_true",
        help="with --shield: the training shield ranges standing robots as deployed (else by sectors alone)",
    )
    t.add_argument(
        "--clearance",
        type=float,
        default=d.clearance,
        help="m, body to body: nearer to another robot costs E --clearance-penalty x (1 - gap/clearance) (0: off)",
    )
    t.add_argument("--clearance-penalty", type=float, default=d.clearance_penalty, help="see --clearance")
    t.add_argument(
        "--stop-cost", type=float, default=d.stop_cost, help="E of a stop made short of the goal loses this (0: off)"
    )
    t.add_argument(
        "--robot-range",
        type=float,
        default=d.robot_range,
        metavar="M",
        help="d_r counts a robot only within this centre distance (m), as d_w counts an obstacle "
        "within obstacle_range (0: comm_range, the paper's)",
    )
    t.add_argument(
        "--arrived-range",
        type=float,
        default=d.arrived_range,
        metavar="M",
        help="the same for a robot that has arrived, standing at its goal (0: as --robot-range)",
    )
    t.add_argument(
        "--parked",
        type=float,
        default=d.parked,
        metavar="SHARE",
        help="share of layer 3-4 episodes in which some robots stand at their goals, "
        "already arrived, in the others' way (0: the curriculum as shipped)",
    )
    t.add_argument(
        "--layout",
        choices=("table1", "standing-range"),
        default=d.layout,
        help="table1: the paper's Table 1; standing-range: the same sizes, a standing robot's "
        "object code carries its coarse range from the ranging, and whether the way to the goal "
        "passes it, instead of its relative direction",
    )
    t.add_argument(
        "--goal-hysteresis",
        type=float,
        default=d.goal_hysteresis,
        metavar="DEG",
        help="degrees beyond a sector boundary the goal's bearing must go before layer 1's goal "
        "sector changes (in training and in the tables written, which every controller then "
        "applies; 0: none, the paper's sectors)",
    )
    t.add_argument(
        "--validate-alone",
        action="store_true",
        help="checkpoints, candidates and restarts are judged on the tables alone (else behind the rules)",
    )
    t.add_argument(
        "--robot-credit",
        choices=("own", "total"),
        default=d.robot_credit,
        help="dd_r from the robot's own move only, or the whole change (the literal reading)",
    )
    t.add_argument(
        "--numpy",
        action="store_true",
        help="numpy only, without the compiled kernels (the same tables bit for bit, ~3x slower)",
    )
    t.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    needs("train", "train")
    from ..learning.config import DEFAULT_STEPS, TrainConfig
    from ..learning.train import no_progress, tqdm_progress, train
    from ..tables.format import TableMeta, save_tables

    steps = tuple(args.steps_per_layer) if args.steps_per_layer else DEFAULT_STEPS
    if len(steps) == 1:
        steps = steps * 4
    if len(steps) != 4 or any(s <= 0 for s in steps):
        raise UsageError("--steps-per-layer: give one positive number, or four (one per layer)")
    if args.worlds <= 0:
        raise UsageError("--worlds must be positive")
    if (
        args.window < 1
        or args.candidates < 1
        or args.validation_episodes < 1
        or args.checkpoints < 0
        or args.stall_cycles < 0
        or args.restarts < 1
    ):
        raise UsageError(
            "--window, --candidates, --validation-episodes and --restarts must be >= 1, "
            "--checkpoints and --stall-cycles >= 0"
        )
    for name in ("override_penalty", "clearance", "clearance_penalty", "stop_cost", "robot_range", "arrived_range"):
        value = getattr(args, name)
        if not 0.0 <= value < float("inf"):
            raise UsageError(f"--{name.replace('_', '-')} must be a finite number >= 0, got {value}")
    if (args.override_penalty > 0 or args.shield_critic or args.shield_ranging) and not args.shield:
        raise UsageError(
            "--override-penalty, --shield-critic and --shield-ranging train behind the shield: add --shield"
        )
    for name in ("baseline_rate", "epsilon", "polish", "average", "parked"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise UsageError(f"--{name.replace('_', '-')} must be in [0, 1]")
    if not 0.0 <= args.goal_hysteresis < 22.5:
        raise UsageError(f"--goal-hysteresis must be in [0, 22.5) degrees (half a sector), got {args.goal_hysteresis}")
    physical = physical_overrides(args.param)
    learning = learning_overrides(args.learning)
    cfg = TrainConfig(
        steps_per_layer=steps,
        seed=args.seed,
        n_worlds=args.worlds,
        physical=physical,
        learning=learning,
        baseline_rate=args.baseline_rate,
        window=args.window,
        robot_credit=args.robot_credit,
        epsilon=args.epsilon,
        min_visits=args.min_visits,
        polish=args.polish,
        checkpoints=args.checkpoints,
        candidates=args.candidates,
        average=args.average,
        validation_episodes=args.validation_episodes,
        stall_cycles=args.stall_cycles,
        shield=args.shield,
        override_penalty=args.override_penalty,
        shield_critic=args.shield_critic,
        shield_ranging=args.shield_ranging,
        clearance=args.clearance,
        clearance_penalty=args.clearance_penalty,
        stop_cost=args.stop_cost,
        robot_range=args.robot_range,
        arrived_range=args.arrived_range,
        parked=args.parked,
        layout=args.layout,
        goal_hysteresis=args.goal_hysteresis,
        validate_alone=args.validate_alone,
        restarts=args.restarts,
        sidestep=not args.no_sidestep,
        wall_follow=not args.no_wall_follow,
        common_heading=args.common_heading,
        compiled=not args.numpy,
    )
    tables, stats = train(cfg, progress=no_progress if args.quiet else tqdm_progress)
    meta = TableMeta(
        physical=cfg.physical.to_dict(),
        learning=cfg.learning.to_dict(),
        seed=cfg.seed,
        steps_per_layer=list(steps),
        trainer={"layers": [s.as_dict() for s in stats], "n_worlds": cfg.n_worlds, "config": cfg.options()},
    )
    out = save_tables(args.out, tables, meta)
    for st in stats:
        print(json.dumps(st.as_dict()))
    print(f"wrote {out} ({out.stat().st_size:,} bytes)")
    return 0
