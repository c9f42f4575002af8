"""The world model with its hot paths compiled (:mod:`sim_bus.world_kernels`).

:class:`CompiledWorld` is a :class:`sim_bus.world.World` whose :meth:`sense`,
:meth:`step` and :meth:`distances` run compiled kernels, one world per iteration of
a parallel loop (numba's threads, one per core), with results equal bit for bit to
the numpy code's (tested); everything else (state, views, ``step_velocity``, the
per-robot observation) is the numpy world's.  The trainer uses it; the first call
compiles the kernels (cached on disk afterwards).
"""
from __future__ import annotations

import numpy as np

from locirl_hw.observation import Reception
from locirl_hw.params import N_CHANNELS

from . import world_kernels as kernels
from .world import Sensing, StepResult, World


class CompiledWorld(World):
    """A :class:`World` whose sensing, motion and evaluation terms are compiled kernels.

    Equal to the numpy world bit for bit where :func:`sim_bus.world_kernels.matches_numpy`
    holds (numpy's FMA loops; the trainer checks it and falls back to numpy), for finite
    states (a NaN the numpy world would carry into a sum or a minimum can come out finite
    here) and, for wall reflections, in batches of more than ``dense_robots`` robots
    (module doc of :mod:`sim_bus.world_kernels`).

    Its derived arrays and edge rays are also kept up to date world by world: the trainer
    writes a new episode into a few worlds of the batch nearly every cycle, and the numpy
    world recomputes them for the whole batch whenever any world changed.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._kept_derived = None  # (byte key of the inputs kept, copies of them, the derived arrays)
        self._kept_edges = None  # (byte key of the headings kept, a copy of them, the edge rays)

    def _padded(self, cols: np.ndarray) -> np.ndarray:
        """``cols``, a single world widened to two (insurance: numpy could pick other loops for a
        single column; our trials saw no difference)."""
        if cols.size == 1 and self.n_worlds > 1:
            c = int(cols[0])
            return np.array([c, c + 1] if c + 1 < self.n_worlds else [c - 1, c])
        return cols

    def _changed_worlds(self, now: tuple, kept: list) -> np.ndarray:
        """Indices of the worlds whose columns differ, bit for bit (-0.0 against 0.0 too, as the
        numpy world's byte key), between ``now`` and ``kept`` (:meth:`_padded`)."""
        W = self.n_worlds
        changed = np.zeros(W, dtype=bool)
        for x, y in zip(now, kept):
            if not x.size:
                continue
            if x.dtype.kind == "c":
                parts = ((x.real, y.real), (x.imag, y.imag))
            else:
                parts = ((x, y),)
            for u, v in parts:
                if u.dtype.kind == "f":
                    u, v = u.view(np.int64), v.view(np.int64)
                changed |= (u != v).reshape(-1, W).any(axis=0)
        return self._padded(np.flatnonzero(changed))

    def _derived_inputs(self) -> tuple:
        return (self._active, self._wall_mask, self._walls_z, self._obstacle_mask, self._obstacle_radius)

    def _derived(self) -> dict:
        now = self._derived_inputs()
        key = b"".join(x.tobytes() for x in now)  # as the numpy world's: nothing changed, nothing to do
        if self._kept_derived is None:
            out = self._derive(*now, self._obstacle_z)
            self._kept_derived = (key, [x.copy() for x in now], out)
            return out
        last, kept, out = self._kept_derived
        if key != last:
            self._update_derived(self._changed_worlds(now, kept))
            self._kept_derived = (key, kept, out)
        return out

    def _update_derived(self, cols: np.ndarray) -> None:
        """Recompute the derived arrays of worlds ``cols`` and keep their inputs."""
        if not cols.size:
            return
        now = self._derived_inputs()
        _, kept, out = self._kept_derived
        part = self._derive(*(x[..., cols] for x in now), self._obstacle_z[..., cols])
        for name in ("pair_add", "pair_valid", "act", "rad2"):
            out[name][..., cols] = part[name]
        if out["walls"] is not None:  # the statics share the walls' first three arrays
            for full, sub in zip(out["walls"], part["walls"]):
                full[..., cols] = sub
        if out["statics"] is not None:  # [3] and [4] are the state's own arrays
            out["statics"][5][..., cols] = part["statics"][5]
        for x, y in zip(now, kept):
            y[..., cols] = x[..., cols]

    def _edges(self) -> np.ndarray:
        key = self._heading.tobytes()
        if self._kept_edges is None:
            self._kept_edges = (key, self._heading.copy(), self._edge_rays(self._heading))
            return self._kept_edges[2]
        last, kept, ce = self._kept_edges
        if key != last:
            self._update_edges(self._changed_worlds((self._heading,), [kept]))
            self._kept_edges = (key, kept, ce)
        return ce

    def _update_edges(self, cols: np.ndarray) -> None:
        if cols.size:
            _, kept, ce = self._kept_edges
            ce[..., cols] = self._edge_rays(self._heading[:, cols])
            kept[:, cols] = self._heading[:, cols]

    def note_written(self, worlds: np.ndarray) -> None:
        """The state of ``worlds`` (indices) was just rewritten (a new episode): their derived
        arrays and edge rays are brought up to date at once, without comparing every world.
        Only a hint: if anything else changed too (the kept inputs then differ from the state),
        the next use finds it by comparison as without the hint."""
        cols = self._padded(np.asarray(worlds, dtype=np.int64))
        if self._kept_derived is not None:
            self._update_derived(cols)
            key = b"".join(x.tobytes() for x in self._derived_inputs())
            _, kept, out = self._kept_derived
            if key == b"".join(x.tobytes() for x in kept):  # nothing else changed
                self._kept_derived = (key, kept, out)
        if self._kept_edges is not None:
            self._update_edges(cols)
            _, kept_h, ce = self._kept_edges
            key_h = self._heading.tobytes()
            if key_h == kept_h.tobytes():
                self._kept_edges = (key_h, kept_h, ce)

    def _statics_args(self):
        """Walls and discs as the kernels take them (empty (0, W) arrays when there are none)."""
        d = self._derived()
        W = self.n_worlds
        if self.n_walls:
            a, ab, inv_l2, wall_add = d["walls"]
            walls = (a, ab, inv_l2, wall_add, self._wall_mask)
        else:
            walls = (np.zeros((0, W), np.complex128), np.zeros((0, W), np.complex128),
                     np.zeros((0, W)), np.zeros((0, W)), np.zeros((0, W), bool))
        if self.n_obstacles:
            discs = (self._obstacle_z, self._obstacle_radius, self._obstacle_mask)
        else:
            discs = (np.zeros((0, W), np.complex128), np.zeros((0, W)), np.zeros((0, W), bool))
        return d, walls, discs

    def sense(self) -> Sensing:
        """As :meth:`World.sense` (compiled; ``ir_loss`` drawn as there)."""
        p = self.params
        W, R, NO = self.n_worlds, self.n_robots, self.n_obstacles
        z = self._z
        d, walls, discs = self._statics_args()
        # bearings need arctan2: computed by numpy as World.sense computes them (module doc of
        # world_kernels), for every pair and every disc centre; the kernel takes their sectors
        dz = z[None, :, :] - z[:, None, :]
        bearing = np.arctan2(dz.imag, dz.real)
        if NO:
            rc = self._obstacle_z[None, :, :] - z[:, None, :]
            obst_bearing = np.arctan2(rc.imag, rc.real)
        else:
            obst_bearing = np.zeros((R, 0, W))
        edges = self._edges()[:, :, 0, :] if (self.n_walls or NO) else np.zeros((R, 9, W), np.complex128)
        shape = (W, R, N_CHANNELS)
        kind = np.empty(shape, np.int8)
        sender = np.empty(shape, np.int64)
        sender_id = np.empty(shape, np.int64)
        code = np.empty(shape, np.int64)
        speed = np.empty(shape, np.int64)
        distance = np.empty(shape)
        kernels.sense(z, self._active, self._transmitting, bearing, self._heading, self._motion_dir, self._speed,
                      self._robot_id, p.comm_range, p.obstacle_range, p.obstacle_range ** 2, d["rad2"], *discs,
                      obst_bearing, *walls, edges,
                      kind, sender, sender_id, code, speed, distance)
        if p.ir_loss > 0.0:
            drop = self.rng.random((W, R, N_CHANNELS)) < p.ir_loss
            kind[drop] = Reception.NONE
            sender[drop] = -1
            sender_id[drop] = 0
            code[drop] = 0
            speed[drop] = 0
            distance[drop] = np.inf
        return Sensing(kind, sender, sender_id, code, speed, distance)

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
        kernels.integrate(self._z, disp, live, self._goal_z, p.substeps, p.goal_tolerance, p.robot_radius,
                          self.contact_release, self.fast_path, walls[0], walls[1], walls[2], *discs[:2],
                          static_add, d["pair_add"], self._contact_pair, self._contact_static,
                          new_p, new_s, reached_now, in_contact, collided, gap, clearance)
        rn = reached_now.T
        self._reached |= rn
        self._speed[rn] = 0
        self.time += p.cycle
        return StepResult(new_robot_contacts=new_p, new_static_contacts=new_s, collided=collided,
                          in_contact=in_contact, reached_now=reached_now, min_robot_gap=gap,
                          min_static_clearance=clearance)

    def distances(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`World.distances` (compiled; one world: numpy's, whose sums over a single
        world run along a contiguous axis in numpy's pairwise order)."""
        if self.n_worlds == 1:
            return super().distances()
        p = self.params
        W, R = self.n_worlds, self.n_robots
        d, walls, discs = self._statics_args()
        d_w = np.empty((W, R))
        d_r = np.empty((W, R))
        d_g = np.empty((W, R))
        kernels.distances(self._z, self._goal_z, self._active, d["pair_valid"], p.comm_range, p.obstacle_range,
                          walls[0], walls[1], walls[2], walls[4], *discs, d_w, d_r, d_g)
        return d_w, d_r, d_g
