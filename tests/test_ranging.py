"""Ranging from the ring and the robot's own motion, and the shield that judges by it."""

import numpy as np

from locirl_hw import encoding as enc
from locirl_hw.controllers import ranging as rg
from locirl_hw.controllers.layered import LayeredController
from locirl_hw.params import PhysicalParams
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.tables.scores import ScoreTables
from sim_bus.rollout import ring_view
from sim_bus.runner import run_direct
from sim_bus.scenario import RobotSpec, Scenario
from sim_bus.world import World

PHYS = PhysicalParams()
FULL_AHEAD = enc.behaviour_index(0, 3)


def _drive_past(standing_at, steps=30):
    """Robot 0 drives along +x at full speed past robot 1 standing at ``standing_at``: each
    cycle's (world, robot 0's view, the ranging state) before the step."""
    world = World(PHYS, 1, 2, seed=0)
    world.pos[0, 0] = (0.0, 0.0)
    world.goal[0, 0] = (5.0, 0.0)
    world.pos[0, 1] = standing_at
    world.goal[0, 1] = (9.0, 9.0)
    world.reset_contacts(np.ones(1, bool))
    state = rg.RangingState.empty(2, 2)
    deciding = np.array([[True, False]])
    for _ in range(steps):
        sensing = world.sense()
        yield world, ring_view(world, sensing, np.nonzero(deciding), state, deciding), state
        world.step(np.array([[FULL_AHEAD, enc.STOP]]))


def _track_past(standing_at, steps=30):
    """(distance, the track's error, blocked) each cycle robot 1 is tracked (:func:`_drive_past`)."""
    out = []
    for world, view, state in _drive_past(standing_at, steps):
        if state.tracked[0, 1]:
            cand = state.cand[0, 1][state.valid[0, 1]]
            truth = world.pos[0, 1] - world.goal[0, 0]
            error = float(np.min(np.hypot(*(cand - truth).T)))
            hazard = bool(rg.standing_hazard(view, np.array([0]), np.array([3]), strict=False)[0])
            dist = float(np.hypot(*(world.pos[0, 1] - world.pos[0, 0])))
            out.append((dist, error, hazard))
    return out


def test_a_robot_coming_into_range_is_ranged_from_that_moment():
    seen = _track_past((2.0, 0.35))
    assert seen, "robot 1 comes within range"
    assert seen[0][0] > PHYS.comm_range - 2 * PHYS.max_speed * PHYS.cycle
    # the true place stays among the candidates (within the grid's spacing) all the way
    assert max(e for _, e, _ in seen) < 0.05
    # the path passes 0.35 m from its centre: blocked before touching, not at first sight
    assert not seen[0][2]
    first_block = next(d for d, _, h in seen if h)
    assert 2 * PHYS.robot_radius < first_block < 2 * PHYS.robot_radius + 0.25


def test_a_robot_beside_the_path_does_not_block_it():
    seen = _track_past((2.0, 0.7))  # 0.4 m touching + margin + the grid slack of the candidates
    assert seen and not any(h for _, _, h in seen)
    assert max(e for _, e, _ in seen) < 0.05


def _scenario(standing_at, duration=40.0):
    return Scenario(
        name="pass",
        duration=duration,
        params=PHYS,
        walls=(),
        obstacles=(),
        robots=(RobotSpec(1, (0.0, 0.0), (4.0, 0.0)), RobotSpec(2, standing_at, standing_at)),
    )


def _goal_seeking_tables() -> ScoreTables:
    t = ScoreTables.fresh()
    t.visited[:] = False  # nothing learned: every robot heads straight for its goal
    return t.quantised()


def test_the_shield_steers_round_a_parked_robot_it_would_graze():
    tables = _goal_seeking_tables()
    scenario = _scenario((2.0, 0.3))
    blind = run_direct(
        scenario, lambda s: LayeredController(tables, rules=DeploymentRules(shield=False)), "layered", record=False
    )
    assert blind.summary["collisions"] >= 1
    shielded = run_direct(scenario, lambda s: LayeredController(tables), "layered", record=False)
    assert shielded.summary["collisions"] == 0 and shielded.summary["success"]


def test_a_robot_passing_at_a_safe_distance_is_not_slowed():
    tables = _goal_seeking_tables()
    free = run_direct(_scenario((2.0, 0.7)), lambda s: LayeredController(tables), "layered", record=False)
    alone = run_direct(_scenario((9.0, 9.0)), lambda s: LayeredController(tables), "layered", record=False)
    assert free.summary["collisions"] == 0 and free.summary["success"]
    assert free.summary["time_to_goal"] == alone.summary["time_to_goal"]


def _update(state, pos, sender_slot=None, speed=0, channel=0, direction=0):
    sender = np.full((1, 8), -1)
    spd = np.zeros((1, 8), np.int64)
    motion = np.zeros((1, 8), np.int64)
    if sender_slot is not None:
        sender[0, channel] = sender_slot
        spd[0, channel] = speed
        motion[0, channel] = direction
    rg.update(state, np.array([pos], float), np.ones(1, bool), sender, spd, motion, PHYS)


def test_tracks_lapse_and_a_new_goal_drops_them():
    state = rg.RangingState.empty(1, 2)
    _update(state, (-3.0, 0.0))
    _update(state, (-2.94, 0.0), sender_slot=0, speed=0)
    _update(state, (-2.88, 0.0), sender_slot=1, speed=2, channel=1, direction=4)
    assert state.tracked[0].tolist() == [True, True]
    # neither received: the moving one may have gone anywhere, the standing one is kept a while
    _update(state, (-2.82, 0.0))
    assert state.tracked[0].tolist() == [True, False]
    for _ in range(rg.MEMORY):
        _update(state, (-2.82, 0.0))
    assert not state.tracked[0].any()
    _update(state, (-2.82, 0.0), sender_slot=0)
    assert state.tracked[0, 0]
    _update(state, (1.5, 1.0), sender_slot=0)  # a new goal: the frame jumped
    # the old track is gone; robot 0 is tracked again, from the whole sector (no onset)
    cand = state.cand[0, 0][state.valid[0, 0]]
    r = np.hypot(*(cand - (1.5, 1.0)).T)
    assert r.max() - r.min() > rg.RANGED_SPREAD


def test_the_runtime_controller_reuses_slots_of_lapsed_senders():
    ctl = LayeredController(_goal_seeking_tables())
    from locirl_hw.controllers.layered import RANGING_SLOTS
    from locirl_hw.observation import ChannelReport, Observation, Reception

    for sender in range(2, 2 + 3 * RANGING_SLOTS):
        ch = [ChannelReport()] * 8
        ch[2] = ChannelReport(Reception.ROBOT, sender, 0, 0)
        ctl.decide(Observation(tuple(ch), 0, 0, 0.0, 3.0))
    assert len(ctl._slots) <= RANGING_SLOTS


def test_without_ranging_no_tracks_are_kept():
    tables = _goal_seeking_tables()
    ctls = []

    def make(spec):
        ctls.append(LayeredController(tables, rules=DeploymentRules(ranging=False)))
        return ctls[-1]

    run = run_direct(_scenario((2.0, 0.3)), make, "layered", record=False)
    assert run.summary["collisions"] == 0  # first seen straight ahead: the sector rule suffices here
    assert not any(c._ranging.started.any() or c._ranging.tracked.any() for c in ctls)


def test_the_batched_rollout_and_the_runtime_agree_with_and_without_ranging():
    from sim_bus.batch_eval import run_batched
    from sim_bus.families import random_instance

    scens = [random_instance(s) for s in range(910, 916)]
    for ranging in (True, False):
        # no stalled draws: the two paths draw from different random streams
        batched = run_batched(_deployed_tables(), scens, rules=DeploymentRules(unstick_after=0, ranging=ranging))
        for s, b in zip(scens, batched):
            d = run_direct(
                s,
                lambda spec, ranging=ranging: LayeredController(
                    _deployed_tables(), seed=0, rules=DeploymentRules(unstick_after=0, ranging=ranging)
                ),
                "layered",
                record=False,
            ).summary
            assert (b.success, b.reached, b.collisions) == (d["success"], d["reached"], d["collisions"]), s.name


def test_both_paths_agree_with_other_body_orientations_where_the_sidestep_acts(monkeypatch):
    import dataclasses
    import math

    from locirl_hw.controllers.shield import OneRobotShield
    from sim_bus.batch_eval import run_batched
    from sim_bus.families import random_instance

    turned = []
    plain = OneRobotShield.sidestep

    def counting(self, b):
        out = plain(self, b)
        turned.append(out != b)
        return out

    monkeypatch.setattr(OneRobotShield, "sidestep", counting)
    rng = np.random.default_rng(5)
    scens = [
        dataclasses.replace(
            s, robots=tuple(dataclasses.replace(r, heading=float(rng.uniform(-math.pi, math.pi))) for r in s.robots)
        )
        for s in (random_instance(k) for k in range(940, 946))
    ]
    batched = run_batched(_deployed_tables(), scens, rules=DeploymentRules(unstick_after=0))
    for s, b in zip(scens, batched):
        d = run_direct(
            s,
            lambda spec: LayeredController(_deployed_tables(), seed=0, rules=DeploymentRules(unstick_after=0)),
            "layered",
            record=False,
        ).summary
        assert (b.success, b.reached, b.collisions) == (d["success"], d["reached"], d["collisions"]), s.name
    assert sum(turned) > 0, "the sidestep acted in these runs"


def _deployed_tables():
    from pathlib import Path

    from locirl_hw.tables.format import load_tables

    return load_tables(Path(__file__).resolve().parent.parent / "tables" / "default.lcrt")


def test_with_ir_loss_both_paths_hold_vanished_robots_alike():
    import dataclasses

    from sim_bus.batch_eval import run_batched
    from sim_bus.families import random_instance

    tables = _deployed_tables()
    for seed in (920, 921, 922):
        s = random_instance(seed)
        s = dataclasses.replace(s, params=s.params.with_overrides({"ir_loss": 0.1}))
        # one world: the same loss draws as the direct run; no stalled draws (other random streams)
        b = run_batched(tables, [s], seed=0, rules=DeploymentRules(unstick_after=0))[0]
        d = run_direct(
            s,
            lambda spec: LayeredController(tables, seed=0, rules=DeploymentRules(unstick_after=0)),
            "layered",
            seed=0,
            record=False,
        ).summary
        assert (b.success, b.reached, b.collisions) == (d["success"], d["reached"], d["collisions"]), s.name


def test_held_receptions_hold_only_robots_that_vanished():
    from locirl_hw.controllers.shield import held_receptions
    from locirl_hw.observation import Reception

    none, robot = int(Reception.NONE), int(Reception.ROBOT)
    prev = (
        np.array([[robot, robot, none, none, none, none, none, none]]),
        np.array([[2, 3, 0, 0, 0, 0, 0, 0]]),
        np.array([[4, 5, 0, 0, 0, 0, 0, 0]]),
        np.array([[1, 0, 0, 0, 0, 0, 0, 0]]),
    )
    # robot 2 vanished; robot 3 moved from channel 1 to channel 2
    now = (
        np.array([[none, none, robot, none, none, none, none, none]]),
        np.array([[0, 0, 3, 0, 0, 0, 0, 0]]),
        np.array([[0, 0, 5, 0, 0, 0, 0, 0]]),
        np.array([[0, 0, 0, 0, 0, 0, 0, 0]]),
    )
    kind, sender, code, speed = held_receptions(*now, *prev)
    assert kind[0].tolist() == [robot, none, robot, none, none, none, none, none]
    assert sender[0, 0] == 2 and code[0, 0] == 4 and speed[0, 0] == 1


def test_moving_away_from_a_robot_already_close_is_allowed():
    state = rg.RangingState.empty(1, 1)
    state.tracked[0, 0] = True
    state.cand[0, 0] = (0.42, 0.0)  # every candidate: 0.42 m straight ahead, inside the margin
    state.valid[0, 0] = True
    view = rg.RingView(
        state,
        np.array([0]),
        np.zeros((1, 2)),
        np.array([[0, -1, -1, -1, -1, -1, -1, -1]]),
        np.zeros((1, 8), np.int64),
        np.array([0]),
        PHYS,
    )

    def hazard(offset):
        return bool(rg.standing_hazard(view, np.array([offset]), np.array([3]), strict=True)[0])

    assert hazard(0) and hazard(1) and hazard(7), "towards it, or past it within touching distance"
    assert not hazard(4) and not hazard(3) and not hazard(5), "away from it"
    assert not hazard(2) and not hazard(6), "sideways: never nearer than now"


def _spread(state, slot, pos):
    cand = state.cand[0, slot][state.valid[0, slot]]
    r = np.hypot(*(cand - pos).T)
    return r.max() - r.min()


def test_a_robot_behind_a_reflecting_wall_is_not_taken_as_just_in_range():
    pos0, pos1 = (-3.0, 0.0), (-2.94, 0.0)
    quiet = rg.RangingState.empty(1, 1)
    _update(quiet, pos0)
    _update(quiet, pos1, sender_slot=0)
    assert _spread(quiet, 0, pos1) < rg.RANGED_SPREAD  # came into range: ranged at once
    walled = rg.RangingState.empty(1, 1)
    reflection = np.zeros((1, 8), bool)
    reflection[0, 1] = True  # a wall beside channel 0 last cycle: it may have hidden the robot
    rg.update(
        walled,
        np.array([pos0]),
        np.ones(1, bool),
        np.full((1, 8), -1),
        np.zeros((1, 8), np.int64),
        np.zeros((1, 8), np.int64),
        PHYS,
        reflection,
    )
    _update(walled, pos1, sender_slot=0)
    assert _spread(walled, 0, pos1) > rg.RANGED_SPREAD


def test_on_a_lossy_ring_a_robot_seen_lately_is_not_taken_as_just_in_range():
    import dataclasses

    lossy = dataclasses.replace(PHYS, ir_loss=0.1)
    st = rg.RangingState.empty(1, 1)

    def step(pos, seen, speed=2):
        sender = np.full((1, 8), -1)
        if seen:
            sender[0, 0] = 0
        rg.update(
            st, np.array([pos], float), np.ones(1, bool), sender, np.full((1, 8), speed), np.full((1, 8), 4), lossy
        )

    step((-3.0, 0.0), False)
    step((-2.94, 0.0), True)  # first reception, nothing near before: ranged
    assert _spread(st, 0, (-2.94, 0.0)) < rg.RANGED_SPREAD
    step((-2.88, 0.0), False)  # one frame lost: the moving robot's track ends
    assert not st.tracked[0, 0]
    step((-2.82, 0.0), True)  # back: it may have been anywhere near, not just in range
    assert _spread(st, 0, (-2.82, 0.0)) > rg.RANGED_SPREAD


def test_the_idle_update_has_the_full_updates_effect():
    """The runtime's shortcut for a robot that tracks and receives nothing, against update()."""
    rng = np.random.default_rng(4)
    full, idle = rg.RangingState.empty(1, 8), rg.RangingState.empty(1, 8)
    full.unseen[0, :3] = idle.unseen[0, :3] = (2, 7, 40)  # senders seen long ago, no track left
    pos = np.array([[-3.0, 0.0]])
    for k in range(40):
        pos = pos + (rng.normal(0, 0.03, (1, 2)) if k != 20 else [[2.0, 1.0]])  # k = 20: a new goal
        reflection = rng.random((1, 8)) < 0.2
        rg.update(
            full,
            pos,
            np.ones(1, bool),
            np.full((1, 8), -1),
            np.zeros((1, 8), np.int64),
            np.zeros((1, 8), np.int64),
            PHYS,
            reflection,
        )
        rg.update_idle(idle, pos, reflection, PHYS)
        for name in ("unseen", "prev_pos", "prev_robot", "started", "tracked"):
            assert np.array_equal(getattr(full, name), getattr(idle, name)), (k, name)


def test_the_ranging_update_put_off_until_the_command_is_out_changes_no_decision():
    from sim_bus.families import random_instance
    from sim_bus.runner import world_from_scenario

    tables = _deployed_tables()
    put_off = asked = 0
    for seed in (920, 921):
        sc = random_instance(seed)
        world = world_from_scenario(sc, seed=0)
        settled = [LayeredController(tables, seed=r.id) for r in sc.robots]  # as the daemon runs it
        lazy = [LayeredController(tables, seed=r.id) for r in sc.robots]  # nobody calls settle()
        eager = [LayeredController(tables, seed=r.id) for r in sc.robots]  # updates in decide()
        for e in eager:
            e.put_off_ranging = False
        for _ in range(150):
            sensing = world.sense()
            b = np.zeros((1, len(sc.robots)), dtype=np.int64)
            for i, (a, c, e) in enumerate(zip(settled, lazy, eager)):
                if world.reached[0, i]:
                    continue
                o = world.observation(0, i, sensing)
                da = a.decide(o)
                if a._pending is None:
                    asked += 1  # the shield needed this cycle's ranging
                else:
                    put_off += 1
                a.settle()
                assert a._pending is None
                assert c.decide(o).behaviour == da.behaviour
                assert e.decide(o).behaviour == da.behaviour and e._pending is None
                b[0, i] = da.behaviour
            world.step(b)
        for a, c, e in zip(settled, lazy, eager):
            assert a.neighbour_estimates() == c.neighbour_estimates() == e.neighbour_estimates()
    assert put_off > 0 and asked > 0


def _moving_view(at, velocity, tracked=True, own_dir=0):
    """One robot at the goal frame's origin receiving, on the channel of ``at``, a robot at
    ``at`` (every candidate there) that reported the move ``velocity`` (m per cycle)."""
    state = rg.RangingState.empty(1, 1)
    state.tracked[0, 0] = tracked
    state.cand[0, 0] = at
    state.valid[0, 0] = True
    state.velocity[0, 0] = velocity
    channel = int(round(np.arctan2(at[1], at[0]) / enc.SECTOR)) % enc.N_DIRECTIONS
    sender = np.full((1, 8), -1)
    sender[0, channel] = 0
    speed = np.zeros((1, 8), np.int64)
    speed[0, channel] = 3
    return rg.RingView(state, np.array([0]), np.zeros((1, 2)), sender, speed, np.array([own_dir]), PHYS, True)


def _moving_hazard(view, offset, speed=3):
    return bool(rg.moving_hazard(view, np.array([offset]), np.array([speed]))[0])


def test_a_moving_robot_is_judged_by_where_its_track_puts_it():
    step = PHYS.max_speed * PHYS.cycle
    # head-on, closing at both top speeds: far enough for the look-ahead, then not
    assert not _moving_hazard(_moving_view((1.1, 0.0), (-step, 0.0)), 0)
    assert _moving_hazard(_moving_view((0.8, 0.0), (-step, 0.0)), 0)
    # ahead and leaving at the same speed: following it is safe only beyond what its stopping
    # now would close (the sender may change its move this cycle)
    assert not _moving_hazard(_moving_view((0.8, 0.0), (step, 0.0)), 0)
    assert _moving_hazard(_moving_view((0.55, 0.0), (step, 0.0)), 0)
    # moving away from it is allowed however close it is, and a move beside its sector is not
    # its business
    assert not _moving_hazard(_moving_view((0.45, 0.0), (-step, 0.0)), 4)
    assert not _moving_hazard(_moving_view((0.45, 0.0), (-step, 0.0)), 2)
    # standing still never is a hazard
    assert not _moving_hazard(_moving_view((0.45, 0.0), (-step, 0.0)), 0, speed=0)


def test_a_moving_robot_without_a_track_is_judged_by_its_sector():
    step = PHYS.max_speed * PHYS.cycle
    untracked = _moving_view((1.1, 0.0), (-step, 0.0), tracked=False)
    assert _moving_hazard(untracked, 0) and _moving_hazard(untracked, 1) and _moving_hazard(untracked, 7)
    assert not _moving_hazard(untracked, 2)


def test_a_robot_beside_that_stops_is_not_run_into():
    """Two robots side by side 45 degrees apart, both driving the same way at top speed: the one
    behind may not keep on, since the other may stop this cycle (a contact the sector rule's
    relaxation first let through)."""
    step = PHYS.max_speed * PHYS.cycle
    d = 0.46 / np.sqrt(2)
    view = _moving_view((d, -d), (step * np.cos(-np.pi / 4), step * np.sin(-np.pi / 4)), own_dir=7)
    assert _moving_hazard(view, 0)


def test_the_one_robot_shield_judges_moving_robots_as_the_batched_one():
    from locirl_hw.controllers.shield import OneRobotShield, unsafe

    step = PHYS.max_speed * PHYS.cycle
    rng = np.random.default_rng(3)
    for _ in range(200):
        r, a = rng.uniform(0.4, 1.2), rng.uniform(-np.pi, np.pi)
        v = rng.uniform(-step, step, 2)
        view = _moving_view((r * np.cos(a), r * np.sin(a)), tuple(v), tracked=bool(rng.integers(2)))
        objs = np.full((1, 8), -1)
        channel = int(np.flatnonzero(view.sender[0] >= 0)[0])
        objs[0, channel] = enc.N_SPEEDS * int(rng.integers(8)) + 3  # moving, some direction
        for b in range(enc.N_BEHAVIOURS):
            for strict in (False, True):
                batched = bool(unsafe(np.array([b]), objs, view, strict)[0])
                assert OneRobotShield(list(objs[0]), view, True).unsafe(b, strict) == batched


def test_only_a_fleet_of_one_heading_judges_moving_robots_by_their_tracks():
    """With other body orientations a sender's reported motion is right only to within a sector,
    and its track drifts from where it is: without ``common_heading`` a moving robot blocks a
    move into or beside its sector however far its track puts it."""
    from locirl_hw.cli import build_parser
    from locirl_hw.cli.common import rules_from_args
    from locirl_hw.controllers.shield import OneRobotShield, unsafe

    step = PHYS.max_speed * PHYS.cycle
    view = _moving_view((1.1, 0.0), (-step, 0.0))
    objs = np.full((1, 8), -1)
    objs[0, 0] = 4 * enc.N_SPEEDS + 3  # coming head-on
    ahead = enc.behaviour_index(0, 3)
    assert not unsafe(np.array([ahead]), objs, view)[0]
    assert not OneRobotShield(list(objs[0]), view, True).unsafe(ahead)
    view.moving_tracks = False
    assert unsafe(np.array([ahead]), objs, view)[0]
    assert OneRobotShield(list(objs[0]), view).unsafe(ahead)
    assert not DeploymentRules().common_heading
    args = build_parser().parse_args(["eval", "--common-heading"])
    assert rules_from_args(args).common_heading


def test_a_robot_is_beyond_a_shorter_reach_only_while_every_candidate_of_its_track_is():
    reach = 0.8
    seen = []
    for world, view, _ in _drive_past((2.0, 0.35)):
        if (view.sender[0] >= 0).any():
            far = rg.beyond_reach(view.state, view.rows, view.pos, view.sender, reach)[0]
            seen.append((float(np.hypot(*(world.pos[0, 1] - world.pos[0, 0]))), bool(far.any())))
    assert seen and seen[0][0] > reach + 0.3
    # ranged from the moment it came into range: hidden while it is beyond the reach (give or
    # take the grid's spacing), shown from then on
    assert all(far for d, far in seen if d > reach + 0.1)
    assert not any(far for d, far in seen if d < reach)
    # a robot of unknown place is never beyond reach
    untracked = _moving_view((1.1, 0.0), (0.0, 0.0), tracked=False)
    assert not rg.beyond_reach(untracked.state, untracked.rows, untracked.pos, untracked.sender, reach).any()
    tracked = _moving_view((1.1, 0.0), (0.0, 0.0))
    assert rg.beyond_reach(tracked.state, tracked.rows, tracked.pos, tracked.sender, reach).any()


def test_a_standing_robot_that_comes_back_moving_after_going_unseen_is_ranged_again():
    def after(back_speed):
        state = rg.RangingState.empty(1, 1)
        _update(state, (0.0, 0.0))
        _update(state, (0.06, 0.0), sender_slot=0, speed=0, channel=0)  # just came within range
        ranged = _spread(state, 0, (0.06, 0.0))
        _update(state, (0.12, 0.0))  # hidden for a cycle: a standing robot's track is kept
        _update(state, (0.18, 0.0), sender_slot=0, speed=back_speed, channel=0, direction=4)
        return ranged, _spread(state, 0, (0.18, 0.0))

    ranged, still_standing = after(0)
    assert ranged < 0.1 and still_standing < 0.1
    # it may have moved in the cycle it went unseen: the whole sector again
    _, came_back_moving = after(3)
    assert came_back_moving > 0.5
