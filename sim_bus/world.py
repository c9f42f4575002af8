"""The batched world model (SPEC section 1): W independent worlds, R robots each.

Everything is vectorised over the whole batch; the only Python loops run over
the substeps of a cycle and over the passes of the collision resolution.  The
sensor numbering, codes, sectors and behaviour encoding come from
:mod:`locirl_hw.encoding`; nothing here re-derives them.

State layout
------------
Internally every array keeps the world index on its *last* axis (robots
``(R, W)``, pairs ``(R, R, W)``, ...), so that numpy's inner loops run over the
whole batch and reductions over robots are slab-wise; positions are complex
numbers ``x + 1j*y`` (see :mod:`sim_bus.geometry`).  The public arrays are
*views* of that storage with the documented shapes and (W, ...) indexing:
``world.pos[w, i] = (x, y)`` writes through, and ``world.pos = array`` copies
into the storage.  They are non-contiguous views; public arrays are updated in
place by :meth:`World.step`, never rebound.  Arrays returned in
:class:`Sensing` and :class:`StepResult` are (W, ...) views too.

Arrays derived from the walls, masks, obstacle radii, active flags and headings
are cached between calls and recomputed whenever those inputs differ byte for
byte from the last call, so direct writes are always seen.

Defaults: robots at the origin, ``robot_id`` 1..R, all active, heading 0,
motion direction 0, speed 0; walls and obstacles zero-sized with their masks
**True**: a caller that allocates slots and leaves some unused must clear their
masks (the scenario loader and the curriculum do).

Sensing (:meth:`World.sense`)
-----------------------------
* Robot j is received on robot i's channel ``sectors_of_angles(bearing_ij - heading_i)``
  when ``|p_j - p_i| <= comm_range``, both are active, and the open segment
  between the centres misses every wall segment (a proper crossing; a line of
  sight that only grazes a wall's end point, or runs along the wall, is not
  blocked), every disc obstacle and every third active robot's disc (blocked
  when the segment passes strictly closer than the disc radius to the disc's
  centre, with the foot of the perpendicular strictly between the two robots;
  a body whose foot falls outside could only touch the segment by overlapping
  one of the two robots).
  It reads ``code = sensor_number(k_j, m_j)`` (k_j: j's channel holding the
  bearing j->i), j's speed level and id.  Of several robots on one channel the
  nearest wins (exact ties: the lower robot index).
* Reflections: channel k sees OBSTACLE when the nearest point of a wall segment
  or disc obstacle inside its wedge is within ``obstacle_range`` (inclusive).
  Both are computed exactly (segments clipped to the wedge by its two
  half-planes; discs by the centre-direction / edge-ray argument of
  :func:`sim_bus.geometry.wedge_disc_distance`), with the wedge taken as closed.
  Reflections are not occluded (the nearest obstacle point is what answers).
  A robot reception wins over a reflection on the same channel.
* ``transmitting`` (default all True) switches a robot's IR transmitters: a
  robot that does not transmit is not received by others (it still occludes
  and is still an obstacle to move into) and gets no reflection of its own ID.
* Large batches (more than ``dense_pairs`` robot pairs R*R*W, more than
  ``dense_robots`` robots R*W) evaluate the receptions only for the pairs in
  range and the wall reflections only for the robots near a wall line; the
  expressions are the same element by element, so the results are identical to
  the dense code (tested).  Disc reflections are always evaluated densely.
* ``ir_loss``: every channel of every robot is dropped to NONE independently
  with that probability (one ``rng.random((W, R, 8))`` draw per call when
  ``ir_loss > 0``; no draw otherwise).

Motion and contacts (:meth:`World.step`, :meth:`World.step_velocity`)
---------------------------------------------------------------------
One cycle = ``params.substeps`` substeps of ``dt = cycle/substeps``.  A robot
only ever stands on its *free trajectory* ``p0 + n*disp`` (n = moves made so
far, 0..substeps; computed as that product, never by repeated addition, so the
result does not depend on how the cycle was evaluated).  In each substep every
moving robot proposes its next move.  A move is blocked (the robot stays where
it is for that substep and tries again in the next) if it would create a new or
deeper overlap: centre distance < 2r to another active robot, or centre closer
than r to a wall segment or to a disc obstacle's edge.

* Static objects do not move, so a robot blocked by one at trajectory point n
  stays blocked there for the rest of the cycle: this is evaluated exactly as a
  cap on the robot's moves, for all robots and worlds at once.
* Robot pairs: a robot is blocked if its own move brings it closer to the
  other's proposed place; if neither move alone does but both together would
  overlap, both are blocked.  This is repeated until no blocked overlap remains
  (each pass blocks at least one more robot, so it ends).  It is evaluated
  substep by substep, only for the worlds where free motion (with the caps)
  would create such an overlap; in all others free motion is the exact answer
  (``world.fast_path = False`` evaluates every world substep by substep; the
  tests check that both agree).

Contacts are judged per control cycle.  A pair (or a robot and "the static
world": static contact is tracked per robot, not per wall) *touches* in a cycle
if a move was blocked by it at some substep (the attempted overlap) or it
actually overlaps at the start or at some substep end (only possible when it
started overlapping).  A contact *event* is a cycle in which a pair touches
that was not in contact before.  The contact then lasts while the pair keeps
touching or stays within ``contact_release`` of touching distance at the cycle
ends (``2r + contact_release`` between centres, ``r + contact_release`` to a
static object); ``contact_release`` defaults to the largest closing distance of
one substep, ``2 * max_speed * dt`` (3 cm at the defaults).  Without it, a robot
following a slower one would bump it, fall back to the gap a blocked move
leaves, catch up and bump again: one physical contact counted as many.
``in_contact`` is the contact state at the end of the cycle.  Separating and
touching again within one control cycle is the same contact.

``min_robot_gap`` / ``min_static_clearance`` are taken over the start of the
cycle and every substep end (the positions the robots actually occupied).

Goals: a robot not yet arrived whose centre is within ``goal_tolerance``
(inclusive) of its goal at the start or after any of its moves in the cycle
arrives there: it is marked ``reached``, makes no further move, its speed is
set to 0, and it stays active (sensed, sensing, an obstacle to others).  A robot
that is blocked before the point of arrival does not arrive.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from locirl_hw import encoding as enc
from locirl_hw.observation import ChannelReport, Observation, Reception, body_bearing
from locirl_hw.params import N_CHANNELS, SPEED_LEVELS, PhysicalParams

from . import geometry as geo

__all__ = ["Sensing", "StepResult", "World"]

_INF = np.inf


@dataclass
class Sensing:
    """What every physical channel k of every robot received; arrays (W, R, 8)."""

    kind: np.ndarray  # int8, Reception values (NONE/OBSTACLE/ROBOT)
    sender: np.ndarray  # int64, robot index j within the world (-1 if not ROBOT)
    sender_id: np.ndarray  # int64, robot_id of j (own id for OBSTACLE, 0 for NONE)
    code: np.ndarray  # int64, sensor code c sent by j's transmitter facing i (0 unless ROBOT)
    speed: np.ndarray  # int64, j's speed level (0 unless ROBOT)
    distance: np.ndarray  # float64, centre distance to j, or to the nearest obstacle point (inf for NONE)


@dataclass
class StepResult:
    """What happened in one control cycle."""

    new_robot_contacts: np.ndarray  # (W, R, R) bool, symmetric: pair (i, j) started a contact
    new_static_contacts: np.ndarray  # (W, R) bool: robot i started a contact with a wall/obstacle
    collided: np.ndarray  # (W, R) bool: robot i had any new contact event this cycle
    in_contact: np.ndarray  # (W, R) bool: robot i touches something at the end of the cycle
    reached_now: np.ndarray  # (W, R) bool: robot i reached its goal during this cycle
    min_robot_gap: np.ndarray  # (W,) least centre distance - 2r over robot pairs (inf if < 2 robots)
    min_static_clearance: np.ndarray  # (W,) least centre-to-static distance - r (inf if none)


class _View:
    """A public array attribute: reads give the stored (W, ...) view, writes copy into it."""

    def __set_name__(self, owner, name):
        self.name = "_v_" + name

    def __get__(self, obj, objtype=None):
        if obj is None:
            return self
        return getattr(obj, self.name)

    def __set__(self, obj, value):
        getattr(obj, self.name)[...] = value


def _complex_view(z: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """float64 (x, y) view of complex storage ``z``, axes permuted to the public order."""
    return z.view(np.float64).reshape(z.shape + (2,)).transpose(axes)


class World:
    """A batch of W independent worlds, each with up to R robots, NW wall segments, NO disc obstacles."""

    pos = _View()  # (W, R, 2) float64, world frame, m
    goal = _View()  # (W, R, 2)
    heading = _View()  # (W, R) float64, body orientation, rad (constant)
    motion_dir = _View()  # (W, R) int64, body sector 0..7
    speed = _View()  # (W, R) int64, speed level 0..3
    robot_id = _View()  # (W, R) int64
    active = _View()  # (W, R) bool
    reached = _View()  # (W, R) bool
    transmitting = _View()  # (W, R) bool: the robot's IR transmitters are on (default True)
    walls = _View()  # (W, NW, 2, 2): [w, n, 0] start, [w, n, 1] end
    wall_mask = _View()  # (W, NW) bool
    obstacle_center = _View()  # (W, NO, 2)
    obstacle_radius = _View()  # (W, NO)
    obstacle_mask = _View()  # (W, NO) bool

    def __init__(self, params: PhysicalParams, n_worlds: int, n_robots: int,
                 n_walls: int = 0, n_obstacles: int = 0, seed: int | None = None):
        if n_worlds < 1 or n_robots < 1 or n_walls < 0 or n_obstacles < 0:
            raise ValueError("World needs n_worlds >= 1, n_robots >= 1, n_walls >= 0, n_obstacles >= 0")
        W, R, NW, NO = n_worlds, n_robots, n_walls, n_obstacles
        self.params = params
        self.n_worlds, self.n_robots, self.n_walls, self.n_obstacles = W, R, NW, NO
        # storage, world index last
        self._z = np.zeros((R, W), np.complex128)
        self._goal_z = np.zeros((R, W), np.complex128)
        self._heading = np.zeros((R, W))
        self._motion_dir = np.zeros((R, W), np.int64)
        self._speed = np.zeros((R, W), np.int64)
        self._robot_id = np.repeat(np.arange(1, R + 1, dtype=np.int64)[:, None], W, axis=1)
        self._active = np.ones((R, W), bool)
        self._reached = np.zeros((R, W), bool)
        self._transmitting = np.ones((R, W), bool)
        self._walls_z = np.zeros((NW, 2, W), np.complex128)
        self._wall_mask = np.ones((NW, W), bool)
        self._obstacle_z = np.zeros((NO, W), np.complex128)
        self._obstacle_radius = np.zeros((NO, W))
        self._obstacle_mask = np.ones((NO, W), bool)
        self._v_pos = _complex_view(self._z, (1, 0, 2))
        self._v_goal = _complex_view(self._goal_z, (1, 0, 2))
        self._v_walls = _complex_view(self._walls_z, (2, 0, 1, 3))
        self._v_obstacle_center = _complex_view(self._obstacle_z, (1, 0, 2))
        for name in ("heading", "motion_dir", "speed", "robot_id", "active", "reached",
                     "transmitting", "wall_mask", "obstacle_radius", "obstacle_mask"):
            setattr(self, "_v_" + name, getattr(self, "_" + name).T)
        self.time = np.zeros(W)
        self.rng = np.random.default_rng(seed)
        #: beyond touching distance, how far a pair in contact must separate to end the contact (m)
        self.contact_release = 2.0 * params.max_speed * params.cycle / params.substeps
        #: evaluate interaction-free cycles for all substeps at once (exact; see module doc)
        self.fast_path = True
        #: batches with more robot pairs (R*R*W) than this sense through the sparse code path
        self.dense_pairs = 256
        #: batches with more robots (R*W) than this compute wall reflections sparsely
        self.dense_robots = 64
        self._contact_pair = np.zeros((R, R, W), bool)
        self._contact_static = np.zeros((R, W), bool)
        # constants
        self._not_eye = ~np.eye(R, dtype=bool)[:, :, None]
        # third bodies of a line of sight i-j: robots l != i, j, then all obstacles
        third = np.ones((R, R, R + NO, 1))
        ar = np.arange(R)
        third[ar, :, ar] = 0.0
        third[:, ar, ar] = 0.0
        self._third = third
        self._chan_col = np.arange(N_CHANNELS)[:, None, None]  # (8, 1, 1)
        self._chan_row = np.arange(N_CHANNELS)[:, None]  # (8, 1)
        self._j_col = np.arange(R)[:, None, None, None]  # (R, 1, 1, 1)
        self._e9 = np.exp(-1j * geo.edge_angles())[:, None]  # (9, 1)
        self._speed_mps = np.array(SPEED_LEVELS)
        self._ii = np.arange(R)[:, None, None]  # (R, 1, 1)
        self._ww = np.arange(W)[None, None, :]  # (1, 1, W)
        self._i_rw = (np.arange(R) * R * W)[:, None, None]  # (R, 1, 1): row i of an (R, R, W) array
        self._heading_cache = (None, None)  # heading bytes, conj edges
        self._cache = None  # see _derived
        self._steps0 = np.arange(params.substeps + 1, dtype=np.float64)[:, None, None]
        self._all_moves = np.full((R, W), params.substeps, np.int64)
        self._no_robots = np.zeros((R, W), bool)

    # --- helpers ---------------------------------------------------------------

    def note_written(self, worlds: np.ndarray) -> None:
        """Optional hint after writing new state into ``worlds`` (indices): the numpy world finds
        changes itself (:meth:`_derived`); :class:`sim_bus.compiled_world.CompiledWorld` uses it."""

    def _derived(self) -> dict:
        """Arrays derived from the active flags, the walls, the masks and the obstacle radii.

        Recomputed whenever any of those inputs differs (byte for byte) from the last
        call, so direct writes to the public arrays are always seen:

        ``pair_add`` (R, R, W) 0 for pairs of distinct active robots, inf otherwise;
        ``pair_valid`` the same as 1.0 / 0.0; ``act`` (R, W) 1.0 / 0.0; ``walls`` (a, ab,
        1/|ab|^2, 0/inf mask), (NW, W) each, or None; ``statics`` the tuple of
        :meth:`_clearance` or None; ``rad2`` (B, W) squared radii of the bodies that can
        block a line of sight (0: cannot).
        """
        key = b"".join((self._active.tobytes(), self._wall_mask.tobytes(),
                        self._walls_z.tobytes(), self._obstacle_mask.tobytes(),
                        self._obstacle_radius.tobytes()))
        cache = self._cache
        if cache is not None and cache[0] == key:
            return cache[1]
        out = self._derive(self._active, self._wall_mask, self._walls_z, self._obstacle_mask,
                           self._obstacle_radius, self._obstacle_z)
        self._cache = (key, out)
        return out

    def _derive(self, act, wall_mask, walls_z, obstacle_mask, obstacle_radius, obstacle_z) -> dict:
        """:meth:`_derived` of the given inputs (the state's arrays, or some worlds' columns of them:
        every expression is element-wise along the world axis)."""
        p = self.params
        ok = act[:, None, :] & act[None, :, :]
        ok &= self._not_eye
        out = {"pair_add": np.where(ok, 0.0, _INF), "pair_valid": ok.astype(np.float64),
               "act": act.astype(np.float64), "walls": None, "statics": None}
        if self.n_walls:
            a = walls_z[:, 0, :].copy()
            ab = walls_z[:, 1, :] - a
            out["walls"] = (a, ab, geo.inverse_square_length(ab),
                            np.where(wall_mask, 0.0, _INF))
        if self.n_walls or self.n_obstacles:
            mask = np.concatenate([wall_mask, obstacle_mask], axis=0)  # (NS, W)
            add = np.where(act[:, None, :] & mask[None, :, :], 0.0, _INF)  # (R, NS, W)
            wp = out["walls"] or (None, None, None, None)
            out["statics"] = (wp[0], wp[1], wp[2], obstacle_z, obstacle_radius, add)
        rad2 = np.where(act, p.robot_radius ** 2, 0.0)
        if self.n_obstacles:
            rad2 = np.concatenate(
                [rad2, np.where(obstacle_mask, obstacle_radius ** 2, 0.0)])
        out["rad2"] = rad2
        return out

    def _clearance(self, z: np.ndarray, st) -> np.ndarray:
        """(..., R, NS, W): distance from each centre z (..., R, W) to each wall / disc edge."""
        a, ab, inv_l2, oc, orad, add = st
        zz = z[..., None, :]
        if self.n_walls:
            c = geo.segment_distance(a - zz, ab, inv_l2)
            if self.n_obstacles:
                c = np.concatenate([c, np.abs(oc - zz) - orad], axis=-2)
        else:
            c = np.abs(oc - zz)
            c -= orad
        c += add
        return c

    @staticmethod
    def _pair_dist(z: np.ndarray, pair_add: np.ndarray) -> np.ndarray:
        """(..., R, R, W) centre distances of z (..., R, W), inf for pairs that do not count."""
        d = z[..., None, :, :] - z[..., :, None, :]
        d = np.abs(d)
        d += pair_add
        return d

    def _edges(self) -> np.ndarray:
        """(R, 9, 1, W) conjugated world-frame unit vectors of every robot's edge rays
        (cached while ``heading`` does not change)."""
        h, ce = self._heading_cache
        key = self._heading.tobytes()
        if h != key:
            h = key
            ce = self._edge_rays(self._heading)
            self._heading_cache = (h, ce)
        return ce

    def _edge_rays(self, heading: np.ndarray) -> np.ndarray:
        """(R, 9, 1, W') conjugated edge rays of robots with ``heading`` (R, W')."""
        eh = np.exp(1j * heading)
        return (np.conj(eh)[:, None, :] * self._e9)[:, :, None, :]

    # --- sensing ---------------------------------------------------------------

    def sense(self) -> Sensing:
        """What every channel of every robot receives now (SPEC 1; module doc for the details)."""
        p = self.params
        W, R, NW, NO = self.n_worlds, self.n_robots, self.n_walls, self.n_obstacles
        z = self._z
        act = self._active
        heading = self._heading
        if NO:
            bodies = np.concatenate([z, self._obstacle_z], axis=0)  # (B, W)
        else:
            bodies = z
        rel = bodies[None, :, :] - z[:, None, :]  # (R, B, W): body l relative to robot i
        dz = rel[:, :R]  # (R, R, W): [i, j] = p_j - p_i
        dist = np.abs(dz)
        ok = dist <= p.comm_range
        ok &= act[:, None, :]
        ok &= act[None, :, :]
        ok &= self._transmitting[None, :, :]
        ok &= self._not_eye
        in_range = ok.any()
        if NW:
            a, ab, inv_l2, wall_add = self._derived()["walls"]  # (NW, W)
            ra = a - z[:, None, :]  # (R, NW, W): wall start relative to robot
            # |ab| x (signed distance of each robot from each wall line); 0 for masked walls
            side = (np.conj(ab) * ra).imag
            side *= self._wall_mask
        if in_range and R * R * W > self.dense_pairs:
            kind, sender, sender_id, code, speed, distance = self._receive_sparse(
                rel, dist, ok, side if NW else None, ra if NW else None, ab if NW else None)
            has_robot = kind != 0
        elif in_range:
            d2 = dist * dist
            chan = enc.sectors_of_angles(np.arctan2(dz.imag, dz.real) - heading[:, None, :])
            cdz = np.conj(dz)[:, :, None, :]  # (R, R, 1, W)
            if R > 2 or NO:
                # occlusion of i-j by third bodies l: perpendicular distance < the body's radius
                # (radius 0 for excluded bodies), foot of the perpendicular strictly inside i-j
                rad2 = self._derived()["rad2"]
                q = rel[:, None, :, :] * cdz  # (R, R, B, W): real along i->j (x |dz|), imag across
                along = q.real
                across = q.imag
                across *= across
                d2e = d2[:, :, None, :]
                blocked = across < (self._third * rad2) * d2e
                along *= d2e - along  # > 0 iff the foot is strictly between i and j
                blocked &= along > 0
                ok &= ~blocked.any(axis=2)
            if NW:
                blk = side[:, None] * side[None, :] < 0  # (R, R, NW, W): i, j on opposite sides
                ca = (cdz * ra[:, None]).imag  # sides of the wall's ends w.r.t. the line i-j
                ca *= (cdz * (ra + ab)[:, None]).imag
                blk &= ca < 0
                ok &= ~blk.any(axis=2)
            # the nearest robot on each channel: per_chan[j, i, k] = distance if j is on i's k
            dm = np.where(ok, dist, _INF).transpose(1, 0, 2)[:, :, None, :]  # (R_j, R_i, 1, W)
            per_chan = np.where(chan.transpose(1, 0, 2)[:, :, None, :] == self._chan_row, dm, _INF)
            distance = per_chan.min(axis=0)  # (R, 8, W)
            has_robot = distance < _INF
            if per_chan.size <= 8192:  # same result (lowest j among the nearest); faster when small
                jbest = per_chan.argmin(axis=0)
            else:
                jbest = np.where(per_chan == distance, self._j_col, R - 1).min(axis=0)
            # gathers through flat indices (much cheaper than multi-array fancy indexing)
            jw = jbest * W
            jw += self._ww  # (R, 8, W): flat index of (jbest, w) in an (R, W) array
            back = chan.transpose(1, 0, 2).ravel().take(jw + self._i_rw)  # j's channel facing i
            code = enc.sensor_number(back, self._motion_dir.ravel().take(jw))
            no_robot = ~has_robot
            code[no_robot] = 0
            sender = jbest
            sender[no_robot] = -1
            sender_id = self._robot_id.ravel().take(jw)
            sender_id[no_robot] = 0
            speed = self._speed.ravel().take(jw)
            speed[no_robot] = 0
            kind = has_robot.view(np.int8) * np.int8(Reception.ROBOT)
        else:
            has_robot = None
            shape = (R, N_CHANNELS, W)
            kind = np.zeros(shape, np.int8)
            sender = np.full(shape, -1, np.int64)
            sender_id = np.zeros(shape, np.int64)
            code = np.zeros(shape, np.int64)
            speed = np.zeros(shape, np.int64)
            distance = np.full(shape, _INF)
        # reflections
        near_wall = False
        if NW:
            # broad phase: a wall can only reflect if its line is within range
            line2 = side * side
            line2 *= inv_l2
            line2 += wall_add
            near = line2 <= p.obstacle_range ** 2  # (R, NW, W)
            near_wall = near.any()
        if near_wall or NO:
            ce = self._edges()
            rd = None
            with np.errstate(invalid="ignore", divide="ignore"):
                if near_wall and R * W > self.dense_robots:
                    # only the robots near some wall line, gathered (same expressions)
                    idx = np.flatnonzero(near.any(axis=1))  # r*W + w
                    w_ = idx % W
                    NW_ = self.n_walls
                    ra_p = ra.transpose(0, 2, 1).reshape(R * W, NW_).take(idx, axis=0)
                    ab_p = ab.T.take(w_, axis=0)
                    t_proj = geo.projection_parameter(ra_p, ab_p, inv_l2.T.take(w_, axis=0))
                    ce_p = ce[:, :, 0, :].transpose(0, 2, 1).reshape(R * W, 9).take(idx, axis=0)
                    ex = (slice(None), None, slice(None), None)
                    rd_p = geo.wedge_segment_distance(ra_p[ex], (ra_p + ab_p)[ex], ab_p[ex],
                                                      t_proj[ex], ce_p[:, :, None, None])
                    rd_p += wall_add.T.take(w_, axis=0)[ex]  # (P, 8, NW, 1)
                    rd_rw = np.full((R * W, N_CHANNELS), _INF)
                    rd_rw[idx] = rd_p.min(axis=2)[:, :, 0]
                    rd = rd_rw.reshape(R, W, N_CHANNELS).transpose(0, 2, 1)
                elif near_wall:
                    t_proj = geo.projection_parameter(ra, ab, inv_l2)[:, None]
                    rd = geo.wedge_segment_distance(ra[:, None], (ra + ab)[:, None], ab, t_proj, ce)
                    rd += wall_add  # (R, 8, NW, W)
                    rd = rd.min(axis=2)
                if NO:
                    rc = rel[:, None, R:]  # (R, 1, NO, W): obstacle centres relative to robot
                    csec = enc.sectors_of_angles(np.arctan2(rc.imag, rc.real) - heading[:, None, None])
                    do = geo.wedge_disc_distance(rc, self._obstacle_radius, csec, ce, self._chan_col)
                    do += np.where(self._obstacle_mask, 0.0, _INF)
                    do = do.min(axis=2)
                    rd = do if rd is None else np.minimum(rd, do)
            refl = rd <= p.obstacle_range
            refl &= act[:, None, :]
            refl &= self._transmitting[:, None, :]
            if has_robot is not None:
                refl &= ~has_robot
            kind[refl] = Reception.OBSTACLE
            sender_id = np.where(refl, self._robot_id[:, None, :], sender_id)
            distance = np.where(refl, rd, distance)
        if p.ir_loss > 0.0:
            drop = self.rng.random((W, R, N_CHANNELS)) < p.ir_loss
            drop = drop.transpose(1, 2, 0)
            kind[drop] = Reception.NONE
            sender[drop] = -1
            sender_id[drop] = 0
            code[drop] = 0
            speed[drop] = 0
            distance[drop] = _INF
        t = (2, 0, 1)
        return Sensing(kind.transpose(t), sender.transpose(t), sender_id.transpose(t),
                       code.transpose(t), speed.transpose(t), distance.transpose(t))

    def _receive_sparse(self, rel, dist, ok, side, ra, ab):
        """The robot receptions of :meth:`sense` for the candidate pairs only (large batches).

        Evaluates exactly the same element-wise expressions as the dense code, on the
        pairs ``ok`` (in range, both active) gathered into flat arrays; the nearest
        sender per channel is found with a scatter-minimum.  Returns kind, sender,
        sender_id, code, speed and distance as (R, 8, W) arrays.
        """
        R, W, NO = self.n_robots, self.n_worlds, self.n_obstacles
        z = self._z
        flat = np.flatnonzero(ok)  # (i*R + j)*W + w
        w_ = flat % W
        ij = flat // W
        j_ = ij % R
        i_ = ij // R
        iw = i_ * W + w_
        jw = j_ * W + w_
        zf = z.ravel()
        zi = zf.take(iw)
        zj = zf.take(jw)
        dz = zj - zi
        dp = dist.ravel().take(flat)
        keep = np.ones(flat.size, bool)
        cdz = np.conj(dz)
        if R > 2 or NO:
            bodies_t = np.concatenate([z, self._obstacle_z]).T if NO else z.T  # (W, B)
            relp = bodies_t.take(w_, axis=0) - zi[:, None]  # (P, B)
            q = relp * cdz[:, None]
            along = q.real
            across = q.imag
            across *= across
            d2 = dp * dp
            d2e = d2[:, None]
            rad = self._third[i_, j_, :, 0] * self._derived()["rad2"].T.take(w_, axis=0)
            blocked = across < rad * d2e
            along *= d2e - along
            blocked &= along > 0
            keep &= ~blocked.any(axis=1)
        if side is not None:
            NW = self.n_walls
            side_rw = side.transpose(0, 2, 1).reshape(R * W, NW)
            blk = side_rw.take(iw, axis=0) * side_rw.take(jw, axis=0) < 0
            ra_rw = ra.transpose(0, 2, 1).reshape(R * W, NW)
            ra_p = ra_rw.take(iw, axis=0)
            ca = (cdz[:, None] * ra_p).imag
            ca *= (cdz[:, None] * (ra_p + ab.T.take(w_, axis=0))).imag
            blk &= ca < 0
            keep &= ~blk.any(axis=1)
        if not keep.all():
            flat, i_, j_, w_, iw, jw, zi, zj, dz, dp = (
                x[keep] for x in (flat, i_, j_, w_, iw, jw, zi, zj, dz, dp))
        hf = self._heading.ravel()
        chan_ij = enc.sectors_of_angles(np.arctan2(dz.imag, dz.real) - hf.take(iw))
        back = zi - zj  # j -> i, the same subtraction the dense code makes
        chan_ji = enc.sectors_of_angles(np.arctan2(back.imag, back.real) - hf.take(jw))
        key = i_ * N_CHANNELS
        key += chan_ij
        key *= W
        key += w_  # flat index into (R, 8, W)
        n = R * N_CHANNELS * W
        distance = np.full(n, _INF)
        np.minimum.at(distance, key, dp)
        jcand = np.where(dp == distance.take(key), j_, R)
        jbest = np.full(n, R, np.int64)
        np.minimum.at(jbest, key, jcand)
        win = j_ == jbest.take(key)
        kw = key[win]
        jww = jw[win]
        shape = (R, N_CHANNELS, W)
        kind = np.zeros(n, np.int8)
        kind[kw] = Reception.ROBOT
        sender = np.full(n, -1, np.int64)
        sender[kw] = j_[win]
        code = np.zeros(n, np.int64)
        code[kw] = enc.sensor_number(chan_ji[win], self._motion_dir.ravel().take(jww))
        sender_id = np.zeros(n, np.int64)
        sender_id[kw] = self._robot_id.ravel().take(jww)
        speed = np.zeros(n, np.int64)
        speed[kw] = self._speed.ravel().take(jww)
        return (kind.reshape(shape), sender.reshape(shape), sender_id.reshape(shape),
                code.reshape(shape), speed.reshape(shape), distance.reshape(shape))

    # --- motion ----------------------------------------------------------------

    def step(self, behaviour: np.ndarray) -> StepResult:
        """Execute one behaviour (W, R) ints 0..31 per robot for one control cycle.

        Sets ``motion_dir = new_motion_direction(motion_dir, b)`` and
        ``speed = behaviour_speed(b)`` for active robots that have not reached
        their goal (reached robots: speed 0; inactive robots: untouched, never
        move), integrates the cycle in ``params.substeps`` substeps (module doc)
        and advances ``time`` by ``params.cycle``.
        """
        p = self.params
        S = p.substeps
        W, R = self.n_worlds, self.n_robots
        b = np.asarray(behaviour)
        if b.shape != (W, R) or b.dtype.kind not in "iu":
            raise ValueError(f"behaviour must be integers of shape {(W, R)}, got {b.dtype} {b.shape}")
        if b.dtype != np.int64:
            b = b.astype(np.int64)
        if (b.view(np.uint64) >= enc.N_BEHAVIOURS).any():  # negative values wrap to huge ones
            raise ValueError("behaviour must hold integers 0..31")
        b = b.T
        live = self._active & ~self._reached
        np.copyto(self._motion_dir, enc.new_motion_direction(self._motion_dir, b), where=live)
        np.copyto(self._speed, enc.behaviour_speed(b), where=live)
        self._speed[self._reached] = 0
        disp = np.exp(1j * (self._heading + self._motion_dir * enc.SECTOR))
        disp *= self._speed_mps[self._speed] * (p.cycle / S)
        disp *= live
        return self._integrate(disp, None, live)

    def step_velocity(self, velocity: np.ndarray) -> StepResult:
        """Move every robot with given world-frame velocities (m/s) for one control cycle.

        ``velocity`` is (W, R, 2), constant over the cycle, or (S, W, R, 2), one per
        substep (S = ``params.substeps``).  The hardware-in-the-loop simulator drives
        the world this way (its emulated bases turn wheel speeds into velocities).
        Blocking, contacts and arrivals are those of :meth:`step` (module doc): a robot
        makes the substep moves of its velocity in order, a blocked move is tried again
        in the next substep; with a constant velocity equal to a behaviour's, the result
        is exactly that of :meth:`step`.  ``motion_dir`` and ``speed`` (what sensing
        reports) are left to the caller; inactive and reached robots do not move, and
        robots that reach their goal get speed 0.  Advances ``time`` by ``params.cycle``.
        """
        p = self.params
        S = p.substeps
        W, R = self.n_worlds, self.n_robots
        v = np.asarray(velocity, dtype=np.float64)
        if v.shape not in ((W, R, 2), (S, W, R, 2)) or not np.isfinite(v).all():
            raise ValueError(f"velocity must be finite, of shape {(W, R, 2)} or {(S, W, R, 2)}, "
                             f"got {v.shape}")
        live = self._active & ~self._reached
        dz = v[..., 0] + 1j * v[..., 1]
        if dz.ndim == 2:
            disp = dz.T * (p.cycle / S)
            disp *= live
            return self._integrate(disp, None, live)
        moves = dz.transpose(0, 2, 1) * (p.cycle / S)  # (S, R, W)
        moves *= live
        path = np.zeros((S + 1, R, W), np.complex128)
        np.cumsum(moves, axis=0, out=path[1:])
        return self._integrate(None, path, live)

    def _integrate(self, disp, path, live) -> StepResult:
        """One cycle of motion along the free trajectories (module doc).

        Either ``disp`` (R, W), the same move in every substep (trajectory point n is
        ``p0 + n*disp``), or ``path`` (S+1, R, W), the trajectory points relative to
        ``p0``; ``live`` (R, W) the robots that may move and arrive.
        """
        p = self.params
        S = p.substeps
        r = p.robot_radius
        two_r = 2.0 * r
        W, R = self.n_worlds, self.n_robots
        steps = self._steps0  # (S+1, 1, 1): the free trajectory p0 + n*disp, n = 0..S
        z0 = self._z
        if path is None:
            def capped(cap):
                zs = np.minimum(steps, cap) * disp
                zs += z0
                return zs
            zs = steps * disp
            zs += z0
            mover = live & (disp != 0)
        else:
            steps_i = self._steps0.astype(np.int64)
            ii, ww = self._ii[:, :, 0], self._ww[0]

            def capped(cap):
                return path[np.minimum(steps_i, cap), ii, ww] + z0
            zs = path + z0
            mover = live & (path[1:] != path[:-1]).any(axis=0)
        # arrivals: a robot stops at the first trajectory point within tolerance
        near = np.abs(zs - self._goal_z) <= p.goal_tolerance  # (S+1, R, W)
        near &= live
        cap = self._all_moves.copy()  # (R, W): moves a robot can make in this cycle
        arrives = None
        if near.any():
            arrives = near.any(axis=0)
            cap[arrives] = near.argmax(axis=0)[arrives]
            zs = capped(cap)
        acap = cap
        # static objects: they do not move, so a robot blocked by one at trajectory point n
        # stays blocked there for the rest of the cycle: a cap on its moves, exactly
        derived = self._derived()
        st = derived["statics"]
        sblock = None
        if st is not None:
            c = self._clearance(zs, st)  # (S+1, R, NS, W)
            bs = c[1:] < np.minimum(c[:-1], r)  # move n -> n+1 blocked (S, R, NS, W)
            if bs.any():
                bs = bs.any(axis=2)
                first = np.where(bs.any(axis=0), bs.argmax(axis=0), S)
                sblock = first < acap  # robots stopped by a wall/obstacle before any arrival
                cap = np.minimum(acap, first)
                zs = capped(cap)
                c = self._clearance(zs, st)
            cm = c.min(axis=2)  # (S+1, R, W)
        pair_add = derived["pair_add"]
        d = self._pair_dist(zs, pair_add)  # (S+1, R, R, W)
        # robot pairs: free motion (with the caps) is exact unless some move creates a new
        # or deeper overlap; only the worlds where one does are resolved substep by substep
        hits = d[1:] < np.minimum(d[:-1], two_r)  # (S, R, R, W): free move s -> s+1
        if hits.any():
            hits = hits.any(axis=(1, 2))  # (S, W)
            need = hits.any(axis=0)
        else:
            need = None
        dmin = d.min(axis=0)
        if self.fast_path and need is None:
            # free motion with the caps: every robot made all its moves; beyond its cap a
            # trajectory repeats its last point, so the last point is where it ends
            cnt = cap
            d_end = d[S]
            z = zs[S]
            touched = dmin < two_r
            if st is not None:
                visited = cm.min(axis=0)  # (R, W) least clearance over the points visited
                cm_end = cm[S]
                att_s = sblock
        else:
            if need is None:  # no conflict anywhere (only reached with fast_path False)
                need = np.ones(W, bool)
                hits = np.zeros((S, W), bool)
            idx = slice(None) if (not self.fast_path or need.all()) else np.flatnonzero(need)
            cnt = cap.copy()
            att_p = np.zeros((R, R, W), bool)
            att_s = np.zeros((R, W), bool) if sblock is None else sblock.copy()
            d_end = d[S].copy()
            # before the first substep with a conflict in any of these worlds, free motion holds
            s0 = int(hits[:, idx].any(axis=1).argmax())
            part = self._resolve(zs[..., idx], d[..., idx], s0, cap[:, idx],
                                 mover[:, idx], pair_add[..., idx],
                                 None if sblock is None else sblock[:, idx],
                                 None if sblock is None else first[:, idx])
            for full, sub in zip((cnt, att_p, att_s, dmin, d_end), part):
                full[..., idx] = sub
            ii, ww = self._ii[:, :, 0], self._ww[0]
            z = zs[cnt, ii, ww]
            touched = att_p
            touched |= dmin < two_r
            if st is not None:
                visited = np.where(steps <= cnt, cm, _INF).min(axis=0)
                cm_end = cm[cnt, ii, ww]
        self._z[...] = z
        # contacts (module doc): touching at some point of the cycle, released beyond the margin
        new_p = touched & ~self._contact_pair
        touched |= self._contact_pair
        touched &= d_end < two_r + self.contact_release
        self._contact_pair = touched
        gap = dmin.min(axis=(0, 1)) - two_r
        if st is not None:
            ts = visited < r
            if att_s is not None:
                ts |= att_s
            new_s = ts & ~self._contact_static
            ts |= self._contact_static
            ts &= cm_end < r + self.contact_release
            self._contact_static = ts
            clearance = visited.min(axis=0) - r
        else:
            new_s = np.zeros((R, W), bool)
            self._contact_static[...] = False
            clearance = np.full(W, _INF)
        reached_now = self._no_robots.copy() if arrives is None else arrives & (cnt >= acap)
        self._reached |= reached_now
        self._speed[reached_now] = 0
        self.time += p.cycle
        if new_p.any():
            collided = new_p.any(axis=1)
            collided |= new_s
        else:
            collided = new_s.copy()
        in_contact = self._contact_pair.any(axis=1)
        in_contact |= self._contact_static
        return StepResult(
            new_robot_contacts=new_p.transpose(2, 0, 1),
            new_static_contacts=new_s.T,
            collided=collided.T,
            in_contact=in_contact.T,
            reached_now=reached_now.T,
            min_robot_gap=gap,
            min_static_clearance=clearance,
        )

    def _resolve(self, zs, d_all, s0, cap, mover, pair_add, sblock, first):
        """Robot-robot blocking substep by substep (module doc), for a batch of worlds.

        ``zs`` (S+1, R, W') the capped trajectory points, ``d_all`` the pair distances along
        them, ``s0`` a substep before which free motion holds in all these worlds,
        ``cap`` the moves each robot may make at most, ``mover`` robots with a move to
        make, ``sblock``/``first`` the robots stopped by a static object and where (or
        None).  Returns the moves made, the attempted robot-robot overlaps, the
        attempted static overlaps, the least pair distances over the substep ends and
        the pair distances at the end.
        """
        two_r = 2.0 * self.params.robot_radius
        R, Wp = cap.shape
        ii = self._ii[:, :, 0]  # (R, 1)
        ww = np.arange(Wp)[None, :]
        cnt = np.minimum(cap, s0)  # the free moves of substeps 0 .. s0-1
        att_p = np.zeros((R, R, Wp), bool)
        att_s = np.zeros((R, Wp), bool)
        if sblock is not None:
            att_s |= sblock & (first < s0)  # stopped by a static object in those substeps
        d_prev = d_all[s0]
        dmin = d_all[:s0 + 1].min(axis=0)
        for _ in range(s0, self.params.substeps):
            if sblock is not None:
                att_s |= sblock & (cnt == first)
            moving = mover & (cnt < cap)
            thr = np.minimum(d_prev, two_r)  # a move into a new or deeper overlap is blocked
            zc = zs[cnt, ii, ww]  # where the robots are
            while True:
                tc = cnt + moving
                zt = zs[tc, ii, ww]  # where they would be
                d = self._pair_dist(zt, pair_add)
                hit_p = d < thr
                if not hit_p.any():
                    break
                # a robot is blocked if its own move brings it closer to the other's new place;
                # a pair where neither move alone does (but both together do) blocks both
                blame = np.abs(zt[None, :, :] - zc[:, None, :])  # [i, j]: i stays, j moves
                blame += pair_add
                blame = d < blame
                blame &= hit_p
                hit = blame.any(axis=1)
                neither = hit_p & ~(blame | blame.transpose(1, 0, 2))
                hit |= neither.any(axis=1)
                hit &= moving
                if not hit.any():
                    break
                att_p |= hit_p
                moving &= ~hit
            if not moving.any():
                # nobody moved: the next substeps start from the same state with the same
                # proposals, so they end the same way (a standstill, e.g. robots pushing)
                if sblock is not None:
                    att_s |= sblock & (cnt == first)
                break
            cnt = tc
            d_prev = d
            np.minimum(dmin, d, out=dmin)
        return cnt, att_p, att_s, dmin, d_prev

    def reset_contacts(self, worlds_mask) -> None:
        """Forget the contact state of the worlds selected by ``worlds_mask`` (bool (W,) or indices)."""
        self._contact_pair[..., worlds_mask] = False
        self._contact_static[..., worlds_mask] = False

    # --- evaluation and the per-robot view ------------------------------------------

    def distances(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d_w, d_r, d_g), each (W, R): the SPEC 3 evaluation terms at the current state.

        ``d_w``: sum over (unmasked) walls and obstacles of min(distance from the centre
        to the object's nearest point, ``obstacle_range``); ``d_r``: sum over the other
        active robots of min(centre distance, ``comm_range``) (occlusion does not
        matter here); ``d_g``: distance to the goal.  All three are 0 for inactive robots.
        """
        p = self.params
        z = self._z
        derived = self._derived()
        act = derived["act"]  # (R, W) 1.0 / 0.0
        d = np.abs(z[None, :, :] - z[:, None, :])  # (R, R, W)
        np.minimum(d, p.comm_range, out=d)
        d *= derived["pair_valid"]
        d_r = d.sum(axis=1)
        d_w = np.zeros(z.shape)
        if self.n_walls:
            a, ab, inv_l2, _ = derived["walls"]
            c = geo.segment_distance(a - z[:, None, :], ab, inv_l2)
            np.minimum(c, p.obstacle_range, out=c)
            c *= self._wall_mask
            d_w += c.sum(axis=1)
        if self.n_obstacles:
            c = np.abs(self._obstacle_z - z[:, None, :])
            c -= self._obstacle_radius
            np.maximum(c, 0.0, out=c)
            np.minimum(c, p.obstacle_range, out=c)
            c *= self._obstacle_mask
            d_w += c.sum(axis=1)
        d_w *= act
        d_g = np.abs(self._goal_z - z)
        d_g *= act
        return d_w.T, d_r.T, d_g.T

    def observation(self, w: int, i: int, sensing: Sensing) -> Observation:
        """Robot i of world w as its controller sees it (goal bearing in the body frame, true pose)."""
        kind = sensing.kind[w, i].tolist()
        sid = sensing.sender_id[w, i].tolist()
        code = sensing.code[w, i].tolist()
        spd = sensing.speed[w, i].tolist()
        channels = tuple(ChannelReport(Reception(kind[k]), sid[k], code[k], spd[k])
                         for k in range(N_CHANNELS))
        g = complex(self._goal_z[i, w] - self._z[i, w])
        return Observation(channels=channels, motion_dir=int(self._motion_dir[i, w]),
                           speed=int(self._speed[i, w]),
                           goal_bearing=body_bearing(g.real, g.imag, float(self._heading[i, w])),
                           goal_distance=abs(g))
