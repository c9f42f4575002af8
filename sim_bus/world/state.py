"""The state of a batch of worlds: storage, public views, derived arrays, the per-robot view.

State layout
------------
Internally every array keeps the world index on its *last* axis (robots
``(R, W)``, pairs ``(R, R, W)``, ...), so that numpy's inner loops run over the
whole batch and reductions over robots are slab-wise; positions are complex
numbers ``x + 1j*y`` (see :mod:`locirl_hw.geometry`).  The public arrays are
*views* of that storage with the documented shapes and (W, ...) indexing:
``world.pos[w, i] = (x, y)`` writes through, and ``world.pos = array`` copies
into the storage.  They are non-contiguous views; public arrays are updated in
place by :meth:`~sim_bus.world.World.step`, never rebound.  Arrays returned in
:class:`Sensing` and :class:`StepResult` are (W, ...) views too.

Arrays derived from the walls, masks, obstacle radii, active flags and headings
are cached between calls and recomputed whenever those inputs differ byte for
byte from the last call, so direct writes are always seen.

Defaults: robots at the origin, ``robot_id`` 1..R, all active, heading 0,
motion direction 0, speed 0; walls and obstacles zero-sized with their masks
**True**: a caller that allocates slots and leaves some unused must clear their
masks (the scenario loader and the curriculum do).
"""

from __future__ import annotations

import numpy as np

from locirl_hw import geometry as geo
from locirl_hw.observation import ChannelReport, Observation, Reception, body_bearing
from locirl_hw.params import N_CHANNELS, SPEED_LEVELS, PhysicalParams

from .records import Sensing

__all__ = ["WorldState"]

_INF = np.inf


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


class WorldState:
    """The state of W independent worlds, each with up to R robots, NW wall segments, NO disc obstacles.

    Sensing, motion and the evaluation terms are added by :mod:`.sensing`, :mod:`.motion` and
    :mod:`.evaluation` (:class:`sim_bus.world.World`, :class:`sim_bus.world.ReferenceWorld`)."""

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

    def __init__(
        self,
        params: PhysicalParams,
        n_worlds: int,
        n_robots: int,
        n_walls: int = 0,
        n_obstacles: int = 0,
        seed: int | None = None,
    ):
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
        for name in (
            "heading",
            "motion_dir",
            "speed",
            "robot_id",
            "active",
            "reached",
            "transmitting",
            "wall_mask",
            "obstacle_radius",
            "obstacle_mask",
        ):
            setattr(self, "_v_" + name, getattr(self, "_" + name).T)
        self.time = np.zeros(W)
        self.rng = np.random.default_rng(seed)
        #: beyond touching distance, how far a pair in contact must separate to end the contact (m)
        self.contact_release = 2.0 * params.max_speed * params.cycle / params.substeps
        #: evaluate interaction-free cycles for all substeps at once (exact; :mod:`sim_bus.world.motion`)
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
        self._heading_cache: tuple[bytes | None, np.ndarray | None] = (None, None)  # heading bytes, conj edges
        self._cache: tuple[bytes, dict] | None = None  # see _derived
        self._steps0 = np.arange(params.substeps + 1, dtype=np.float64)[:, None, None]
        self._all_moves = np.full((R, W), params.substeps, np.int64)
        self._no_robots = np.zeros((R, W), bool)

    def note_written(self, worlds: np.ndarray) -> None:
        """Optional hint after writing new state into ``worlds`` (indices): this state finds
        changes itself (:meth:`_derived`); :class:`~sim_bus.world.kept.KeptState` uses it."""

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
        key = b"".join(
            (
                self._active.tobytes(),
                self._wall_mask.tobytes(),
                self._walls_z.tobytes(),
                self._obstacle_mask.tobytes(),
                self._obstacle_radius.tobytes(),
            )
        )
        cache = self._cache
        if cache is not None and cache[0] == key:
            return cache[1]
        out = self._derive(
            self._active, self._wall_mask, self._walls_z, self._obstacle_mask, self._obstacle_radius, self._obstacle_z
        )
        self._cache = (key, out)
        return out

    def _derive(self, act, wall_mask, walls_z, obstacle_mask, obstacle_radius, obstacle_z) -> dict:
        """:meth:`_derived` of the given inputs (the state's arrays, or some worlds' columns of them:
        every expression is element-wise along the world axis)."""
        p = self.params
        ok = act[:, None, :] & act[None, :, :]
        ok &= self._not_eye
        out = {
            "pair_add": np.where(ok, 0.0, _INF),
            "pair_valid": ok.astype(np.float64),
            "act": act.astype(np.float64),
            "walls": None,
            "statics": None,
        }
        if self.n_walls:
            a = walls_z[:, 0, :].copy()
            ab = walls_z[:, 1, :] - a
            out["walls"] = (a, ab, geo.inverse_square_length(ab), np.where(wall_mask, 0.0, _INF))
        if self.n_walls or self.n_obstacles:
            mask = np.concatenate([wall_mask, obstacle_mask], axis=0)  # (NS, W)
            add = np.where(act[:, None, :] & mask[None, :, :], 0.0, _INF)  # (R, NS, W)
            wp = out["walls"] or (None, None, None, None)
            out["statics"] = (wp[0], wp[1], wp[2], obstacle_z, obstacle_radius, add)
        rad2 = np.where(act, p.robot_radius**2, 0.0)
        if self.n_obstacles:
            rad2 = np.concatenate([rad2, np.where(obstacle_mask, obstacle_radius**2, 0.0)])
        out["rad2"] = rad2
        return out

    def _edges(self) -> np.ndarray:
        """(R, 9, 1, W) conjugated world-frame unit vectors of every robot's edge rays
        (cached while ``heading`` does not change)."""
        h, ce = self._heading_cache
        key = self._heading.tobytes()
        if h != key:
            h = key
            ce = self._edge_rays(self._heading)
            self._heading_cache = (h, ce)
        assert ce is not None  # set with the key the headings matched
        return ce

    def _edge_rays(self, heading: np.ndarray) -> np.ndarray:
        """(R, 9, 1, W') conjugated edge rays of robots with ``heading`` (R, W')."""
        eh = np.exp(1j * heading)
        return (np.conj(eh)[:, None, :] * self._e9)[:, :, None, :]

    def goal_atan(self) -> np.ndarray:
        """(W, R) world-frame ``arctan2`` of each robot's goal vector (goal - position), numpy's
        (the body-frame goal bearing is this minus ``heading``)."""
        g = self._goal_z - self._z
        return np.arctan2(g.imag, g.real).T

    def reset_contacts(self, worlds_mask) -> None:
        """Forget the contact state of the worlds selected by ``worlds_mask`` (bool (W,) or indices)."""
        self._contact_pair[..., worlds_mask] = False
        self._contact_static[..., worlds_mask] = False

    def observation(self, w: int, i: int, sensing: Sensing) -> Observation:
        """Robot i of world w as its controller sees it (goal bearing in the body frame, true pose)."""
        kind = sensing.kind[w, i].tolist()
        sid = sensing.sender_id[w, i].tolist()
        code = sensing.code[w, i].tolist()
        spd = sensing.speed[w, i].tolist()
        channels = tuple(ChannelReport(Reception(kind[k]), sid[k], code[k], spd[k]) for k in range(N_CHANNELS))
        g = complex(self._goal_z[i, w] - self._z[i, w])
        return Observation(
            channels=channels,
            motion_dir=int(self._motion_dir[i, w]),
            speed=int(self._speed[i, w]),
            goal_bearing=body_bearing(g.real, g.imag, float(self._heading[i, w])),
            goal_distance=abs(g),
        )
