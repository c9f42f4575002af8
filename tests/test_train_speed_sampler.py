"""The compiled curriculum sampler gives the Python sampler's episodes from the same draws."""

from __future__ import annotations

import numpy as np
import pytest

from locirl_hw.learning import curriculum as C
from locirl_hw.learning import curriculum_kernels as K
from locirl_hw.params import PhysicalParams

P = PhysicalParams()


def _bits(x) -> bytes:
    return np.asarray(x, dtype=np.float64).tobytes()


def _same_episode(e1, e2) -> bool:
    (s1, g1, h1, w1, o1, p1), (s2, g2, h2, w2, o2, p2) = e1, e2
    return (
        [_bits(p) for p in s1 + g1] == [_bits(p) for p in s2 + g2]
        and _bits(h1) == _bits(h2)
        and all(type(h) is float for h in h1)
        and [(_bits(a), _bits(b)) for a, b in w1] == [(_bits(a), _bits(b)) for a, b in w2]
        and [(_bits(c), r) for c, r in o1] == [(_bits(c), r) for c, r in o2]
        and all(type(r) is float for _, r in o1)
        and p1 == p2 == {}
    )


@pytest.mark.parametrize("layer", [2, 3])
def test_compiled_episodes_and_stream_are_the_python_samplers(layer):
    cur = C.CURRICULA[layer]
    for seed in range(2):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        walls = discs = 0
        for _ in range(1500):
            e1 = C.sample_episode(a, cur, P.robot_radius)
            e2 = C._sample_episode_py(b, cur, P.robot_radius)
            assert _same_episode(e1, e2)
            walls += len(e1[3])
            discs += len(e1[4])
        assert a.bit_generator.random_raw(4).tolist() == b.bit_generator.random_raw(4).tolist()
        assert walls > 100 and discs > 100


def test_compiled_decisions_at_the_limit_are_numpys():
    """Near a limit numpy's own expressions decide (in object mode), as in the Python sampler."""
    rng = np.random.default_rng(1)
    for _ in range(500):
        v = rng.normal(0, 1.5, 2)
        exact = float(np.linalg.norm(v))
        for limit in (exact, np.nextafter(exact, 0), np.nextafter(exact, 9), exact * 1.1):
            assert K._shorter_nb(float(v[0]), float(v[1]), limit) == C._shorter(float(v[0]), float(v[1]), limit)
    margin = 0.35
    for _ in range(500):
        walls = [(rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)) for _ in range(int(rng.integers(0, 3)))]
        discs = [(rng.uniform(-2, 2, 2), float(rng.uniform(0.1, 0.4))) for _ in range(int(rng.integers(0, 3)))]
        p = rng.uniform(-2, 2, 2)
        if walls and rng.random() < 0.5:  # exactly at the margin from a wall's end
            p = walls[0][0] + margin * np.array([1.0, 0.0])
        wf, of = C._static_floats(walls, discs)
        wa = np.array(wf, dtype=np.float64).reshape(-1, 5)
        oa = np.array(of, dtype=np.float64).reshape(-1, 3)
        got = K._clear_nb(float(p[0]), float(p[1]), wa, len(wf), oa, len(of), margin)
        assert got == C._clear_of_static((float(p[0]), float(p[1])), wf, of, margin)
