"""Training behind the shield with the deployed ranging (``TrainConfig.shield_ranging``)."""

import numpy as np
import pytest

from locirl_hw.controllers.ranging import RangingState
from locirl_hw.learning import train as train_mod
from locirl_hw.learning.config import TrainConfig
from locirl_hw.learning.curriculum import CURRICULA
from locirl_hw.learning.train import train, train_layer
from locirl_hw.tables.scores import ScoreTables
from sim_bus import rollout

SMALL = (300, 600, 600, 600)


def small_cfg(**kw):
    kw.setdefault("checkpoints", 0)
    kw.setdefault("candidates", 1)
    return TrainConfig(steps_per_layer=SMALL, n_worlds=16, **kw)


def test_the_training_shield_ranges_only_when_asked():
    assert not TrainConfig(shield=True).training_rules().ranging
    assert not TrainConfig(shield_ranging=True).training_rules().ranging  # no shield, no rules at all
    rules = TrainConfig(shield=True, shield_ranging=True).training_rules()
    assert rules.ranging and rules.shield and rules.sidestep
    assert not (rules.wall_follow or rules.unstick_after)  # the shield alone, as before
    assert TrainConfig().options()["shield_ranging"] is False  # recorded in the table file


def test_the_training_shield_judges_moving_robots_by_tracks_only_when_ranged_and_asked():
    assert not TrainConfig(shield=True, shield_ranging=True).training_rules().common_heading
    assert not TrainConfig(shield=True, common_heading=True).training_rules().common_heading  # no tracks
    assert TrainConfig(shield=True, shield_ranging=True, common_heading=True).training_rules().common_heading
    assert TrainConfig(common_heading=True).validation_rules().common_heading
    assert not TrainConfig().validation_rules().common_heading


def test_without_the_shield_the_option_keeps_the_tables():
    base, _ = train(small_cfg(seed=3))
    t, _ = train(small_cfg(seed=3, shield_ranging=True))
    np.testing.assert_array_equal(t.scores, base.scores)
    np.testing.assert_array_equal(t.visited, base.visited)


def _overrides_and_views(monkeypatch, shield_ranging: bool, layer: int = 2, steps: int = 3000):
    """Train ``layer`` behind the shield; (tables, shield overrides, ranging states seen, views)."""
    counted = {"overrides": 0, "decisions": 0}
    states: list[RangingState] = []
    views: list[int] = []
    penalise = train_mod.penalise_overrides
    view_of = rollout.ring_view  # the trainer's cycle ranges through sim_bus.rollout.ranged_inputs

    def counting_penalise(scores, rows, chosen, executed, penalty):
        counted["overrides"] += int((chosen != executed).sum())
        counted["decisions"] += int(chosen.size)
        penalise(scores, rows, chosen, executed, penalty)

    def recording_view(world, sensing, idx, state, deciding, *rest):
        view = view_of(world, sensing, idx, state, deciding, *rest)
        if not states or states[-1] is not state:
            states.append(state)
        views.append(int(state.tracked.sum()))  # tracks after this cycle's update
        return view

    monkeypatch.setattr(train_mod, "penalise_overrides", counting_penalise)
    monkeypatch.setattr(rollout, "ring_view", recording_view)
    tables = ScoreTables.fresh()
    cfg = TrainConfig(n_worlds=32, shield=True, override_penalty=30.0, shield_ranging=shield_ranging)
    train_layer(tables, CURRICULA[layer], steps, cfg, np.random.default_rng(4))
    return tables, counted, states, views


def test_the_training_shield_keeps_the_ranging_as_deployed(monkeypatch):
    tables, counted, states, views = _overrides_and_views(monkeypatch, True)
    assert len(states) == 1  # one ranging state through the whole layer, fed every cycle
    assert len(views) > 20 and min(views[1:]) > 0  # every cycle robots were received and tracked
    state = states[0]
    assert state.started.any()
    assert counted["decisions"] > 0
    plain, counted_plain, states_plain, _ = _overrides_and_views(monkeypatch, False)
    assert not states_plain  # without the option the shield judges by sectors alone
    # the same seed, the same layer: the ranged shield replaces other choices
    assert counted["overrides"] != counted_plain["overrides"]
    assert not np.array_equal(tables.scores, plain.scores)


def test_a_new_episode_forgets_the_tracks(monkeypatch):
    resets = []
    reset = train_mod.RangingState.reset

    def recording_reset(self, rows=slice(None)):
        resets.append(np.asarray(rows).copy() if not isinstance(rows, slice) else rows)
        reset(self, rows)

    monkeypatch.setattr(train_mod.RangingState, "reset", recording_reset)
    cfg = TrainConfig(n_worlds=16, shield=True, shield_ranging=True)
    n_robots = CURRICULA[1].n_robots
    st = train_layer(ScoreTables.fresh(), CURRICULA[1], 3000, cfg, np.random.default_rng(1))
    assert st.episodes > 0
    # whole worlds at a time: every robot of a world whose episode ended
    by_world = [r.reshape(-1, n_robots) for r in resets if isinstance(r, np.ndarray) and r.size == 16 * n_robots]
    assert by_world and all((w.all(axis=1) | ~w.any(axis=1)).all() for w in by_world)


@pytest.mark.parametrize("layer", [1, 3])
def test_compiled_and_numpy_train_alike_behind_the_ranged_shield(layer):
    out = []
    for compiled in (False, True):
        tables = ScoreTables.fresh()
        cfg = TrainConfig(n_worlds=16, shield=True, override_penalty=30.0, shield_ranging=True, compiled=compiled)
        rng = np.random.default_rng(6)
        st = train_layer(tables, CURRICULA[layer], 2000, cfg, rng)
        out.append((tables.scores.tobytes(), tables.visited.tobytes(), st.steps, st.collisions, rng.random()))
    assert out[0] == out[1]
