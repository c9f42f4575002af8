"""The world state with its derived arrays and edge rays kept up to date world by world.

The trainer writes a new episode into a few worlds of a batch nearly every cycle; the plain
state (:class:`~sim_bus.world.state.WorldState`) recomputes those arrays for the whole batch
whenever any world changed, this one only for the worlds that changed (the same values).
"""

from __future__ import annotations

import numpy as np

from .. import world_kernels as kernels
from .state import WorldState

__all__ = ["KeptState"]


class KeptState(WorldState):
    """:class:`WorldState` whose derived arrays and edge rays are updated only where inputs changed;
    also hands the walls and discs to the compiled kernels (:meth:`_statics_args`)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        #: (byte key of the inputs kept, copies of them, the derived arrays)
        self._kept_derived: tuple[bytes, list[np.ndarray], dict] | None = None
        #: (byte key of the headings kept, a copy of them, the edge rays)
        self._kept_edges: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def _padded(self, cols: np.ndarray) -> np.ndarray:
        """``cols``, a single world widened to two (numpy could pick other loops for a single column,
        and the derived arrays must be numpy's whole-batch values bit for bit)."""
        if cols.size == 1 and self.n_worlds > 1:
            c = int(cols[0])
            return np.array([c, c + 1] if c + 1 < self.n_worlds else [c - 1, c])
        return cols

    def _changed_worlds(self, now: tuple, kept: list) -> np.ndarray:
        """Indices of the worlds whose columns differ, bit for bit (-0.0 against 0.0 too, as the
        plain state's byte key), between ``now`` and ``kept`` (:meth:`_padded`)."""
        W = self.n_worlds
        changed = np.zeros(W, dtype=bool)
        for x, y in zip(now, kept):
            if not x.size:
                continue
            if x.dtype.kind == "c":
                parts: tuple[tuple[np.ndarray, np.ndarray], ...] = ((x.real, y.real), (x.imag, y.imag))
            else:
                parts = ((x, y),)
            for u, v in parts:
                if u.dtype.kind == "f":
                    u, v = u.view(np.int64), v.view(np.int64)
                changed |= (u != v).reshape(-1, W).any(axis=0)
        return self._padded(np.flatnonzero(changed))

    def _derived_inputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (self._active, self._wall_mask, self._walls_z, self._obstacle_mask, self._obstacle_radius)

    def _derived(self) -> dict:
        now = self._derived_inputs()
        key = b"".join(x.tobytes() for x in now)  # as the plain state's: nothing changed, nothing to do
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
        assert self._kept_derived is not None  # only called once the arrays are derived
        _, kept, out = self._kept_derived
        R, W = self.n_robots, self.n_worlds
        walls = out["walls"] or (np.zeros((0, W), np.complex128),) * 2 + (np.zeros((0, W)),) * 2
        # the statics share the walls' first three arrays; [3] and [4] are the state's own arrays
        static_add = out["statics"][5] if out["statics"] is not None else np.zeros((R, 0, W))
        kernels.derive_columns(  # type: ignore[call-arg]  # numba's stub
            cols,
            *now,
            self.params.robot_radius**2,
            out["pair_add"],
            out["pair_valid"],
            out["act"],
            *walls,
            static_add,
            out["rad2"],
        )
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
            assert self._kept_edges is not None  # only called once the edge rays are computed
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

    def _statics_args(
        self,
    ) -> tuple[
        dict,
        tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        tuple[np.ndarray, np.ndarray, np.ndarray],
    ]:
        """Walls and discs as the kernels take them (empty (0, W) arrays when there are none)."""
        d = self._derived()
        W = self.n_worlds
        if self.n_walls:
            a, ab, inv_l2, wall_add = d["walls"]
            walls = (a, ab, inv_l2, wall_add, self._wall_mask)
        else:
            walls = (
                np.zeros((0, W), np.complex128),
                np.zeros((0, W), np.complex128),
                np.zeros((0, W)),
                np.zeros((0, W)),
                np.zeros((0, W), bool),
            )
        if self.n_obstacles:
            discs = (self._obstacle_z, self._obstacle_radius, self._obstacle_mask)
        else:
            discs = (np.zeros((0, W), np.complex128), np.zeros((0, W)), np.zeros((0, W), bool))
        return d, walls, discs
