"""Feasibility probe for the trainer figure: robot-robot receptions as a numba kernel beside
the numpy world's ``sense()``, measured side by side in one run, with the agreement of their
senders and codes.

The trainer misses its >= 500,000 robot-cycles/s (``bench_train.py``): layer 4 is bound by
the numpy world.  This one-off script asks how much a compiled world could give.  numba is
*not* a dependency of the project: run it from a venv of its own,

    python3 -m venv /tmp/nbvenv && /tmp/nbvenv/bin/pip install "numpy==2.4.*" numba
    /tmp/nbvenv/bin/python tools/probe_numba_sensing.py

The kernel covers robots only (line of sight through third robots, nearest per channel,
the sender's code); the numpy world here has no walls or discs either.  Results:
tools/results/probe_numba_sensing.txt.
"""
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import numpy as np  # noqa: E402
import numba as nb  # noqa: E402

from locirl_hw.params import PhysicalParams  # noqa: E402
from sim_bus.world import World  # noqa: E402

SECTOR = 2 * math.pi / 8

@nb.njit(cache=False, fastmath=False)
def receive(x, y, heading, motion, speed, comm, radius, out_dist, out_sender, out_code, out_speed):
    W, R = x.shape
    r2 = radius * radius
    for w in range(W):
        for i in range(R):
            for k in range(8):
                out_dist[w, i, k] = np.inf
                out_sender[w, i, k] = -1
            for j in range(R):
                if j == i:
                    continue
                dx = x[w, j] - x[w, i]; dy = y[w, j] - y[w, i]
                d2 = dx * dx + dy * dy
                d = math.sqrt(d2)
                if d > comm:
                    continue
                blocked = False
                for l in range(R):
                    if l == i or l == j:
                        continue
                    qx = x[w, l] - x[w, i]; qy = y[w, l] - y[w, i]
                    along = qx * dx + qy * dy
                    across = qy * dx - qx * dy
                    if across * across < r2 * d2 and along * (d2 - along) > 0:
                        blocked = True
                        break
                if blocked:
                    continue
                a = math.atan2(dy, dx) - heading[w, i]
                k = int(math.floor(a / SECTOR + 0.5)) % 8
                if d < out_dist[w, i, k] or (d == out_dist[w, i, k] and j < out_sender[w, i, k]):
                    out_dist[w, i, k] = d
                    out_sender[w, i, k] = j
                    b = math.atan2(-dy, -dx) - heading[w, j]
                    kb = int(math.floor(b / SECTOR + 0.5)) % 8
                    out_code[w, i, k] = (kb - motion[w, j]) % 8
                    out_speed[w, i, k] = speed[w, j]

phys = PhysicalParams()
W, R = 512, 8
rng = np.random.default_rng(0)
world = World(phys, W, R, seed=0)
world.pos = rng.uniform(0, 4, (W, R, 2))
world.motion_dir = rng.integers(0, 8, (W, R))
world.speed = rng.integers(0, 4, (W, R))
x = np.ascontiguousarray(world.pos[..., 0]); y = np.ascontiguousarray(world.pos[..., 1])
h = np.ascontiguousarray(world.heading); m = np.ascontiguousarray(world.motion_dir); sp = np.ascontiguousarray(world.speed)
od = np.empty((W, R, 8)); osn = np.empty((W, R, 8), np.int64); oc = np.zeros((W, R, 8), np.int64); osp = np.zeros((W, R, 8), np.int64)
receive(x, y, h, m, sp, phys.comm_range, phys.robot_radius, od, osn, oc, osp)  # compile
s = world.sense()
agree = (np.where(s.kind == 2, s.sender, -1) == osn).mean()
code_ok = ((s.code == np.where(osn >= 0, oc, 0)) | (osn < 0)).mean()
n = 50
t0 = time.perf_counter()
for _ in range(n): world.sense()
t_np = (time.perf_counter() - t0) / n
t0 = time.perf_counter()
for _ in range(n): receive(x, y, h, m, sp, phys.comm_range, phys.robot_radius, od, osn, oc, osp)
t_nb = (time.perf_counter() - t0) / n
print(f"{W} worlds x {R} robots, no walls/discs: numpy sense {t_np*1e3:.2f} ms, numba receptions {t_nb*1e3:.3f} ms, ratio {t_np/t_nb:.1f}x; senders agree {agree:.4f}, codes agree {code_ok:.4f}")
