"""The multi-layered controller of paper section 4 (Table 1), on the runtime's code path.

One decision is 13 look-ups: C_g (layer 1), C_00..C_07 (layer 2), C_sA, C_sB,
C_sC (layer 3) and C_m (layer 4).  The composition rules the paper leaves open:

* a sensor that receives nothing passes b_g through (docs/paper.md);
* a sensor group whose three sensors all receive nothing is "through": it
  outputs b_g and is not looked up; likewise layer 4 is not looked up when all
  three groups are through (the robot simply heads for its goal);
* a row that training never visited is not trusted; the layer passes the
  *slowest* of its active inputs through instead (ties: the first in sensor or
  group order).  Layer 2 passes b_g; layer 1 heads for the goal at full speed.
  The same pass-through stands in for a layer that is not trained yet while the
  curriculum trains the layers below (:mod:`locirl_hw.tables.policy`).

Greedy selection (the default for deployment) uses the argmax of every row,
computed once when the tables are loaded; ``greedy=False`` selects by roulette
over the stored scores, as during learning.

The deployment rules behind the tables (stalled robots' draws, wall following and the final
approach, the shield) are the stages of :mod:`locirl_hw.pipeline`, walked in their order after
the tables' pass; :class:`locirl_hw.pipeline.DeploymentRules` says which act.  A stalled robot
selects, in every layer, by roulette among the row's ``UNSTICK_CHOICES`` best *moving*
behaviours (their learned scores as weights; :mod:`locirl_hw.controllers.unstick`).  The ranging
(:mod:`locirl_hw.controllers.ranging`) needs the ring's range and the cycle:
:meth:`LayeredController.configure` gives them (the daemon from its configuration, the
simulator from the scenario; default :class:`PhysicalParams`).
"""

from __future__ import annotations

import dataclasses
import math
import random
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .. import encoding as enc
from ..observation import ChannelReport, Observation, Reception, sensor_objects
from ..params import PhysicalParams
from ..pipeline.config import DeploymentRules
from ..pipeline.stages import SHIELD_STAGES, SIDESTEP_STAGE, active_stages, changed_by, span, walk_one
from ..pipeline.steps import OneRobotStep
from ..pipeline.trace import Trace
from ..tables.scores import UNSTICK_CHOICES, ScoreTables, final_row, goal_row, group_row, hides_beyond, single_row
from .base import Decision, goal_behaviour
from .ranging import NEVER, RangingState, RingView, beyond_reach, own_position, standing_ranges
from .ranging import estimates as ranging_estimates
from .ranging import sender_motion as sender_motion_of
from .ranging import update as update_ranging
from .ranging import update_idle as update_ranging_idle
from .shield import OneRobotShield
from .unstick import stalled_one
from .wall_follow import OneRobotFollower

UNVISITED = 255

#: sender slots of one robot's ranging: at most 8 robots are received at once (one per channel);
#: a new sender takes a free slot, else one whose track has ended, else the one unseen longest
RANGING_SLOTS = 8


def robot_seed(seed: int, robot_id: int) -> int:
    """The stalled-robot draws' seed of robot ``robot_id`` in a run (or fleet) seeded ``seed``:
    one stream per (seed, robot), so runs under seeds 0, 1, 2, ... are independent samples
    (``seed + robot_id`` would give robot 2 of seed 0 the stream of robot 1 of seed 1)."""
    return (seed << 32) + robot_id


def merge_slowest(inputs: list[int]) -> int:
    """The pass-through of a layer: the slowest input behaviour, first one on ties."""
    best = inputs[0]
    for b in inputs[1:]:
        if enc.behaviour_speed(b) < enc.behaviour_speed(best):
            best = b
    return best


class LayeredController:
    """Layered score-table controller for one robot."""

    name = "layered"

    def __init__(
        self,
        tables: ScoreTables,
        greedy: bool = True,
        seed: int = 0,
        rules: DeploymentRules | None = None,
        physical: PhysicalParams | None = None,
    ) -> None:
        self.greedy = greedy
        #: how the tables encode the objects: ``standing-range`` needs the ranging every cycle
        self.layout = tables.layout
        #: the ring range the tables were learned for: on a ring that reaches farther they are
        #: shown only the robots the ranging places within it
        self.learned_range = tables.learned_range
        #: the tables' goal hysteresis (radians) and the goal's body sector held by it (-1: none)
        self._goal_margin = math.radians(tables.goal_hysteresis) if tables.goal_hysteresis else None
        self._goal_body = -1
        #: which deployment rules act behind the tables, and the stages they turn on, in order
        self.rules = rules if rules is not None else DeploymentRules()
        self._stages = active_stages(self.rules)
        self._step: OneRobotStep | None = None
        self._shield_span = span(self._stages, SHIELD_STAGES)
        self._sidestep_span = span(self._stages, SIDESTEP_STAGE)
        self._follow = OneRobotFollower()
        self._standing: dict[int, int] = {}  # sender ID -> cycles received standing without a break
        self._still = 0
        if greedy:
            # one argmax byte per situation (139,552 bytes): indexing bytes is the cheapest
            # look-up Python has; UNVISITED marks rows that training never reached
            choice = tables.greedy_choices()
            choice[~tables.visited] = UNVISITED
            self._choice = choice.tobytes()
            self._scores = None
            self._visited_bits = b""
            # a stalled robot's draw: the best moving behaviours of each row and their scores
            top_b, top_s = tables.quantised().top_moving(UNSTICK_CHOICES)
            self._top_b = top_b.tobytes()
            self._top_s = top_s.astype(np.uint8).tobytes()
        else:
            # roulette needs the scores themselves (one byte each) and one bit per row
            self._choice = b""
            self._scores = tables.scores
            self._visited_bits = np.packbits(tables.visited).tobytes()
        self._rng = random.Random(seed)
        self._seed = seed
        self.physical = physical or PhysicalParams()
        self._ranging = RangingState.empty(1, RANGING_SLOTS)
        self._slots: dict[int, int] = {}
        self._prev_channels: tuple[Any, ...] | None = None
        #: this cycle's ranging update, put off until the command is out (:meth:`settle`)
        self._pending: tuple[Callable[..., None], tuple] | None = None
        #: False: run the ranging update at once in :meth:`decide` (same decisions; benchmarks)
        self.put_off_ranging = True

    def configure(self, physical: PhysicalParams) -> None:
        """The platform's physical parameters (ring range, cycle, radius) for the ranging."""
        self.physical = physical
        self.reset()

    def reset(self) -> None:
        self.skip()
        self._goal_body = -1  # a new run or a new goal: no sector is held
        self._rng = random.Random(self._seed)
        self._follow = OneRobotFollower()

    def skip(self) -> None:
        """A cycle without a decision (the daemon in SAFE_STOP or FAULT): the counts of
        consecutive cycles (own standing, robots received standing: parked), the receptions
        held over one lost frame and the ranging (it follows robots cycle by cycle) start
        again; the draws and the wall-following side are kept."""
        self._still = 0
        self._standing = {}
        self._prev_channels = None
        self._ranging.reset()
        self._slots.clear()
        self._pending = None

    def neighbour_estimates(self) -> list[tuple[int, float, float, float]]:
        """Where the ranging puts the robots it tracks: (sender ID, x, y, range spread m), (x, y)
        in the goal frame (body axes, origin at the goal), for telemetry."""
        self.settle()
        ids = {slot: sid for sid, slot in self._slots.items()}
        return [(ids[j], x, y, spread) for j, x, y, spread in ranging_estimates(self._ranging, 0) if j in ids]

    def _slot(self, sender_id: int, now: set[int]) -> int:
        """The ranging slot of a sender ID; ``now``: slots already given to this cycle's senders.

        A new sender takes a free slot, else one whose track has ended, else the one whose
        sender has gone unseen longest (never one received this cycle: at most 8 robots are
        received at once).
        """
        slot = self._slots.get(sender_id)
        if slot is None:
            st = self._ranging
            used = set(self._slots.values())
            free = [k for k in range(RANGING_SLOTS) if k not in used]
            if free:
                slot = free[0]
            else:  # a slot whose track has ended, else the one unseen longest; never one seen now
                slot = max(
                    (k for k in range(RANGING_SLOTS) if k not in now),
                    key=lambda k: (not st.tracked[0, k], st.unseen[0, k]),
                )
                del self._slots[next(i for i, k in self._slots.items() if k == slot)]
            st.tracked[0, slot] = False
            st.unseen[0, slot] = NEVER
            self._slots[sender_id] = slot
        now.add(slot)
        return slot

    def _held(self, channels: tuple) -> tuple:
        """The shield's receptions: this cycle's, and on a ring that loses frames, last cycle's
        robots that vanished (:func:`locirl_hw.controllers.shield.held_receptions`)."""
        prev, self._prev_channels = self._prev_channels, channels
        if prev is None or self.physical.ir_loss <= 0:
            return channels
        ids_now = {r.sender_id for r in channels if r.kind == Reception.ROBOT}
        return tuple(
            p if c.kind == Reception.NONE and p.kind == Reception.ROBOT and p.sender_id not in ids_now else c
            for c, p in zip(channels, prev)
        )

    def _ring_view(self, obs: Observation, held: tuple) -> Callable[[], RingView] | None:
        """This observation's ranging update, put off (:meth:`settle`); the shield's view of the
        ``held`` receptions as a function that brings the ranging up to date first (None:
        nothing to range)."""
        st = self._ranging
        pos = own_position(np.array([obs.goal_bearing]), np.array([obs.goal_distance]))
        robots = [(k, r) for k, r in enumerate(obs.channels) if r.kind == Reception.ROBOT]
        reflection = np.array([[r.kind == Reception.OBSTACLE for r in obs.channels]])
        if not robots and not st.tracked.any():
            self._pending = (update_ranging_idle, (st, pos, reflection, self.physical))
            return None  # nothing to range
        sender = np.full((1, enc.N_DIRECTIONS), -1, dtype=np.int64)
        speed = np.zeros((1, enc.N_DIRECTIONS), dtype=np.int64)
        code = np.zeros((1, enc.N_DIRECTIONS), dtype=np.int64)
        now: set[int] = set()
        for k, r in robots:
            sender[0, k] = self._slot(r.sender_id, now)
            speed[0, k] = r.speed
            code[0, k] = r.code
        self._pending = (
            update_ranging,
            (st, pos, np.ones(1, bool), sender.copy(), speed.copy(), sender_motion_of(code), self.physical, reflection),
        )
        if held is not obs.channels:
            for k, r in enumerate(held):
                if r.kind == Reception.ROBOT and sender[0, k] < 0 and r.sender_id in self._slots:
                    sender[0, k] = self._slots[r.sender_id]
                    speed[0, k] = r.speed
        view = RingView(
            st,
            np.zeros(1, dtype=np.int64),
            pos,
            sender,
            speed,
            np.array([obs.motion_dir]),
            self.physical,
            self.rules.common_heading,
        )

        def up_to_date() -> RingView:
            self.settle()
            return view

        return up_to_date

    def settle(self) -> None:
        """Run the ranging update that :meth:`decide` put off.

        A decision needs this cycle's ranging only when a move concerns a standing robot;
        otherwise the update can wait until the wheel command is out (the daemon calls this
        after sending it).  The next :meth:`decide` (or the shield, when it needs the ranging)
        calls it anyway, so decisions are the same whether or not anyone calls it."""
        pending, self._pending = self._pending, None
        if pending is not None:
            fn, args = pending
            fn(*args)

    def _draw_moving(self, row: int) -> int:
        """A stalled robot's choice in ``row``: roulette over its best moving behaviours."""
        choices: Sequence[int]
        weights: Sequence[float]
        if self.greedy:
            k = UNSTICK_CHOICES
            choices = self._top_b[k * row : k * row + k]
            weights = self._top_s[k * row : k * row + k]
        else:
            assert self._scores is not None  # roulette keeps the scores
            scores = self._scores[row].tolist()
            moving = sorted(
                (b for b in range(enc.N_BEHAVIOURS) if enc.behaviour_speed(b) > 0), key=lambda b: -scores[b]
            )[:UNSTICK_CHOICES]  # sorted() is stable
            choices, weights = moving, [scores[b] for b in moving]
        if sum(weights) <= 0:
            return enc.STOP
        return self._rng.choices(list(choices), weights=list(weights))[0]

    def _pick(self, row: int, fallback: int, stalled: bool = False) -> int:
        if self.greedy:
            b = self._choice[row]
            if b == UNVISITED:
                return fallback
            return self._draw_moving(row) if stalled else b
        if not (self._visited_bits[row >> 3] >> (7 - (row & 7))) & 1:
            return fallback
        if stalled:
            return self._draw_moving(row)
        assert self._scores is not None  # roulette keeps the scores
        weights = self._scores[row].tolist()
        total = sum(weights)
        if total <= 0:
            return enc.STOP
        return self._rng.choices(range(enc.N_BEHAVIOURS), weights=weights)[0]

    def _compose(self, obs: Observation, objs: list[int], st: bool) -> tuple[int, dict]:
        """One pass through the four layers: the final behaviour and what each layer chose."""
        b_goal = self._pick(goal_row(obs.goal_sector, obs.speed), goal_behaviour(obs), st)
        single = [b_goal if o < 0 else self._pick(single_row(n, o, b_goal), b_goal, st) for n, o in enumerate(objs)]
        groups: list[int] = []
        group_active: list[bool] = []
        for g, sensors in enumerate(enc.SENSOR_GROUPS):
            active = [single[n] for n in sensors if objs[n] >= 0]
            if not active:
                groups.append(b_goal)
                group_active.append(False)
                continue
            a, b, c = (single[n] for n in sensors)
            groups.append(self._pick(group_row(g, a, b, c), merge_slowest(active), st))
            group_active.append(True)
        if any(group_active):
            fallback = merge_slowest([b for b, on in zip(groups, group_active) if on])
            final = self._pick(final_row(*groups), fallback, st)
        else:
            final = b_goal
        return final, {"goal": b_goal, "single": single, "groups": groups, "group_active": group_active}

    def decide(self, obs: Observation) -> Decision:
        if self._goal_margin is not None:  # every stage sees the goal sector the tables see
            self._goal_body = enc.held_sector(obs.goal_bearing, self._goal_body, self._goal_margin)
            obs = dataclasses.replace(obs, goal_body_sector=self._goal_body)
        rules = self.rules
        self._still = self._still + 1 if obs.speed == 0 else 0
        st = stalled_one(self._still, obs.speed == 0, self._follow.since, rules)
        objs = sensor_objects(obs)
        self.settle()  # the last cycle's update, if nobody ran it after that cycle's command
        held = self._held(obs.channels)
        guard = objs if held is obs.channels else sensor_objects(dataclasses.replace(obs, channels=held))
        # the ranging serves the shield and the stalled robots' restarts, and the tables of a
        # layout that ranges standing robots
        ranged_rules = rules.ranging and (rules.shield or rules.unstick_after > 0)
        ranged_layout = self.layout == enc.STANDING_RANGE
        hiding = hides_beyond(self.learned_range, self.physical.comm_range)
        view = self._ring_view(obs, held) if ranged_rules or ranged_layout or hiding else None
        if not ranged_rules:
            view = None
        if not self.put_off_ranging:
            self.settle()
        if ranged_layout:
            objs = self._with_ranges(obs, objs)
        if hiding:
            objs = self._without_far(obs, objs)
        final, layers = self._compose(obs, objs, st)
        if not self._stages:  # the tables alone
            return Decision(
                final, Trace(layers["goal"], layers["single"], layers["groups"], layers["group_active"], final, final)
            )
        # the tables' own choice: a stalled robot's draw is the stalled-robot rule's; its greedy
        # pass (no draws) is worked out when asked, off the path to the wheel command
        tables: int | Callable[[], int] = (lambda: self._compose(obs, objs, False)[0]) if st and self.greedy else final
        # with nothing received no move is unsafe (the common case)
        shield = OneRobotShield(guard, view, rules.common_heading) if any(o >= 0 for o in guard) else None
        step = self._step
        if step is None:  # one record per controller, refilled each decision (the runtime's path)
            step = self._step = OneRobotStep(
                rules,
                obs,
                objs,
                guard,
                held,
                view,
                shield,
                st,
                final,
                layers,
                self._redraw,
                self._follow,
                self._standing,
                0.0,
            )
        else:
            step.obs, step.objs, step.guard, step.held, step.view, step.shield = obs, objs, guard, held, view, shield
            step.stalled, step.behaviour, step.layers = st, final, layers
            step.follower, step.standing = self._follow, self._standing
        step.reach = self.physical.obstacle_range
        history = step.history
        history.clear()
        walk_one(self._stages, step)
        layers, final = step.layers, step.behaviour
        return Decision(
            final,
            Trace(
                layers["goal"],
                layers["single"],
                layers["groups"],
                layers["group_active"],
                tables,
                final,
                st,
                rules.wall_follow and self._follow.following,
                changed_by(history, self._shield_span),
                changed_by(history, self._sidestep_span),
            ),
        )

    def _ranged(self, obs: Observation, robots: list[tuple[int, ChannelReport]]) -> tuple[np.ndarray, np.ndarray]:
        """The ranging brought up to date, and its inputs for the robots received on some
        channels: (1, 8) sender slot per channel (-1: none) and (1, 2) own position, goal frame."""
        self.settle()
        sender = np.full((1, enc.N_DIRECTIONS), -1, dtype=np.int64)
        for k, r in robots:
            sender[0, k] = self._slots[r.sender_id]
        return sender, own_position(np.array([obs.goal_bearing]), np.array([obs.goal_distance]))

    def _with_ranges(self, obs: Observation, objs: list[int]) -> list[int]:
        """Layout ``standing-range``: the object codes with each standing robot's code (its coarse
        range, and whether the way to the goal passes it:
        :func:`locirl_hw.controllers.ranging.standing_ranges`) in place of its relative
        direction; the ranging is brought up to date first when a standing robot is received."""
        standing = [(k, r) for k, r in enumerate(obs.channels) if r.kind == Reception.ROBOT and r.speed == 0]
        if not standing:
            return objs
        sender, pos = self._ranged(obs, standing)
        rows = np.zeros(1, dtype=np.int64)
        ranges = standing_ranges(self._ranging, rows, pos, sender, np.zeros_like(sender), self.physical)[0].tolist()
        out = list(objs)
        for k, _ in standing:
            out[enc.sensor_number(k, obs.motion_dir)] = enc.standing_object(ranges[k])
        return out

    def _without_far(self, obs: Observation, objs: list[int]) -> list[int]:
        """Tables learned for a shorter ring range: the object codes with the robots the ranging
        places beyond it (:func:`locirl_hw.controllers.ranging.beyond_reach`) received as
        nothing; the ranging is brought up to date first when a robot is received."""
        robots = [(k, r) for k, r in enumerate(obs.channels) if r.kind == Reception.ROBOT]
        if not robots:
            return objs
        sender, pos = self._ranged(obs, robots)
        far = beyond_reach(self._ranging, np.zeros(1, dtype=np.int64), pos, sender, self.learned_range)[0]
        out = list(objs)
        for k, _ in robots:
            if far[k]:
                out[enc.sensor_number(k, obs.motion_dir)] = enc.NO_OBJECT
        return out

    def _redraw(self) -> tuple[int, dict[str, Any]]:
        """A stalled robot's further pass through the tables (the unstick stage's redraw)."""
        step = self._step
        assert step is not None
        return self._compose(step.obs, step.objs, step.stalled)
