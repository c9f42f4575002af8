"""Trainer throughput (selection and score updates included): compiled beside numpy.

The default curriculum (``locirl train``: four layers, 512 worlds, the default steps
per layer) run twice in one process, once with the compiled world model, decision
inputs and layered pass (``TrainConfig.compiled``, the default) and once with the
numpy code only, side by side: robot-cycles per second of each layer and of the
whole curriculum, their ratio, and whether both runs produced the same tables bit
for bit (they must).  Robot-cycles: robots deciding x control cycles, all layers.
The kernels are compiled (or loaded from numba's cache) before timing starts; the
time that takes is printed apart.  With the default steps and batch, the tables are
also compared with the shipped ``tables/default.lcrt`` (a byte per score, as shipped).
The machine is shared and noisy: compare the ratio, and the absolute figure against
its target.

    .venv/bin/python tools/bench_train.py [--steps-scale 1.0] [--worlds 512]

Results: tools/results/bench_train.txt.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from locirl_hw.learning.config import DEFAULT_STEPS, TrainConfig  # noqa: E402
from locirl_hw.learning.curriculum import CURRICULA  # noqa: E402
from locirl_hw.learning.train import train, train_layer  # noqa: E402
from locirl_hw.tables.format import load_tables  # noqa: E402
from locirl_hw.tables.scores import ScoreTables  # noqa: E402

TARGET = 1_000_000


def warm_up(worlds: int) -> float:
    """Compile (or load) every kernel the trainer uses: a few steps of each layer."""
    t0 = time.perf_counter()
    cfg = TrainConfig(n_worlds=min(worlds, 32))
    tables = ScoreTables.fresh()
    rng = np.random.default_rng(0)
    for cur in CURRICULA:
        train_layer(tables, cur, 3000, cfg, rng)
    return time.perf_counter() - t0


def digest(scores: np.ndarray, visited: np.ndarray) -> str:
    return hashlib.sha1(scores.tobytes() + visited.tobytes()).hexdigest()[:16]


def run(cfg: TrainConfig) -> tuple[list, str]:
    tables, stats = train(cfg)
    q = tables.quantised()  # as shipped
    return stats, digest(q.scores, q.visited)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps-scale", type=float, default=1.0, help="fraction of the default steps per layer")
    ap.add_argument("--worlds", type=int, default=512)
    args = ap.parse_args()
    steps = tuple(max(1000, int(s * args.steps_scale)) for s in DEFAULT_STEPS)
    base = TrainConfig(steps_per_layer=steps, n_worlds=args.worlds)
    jit = warm_up(args.worlds)
    results = {}
    for compiled in (True, False):
        results[compiled] = run(dataclasses.replace(base, compiled=compiled))
    (fast, d_fast), (slow, d_slow) = results[True], results[False]
    lines = [
        f"trainer, default curriculum: {args.worlds} worlds, steps per layer {list(steps)}; "
        f"{platform.processor() or platform.machine()}, numba threads on "
        f"{__import__('numba').get_num_threads()} cores",
        f"kernels compiled or loaded from the cache before timing: {jit:.1f} s",
        f"{'layer':<6} {'robots/world':>12} {'robot-cycles':>13} {'compiled rc/s':>14} {'numpy rc/s':>11} {'ratio':>6}",
    ]
    for cur, a, b in zip(CURRICULA, fast, slow):
        ra, rb = a.robot_cycles / a.seconds, b.robot_cycles / b.seconds
        lines.append(
            f"{cur.layer + 1:<6} {cur.n_robots:>12} {a.robot_cycles:>13,} {ra:>14,.0f} {rb:>11,.0f} {ra / rb:>5.2f}x"
        )
    rc = sum(s.robot_cycles for s in fast)
    ta, tb = sum(s.seconds for s in fast), sum(s.seconds for s in slow)
    lines.append(
        f"{'all':<6} {'':>12} {rc:>13,} {rc / ta:>14,.0f} {rc / tb:>11,.0f} {tb / ta:>5.2f}x"
        f"   ({ta:.1f} s and {tb:.1f} s)"
    )
    lines.append(f"same tables bit for bit: {d_fast == d_slow} ({d_fast}, {d_slow})")
    if steps == DEFAULT_STEPS and args.worlds == 512:  # the shipped table's configuration
        shipped = load_tables(ROOT / "tables" / "default.lcrt")
        d_ship = digest(shipped.scores, shipped.visited)
        lines.append(f"the same as the shipped tables/default.lcrt: {d_fast == d_ship} ({d_ship})")
    lines.append(
        f"target: trainer >= {TARGET:,} robot-cycles/s over the curriculum: "
        f"{'met' if rc / ta >= TARGET else 'not met'} ({rc / ta:,.0f})"
    )
    text = "\n".join(lines)
    print(text)
    (ROOT / "tools" / "results" / "bench_train.txt").write_text(text + "\n")


if __name__ == "__main__":
    main()
