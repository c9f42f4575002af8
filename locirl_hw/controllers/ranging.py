"""Where the robots a robot receives can be: ranging from the ring and the robot's own motion.

The LOCISS ring gives a bearing sector, never a range.  But a robot knows how it
moved (odometry: its goal vector in the body frame changes by exactly its own
displacement, since the omnidirectional base keeps its body orientation), and
the ring says how every other robot moves (relative direction and speed level).
So the set of places a received robot can be in shrinks as the robot moves:

* a robot first received while either robot moved, on a channel that received
  nothing (no robot, no reflection, nor beside it) in the cycle before, was not
  hidden by anything near (a robot on the line of sight would have been received
  instead, a wall or disc within ``obstacle_range`` would have reflected): it has
  just come within ``comm_range``, so its range is between ``comm_range`` minus
  the two robots' moves in one cycle and ``comm_range``.  A wall farther than
  ``obstacle_range`` can still hide a robot, but then the robot is beyond that
  wall's distance too.  On a ring that loses frames (``ir_loss`` > 0) a robot
  received within the last ``MEMORY`` cycles may only have been lost, so this
  holds only for robots not received for longer;
* otherwise (first cycle, a robot that was hidden, a channel that was busy) its
  range is anything from touching (``2r``) to ``comm_range``;
* every later cycle the candidates are moved by the sender's reported motion
  (speed level and direction, what it executed in the cycle just ended) and the
  ones more than ``GRID_SLACK`` outside the receiving sector or the reception
  range are dropped.  If none is left (a blocked or accelerating robot,
  odometry error), the track starts again from the full sector.  A moving sender
  that is not received in a cycle may have done anything meanwhile: its track ends;
  a standing one is kept for ``MEMORY`` cycles.

Each track is a fixed grid of candidate points (``N_RANGES`` ranges x
``N_ANGLES`` bearings across the sector) in the *goal frame*: body axes, origin
at the robot's goal.  The robot's own position in that frame is minus its goal
vector, so no pose beyond what the controller already gets is needed; a jump of
the goal vector larger than a cycle's move (a new goal) drops every track.

:func:`standing_hazard` then tells the shield (:mod:`locirl_hw.controllers.shield`)
whether a move could touch a *standing* robot within the look-ahead: some
candidate of a standing robot's track lies within touching distance (plus a
margin for the grid spacing) of the segment the robot would sweep.  Only tracks
whose candidates span at most ``RANGED_SPREAD`` of range are judged so; for the
others the range is not known and the shield falls back to sector rules.

Everything is vectorised over B robots and J sender slots (the batched evaluation
uses B = worlds x robots, J = robots per world; the runtime controller B = 1 and
8 slots, one per sender ID received lately), so that both paths run the same formulas
(transcendental functions may differ in the last bit between a one-element and a large
numpy array, or against ``math``: a sector boundary can very rarely fall differently).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import encoding as enc
from ..geometry import points_segment_distance as segment_distance
from ..params import SPEED_LEVELS, PhysicalParams

_SPEED_MPS = np.asarray(SPEED_LEVELS)

#: candidate grid of one track: ranges x bearings across the sector (edges included)
N_RANGES = 9
N_ANGLES = 9
#: how far (m) a candidate may lie outside the receiving sector and still count: at least the
#: largest distance of a point of the sector from the nearest grid point (0.077 m for the full
#: range band at the defaults)
GRID_SLACK = 0.08
#: a track not received for this many cycles is dropped
MEMORY = 5
#: ``unseen`` of a slot whose sender was never received
NEVER = 1 << 40
#: cycles of motion the shield looks ahead (the next decision can still stop)
LOOKAHEAD = 2.0
#: extra clearance (m) beyond touching for the hazard test: the true place may lie that far
#: from the nearest candidate
MARGIN = GRID_SLACK
#: a track whose candidates span at most this range (m) counts as ranged
RANGED_SPREAD = 0.3
#: centre distances (m) between the coarse ranges 1..3 of a standing robot (layout
#: ``standing-range``; touching is 2 radii, 0.4 m at the defaults), judged by its nearest
#: candidate: the closest it can be
RANGE_EDGES = (0.5, 0.7)
#: codes of a standing robot (layout ``standing-range``): its range (0: not ranged, 1..3 nearest
#: to farthest) plus ``CLEAR`` when the straight way to the goal passes it
CLEAR = 2 + len(RANGE_EDGES)  # after the ranges 0..3
#: speed level (20 cm/s) from which a move into an unranged standing robot's sector is blocked
FAST = 2


@dataclass
class RangingState:
    """Tracks of B robots over J sender slots (all arrays are updated in place)."""

    cand: np.ndarray  # (B, J, K, 2) float64 candidate positions, goal frame
    valid: np.ndarray  # (B, J, K) bool
    tracked: np.ndarray  # (B, J) bool
    unseen: np.ndarray  # (B, J) int64 cycles since the sender was last received
    velocity: np.ndarray  # (B, J, 2) the sender's last reported move per cycle (m), goal frame
    prev_pos: np.ndarray  # (B, 2) own position in the goal frame at the last update
    prev_robot: np.ndarray  # (B, 8) bool: channel received a robot or a reflection at the last update
    started: np.ndarray  # (B,) bool: there was a last update

    @classmethod
    def empty(cls, n_robots: int, n_slots: int) -> RangingState:
        k = N_RANGES * N_ANGLES
        return cls(
            np.zeros((n_robots, n_slots, k, 2)),
            np.zeros((n_robots, n_slots, k), bool),
            np.zeros((n_robots, n_slots), bool),
            np.full((n_robots, n_slots), NEVER, np.int64),
            np.zeros((n_robots, n_slots, 2)),
            np.zeros((n_robots, 2)),
            np.zeros((n_robots, enc.N_DIRECTIONS), bool),
            np.zeros(n_robots, bool),
        )

    def reset(self, rows: np.ndarray | slice = slice(None)) -> None:
        """Forget everything about robots ``rows`` (a new run or a new goal)."""
        self.tracked[rows] = False
        self.unseen[rows] = NEVER
        self.valid[rows] = False
        self.started[rows] = False
        self.prev_robot[rows] = False


_FRAC_R = np.linspace(0.0, 1.0, N_RANGES)
_FRAC_A = np.linspace(-0.5, 0.5, N_ANGLES)


def sector_candidates(origin: np.ndarray, channel: np.ndarray, r_lo: np.ndarray, r_hi: np.ndarray) -> np.ndarray:
    """(N, K, 2) grid over channel ``channel``'s sector (body frame) between ranges r_lo..r_hi."""
    r = r_lo[:, None] + (r_hi - r_lo)[:, None] * _FRAC_R[None, :]  # (N, NR)
    a = (channel[:, None] + _FRAC_A[None, :]) * enc.SECTOR  # (N, NA)
    x = r[:, :, None] * np.cos(a)[:, None, :]
    y = r[:, :, None] * np.sin(a)[:, None, :]
    n = origin.shape[0]
    return np.stack([x.reshape(n, -1) + origin[:, 0:1], y.reshape(n, -1) + origin[:, 1:2]], axis=-1)


def in_sector(cand: np.ndarray, origin: np.ndarray, channel: np.ndarray, phys: PhysicalParams) -> np.ndarray:
    """(N, K): candidates (N, K, 2) within ``GRID_SLACK`` of channel ``channel``'s sector seen
    from ``origin`` (N, 2), and of the reception range.

    The slack is the grid's own spacing: the true place lies in the sector, and within the
    slack of some grid point, so that point is never dropped while the model holds.
    """
    d = cand - origin[:, None, :]
    dist = np.hypot(d[..., 0], d[..., 1])
    off = np.arctan2(d[..., 1], d[..., 0]) - channel[:, None] * enc.SECTOR
    excess = np.abs((off + np.pi) % (2 * np.pi) - np.pi) - enc.SECTOR / 2
    # distance to the sector: 0 inside, to its nearer edge ray beside it, to its apex behind it
    outside = np.where(excess <= 0.0, 0.0, np.where(excess < np.pi / 2, dist * np.sin(excess), dist))
    return (
        (outside <= GRID_SLACK) & (dist <= phys.comm_range + GRID_SLACK) & (dist >= 2 * phys.robot_radius - GRID_SLACK)
    )


def update(
    state: RangingState,
    pos: np.ndarray,
    live: np.ndarray,
    sender: np.ndarray,
    speed: np.ndarray,
    direction: np.ndarray,
    phys: PhysicalParams,
    reflection: np.ndarray | None = None,
) -> None:
    """One cycle's observations of the robots ``live`` (B,) into their tracks.

    ``pos`` (B, 2): own position in the goal frame (minus the body-frame goal vector);
    per physical channel (B, 8): ``sender`` *slot* of the robot received there (-1: no
    robot), its ``speed`` level, its motion ``direction`` as a body sector of this robot
    (own motion direction + relative direction), and whether the channel received a
    ``reflection`` (None: none anywhere).
    """
    B, J = state.tracked.shape
    d = pos - state.prev_pos
    moved = np.hypot(d[:, 0], d[:, 1])
    # a new goal (or the first cycle after a reset) moves the frame: start again
    jump = state.started & (moved > 2.0 * phys.max_speed * phys.cycle)
    if jump.any():
        state.reset(jump & live)
    robot_here = sender >= 0
    busy_now = robot_here if reflection is None else robot_here | reflection
    received = robot_here & live[:, None]
    # tracks through flat views (B * J, ...): one index per (robot, sender) pair
    tracked = state.tracked.reshape(-1)
    velocity = state.velocity.reshape(B * J, 2)
    cand = state.cand.reshape(B * J, -1, 2)
    valid = state.valid.reshape(B * J, -1)
    b_i, k_i = np.nonzero(received)
    f = b_i * J + sender[b_i, k_i]
    seen = np.zeros(B * J, bool)
    seen[f] = True
    live_j = np.repeat(live, J)
    # a moving sender not received this cycle (out of range, or behind a nearer robot on the
    # same channel) may have done anything meanwhile: its track starts again when it is back;
    # a standing one is kept a few cycles (a robot parked on its goal does not move)
    hidden = tracked & ~seen & live_j
    if hidden.any():
        tracked &= ~(hidden & (velocity != 0.0).any(axis=1))
    if f.size:
        # move every received sender's candidates by what it executed in the cycle just ended
        step = _SPEED_MPS[speed[b_i, k_i]] * phys.cycle
        ang = direction[b_i, k_i] * enc.SECTOR
        velocity[f, 0] = step * np.cos(ang)
        velocity[f, 1] = step * np.sin(ang)
        old = tracked[f]
        # a standing sender kept while hidden that comes back moving may have moved in any of
        # the cycles it went unseen: its track starts again
        old &= ~((state.unseen.reshape(-1)[f] > 0) & (speed[b_i, k_i] > 0))
        if old.any():
            fo = f[old]
            moved_cand = cand[fo] + velocity[fo][:, None, :]
            cand[fo] = moved_cand
            still = valid[fo] & in_sector(moved_cand, pos[b_i[old]], k_i[old], phys)
            valid[fo] = still
            old[np.flatnonzero(old)[~still.any(axis=1)]] = False  # start again from the whole sector
        new = ~old
        if new.any():
            bn, kn, fn = b_i[new], k_i[new], f[new]
            prev = state.prev_robot
            busy = prev[bn, kn] | prev[bn, (kn + 1) % enc.N_DIRECTIONS] | prev[bn, (kn - 1) % enc.N_DIRECTIONS]
            # just come within range: only if nothing could have hidden it and somebody moved
            closing = moved[bn] + step[new]
            onset = state.started[bn] & ~busy & (closing > 1e-6) & ~tracked[fn]
            if phys.ir_loss > 0.0:
                onset &= state.unseen.reshape(-1)[fn] > MEMORY
            r_hi = np.full(bn.size, phys.comm_range)
            r_lo = np.where(
                onset, np.maximum(phys.comm_range - closing - 0.02, 2 * phys.robot_radius), 2 * phys.robot_radius
            )
            fresh = sector_candidates(pos[bn], kn, r_lo, r_hi)
            cand[fn] = fresh
            valid[fn] = in_sector(fresh, pos[bn], kn, phys)
            tracked[fn] = True
    _end_cycle(state, pos, live, live_j, f, busy_now)


def update_idle(state: RangingState, pos: np.ndarray, busy_now: np.ndarray, phys: PhysicalParams) -> None:
    """:func:`update` for robots (all live) that track nothing and receive no robot: the same
    effect on ``state`` with a few operations (the runtime's common case: a robot alone).

    ``busy_now`` (B, 8): the channels that received a reflection.
    """
    d = pos - state.prev_pos
    jump = state.started & (np.hypot(d[:, 0], d[:, 1]) > 2.0 * phys.max_speed * phys.cycle)
    if jump.any():
        state.unseen[jump] = NEVER  # all that reset() leaves when nothing is tracked
    np.add(state.unseen, 1, out=state.unseen, where=state.unseen < NEVER)
    state.prev_pos[:] = pos
    state.prev_robot[:] = busy_now
    state.started[:] = True


def _end_cycle(
    state: RangingState,
    pos: np.ndarray,
    live: np.ndarray,
    live_j: np.ndarray,
    received: np.ndarray,
    busy_now: np.ndarray,
) -> None:
    """The end of :func:`update`: unseen counts (``received``: flat track indices received now),
    lapsed tracks, and what the next cycle compares with."""
    tracked = state.tracked.reshape(-1)
    unseen = state.unseen.reshape(-1)
    # senders not received: kept a few cycles (hidden for a moment), then forgotten
    np.add(unseen, 1, out=unseen, where=live_j & (unseen < NEVER))
    unseen[received] = 0
    tracked &= ~(live_j & (unseen > MEMORY))
    state.prev_pos[live] = pos[live]
    state.prev_robot[live] = busy_now[live]
    state.started |= live


def estimates(state: RangingState, row: int) -> list[tuple[int, float, float, float]]:
    """Robot ``row``'s tracks: (slot, x, y, range spread) with (x, y) the mean of the valid
    candidates in the goal frame and the spread of their distances from the robot (m)."""
    out = []
    for j in np.flatnonzero(state.tracked[row]):
        valid = state.valid[row, j]
        if valid.any():
            c = state.cand[row, j][valid]
            spread = range_spread(state.cand[row, j][None], valid[None], state.prev_pos[row][None])[0]
            out.append((int(j), float(c[:, 0].mean()), float(c[:, 1].mean()), float(spread)))
    return out


def range_spread(cand: np.ndarray, valid: np.ndarray, pos: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
    """(N,): how far apart in range from ``pos`` (N, 2) the valid candidates (N, K, 2) of each
    track are (-inf for a track without any); ``dist``: their distances, if already computed."""
    if dist is None:
        rel = cand - pos[:, None, :]
        dist = np.hypot(rel[..., 0], rel[..., 1])
    return np.where(valid, dist, -np.inf).max(axis=1) - np.where(valid, dist, np.inf).min(axis=1)


def own_position(goal_bearing: np.ndarray, goal_distance: np.ndarray) -> np.ndarray:
    """(N, 2) the robot's position in its goal frame: minus its body-frame goal vector."""
    return np.stack([-goal_distance * np.cos(goal_bearing), -goal_distance * np.sin(goal_bearing)], axis=-1)


def sender_motion(code: np.ndarray) -> np.ndarray:
    """(..., 8) body sector of the received robots' motion, per physical channel k:
    own motion direction + relative direction ``(n + 4 - c)`` = ``k + 4 - c``."""
    return (np.arange(enc.N_DIRECTIONS) + 4 - code) % enc.N_DIRECTIONS


@dataclass
class RingView:
    """What one cycle's ring and odometry say about N deciding robots, for the shield."""

    state: RangingState
    rows: np.ndarray  # (N,) the robots' rows in ``state``
    pos: np.ndarray  # (N, 2) own positions, goal frame
    sender: np.ndarray  # (N, 8) sender slot per physical channel (-1: no robot)
    speed: np.ndarray  # (N, 8) the senders' speed levels
    motion_dir: np.ndarray  # (N,) own motion direction (body sector)
    phys: PhysicalParams
    #: the fleet shares one body orientation (``DeploymentRules.common_heading``): moving
    #: robots' tracks are exact enough to judge them by (:func:`moving_hazard`)
    moving_tracks: bool = False

    def subset(self, idx: np.ndarray) -> RingView:
        return RingView(
            self.state,
            self.rows[idx],
            self.pos[idx],
            self.sender[idx],
            self.speed[idx],
            self.motion_dir[idx],
            self.phys,
            self.moving_tracks,
        )


def _tracks_seen(
    state: RangingState, rows: np.ndarray, pos: np.ndarray, sender: np.ndarray, r_i: np.ndarray, k_i: np.ndarray
) -> tuple[np.ndarray, ...]:
    """For robots ``r_i`` (at ``rows`` of ``state``, own positions ``pos``) and the senders on
    their channels ``k_i`` (``sender`` slots): the tracks' indices (b, j), their candidates and
    validity, and the candidates' distances from the robots."""
    b, j = rows[r_i], sender[r_i, k_i]
    cand, valid = state.cand[b, j], state.valid[b, j]
    rel = cand - pos[r_i][:, None, :]
    return b, j, cand, valid, np.hypot(rel[..., 0], rel[..., 1])


def standing_ranges(
    state: RangingState, rows: np.ndarray, pos: np.ndarray, sender: np.ndarray, speed: np.ndarray, phys: PhysicalParams
) -> np.ndarray:
    """(N, 8) per physical channel: the code of the standing robot received there (-1: none),
    for N robots at ``rows`` of ``state`` with own positions ``pos`` (N, 2) in the goal frame;
    ``sender`` (N, 8) slot per channel (-1: no robot) and its ``speed`` level.

    The range is 0 when the track is not ranged (as :func:`standing_hazard` judges: more than
    ``RANGED_SPREAD`` of range), else 1 + the number of ``RANGE_EDGES`` its nearest candidate is
    beyond; ``CLEAR`` is added when the track has candidates and none of them lies within touching distance (plus
    ``MARGIN``) of the straight way to the goal: a robot parked beside the way, or beyond the
    goal, is another situation than one parked on it.
    """
    out = np.full(sender.shape, -1, dtype=np.int64)
    r_i, k_i = np.nonzero((sender >= 0) & (speed == 0))
    if r_i.size == 0:
        return out
    b, j, cand, valid, dist = _tracks_seen(state, rows, pos, sender, r_i, k_i)
    here = pos[r_i]
    spread = range_spread(cand, valid, here, dist)
    known = state.tracked[b, j] & valid.any(axis=1)
    ranged = known & (spread <= RANGED_SPREAD)
    nearest = np.where(valid, dist, np.inf).min(axis=1)
    rng_code = np.where(ranged, 1 + np.searchsorted(np.asarray(RANGE_EDGES), nearest, side="right"), 0)
    # the goal is the frame's origin: the way there is the segment from here by -here
    way = segment_distance(cand, here, -here)
    clear = known & ~(valid & (way < 2 * phys.robot_radius + MARGIN)).any(axis=1)
    out[r_i, k_i] = rng_code + CLEAR * clear
    return out


def beyond_reach(
    state: RangingState, rows: np.ndarray, pos: np.ndarray, sender: np.ndarray, reach: float
) -> np.ndarray:
    """(N, 8) per physical channel: the robot received there (``sender`` slot, -1: none) has a
    track whose every candidate lies farther than ``reach`` (m, centre to centre) from ``pos``
    (N, 2, goal frame) of the N robots at ``rows`` of ``state``.  A robot of unknown place (no
    track) is never beyond reach."""
    out = np.zeros(sender.shape, dtype=bool)
    r_i, k_i = np.nonzero(sender >= 0)
    if r_i.size == 0:
        return out
    b, j, _, valid, dist = _tracks_seen(state, rows, pos, sender, r_i, k_i)
    nearest = np.where(valid, dist, np.inf).min(axis=1)
    out[r_i, k_i] = state.tracked[b, j] & valid.any(axis=1) & (nearest > reach)
    return out


def sender_change(phys: PhysicalParams) -> float:
    """How far (m) a moving sender's move this cycle may lie from the one it reported: it
    decides anew each cycle, at most reversing a move at top speed."""
    return 2.0 * phys.max_speed * phys.cycle


def _sweep(
    view: RingView, r_i: np.ndarray, k_i: np.ndarray, move_dir: np.ndarray, speed: np.ndarray
) -> tuple[np.ndarray, ...]:
    """For deciding robots ``r_i`` and the senders on their channels ``k_i``: the senders' track
    indices (b, j), the robots' moves over ``LOOKAHEAD`` cycles (M, 2) in direction ``move_dir``
    at ``speed`` (by robot), the tracks' candidates and validity, and the candidates' distances."""
    b, j, cand, valid, dist = _tracks_seen(view.state, view.rows, view.pos, view.sender, r_i, k_i)
    length = _SPEED_MPS[speed[r_i]] * view.phys.cycle * LOOKAHEAD
    ang = move_dir[r_i] * enc.SECTOR
    ab = np.stack([length * np.cos(ang), length * np.sin(ang)], axis=1)
    return b, j, ab, cand, valid, dist


def moving_hazard(view: RingView, offset: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """(N,): the moves (direction offset, speed level) head into or beside the sector of a
    received moving robot they could touch.

    A moving robot with a track is judged by geometry, in its frame: the robot sweeps
    ``LOOKAHEAD`` cycles of its move less the sender's reported one, and a candidate that path
    comes within touching distance plus ``MARGIN`` plus :func:`sender_change` of makes the move
    a hazard, unless the move alone leads away from the candidate (whatever the sender does
    then is its own shield's business).  A moving robot without a track (one not received last
    cycle: its track ended) by the sector alone, as without ranging.
    """
    hazard = np.zeros(offset.shape[0], bool)
    move_dir = (view.motion_dir + offset) % enc.N_DIRECTIONS
    r_i, k_i = np.nonzero((view.sender >= 0) & (view.speed > 0) & (speed > 0)[:, None])
    off = (k_i - move_dir[r_i]) % enc.N_DIRECTIONS
    ahead = (off <= 1) | (off == enc.N_DIRECTIONS - 1)
    r_i, k_i = r_i[ahead], k_i[ahead]
    if r_i.size == 0:
        return hazard
    st = view.state
    b, j, own, cand, valid, dist = _sweep(view, r_i, k_i, move_dir, speed)
    here = view.pos[r_i]
    passing = segment_distance(cand, here, own - LOOKAHEAD * st.velocity[b, j])
    reach = 2 * view.phys.robot_radius + MARGIN + sender_change(view.phys)
    closer = segment_distance(cand, here, own) < dist - 1e-9
    near = (passing < reach) & closer & valid
    known = st.tracked[b, j] & valid.any(axis=1)
    np.logical_or.at(hazard, r_i, np.where(known, near.any(axis=1), True))
    return hazard


def standing_hazard(view: RingView, offset: np.ndarray, speed: np.ndarray, strict: bool) -> np.ndarray:
    """(N,): the moves (direction offset, speed level) could touch a received standing robot.

    A *ranged* track (its candidates span at most ``RANGED_SPREAD`` of range) is judged by
    geometry: some candidate within touching distance plus ``MARGIN`` of the segment the
    robot sweeps in ``LOOKAHEAD`` cycles, and nearer to it there than now.  An unranged one
    by the sector alone: ``strict`` forbids any move into its sector or beside it (restarts,
    detours), otherwise only a move of ``FAST`` (20 cm/s) or more into its sector (creeping
    closer stays allowed: it may be parked next to this robot's goal).
    """
    n = offset.shape[0]
    hazard = np.zeros(n, bool)
    standing = (view.sender >= 0) & (view.speed == 0) & (speed > 0)[:, None]
    r_i, k_i = np.nonzero(standing)
    if r_i.size == 0:
        return hazard
    move_dir = (view.motion_dir + offset) % enc.N_DIRECTIONS
    off = (k_i - move_dir[r_i]) % enc.N_DIRECTIONS
    if strict:
        sector_rule = (off <= 1) | (off == enc.N_DIRECTIONS - 1)
    else:
        sector_rule = (off == 0) & (speed[r_i] >= FAST)
    st = view.state
    b, j, ab, cand, valid, dist = _sweep(view, r_i, k_i, move_dir, speed)
    # a candidate the path comes within touching distance (+ margin) of, and closer than it is
    # now: moving away from a robot that may already be that close stays allowed (as the world
    # blocks only a move that makes an overlap new or deeper)
    passing = segment_distance(cand, view.pos[r_i], ab)
    near = (passing < 2 * view.phys.robot_radius + MARGIN) & (passing < dist - 1e-9) & valid
    spread = range_spread(cand, valid, view.pos[r_i], dist)
    ranged = st.tracked[b, j] & valid.any(axis=1) & (spread <= RANGED_SPREAD)
    np.logical_or.at(hazard, r_i, np.where(ranged, near.any(axis=1), sector_rule))
    return hazard
