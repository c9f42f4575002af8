"""The trainer's speed-ups keep the numpy code's results bit for bit on every path they choose.

The compiled world takes some transcendental functions itself where a compiled one is numpy's
(:func:`sim_bus.world_kernels.atan2_matches_numpy`, :func:`~sim_bus.world_kernels.exp_matches_numpy`);
the other path (numpy computes them, as on
a CPU whose numpy has SIMD loops of its own) is forced here and must give the same results.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_compiled_world import (
    SENSE,
    _crowded_worlds,
    _curriculum_worlds,
    _run_side_by_side,
    _same,
)

import sim_bus.world_kernels as kernels
from sim_bus.world_kernels import matches_numpy

pytestmark = pytest.mark.skipif(not matches_numpy(), reason="the compiled kernels differ from numpy here")


@pytest.fixture(params=[True, False], ids=["own", "numpys"])
def own_math(request, monkeypatch):
    """Both paths: the kernels' own transcendental functions (where they are numpy's) and numpy's."""
    checks = ("atan2_matches_numpy", "exp_matches_numpy")
    if request.param and not all(getattr(kernels, c)() for c in checks):
        pytest.skip("a compiled atan2 or exp is not numpy's on this machine")
    if not request.param:
        for c in checks:
            monkeypatch.setattr(kernels, c, lambda: False)
    return request.param


@pytest.mark.parametrize("layer", [1, 3])
def test_curriculum_batches_equal_on_both_paths(own_math, layer):
    a, b = _curriculum_worlds(layer, 96, seed=layer + 11)
    events, reflections = _run_side_by_side(a, b, 60, seed=layer, layer=layer)
    assert events > 0 and reflections > 0  # the scenes did interact


def test_crowded_batches_equal_on_both_paths(own_math):
    a, b = _crowded_worlds(40, 6, seed=7)
    events, reflections = _run_side_by_side(a, b, 30, seed=2)
    assert events > 10 and reflections > 10


def test_sense_and_distances_equal_on_both_paths(own_math):
    a, b = _curriculum_worlds(3, 40, seed=12)
    rng = np.random.default_rng(5)
    for _ in range(10):
        s = b.sense_and_distances()[0]
        ref = a.sense()
        for f in SENSE:
            assert _same(getattr(s, f), getattr(ref, f)), f
        beh = rng.integers(0, 32, a.active.shape)
        a.step(beh)
        b.step(beh)
