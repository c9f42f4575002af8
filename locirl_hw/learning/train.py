"""The curriculum trainer (the paper's sections 3 and 4): the four layers in order, lower layers frozen.

Every robot of a batch of worlds (:class:`sim_bus.world.World`) runs the shared
tables.  The layer being trained selects by roulette (``P(b) = S_b / sum S``), the
frozen layers below greedily, the layers above pass their inputs through.  The
rows of the trained layer that a robot looked up get ``S_b += E`` for the
executed behaviour ``b``, with ``E = alpha*dd_w + beta*dd_r - gamma*dd_g``
(alpha = beta = 50, gamma = 100 per metre); a collision sets ``S_b = 0``; scores
never go below 0.  That is the paper's rule; on top of it, each a
:class:`TrainConfig` field whose neutral value gives the paper's rule back:

* ``window`` (5): the distances' change is measured over 5 cycles (the paper's
  Delta t, which docs/paper.md reads as one cycle), and a collision within those 5 cycles disables
  the behaviour: with 6 cm per cycle the last cycle before a contact rarely decides it;
* ``robot_credit`` ("own"): dd_r counts only what the robot's own move changed (the
  others' move is measured against the robot standing still); otherwise an
  approaching robot makes every behaviour look bad and all scores decay to 0;
* ``baseline_rate`` (0.05): reinforcement comparison, ``S_b += E - mean E`` of the
  situation (running mean), so that what cannot be helped cancels out;
* ``epsilon`` (0.05): sometimes a uniformly random behaviour, since roulette never
  draws a disabled (zero) behaviour again and it could never earn its score back;
* ``average`` (0.5): the layer's deployed scores are its selecting ratios averaged
  over the second half of its steps (x 1000), not the last snapshot, which depends on
  whichever behaviour happened to collide last (Polyak averaging);
* optional, off by default (tried, not better in our measurements, docs/learning.md):
  ``candidates`` (several runs per layer, the best on held-out episodes of the layer's
  curriculum kept), ``polish`` (a greedy last phase), ``checkpoints`` (keep the best
  validated snapshot within a run), ``stall_cycles`` (standing too long disables like a
  collision), ``shield`` (train behind the deployed shield; ``shield_ranging``: the
  shield with the deployed ranging of standing robots, else by sectors alone);
* optional, off by default (added to make the tables avoid on their own, without the
  deployment rules): ``override_penalty`` (with ``shield``: a choice the shield replaced
  loses score; with ``shield_critic`` the shield only judges and the tables' choice is
  made), ``clearance`` / ``clearance_penalty`` (E loses score for coming nearer than
  a clearance to another robot), ``stop_cost`` (a stop short of the goal costs E),
  ``parked`` (some episodes of layers 3-4 start with robots already arrived, standing in
  the others' way);
* ``restarts``: whole runs with other seeds, the best on held-out scattered crowds kept
  (the seed matters more than any option above).

A *learning step* is one robot-cycle in which the trained layer decided (at
least one of its rows was looked up).  The trainer imports the simulator; the
runtime never imports the trainer.
"""

from __future__ import annotations

import dataclasses
import functools
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sim_bus.rollout import decision_inputs, goal_polar, greedy_rollout, ranged_inputs

from .. import encoding as enc
from ..controllers.ranging import RangingState
from ..controllers.shield import held_receptions
from ..observation import HeldGoal, Reception
from ..params import PhysicalParams
from ..pipeline.config import DeploymentRules
from ..tables import policy_kernels
from ..tables.policy import BatchPolicy, explore_draws
from ..tables.scores import FINAL_OFFSET, GROUP_OFFSET, LAYERS, SINGLE_OFFSET, ScoreTables
from .config import TrainConfig
from .curriculum import CURRICULA, LayerCurriculum, sample_episode, write_episode, write_episodes
from .kernels import accumulate_ratios, after_step, apply_updates, cycle_inputs_from, evaluate_and_record


@dataclass
class LayerStats:
    layer: int
    steps: int = 0
    robot_cycles: int = 0
    collisions: int = 0
    episodes: int = 0
    reached: int = 0
    seconds: float = 0.0
    validation: list = field(default_factory=list)
    kept_step: int | None = None
    kept_candidate: int | None = None

    def as_dict(self) -> dict:
        return {
            "layer": self.layer + 1,
            "steps": self.steps,
            "robot_cycles": self.robot_cycles,
            "collisions": self.collisions,
            "episodes": self.episodes,
            "reached": self.reached,
            "seconds": round(self.seconds, 2),
            "kept_step": self.kept_step,
            "kept_candidate": self.kept_candidate,
            "validation": self.validation,
            "collisions_per_1000_cycles": round(1000 * self.collisions / max(self.robot_cycles, 1), 3),
        }


@functools.cache
def _kernels_match_numpy() -> bool:
    """The compiled kernels' arithmetic is this machine's numpy's (checked once per process)."""
    from sim_bus.world_kernels import matches_numpy

    ok = matches_numpy()
    if not ok:
        warnings.warn(
            "the compiled kernels do not compute as this CPU's numpy does (no FMA loops?): the "
            "decisions and updates run in numpy; the world model's last bits, and so the tables, may "
            "differ from those of a CPU with them",
            RuntimeWarning,
            stacklevel=2,
        )
    return ok


def compiled_here(cfg: TrainConfig) -> bool:
    """``cfg.compiled``, unless the kernels would not reproduce the numpy trainer on this machine."""
    return cfg.compiled and _kernels_match_numpy()


class Progress(Protocol):
    """What the trainer tells its progress display (a tqdm bar has these)."""

    def update(self, n: int) -> object: ...

    def set_postfix_str(self, s: str) -> object: ...

    def close(self) -> object: ...


ProgressFactory = Callable[[int, str], Progress]


def robot_distance_sum(
    p_self: np.ndarray, p_other: np.ndarray, active: np.ndarray, comm_range: float | np.ndarray
) -> np.ndarray:
    """(W, R): sum over the other active robots j of min(|p_self_i - p_other_j|, comm_range);
    ``comm_range`` may be (W, R), a cap per robot j (:func:`distance_caps`)."""
    d = np.linalg.norm(p_self[:, :, None, :] - p_other[:, None, :, :], axis=-1)
    cap = comm_range if np.isscalar(comm_range) else np.asarray(comm_range)[:, None, :]
    np.minimum(d, cap, out=d)
    mask = active[:, None, :] & active[:, :, None]
    mask &= ~np.eye(active.shape[1], dtype=bool)[None]
    return np.where(mask, d, 0.0).sum(axis=2)


def distance_caps(reached: np.ndarray, comm_range: float, robot_range: float, arrived_range: float) -> np.ndarray:
    """(W, R): up to which centre distance d_r counts each robot (:attr:`TrainConfig.robot_range`,
    :attr:`TrainConfig.arrived_range`; 0: the one before, ``comm_range`` first), never beyond
    ``comm_range``."""
    moving = min(robot_range, comm_range) if robot_range > 0 else comm_range
    arrived = min(arrived_range, comm_range) if arrived_range > 0 else moving
    return np.where(reached, arrived, moving)


def robot_gaps(pos: np.ndarray, active: np.ndarray, radius: float) -> np.ndarray:
    """(W, R): each active robot's least body-to-body gap to another active robot (inf if none)."""
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1) - 2 * radius
    mask = active[:, None, :] & active[:, :, None]
    mask &= ~np.eye(active.shape[1], dtype=bool)[None]
    return np.where(mask, d, np.inf).min(axis=2, initial=np.inf)


def penalise_overrides(
    scores: np.ndarray, rows: np.ndarray, chosen: np.ndarray, executed: np.ndarray, penalty: float
) -> None:
    """Where the rules replaced the tables' choice (``chosen`` != ``executed``, (N,)), the choice
    loses ``penalty`` in every row of ``rows`` (N, k; -1: not looked up) that led to it, at least 0."""
    over = (chosen != executed)[:, None] & (rows >= 0)
    n_i, k_i = np.nonzero(over)
    if n_i.size:
        rr, bb = rows[n_i, k_i], chosen[n_i]
        np.subtract.at(scores, (rr, bb), np.float32(penalty))
        np.maximum.at(scores, (rr, bb), 0.0)


def explore_sizes(layer: int, counts: np.ndarray) -> list[int]:
    """:func:`locirl_hw.tables.policy_kernels.explore_counts` of the explored ``layer`` from the
    ``counts`` of :func:`locirl_hw.learning.kernels.cycle_inputs_from`."""
    if layer == 0:
        return [int(counts[0])]
    if layer == 2:
        return [int(c) for c in counts[2:5] if c]
    c = int(counts[1 if layer == 1 else 5])
    return [c] if c else []


_NO_ATAN = np.empty((0, 0))
_NO_POS = np.empty((0, 0, 2))


class _FastCycle:
    """The compiled trainer's cycle from sensing to the recorded slot, for the default options
    (no deployment rules, no clearance penalty, no stop cost): the policy's compiled pass with its
    draws in the same order, and the evaluation and recording in one kernel, into arrays allocated
    once.  The same results as the general loop of :func:`train_layer` (tested)."""

    def __init__(self, n_worlds: int, n_robots: int) -> None:
        from sim_bus.world_kernels import atan2_matches_numpy

        #: the kernel takes the deciding robots' goal bearings (else numpy's, of every robot)
        self.own_atan = atan2_matches_numpy()
        n = n_worlds * n_robots
        self.wi = np.empty(n, np.int64)
        self.ri = np.empty(n, np.int64)
        self.goal_sector = np.empty(n, np.int64)
        self.own = np.empty(n, np.int64)
        self.objs = np.empty((n, enc.N_DIRECTIONS), np.int64)
        self.counts = np.zeros(6, np.int64)
        self.behaviour = np.empty(n, np.int64)
        self.b_goal = np.empty(n, np.int64)
        self.goal_rows = np.empty(n, np.int64)
        self.single_rows = np.empty((n, enc.N_DIRECTIONS), np.int64)
        self.single_b = np.empty((n, enc.N_DIRECTIONS), np.int64)
        self.group_rows = np.empty((n, 3), np.int64)
        self.group_b = np.empty((n, 3), np.int64)
        self.final_rows = np.empty(n, np.int64)

    def decide(self, world, sensing, policy: BatchPolicy, layer: int, rng: np.random.Generator) -> int:
        """Decision inputs and the pass through the layers of the deciding robots; returns how many."""
        own_atan = self.own_atan
        n = cycle_inputs_from(
            world.active,
            world.reached,
            sensing.kind,
            sensing.code,
            sensing.speed,
            world.motion_dir,
            world.speed,
            _NO_ATAN if own_atan else world.goal_atan(),
            world.pos if own_atan else _NO_POS,
            world.goal if own_atan else _NO_POS,
            world.heading,
            self.wi,
            self.ri,
            self.goal_sector,
            self.own,
            self.objs,
            self.counts,
        )
        sizes = explore_sizes(layer, self.counts)
        u, wild_u, wild_b, starts = explore_draws(rng, sizes, policy.explore_greedy, float(policy.epsilon))
        policy_kernels.compose(
            self.goal_sector[:n],
            self.own[:n],
            self.objs[:n],
            policy.scores,
            policy.visited,
            policy.choice,
            policy.usable_layers,
            layer,
            policy.explore_greedy,
            float(policy.epsilon),
            u,
            wild_u,
            wild_b,
            starts,
            self.behaviour[:n],
            self.b_goal[:n],
            self.goal_rows[:n],
            self.single_rows[:n],
            self.single_b[:n],
            self.group_rows[:n],
            self.group_b[:n],
            self.final_rows[:n],
            SINGLE_OFFSET,
            GROUP_OFFSET,
            FINAL_OFFSET,
        )
        return n

    def rows(self, layer: int, n: int) -> np.ndarray:
        """(n, k) rows of ``layer`` looked up this cycle (``Forward.rows_of_layer``)."""
        return (self.goal_rows[:n, None], self.single_rows[:n], self.group_rows[:n], self.final_rows[:n, None])[layer]


class ThreadChooser:
    """numba's thread count for the trainer's loop, chosen by measuring it.

    The compiled kernels spread their worlds over numba's threads, and each launch waits for every
    thread; on a machine whose cores other processes keep busy a second thread is often not
    running when a launch needs it, and one thread does the cycle sooner.  So every ``period``
    cycles each count (all threads, one) runs ``trial`` cycles, and the count with the shorter time
    per robot-cycle is kept until the next trial.  The results do not depend on the count (the
    kernels take one world per iteration), only the speed does.
    """

    def __init__(self, period: int = 400, trial: int = 12) -> None:
        import numba

        self._numba = numba
        self.initial = numba.get_num_threads()
        self.options = [self.initial, 1] if self.initial > 1 else [self.initial]
        self.period, self.trial = period, trial
        self.tick = 0
        self.chosen = self.initial
        self._spent = [0.0] * len(self.options)
        self._work = [0] * len(self.options)
        self._t = 0.0

    def _phase(self) -> int | None:
        """The option on trial in this cycle (None: the chosen count runs)."""
        k = self.tick % self.period
        return k // self.trial if k < self.trial * len(self.options) else None

    def start(self) -> None:
        """Before a cycle: set the count it runs with."""
        ph = self._phase()
        n = self.options[ph] if ph is not None else self.chosen
        if n != self._numba.get_num_threads():
            self._numba.set_num_threads(n)
        self._t = time.perf_counter()

    def stop(self, robot_cycles: int) -> None:
        """After a cycle of ``robot_cycles``: account for it; after the last trial cycle, choose."""
        ph = self._phase()
        if ph is not None:
            self._spent[ph] += time.perf_counter() - self._t
            self._work[ph] += max(robot_cycles, 1)
            if self.tick % self.period == self.trial * len(self.options) - 1:
                rate = [w / max(t, 1e-9) for t, w in zip(self._spent, self._work)]
                self.chosen = self.options[int(np.argmax(rate))]
                self._spent = [0.0] * len(self.options)
                self._work = [0] * len(self.options)
        self.tick += 1

    def restore(self) -> None:
        self._numba.set_num_threads(self.initial)


def no_progress(total: int, desc: str):
    """A progress factory that shows nothing."""

    class _Null:
        def update(self, n):
            pass

        def set_postfix_str(self, s):
            pass

        def close(self):
            pass

    return _Null()


def episode_world(
    episodes: list,
    cur: LayerCurriculum,
    phys: PhysicalParams,
    rng: np.random.Generator,
    seed: int = 0,
    compiled: bool = True,
):
    """A batch of worlds (:class:`sim_bus.world.World`, shaped by ``cur``) holding ``episodes``
    (from :func:`curriculum.sample_episode`), one per world, contacts reset (``compiled`` is
    kept for the callers' symmetry: the world model is the one world model either way)."""
    from sim_bus.world import World  # the trainer drives the simulator's world model

    n = len(episodes)
    world = World(phys, n, cur.n_robots, n_walls=cur.n_walls, n_obstacles=cur.n_obstacles, seed=seed)
    for w, ep in enumerate(episodes):
        write_episode(world, w, ep, rng, False)
    world.reset_contacts(np.ones(n, dtype=bool))
    return world


def validate(
    scores: np.ndarray,
    visited: np.ndarray,
    cur: LayerCurriculum,
    episodes: list,
    phys: PhysicalParams,
    seed: int = 0,
    rules: DeploymentRules | None = None,
    compiled: bool = True,
    layout: str = enc.TABLE1,
    goal_hysteresis: float = 0.0,
) -> dict:
    """Greedy run of layers 0..cur.layer on fixed episodes: reached and collision counts.

    As deployed: behind the deployment rules ``rules`` (default: all on), the objects encoded
    as ``layout`` says, the goal sectors held by ``goal_hysteresis``.

    The score is the share of episodes in which every robot arrived without any
    collision (what the evaluation calls success), with the share of robots that
    arrived and the collisions per robot as tie-breakers.
    """
    n = len(episodes)
    rng = np.random.default_rng(seed)
    world = episode_world(episodes, cur, phys, rng, seed, compiled)
    policy = BatchPolicy(
        scores,
        visited,
        usable_layers=cur.layer + 1,
        rules=rules or DeploymentRules(),
        compiled=compiled,
        layout=layout,
        goal_hysteresis=goal_hysteresis,
    )
    robots = int(world.active.sum())
    per_world, _ = greedy_rollout(world, policy, np.full(n, int(cur.episode_cycles * 1.5)), rng)
    collisions = int(per_world.sum())
    clean = per_world == 0
    reached = int((world.reached & world.active).sum())
    success = float(((world.reached | ~world.active).all(axis=1) & clean).mean())
    return {
        "reached": reached,
        "robots": robots,
        "collisions": collisions,
        "success": success,
        "score": success + 0.1 * reached / max(robots, 1) - 0.1 * collisions / max(robots, 1),
    }


def train_layer(
    tables: ScoreTables,
    cur: LayerCurriculum,
    steps: int,
    cfg: TrainConfig,
    rng: np.random.Generator,
    progress: ProgressFactory = no_progress,
    baseline: np.ndarray | None = None,
    visits: np.ndarray | None = None,
) -> LayerStats:
    """Train one layer in place on ``tables`` (float scores) until ``steps`` learning steps.

    ``baseline`` (per situation, float) is the running mean of E used for
    reinforcement comparison; it is training state only and not shipped.
    """
    from sim_bus.world import World  # the trainer drives the simulator's world model
    from sim_bus.world_kernels import robot_distance_sum as robot_distance_sum_compiled

    phys, lp = cfg.physical, cfg.learning
    compiled = compiled_here(cfg)
    # the default options take the compiled cycle (_FastCycle): rules, clearance and stop cost
    # take the general one; the kernel sums d_r as numpy does up to 128 robots
    fast = (
        compiled
        and not cfg.shield
        and not (cfg.clearance > 0 and cfg.clearance_penalty > 0)
        and not cfg.stop_cost > 0
        and cur.n_robots <= 128
        and cfg.n_worlds > 1
        and tables.scores.dtype == np.float32
        and cfg.layout == enc.TABLE1
        and not cfg.goal_hysteresis
        and not (cfg.robot_range > 0 or cfg.arrived_range > 0)
    )
    world = World(
        phys,
        cfg.n_worlds,
        cur.n_robots,
        n_walls=cur.n_walls,
        n_obstacles=cur.n_obstacles,
        seed=int(rng.integers(2**31)),
    )
    for w in range(cfg.n_worlds):
        write_episode(world, w, sample_episode(rng, cur, phys.robot_radius), rng, cur.layer == 0)
    world.reset_contacts(np.ones(cfg.n_worlds, dtype=bool))
    policy = BatchPolicy(
        tables.scores,
        tables.visited,
        usable_layers=cur.layer + 1,
        explore_layer=cur.layer,
        epsilon=cfg.epsilon,
        rules=cfg.training_rules(),
        compiled=compiled,
        layout=cfg.layout,
        goal_hysteresis=cfg.goal_hysteresis,
    )
    stats = LayerStats(cur.layer)
    bar = progress(steps, f"layer {cur.layer + 1}")
    t0 = time.perf_counter()
    cycles = np.zeros(cfg.n_worlds, dtype=np.int64)
    behaviour = np.zeros((cfg.n_worlds, cur.n_robots), dtype=np.int64)
    scores = tables.scores
    if baseline is None:
        baseline = np.zeros(scores.shape[0], dtype=np.float32)
    if visits is None:
        visits = np.zeros(scores.shape[0], dtype=np.int64)
    k_rows = (1, enc.N_DIRECTIONS, len(enc.SENSOR_GROUPS), 1)[cur.layer]
    window = max(1, cfg.window)
    # pending evaluations, one slot per cycle of the window: what each robot looked up and did,
    # and where it stood then; a slot is evaluated `window` cycles later
    shape = (window, cfg.n_worlds, cur.n_robots)
    p_rows = np.full(shape + (k_rows,), -1, dtype=np.int64)
    p_b = np.zeros(shape, dtype=np.int64)
    p_pos = np.zeros(shape + (2,), dtype=np.float64)
    p_dw = np.zeros(shape)
    p_dr = np.zeros(shape)
    p_dg = np.zeros(shape)
    tick = 0
    upd_acc = np.zeros(scores.shape[0]) if compiled else None  # apply_updates' scratch
    upd_count = np.zeros(scores.shape[0], dtype=np.int64) if compiled else None
    still = np.zeros((cfg.n_worlds, cur.n_robots), dtype=np.int64)  # cycles stood still short of the goal
    polish_from = int(steps * (1.0 - cfg.polish))
    _, first, n_rows = LAYERS[cur.layer]
    layer_rows = slice(first, first + n_rows)
    val_rng = np.random.default_rng(cfg.seed + 7919 * (cur.layer + 1))  # held out: never trained on
    val_eps = [sample_episode(val_rng, cur, phys.robot_radius) for _ in range(cfg.validation_episodes)]
    start_check = int(steps * (1.0 - cfg.average)) if cfg.average > 0 else steps // 4
    next_check = (
        start_check + steps // (2 * max(cfg.checkpoints, 1)) if cfg.checkpoints and cur.layer > 0 else steps + 1
    )
    check_every = max(1, (steps - start_check) // max(cfg.checkpoints, 1))
    best = None  # (score, scores of the layer's rows, visits of the layer's rows)

    def checkpoint() -> None:
        """Score the layer as it would be deployed now (the running average once averaging)."""
        nonlocal best
        vis = tables.visited.copy()
        vis[layer_rows] = visits[layer_rows] >= max(1, cfg.min_visits)
        candidate = scores
        if avg_sum is not None:
            candidate = scores.copy()
            candidate[layer_rows] = 1000.0 * avg_sum / avg_n
        v = validate(
            candidate,
            vis,
            cur,
            val_eps,
            phys,
            seed=cfg.seed,
            rules=cfg.validation_rules(),
            compiled=compiled,
            layout=cfg.layout,
            goal_hysteresis=cfg.goal_hysteresis,
        )
        stats.validation.append({"step": stats.steps, **v})
        if best is None or v["score"] > best[0]:
            best = (v["score"], candidate[layer_rows].copy(), visits[layer_rows].copy())

    avg_from = int(steps * (1.0 - cfg.average)) if cfg.average > 0 else steps + 1
    avg_sum = None
    avg_n = 0
    # the shield's ranging, as deployed (sim_bus.rollout.greedy_rollout): the tracks of every
    # robot and last cycle's receptions (held on a ring that loses frames); the ranging also
    # gives a standing robot's object code its range in layout ``standing-range``
    ranged_layout = cfg.layout == enc.STANDING_RANGE and cur.layer > 0
    ranging = (
        RangingState.empty(cfg.n_worlds * cur.n_robots, cur.n_robots) if policy.rules.ranging or ranged_layout else None
    )
    prev: tuple[np.ndarray, ...] | None = None
    held_goal = HeldGoal.empty(cfg.n_worlds * cur.n_robots, cfg.goal_hysteresis) if cfg.goal_hysteresis else None

    def general(tick: int) -> tuple[int, int, int]:
        """The cycle from sensing to the recorded slot, every option (numpy or compiled)."""
        nonlocal prev
        sensing = world.sense()
        deciding = world.active & ~world.reached
        idx = np.nonzero(deciding)
        if ranging is None:
            fwd = policy.forward(*decision_inputs(world, sensing, idx, compiled=compiled, held=held_goal), rng)
        else:  # the shield judges as deployed: ranged standing robots, held receptions
            now = (sensing.kind, sensing.sender, sensing.code, sensing.speed)
            held = now if prev is None or phys.ir_loss <= 0 else held_receptions(*now, *prev)
            prev = now
            polar = goal_polar(world, idx)
            inputs, view, shield_objs = ranged_inputs(
                world, sensing, idx, deciding, held, polar, ranging, policy, held_goal
            )
            fwd = policy.forward(*inputs, rng, None, view, shield_objs)
        executed = fwd.behaviour
        if cfg.shield_critic and fwd.tables is not None:
            executed = fwd.tables  # the shield judged, the tables' choice is made
        behaviour[:] = enc.STOP
        behaviour[idx] = executed

        # evaluate the slot recorded `window` cycles ago against the state now
        slot = tick % window
        dw, dr, dg = world.distances()
        caps = None  # d_r's reach per robot, when not comm_range for all
        if cfg.robot_range > 0 or cfg.arrived_range > 0:
            caps = distance_caps(world.reached, phys.comm_range, cfg.robot_range, cfg.arrived_range)
            dr = robot_distance_sum(world.pos, world.pos, world.active, caps)
        if cfg.robot_credit == "own":
            # d_r had the robot stood where it was while the others moved
            if caps is not None:
                dr_then = robot_distance_sum(p_pos[slot], world.pos, world.active, caps)
            elif compiled and cur.n_robots <= 128:  # the kernel sums as numpy does up to 128
                dr_then = np.empty((cfg.n_worlds, cur.n_robots))
                robot_distance_sum_compiled(p_pos[slot], world.pos, world.active, phys.comm_range, dr_then)
            else:
                dr_then = robot_distance_sum(p_pos[slot], world.pos, world.active, phys.comm_range)
        else:
            dr_then = p_dr[slot]
        e = lp.alpha * (dw - p_dw[slot]) + lp.beta * (dr - dr_then) - lp.gamma * (dg - p_dg[slot])
        if cfg.clearance > 0 and cfg.clearance_penalty > 0:
            gap = robot_gaps(world.pos, world.active, phys.robot_radius)
            e = e - cfg.clearance_penalty * np.clip(1.0 - gap / cfg.clearance, 0.0, 1.0)
        if cfg.stop_cost > 0:
            e = e - cfg.stop_cost * (enc.behaviour_speed(p_b[slot]) == 0)
        rows_then = p_rows[slot]
        w_i, r_i, c_i = np.nonzero(rows_then >= 0)
        if w_i.size:
            rr = rows_then[w_i, r_i, c_i]
            bb = p_b[slot][w_i, r_i]
            ee = e[w_i, r_i].astype(np.float32)
            if compiled:  # the same update, compiled (learn_kernels.apply_updates)
                apply_updates(scores, baseline, rr, bb, ee, cfg.baseline_rate, upd_acc, upd_count)
            else:
                if cfg.baseline_rate > 0:
                    adv = ee - baseline[rr]
                    # mean advantage per row: many robots share a row in one cycle
                    uniq, inv, cnt = np.unique(rr, return_inverse=True, return_counts=True)
                    baseline[uniq] += cfg.baseline_rate * (np.bincount(inv, weights=adv) / cnt).astype(np.float32)
                    ee = adv
                np.add.at(scores, (rr, bb), ee)
                np.maximum.at(scores, (rr, bb), 0.0)
        # record this cycle's decisions in the slot just freed
        rows = fwd.rows_of_layer(cur.layer)  # (N, k)
        used = rows >= 0
        if cfg.override_penalty > 0 and fwd.tables is not None:
            penalise_overrides(scores, rows, fwd.tables, fwd.behaviour, cfg.override_penalty)
        p_rows[slot] = -1
        p_rows[slot][idx] = rows
        p_b[slot][idx] = executed
        p_pos[slot] = world.pos
        p_dw[slot], p_dr[slot], p_dg[slot] = dw, dr, dg
        np.add.at(visits, rows[used], 1)
        tick += 1
        return int(used.any(axis=1).sum()), int(deciding.sum()), tick

    cycle = _FastCycle(cfg.n_worlds, cur.n_robots) if fast else None
    # the bookkeeping after the step compiled (kernels.after_step): the fast cycle's options, with
    # no stall limit, no ranging and no held goal to reset with a new episode
    books = fast and cfg.stall_cycles <= 0 and ranging is None and held_goal is None
    done = np.zeros(cfg.n_worlds, dtype=bool)  # after_step's output: the episodes ended
    threads = ThreadChooser()

    while stats.steps < steps:
        if stats.steps >= avg_from and tick % 10 == 0:
            if compiled:
                if avg_sum is None:
                    avg_sum = np.zeros((n_rows, enc.N_BEHAVIOURS), dtype=np.float32)
                accumulate_ratios(scores, first, avg_sum)
            else:
                layer_scores = scores[layer_rows]
                tot = layer_scores.sum(axis=1, keepdims=True)
                ratio = np.divide(layer_scores, tot, out=np.zeros_like(layer_scores), where=tot > 0)
                avg_sum = ratio if avg_sum is None else avg_sum + ratio
            avg_n += 1
        if stats.steps >= next_check:
            checkpoint()
            next_check += check_every
        policy.explore_greedy = stats.steps >= polish_from
        threads.start()
        if fast:
            slot = tick % window
            own = cfg.robot_credit == "own"
            sensing, dw, dr, dg, dr_own = world.sense_and_distances(p_pos[slot] if own else None)
            assert cycle is not None  # made when fast
            n_dec = cycle.decide(world, sensing, policy, cur.layer, rng)
            n_steps = evaluate_and_record(
                slot,
                p_rows,
                p_b,
                p_pos,
                p_dw,
                p_dr,
                p_dg,
                dw,
                dr,
                dg,
                dr_own if own else p_dr[slot],
                float(lp.alpha),
                float(lp.beta),
                float(lp.gamma),
                scores,
                baseline,
                float(cfg.baseline_rate),
                upd_acc,
                upd_count,
                n_dec,
                cycle.wi,
                cycle.ri,
                cycle.rows(cur.layer, n_dec),
                cycle.behaviour,
                world.pos,
                visits,
                behaviour,
            )
            tick += 1
        else:
            n_steps, n_dec, tick = general(tick)

        result = world.step(behaviour)
        stats.steps += n_steps
        stats.robot_cycles += n_dec
        bar.update(n_steps)
        if books:  # the default options: the bookkeeping below in one kernel, the episodes in one call
            n_contacts, n_reached, n_done = after_step(
                result.collided,
                world.active,
                world.reached,
                result.new_robot_contacts,
                result.new_static_contacts,
                result.reached_now,
                p_rows,
                p_b,
                scores,
                cycles,
                cur.episode_cycles,
                done,
            )
            threads.stop(n_dec)
            stats.collisions += n_contacts
            stats.reached += n_reached
            if n_done:
                worlds = np.flatnonzero(done)
                write_episodes(world, worlds, rng, cur, phys.robot_radius)
                world.note_written(worlds)
                world.reset_contacts(done)
                stats.episodes += n_done
        else:
            # a collision disables every behaviour of the robot still waiting for its evaluation
            failed = result.collided & world.active
            if cfg.stall_cycles > 0:
                standing = (world.speed == 0) & world.active & ~world.reached
                still = np.where(standing, still + 1, 0)
                failed = failed | (still >= cfg.stall_cycles)
            hit_w, hit_i = np.nonzero(failed)
            if hit_w.size:
                hr = p_rows[:, hit_w, hit_i, :]  # (window, M, k)
                hb = np.broadcast_to(p_b[:, hit_w, hit_i][..., None], hr.shape)
                ok = hr >= 0
                scores[hr[ok], hb[ok]] = 0.0
                p_rows[:, hit_w, hit_i, :] = -1
            threads.stop(n_dec)
            # robot contacts are symmetric with an empty diagonal: each pair counted twice
            stats.collisions += int(np.count_nonzero(result.new_robot_contacts)) // 2 + int(
                np.count_nonzero(result.new_static_contacts)
            )
            stats.reached += int(result.reached_now.sum())

            cycles += 1
            done = (world.reached | ~world.active).all(axis=1) | (cycles >= cur.episode_cycles)
            if done.any():
                for w in np.flatnonzero(done).tolist():
                    write_episode(world, w, sample_episode(rng, cur, phys.robot_radius), rng, cur.layer == 0)
                world.note_written(np.flatnonzero(done))
                world.reset_contacts(done)
                if ranging is not None:  # a new episode: the robots' tracks and held receptions go
                    ranging.reset(np.repeat(done, cur.n_robots))
                    if prev is not None:
                        prev[0][done] = Reception.NONE
                if held_goal is not None:  # a new goal: no sector is held
                    held_goal.reset(np.repeat(done, cur.n_robots))
                cycles[done] = 0
                still[done] = 0
                p_rows[:, done] = -1
                stats.episodes += int(done.sum())
        if stats.robot_cycles and tick % 20 == 0:
            el = time.perf_counter() - t0
            bar.set_postfix_str(
                f"{stats.robot_cycles / max(el, 1e-9):,.0f} robot-cycles/s, "
                f"collisions {1000 * stats.collisions / stats.robot_cycles:.2f}/1000"
            )
    bar.close()
    threads.restore()
    if best is not None:
        checkpoint()  # the final scores compete too
    elif avg_sum is not None:
        scores[layer_rows] = 1000.0 * avg_sum / avg_n
    if best is not None:
        stats.kept_step = next((c["step"] for c in stats.validation if c["score"] == best[0]), stats.steps)
        scores[layer_rows] = best[1]
        visits[layer_rows] = best[2]
    tables.visited[layer_rows] = visits[layer_rows] >= max(1, cfg.min_visits)
    stats.seconds = time.perf_counter() - t0
    return stats


#: held-out validation of whole runs (``restarts``): scattered crowds of 4-8 robots over a
#: 4-6.5 m square, sometimes walls and discs, from the curriculum's own sampler
RESTART_VALIDATION = dataclasses.replace(CURRICULA[3], scatter=1.0, scatter_side=(4.0, 6.5), episode_cycles=300)


def restart_seed(seed: int, k: int) -> int:
    """Seed of whole run ``k`` of ``--restarts``: run k is ``locirl train --seed`` this value."""
    return seed + 1000 * k


def restart_episodes(seed: int, n: int, phys: PhysicalParams) -> list:
    """The held-out episodes ``--restarts`` judges whole runs on (drawn from the training seed)."""
    val_rng = np.random.default_rng([seed, 4242])  # held out: no run trains on these
    return [sample_episode(val_rng, RESTART_VALIDATION, phys.robot_radius) for _ in range(n)]


def train(
    cfg: TrainConfig, progress: ProgressFactory = no_progress, tables: ScoreTables | None = None
) -> tuple[ScoreTables, list[LayerStats]]:
    """Run the curriculum: each layer in ``cfg.layers`` in order, the ones below frozen.

    With ``cfg.restarts`` > 1, the whole curriculum runs that many times (run k with seed
    :func:`restart_seed`, so run 0 is the plain run and each run can be repeated on its own),
    and the run that does best on held-out scattered crowds (:data:`RESTART_VALIDATION`,
    deployed rules on) is kept; its last layer's stats list every run's validation.
    """
    if cfg.restarts > 1:
        return _train_restarts(cfg, progress, tables)
    tables = tables or ScoreTables.fresh(cfg.layout, cfg.goal_hysteresis)
    if tables.layout != cfg.layout:
        raise ValueError(f"tables of layout {tables.layout!r} cannot go on learning as {cfg.layout!r}")
    if tables.goal_hysteresis != cfg.goal_hysteresis:
        raise ValueError(
            f"tables of goal hysteresis {tables.goal_hysteresis:g} deg cannot go on learning "
            f"with {cfg.goal_hysteresis:g}"
        )
    all_stats = []
    baseline = np.zeros(tables.scores.shape[0], dtype=np.float32)
    visits = np.zeros(tables.scores.shape[0], dtype=np.int64)
    rng = np.random.default_rng(cfg.seed)  # one stream through all layers when there is one run each
    for layer in cfg.layers:
        cur = cfg.curriculum(layer)
        n_cand = max(1, cfg.candidates) if layer > 0 else 1
        if n_cand == 1:
            all_stats.append(train_layer(tables, cur, cfg.steps_per_layer[layer], cfg, rng, progress, baseline, visits))
            continue
        # several independent runs of this layer from the same frozen layers below; the one
        # that does best on held-out episodes of the layer's curriculum is kept
        val_rng = np.random.default_rng([cfg.seed, layer, 999])
        val_eps = [sample_episode(val_rng, cur, cfg.physical.robot_radius) for _ in range(cfg.validation_episodes)]
        best = None
        judged = []
        for k in range(n_cand):
            cand = tables.with_arrays(tables.scores.copy(), tables.visited.copy())
            c_base, c_vis = baseline.copy(), visits.copy()
            st = train_layer(
                cand,
                cur,
                cfg.steps_per_layer[layer],
                cfg,
                np.random.default_rng([cfg.seed, layer, k]),
                progress,
                c_base,
                c_vis,
            )
            v = validate(
                cand.scores,
                cand.visited,
                cur,
                val_eps,
                cfg.physical,
                seed=cfg.seed,
                rules=cfg.validation_rules(),
                compiled=compiled_here(cfg),
                layout=cfg.layout,
                goal_hysteresis=cfg.goal_hysteresis,
            )
            judged.append({"candidate": k, **v})
            if best is None or v["score"] > best[0]:
                best = (v["score"], k, cand, c_base, c_vis, st)
        assert best is not None  # n_cand >= 2 candidates were judged
        _, k, cand, c_base, c_vis, st = best
        st.kept_candidate = k
        st.validation.extend(judged)
        tables.scores[:] = cand.scores
        tables.visited[:] = cand.visited
        baseline[:] = c_base
        visits[:] = c_vis
        all_stats.append(st)
    return tables, all_stats


def _train_restarts(
    cfg: TrainConfig, progress: ProgressFactory, tables: ScoreTables | None
) -> tuple[ScoreTables, list[LayerStats]]:
    phys = cfg.physical
    episodes = restart_episodes(cfg.seed, cfg.restart_validation, phys)
    best = None
    judged = []
    for k in range(cfg.restarts):
        run_cfg = dataclasses.replace(cfg, restarts=1, seed=restart_seed(cfg.seed, k))
        start = None if tables is None else tables.with_arrays(tables.scores.copy(), tables.visited.copy())
        t, stats = train(run_cfg, progress, start)
        q = t.quantised()  # judged as deployed
        v = validate(
            q.scores.astype(np.float32),
            q.visited,
            RESTART_VALIDATION,
            episodes,
            phys,
            seed=cfg.seed,
            rules=cfg.validation_rules(),
            compiled=compiled_here(cfg),
            layout=cfg.layout,
            goal_hysteresis=cfg.goal_hysteresis,
        )
        judged.append({"restart": k, "seed": run_cfg.seed, **v})
        if best is None or v["score"] > best[0]:
            best = (v["score"], k, t, stats)
    assert best is not None  # restarts >= 2 runs were judged
    _, k, t, stats = best
    stats[-1].kept_candidate = k
    stats[-1].validation.extend(judged)
    return t, stats


def tqdm_progress(total: int, desc: str):
    """A tqdm bar (steps/s shown by tqdm, collision rate in the postfix)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", unit_scale=True, smoothing=0.1)
