"""Where the trainer's time goes: one curriculum layer under cProfile, by function.

Trains layer ``--layer`` (1-4) of the default curriculum for ``--steps`` learning steps on the
default 512 worlds, after a short warm-up that compiles (or loads) the kernels, with numba on
``--threads`` threads, and prints the functions that took the most time of their own: calls,
milliseconds per call and share of the layer's time.  The compiled kernels appear under their
Python names (a call into numba is one call).  cProfile slows the Python between the kernels,
so the share outside them reads high; the robot-cycles per second are printed beside it.

    .venv/bin/python tools/profile_train.py [--layer 4] [--steps 1500000] [--threads 1]

Results: tools/results/profile_train.txt.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from locirl_hw.learning.config import TrainConfig  # noqa: E402
from locirl_hw.learning.curriculum import CURRICULA  # noqa: E402
from locirl_hw.learning.train import train_layer  # noqa: E402
from locirl_hw.tables.scores import ScoreTables  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layer", type=int, default=4, choices=(1, 2, 3, 4))
    ap.add_argument("--steps", type=int, default=1_500_000)
    ap.add_argument("--threads", type=int, default=1, help="numba threads (the trainer may still choose one)")
    ap.add_argument("--top", type=int, default=14)
    args = ap.parse_args()
    import numba

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    cur = CURRICULA[args.layer - 1]
    cfg = TrainConfig()
    train_layer(ScoreTables.fresh(), cur, 3000, cfg, np.random.default_rng(0))  # compile or load
    prof = cProfile.Profile()
    prof.enable()
    stats = train_layer(ScoreTables.fresh(), cur, args.steps, cfg, np.random.default_rng(1))
    prof.disable()
    ps = pstats.Stats(prof)
    total = stats.seconds
    rows = sorted(ps.stats.items(), key=lambda kv: -kv[1][2])[: args.top]  # type: ignore[attr-defined]
    lines = [
        f"layer {args.layer} ({cur.n_robots} robots/world, {cfg.n_worlds} worlds), {args.steps:,} steps, "
        f"numba threads {numba.get_num_threads()}: {stats.robot_cycles:,} robot-cycles in {total:.2f} s "
        f"({stats.robot_cycles / total:,.0f} robot-cycles/s under cProfile)",
        f"{'function':<58} {'calls':>7} {'ms/call':>8} {'share':>6}",
    ]
    for (path, line, name), (_, calls, tottime, _, _) in rows:
        where = f"{Path(path).parent.name}/{Path(path).name}:{line}({name})" if line else name
        lines.append(f"{where[:58]:<58} {calls:>7} {1000 * tottime / max(calls, 1):>8.3f} {tottime / total:>6.1%}")
    text = "\n".join(lines)
    print(text)
    out = ROOT / "tools" / "results" / "profile_train.txt"
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
