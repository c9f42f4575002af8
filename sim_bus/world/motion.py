"""Motion and contacts: one control cycle (:meth:`sim_bus.world.World.step`, ``step_velocity``).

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

import numba
import numpy as np

from locirl_hw import encoding as enc
from locirl_hw import geometry as geo

from .. import world_kernels as kernels
from .kept import KeptState
from .records import StepResult
from .state import WorldState

__all__ = ["NumpyMotion", "CompiledMotion"]

_INF = np.inf


class NumpyMotion(WorldState):
    """Motion in numpy (the reference; also the path of per-substep velocities)."""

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
        b = self._behaviours(behaviour).T
        live = self._active & ~self._reached
        np.copyto(self._motion_dir, enc.new_motion_direction(self._motion_dir, b), where=live)
        np.copyto(self._speed, enc.behaviour_speed(b), where=live)
        self._speed[self._reached] = 0
        disp = np.exp(1j * (self._heading + self._motion_dir * enc.SECTOR))
        disp *= self._speed_mps[self._speed] * (p.cycle / S)
        disp *= live
        return self._integrate(disp, None, live)

    def _behaviours(self, behaviour: np.ndarray) -> np.ndarray:
        """``behaviour`` checked: int64 (W, R), values 0..31."""
        W, R = self.n_worlds, self.n_robots
        b = np.asarray(behaviour)
        if b.shape != (W, R) or b.dtype.kind not in "iu":
            raise ValueError(f"behaviour must be integers of shape {(W, R)}, got {b.dtype} {b.shape}")
        if b.dtype != np.int64:
            b = b.astype(np.int64)
        if (b.view(np.uint64) >= enc.N_BEHAVIOURS).any():  # negative values wrap to huge ones
            raise ValueError("behaviour must hold integers 0..31")
        return b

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
            raise ValueError(f"velocity must be finite, of shape {(W, R, 2)} or {(S, W, R, 2)}, got {v.shape}")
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
            part = self._resolve(
                zs[..., idx],
                d[..., idx],
                s0,
                cap[:, idx],
                mover[:, idx],
                pair_add[..., idx],
                None if sblock is None else sblock[:, idx],
                None if sblock is None else first[:, idx],
            )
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
        dmin = d_all[: s0 + 1].min(axis=0)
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


class CompiledMotion(NumpyMotion, KeptState):
    """Motion through :func:`sim_bus.world_kernels.integrate` (one displacement per substep)."""

    def step(self, behaviour: np.ndarray) -> StepResult:
        """As :meth:`NumpyMotion.step`; the new directions, speeds and moves in one kernel where its
        exponential is numpy's (:func:`sim_bus.world_kernels.exp_matches_numpy`)."""
        if not kernels.exp_matches_numpy():
            return super().step(behaviour)
        p = self.params
        b = self._behaviours(behaviour).T
        disp = np.empty(b.shape, np.complex128)
        live = np.empty(b.shape, bool)
        kernels.behaviour_moves(
            b,
            self._active,
            self._reached,
            self._motion_dir,
            self._speed,
            self._heading,
            self._speed_mps,
            p.cycle / p.substeps,
            disp,
            live,
        )
        return self._integrate(disp, None, live)

    def _integrate(self, disp, path, live) -> StepResult:
        if path is not None:  # per-substep velocities (the HIL simulator): the numpy code
            return super()._integrate(disp, path, live)
        p = self.params
        W, R = self.n_worlds, self.n_robots
        d, walls, discs = self._statics_args()
        if self.n_walls or self.n_obstacles:
            static_add = d["statics"][5]
        else:
            static_add = np.zeros((R, 0, W))
        new_p = np.empty((W, R, R), bool)
        new_s = np.empty((W, R), bool)
        reached_now = np.empty((W, R), bool)
        in_contact = np.empty((W, R), bool)
        collided = np.empty((W, R), bool)
        gap = np.empty(W)
        clearance = np.empty(W)
        with kernels.threads_for(self.n_worlds):
            kernels.integrate(
                self._z,
                disp,
                live,
                self._goal_z,
                p.substeps,
                p.goal_tolerance,
                p.robot_radius,
                self.contact_release,
                self.fast_path,
                walls[0],
                walls[1],
                walls[2],
                *discs[:2],
                static_add,
                d["pair_add"],
                self._contact_pair,
                self._contact_static,
                new_p,
                new_s,
                reached_now,
                in_contact,
                collided,
                gap,
                clearance,
                numba.get_num_threads(),
            )
        rn = reached_now.T
        self._reached |= rn
        self._speed[rn] = 0
        self.time += p.cycle
        return StepResult(
            new_robot_contacts=new_p,
            new_static_contacts=new_s,
            collided=collided,
            in_contact=in_contact,
            reached_now=reached_now,
            min_robot_gap=gap,
            min_static_clearance=clearance,
        )
