"""Batched rollouts: many worlds stepped with one batched policy, as deployed.

The inputs of a batched decision are read off the world here (goal bearing and distance,
object codes, the ranging's view); :func:`greedy_rollout` keeps, cycle by cycle, what the
deployment rules' stages need and steps the worlds.  The batched evaluation and the trainer's
validations run through it.
"""

from __future__ import annotations

import numpy as np

from locirl_hw import encoding as enc
from locirl_hw.controllers.ranging import (
    RangingState,
    RingView,
    beyond_reach,
    own_position,
    sender_motion,
    standing_ranges,
)
from locirl_hw.controllers.ranging import update as update_ranging
from locirl_hw.controllers.shield import held_receptions
from locirl_hw.controllers.unstick import stalled_batch
from locirl_hw.controllers.wall_follow import Following, parked_sensors, standing_counts
from locirl_hw.observation import (
    HeldGoal,
    Reception,
    goal_sectors_batch,
    sensor_objects_batch,
    with_standing_ranges,
    without_far,
)
from locirl_hw.tables.policy import BatchPolicy
from locirl_hw.tables.policy_kernels import sensor_objects_rows
from locirl_hw.tables.scores import hides_beyond


def goal_polar(world, idx) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame goal bearing and goal distance of the robots ``idx`` (a np.nonzero of (W, R)),
    as their observations give them."""
    delta = world.goal[idx] - world.pos[idx]
    return np.arctan2(delta[:, 1], delta[:, 0]) - world.heading[idx], np.hypot(delta[:, 0], delta[:, 1])


def decision_inputs(
    world,
    sensing,
    idx,
    polar: tuple[np.ndarray, np.ndarray] | None = None,
    compiled: bool = True,
    ranges: np.ndarray | None = None,
    held: HeldGoal | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(goal sector, own speed, object codes) of the robots ``idx`` (a np.nonzero of (W, R));
    ``polar``: their :func:`goal_polar`, if already computed; ``compiled``: the object codes
    through :func:`policy_kernels.sensor_objects_rows` (the same values); ``ranges``: the
    standing robots' codes (:func:`layout_ranges`) for layout ``standing-range``; ``held``: the
    goal sectors held with the tables' hysteresis, one row per robot of the batch (updated)."""
    if compiled:
        objs = np.empty((idx[0].size, enc.N_DIRECTIONS), dtype=np.int64)
        sensor_objects_rows(sensing.kind, sensing.code, sensing.speed, world.motion_dir, idx[0], idx[1], objs)
    else:
        objs = sensor_objects_batch(sensing.kind, sensing.code, sensing.speed, world.motion_dir)[idx]
    if ranges is not None:
        objs = with_standing_ranges(objs, ranges, world.motion_dir[idx])
    bearing = (polar if polar is not None else goal_polar(world, idx))[0]
    body = None if held is None else held.update(idx[0] * world.n_robots + idx[1], bearing)
    return goal_sectors_batch(bearing, world.motion_dir[idx], body), world.speed[idx], objs


def ring_view(
    world,
    sensing,
    idx,
    state: RangingState,
    deciding: np.ndarray,
    held=None,
    polar: tuple[np.ndarray, np.ndarray] | None = None,
    moving_tracks: bool = False,
) -> RingView:
    """Update the ranging of the deciding robots ``idx`` of a batch (rows w * R + i) and view them.

    The same inputs the runtime controller takes from its observation: its position in the
    goal frame (from the body-frame goal bearing and distance, ``polar`` if already computed)
    and, per physical channel, the robot received (sender index as slot), its speed and its
    motion direction.  The view (what the shield judges) holds ``held`` receptions (kind,
    sender, code, speed; (W, R, 8) each; :func:`locirl_hw.controllers.shield.held_receptions`)
    if given; ``moving_tracks``: the shield may judge moving robots by their tracks (a fleet of
    one heading, ``DeploymentRules.common_heading``).  ``idx`` must be the robots of
    ``deciding``: only their rows are updated.
    """
    n_rows = world.n_worlds * world.n_robots
    rows = idx[0] * world.n_robots + idx[1]
    bearing, distance = polar if polar is not None else goal_polar(world, idx)
    pos = np.zeros((n_rows, 2))  # rows that do not decide are not updated (``live``)
    pos[rows] = own_position(bearing, distance)
    robot = sensing.kind == Reception.ROBOT
    sender = np.where(robot, sensing.sender, -1).reshape(n_rows, enc.N_DIRECTIONS)
    speed = np.where(robot, sensing.speed, 0).reshape(n_rows, enc.N_DIRECTIONS)
    motion = sender_motion(sensing.code).reshape(n_rows, enc.N_DIRECTIONS)
    reflection = (sensing.kind == Reception.OBSTACLE).reshape(n_rows, enc.N_DIRECTIONS)
    update_ranging(state, pos, deciding.reshape(-1), sender, speed, motion, world.params, reflection)
    if held is not None:
        h_kind, h_sender, _, h_speed = held
        h_robot = h_kind == Reception.ROBOT
        sender = np.where(h_robot, h_sender, -1).reshape(n_rows, enc.N_DIRECTIONS)
        speed = np.where(h_robot, h_speed, 0).reshape(n_rows, enc.N_DIRECTIONS)
    return RingView(
        state, rows, pos[rows], sender[rows], speed[rows], world.motion_dir[idx], world.params, moving_tracks
    )


def layout_ranges(sensing, idx, view: RingView) -> np.ndarray:
    """(N, 8) per physical channel: the codes (coarse range, way to the goal) of the standing
    robots the robots ``idx`` receive this cycle
    (:func:`locirl_hw.controllers.ranging.standing_ranges`), from ``view`` (their ranging,
    updated this cycle)."""
    robot = sensing.kind[idx] == Reception.ROBOT
    sender = np.where(robot, sensing.sender[idx], -1)
    return standing_ranges(view.state, view.rows, view.pos, sender, np.where(robot, sensing.speed[idx], 0), view.phys)


def ranged_inputs(
    world,
    sensing,
    idx,
    deciding: np.ndarray,
    held,
    polar: tuple[np.ndarray, np.ndarray],
    state: RangingState | None,
    policy: BatchPolicy,
    held_goal: HeldGoal | None = None,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], RingView | None, np.ndarray]:
    """One cycle's decision inputs (:func:`decision_inputs`) of the robots ``idx`` of ``deciding``,
    the ranging kept in ``state`` (None: none) updated first; with the view the shield judges
    (None unless ``policy.rules.ranging``) and the object codes the rules judge (``held``
    receptions, Table 1's codes whatever the layout).  ``policy.layout`` says whether the
    tables' object codes carry the standing robots' ranges, ``policy.learned_range`` whether
    they are shown only the robots within it; ``held_goal``: as :func:`decision_inputs`."""
    view = None
    if state is not None:
        view = ring_view(world, sensing, idx, state, deciding, held, polar, policy.rules.common_heading)
    ranges = layout_ranges(sensing, idx, view) if view is not None and policy.layout == enc.STANDING_RANGE else None
    shield_objs = sensor_objects_batch(held[0], held[2], held[3], world.motion_dir)[idx]
    inputs = decision_inputs(world, sensing, idx, polar, policy.compiled, ranges, held_goal)
    if view is not None and hides_beyond(policy.learned_range, world.params.comm_range):
        far = beyond_reach(view.state, view.rows, view.pos, view.sender, policy.learned_range)
        inputs = (inputs[0], inputs[1], without_far(inputs[2], far, world.motion_dir[idx]))
    return inputs, view if policy.rules.ranging else None, shield_objs


class RowsSeen:
    """Which table rows each world of a batch looked up (any layer), for a search over rows: a
    change to row r can only change the runs of the worlds that looked r up."""

    #: pairs buffered before they are reduced to the distinct ones
    FLUSH = 1 << 22

    def __init__(self, n_situations: int) -> None:
        self.n_situations = n_situations
        self._keys: list[np.ndarray] = []
        self._buffered = 0

    def add(self, worlds: np.ndarray, fwd) -> None:
        """The rows of one cycle's decisions (``fwd``, a :class:`~locirl_hw.tables.policy.Forward`)
        made by robots of ``worlds`` (one world index per decision)."""
        rows = np.concatenate([fwd.rows_of_layer(layer) for layer in range(4)], axis=1)
        w = np.broadcast_to(worlds[:, None], rows.shape)
        used = rows >= 0
        self._keys.append(w[used].astype(np.int64) * self.n_situations + rows[used])
        self._buffered += self._keys[-1].size
        if self._buffered > self.FLUSH:
            self._keys = [np.unique(np.concatenate(self._keys))]
            self._buffered = self._keys[0].size

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(world, row) of every distinct look-up, sorted by world then row."""
        keys = np.unique(np.concatenate(self._keys)) if self._keys else np.zeros(0, np.int64)
        return keys // self.n_situations, keys % self.n_situations


def greedy_rollout(
    world,
    policy: BatchPolicy,
    cycles: np.ndarray,
    rng: np.random.Generator,
    static: np.ndarray | None = None,
    overrides: np.ndarray | None = None,
    rows_seen: RowsSeen | None = None,
    arrival: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Step every world of a batch with ``policy`` for up to ``cycles[w]`` control cycles.

    Robots decide until they reach their goals, as deployed, with the deployment rules of
    ``policy.rules``: the inputs each stage needs are kept here cycle by cycle (standing
    counts for the stalled-robot rule, held receptions, the ranging, the wall-following state
    and the parked robots).  A world past its cycles just stands.  Returns the contact events
    per world (robot pairs and static) and the least robot gap per world (m); ``static`` (W,),
    if given, accumulates the static ones alone; ``overrides`` (W, 2), if given, per world the decisions
    taken with a reception and those of them whose behaviour the rules changed; ``rows_seen``, if
    given, records the rows each world looked up; ``arrival`` (W, R), if given, gets each robot's
    arrival time (s, the world's clock; left as it was for robots that do not arrive).
    """
    rules = policy.rules
    ranging, wall_follow = rules.ranging, rules.wall_follow
    n = world.n_worlds
    still = np.zeros((n, world.n_robots), dtype=np.int64)
    collisions = np.zeros(n, dtype=np.int64)
    gap = np.full(n, np.inf)
    behaviour = np.zeros((n, world.n_robots), dtype=np.int64)
    ranged_layout = policy.layout == enc.STANDING_RANGE
    # the ranging serves the shield (``rules.ranging``) and a layout that ranges standing robots
    # and tables learned for a shorter ring range, which see only the robots it places within it
    hiding = hides_beyond(policy.learned_range, world.params.comm_range)
    state = RangingState.empty(n * world.n_robots, world.n_robots) if ranging or ranged_layout or hiding else None
    prev = None  # last cycle's receptions (kind, sender index, code, speed), for the shield
    held_goal = HeldGoal.empty(n * world.n_robots, policy.goal_hysteresis) if policy.goal_hysteresis else None
    follow = Following.none(n * world.n_robots) if wall_follow else None
    # cycles each robot has received each sender standing without a break (parked robots)
    standing = np.zeros((n * world.n_robots, world.n_robots), dtype=np.int64) if wall_follow else None
    for cycle in range(int(cycles.max())):
        running = cycle < cycles
        deciding = world.active & ~world.reached & running[:, None]
        if not deciding.any():
            break
        sensing = world.sense()
        idx = np.nonzero(deciding)
        rows = idx[0] * world.n_robots + idx[1]
        still = np.where(world.speed == 0, still + 1, 0)
        stalled = stalled_batch(
            still[idx], world.speed[idx] == 0, None if follow is None else follow.since[rows], rules
        )
        now = (sensing.kind, sensing.sender, sensing.code, sensing.speed)
        # a ring that loses frames: a robot that vanished is held for a cycle (shield only)
        held = now if prev is None or world.params.ir_loss <= 0 else held_receptions(*now, *prev)
        prev = now
        polar = goal_polar(world, idx)  # one goal bearing and distance for the tables and the ranging
        inputs, view, shield_objs = ranged_inputs(world, sensing, idx, deciding, held, polar, state, policy, held_goal)
        behaviour[:] = enc.STOP
        parked = None
        if follow is not None:  # robots standing for long: wall following goes round them
            # counted on the held receptions: on a ring that loses frames one lost frame would
            # otherwise start a parked robot's count again
            robot = held[0] == Reception.ROBOT
            sender = np.where(robot, held[1], -1).reshape(-1, enc.N_DIRECTIONS)
            assert standing is not None  # kept, like ``follow``, whenever wall following is on
            standing = standing_counts(standing, sender, held[3].reshape(-1, enc.N_DIRECTIONS))
            parked = parked_sensors(standing[rows], sender[rows], world.motion_dir[idx], rules.parked_cycles)
        fwd = policy.forward(
            *inputs,
            rng,
            stalled,
            view,
            shield_objs,
            None if follow is None else follow[rows],
            polar[1],
            world.params.obstacle_range,
            parked,
        )
        if overrides is not None:
            received = (inputs[2] >= 0).any(axis=1)
            overrides[:, 0] += np.bincount(idx[0][received], minlength=n)
            if fwd.tables is not None:
                overrides[:, 1] += np.bincount(idx[0][received & (fwd.tables != fwd.behaviour)], minlength=n)
        behaviour[idx] = fwd.behaviour
        if rows_seen is not None:
            rows_seen.add(idx[0], fwd)
        if follow is not None:
            assert fwd.follow is not None  # the wall-following stage ran (rules.wall_follow) and set it
            follow.assign(rows, fwd.follow)
        res = world.step(behaviour)
        if arrival is not None:
            arrival[:] = np.where(res.reached_now & running[:, None], world.time[:, None], arrival)
        with_statics = res.new_static_contacts.sum(axis=1)
        events = np.triu(res.new_robot_contacts, 1).sum(axis=(1, 2)) + with_statics
        collisions += np.where(running, events, 0)
        if static is not None:
            static += np.where(running, with_statics, 0)
        gap = np.where(running, np.minimum(gap, res.min_robot_gap), gap)
    return collisions, gap
