"""Sensing: what every channel of every robot receives (:meth:`sim_bus.world.World.sense`).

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
  :func:`locirl_hw.geometry.wedge_disc_distance`), with the wedge taken as closed.
  Reflections are not occluded (the nearest obstacle point is what answers).
  A robot reception wins over a reflection on the same channel.
* ``transmitting`` (default all True) switches a robot's IR transmitters: a
  robot that does not transmit is not received by others (it still occludes
  and is still an obstacle to move into) and gets no reflection of its own ID.
* Large batches (more than ``dense_pairs`` robot pairs R*R*W, more than
  ``dense_robots`` robots R*W) evaluate the receptions only for the pairs in
  range and the wall reflections only for the robots near a wall line; the
  expressions are the same element by element, so the results are identical to
  the dense code (tested).  Disc reflections are always evaluated densely.  (The numpy
  code; the compiled kernels sense world by world.)
* ``ir_loss``: every channel of every robot is dropped to NONE independently
  with that probability (one ``rng.random((W, R, 8))`` draw per call when
  ``ir_loss > 0``; no draw otherwise).
"""

from __future__ import annotations

import numba
import numpy as np

from locirl_hw import encoding as enc
from locirl_hw import geometry as geo
from locirl_hw.observation import Reception
from locirl_hw.params import N_CHANNELS

from .. import world_kernels as kernels
from .kept import KeptState
from .records import Sensing
from .state import WorldState

__all__ = ["NumpySensing", "CompiledSensing"]

_INF = np.inf
_NO_BEARINGS = np.zeros((0, 0, 0))  # the bearings the kernels take themselves (own_atan)


class NumpySensing(WorldState):
    """Sensing in numpy (the reference)."""

    def sense(self) -> Sensing:
        """What every channel of every robot receives now (module doc for the details)."""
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
                rel, dist, ok, side if NW else None, ra if NW else None, ab if NW else None
            )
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
            near = line2 <= p.obstacle_range**2  # (R, NW, W)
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
                    rd_p = geo.wedge_segment_distance(
                        ra_p[ex], (ra_p + ab_p)[ex], ab_p[ex], t_proj[ex], ce_p[:, :, None, None]
                    )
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
            assert rd is not None  # near a wall or with discs: one of the branches above set it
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
        return Sensing(
            kind.transpose(t),
            sender.transpose(t),
            sender_id.transpose(t),
            code.transpose(t),
            speed.transpose(t),
            distance.transpose(t),
        )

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
            flat, i_, j_, w_, iw, jw, zi, zj, dz, dp = (x[keep] for x in (flat, i_, j_, w_, iw, jw, zi, zj, dz, dp))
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
        return (
            kind.reshape(shape),
            sender.reshape(shape),
            sender_id.reshape(shape),
            code.reshape(shape),
            speed.reshape(shape),
            distance.reshape(shape),
        )


class CompiledSensing(KeptState):
    """Sensing through :func:`sim_bus.world_kernels.sense` (the numpy code's results, bit for bit)."""

    def sense(self) -> Sensing:
        """As :meth:`NumpySensing.sense` (compiled; ``ir_loss`` drawn as there)."""
        args, out = self._sense_args()
        with kernels.threads_for(self.n_worlds):
            kernels.sense(*args, *out, numba.get_num_threads())  # type: ignore[call-arg]  # numba's stub
        return self._lose(out)

    def sense_and_distances(
        self, pos_then: np.ndarray | None = None
    ) -> tuple[Sensing, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """:meth:`sense` and :meth:`~sim_bus.world.evaluation.NumpyEvaluation.distances` of the
        same state in one parallel loop, and with ``pos_then`` (W, R, 2) each robot's d_r had it
        stood at ``pos_then`` while the others are where they are now (the trainer's credit of
        a robot's own move; None: not computed).  Equal to the separate calls bit for bit."""
        W, R = self.n_worlds, self.n_robots
        if W == 1:  # a single world's distances are numpy's (CompiledEvaluation.distances)
            then1 = None
            if pos_then is not None:
                then1 = np.empty((W, R))
                kernels.robot_distance_sum(pos_then, self.pos, self.active, self.params.comm_range, then1)
            return (self.sense(), *self.distances(), then1)  # type: ignore[attr-defined]
        args, out = self._sense_args()
        d = self._derived()
        d_w, d_r, d_g = np.empty((W, R)), np.empty((W, R)), np.empty((W, R))
        then = np.empty((W, R)) if pos_then is not None else np.empty((0, 0))
        p_then = pos_then if pos_then is not None else np.empty((0, R, 2))
        with kernels.threads_for(self.n_worlds):
            kernels.sense_and_distances(  # type: ignore[call-arg]  # numba's stub
                *args,
                *out,
                self._goal_z,
                d["pair_valid"],
                d_w,
                d_r,
                d_g,
                p_then,
                self.pos,
                self.active,
                then,
                numba.get_num_threads(),
            )
        return self._lose(out), d_w, d_r, d_g, (then if pos_then is not None else None)

    def _sense_args(self) -> tuple[list, list]:
        """The inputs of :func:`sim_bus.world_kernels.sense` and its (W, R, 8) outputs, allocated."""
        p = self.params
        W, R, NO = self.n_worlds, self.n_robots, self.n_obstacles
        z = self._z
        d, walls, discs = self._statics_args()
        own_atan = kernels.atan2_matches_numpy()
        if own_atan:  # the kernel takes the bearings it reads, numpy's bit for bit
            bearing = obst_bearing = _NO_BEARINGS
        else:
            # bearings need arctan2: computed by numpy as NumpySensing.sense computes them (module doc
            # of world_kernels), for every pair and every disc centre; the kernel takes their sectors
            dz = z[None, :, :] - z[:, None, :]
            bearing = np.arctan2(dz.imag, dz.real)
            if NO:
                rc = self._obstacle_z[None, :, :] - z[:, None, :]
                obst_bearing = np.arctan2(rc.imag, rc.real)
            else:
                obst_bearing = np.zeros((R, 0, W))
        edges = self._edges()[:, :, 0, :] if (self.n_walls or NO) else np.zeros((R, 9, W), np.complex128)
        shape = (W, R, N_CHANNELS)
        out = [
            np.empty(shape, np.int8),
            np.empty(shape, np.int64),
            np.empty(shape, np.int64),
            np.empty(shape, np.int64),
            np.empty(shape, np.int64),
            np.empty(shape),
        ]
        args = [
            z,
            self._active,
            self._transmitting,
            bearing,
            self._heading,
            self._motion_dir,
            self._speed,
            self._robot_id,
            p.comm_range,
            p.obstacle_range,
            p.obstacle_range**2,
            d["rad2"],
            *discs,
            obst_bearing,
            *walls,
            edges,
            own_atan,
        ]
        return args, out

    def _lose(self, out: list) -> Sensing:
        """The kernel's outputs as :class:`Sensing`, with ``ir_loss`` drawn and applied as in numpy."""
        kind, sender, sender_id, code, speed, distance = out
        p = self.params
        if p.ir_loss > 0.0:
            drop = self.rng.random((self.n_worlds, self.n_robots, N_CHANNELS)) < p.ir_loss
            kind[drop] = Reception.NONE
            sender[drop] = -1
            sender_id[drop] = 0
            code[drop] = 0
            speed[drop] = 0
            distance[drop] = np.inf
        return Sensing(kind, sender, sender_id, code, speed, distance)
