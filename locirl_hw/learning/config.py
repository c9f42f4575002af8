"""The trainer's options (:class:`TrainConfig`): each a switch whose neutral value gives the
paper's learning rule back (see :mod:`locirl_hw.learning.train`); and the row search's
(:class:`SearchConfig`, :mod:`locirl_hw.learning.search`)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

from ..params import LearningParams, PhysicalParams
from ..pipeline.config import DeploymentRules
from ..tables.scores import SINGLE_OFFSET
from .curriculum import CURRICULA, LayerCurriculum

#: default learning steps per layer (the paper used 1000 each)
DEFAULT_STEPS = (200_000, 3_000_000, 6_000_000, 6_000_000)


@dataclass
class TrainConfig:
    steps_per_layer: tuple[int, ...] = DEFAULT_STEPS
    seed: int = 0
    n_worlds: int = 512
    physical: PhysicalParams = field(default_factory=PhysicalParams)
    learning: LearningParams = field(default_factory=LearningParams)
    layers: tuple[int, ...] = (0, 1, 2, 3)
    #: reinforcement comparison: add E minus the situation's running mean of E (0 = the paper's rule)
    baseline_rate: float = 0.05
    #: evaluation interval dt in cycles: E(t) is the change of the distances over `window` cycles,
    #: and a collision within that interval disables the behaviour (1 = one cycle, the literal reading)
    window: int = 5
    #: "total": dd_r is the whole change over the cycle (the literal reading); "own": only the part
    #: the robot's own move caused (the others' move is measured against the robot standing still)
    robot_credit: str = "own"
    #: probability that the trained layer tries a uniformly random behaviour instead of roulette
    epsilon: float = 0.05
    #: last fraction of each layer's steps selected greedily (argmax of the live scores, plus
    #: epsilon): the behaviours the deployed controller will pick are the ones tried and disabled
    polish: float = 0.0
    #: checkpoints per layer: the layer's rows are scored greedily on held-out episodes of its own
    #: curriculum and the best checkpoint is kept (0: keep the last scores)
    checkpoints: int = 0
    #: independent runs of each layer (2..4) from the same frozen layers below; the best on
    #: held-out episodes of the layer's curriculum is kept (1: a single run)
    candidates: int = 1
    validation_episodes: int = 128
    #: last fraction of each layer's steps over which the selecting ratios are averaged; the
    #: average (times 1000) becomes the layer's scores, so that the table does not depend on
    #: whichever behaviour happened to collide last (Polyak averaging; 0: keep the last scores)
    average: float = 0.5
    #: a situation counts as visited (is trusted by the deployed controller) after this many updates
    min_visits: int = 1
    #: a robot that has stood still this many cycles short of its goal has stalled: like a
    #: collision, the stall disables the behaviours still waiting for evaluation (0: off).
    #: E cannot see a deadlock: two robots that stop face to face both earn exactly 0, forever
    stall_cycles: int = 0
    #: train behind the deployed shield (:mod:`locirl_hw.controllers.shield`): a move it forbids is
    #: executed (and credited) as a stop
    shield: bool = False
    #: with ``shield``: a behaviour the trained layer chose and the shield replaced loses this much
    #: score at once (clamped at 0), so the tables learn to choose what the rules would let through
    #: instead of leaning on them (0: no penalty, the executed behaviour alone is credited)
    override_penalty: float = 0.0
    #: with ``shield``: the shield only judges (for ``override_penalty``) and the tables' own choice
    #: is executed and credited, so the layer learns on the situations the tables alone meet,
    #: collisions included (False: a move the shield forbids is executed as the shield's choice)
    shield_critic: bool = False
    #: clearance (m, body to body) below which another robot counts as too near: E of the
    #: behaviour evaluated now loses ``clearance_penalty`` x (1 - gap / clearance); the situations
    #: carry no range, so a collision alone teaches too late which moves come too close (0: off)
    clearance: float = 0.0
    clearance_penalty: float = 0.0
    #: E of a stop made short of the goal loses this much: a standing robot earns E = 0 and a
    #: deadlock costs nothing otherwise; unlike a cost per cycle it does not cancel out against
    #: the reinforcement comparison's mean (0: off)
    stop_cost: float = 0.0
    #: d_r counts a robot only within this centre distance (m), as d_w counts an obstacle only
    #: within ``obstacle_range``: coming nearer than that costs E, coming within ring range does
    #: not.  The paper's d_r counts every robot up to ``comm_range`` (0: that)
    robot_range: float = 0.0
    #: the same for a robot that has arrived (standing at its goal; 0: as ``robot_range``).  With
    #: ``comm_range`` a goal beside arrived robots costs nearly as much as it earns
    arrived_range: float = 0.0
    #: with ``shield``: the training shield judges standing robots by their ranged places, as
    #: deployed (the ranging of :mod:`locirl_hw.controllers.ranging`, fed each cycle; a lossy
    #: ring's held receptions too); False: by their sectors alone, so every brisk move into a
    #: standing robot's sector is replaced however far that robot is
    shield_ranging: bool = False
    #: layers 3-4: share of episodes in which 1 to about n/3 of the robots stand at their goals
    #: from the start, already arrived, those goals in the others' way
    #: (:attr:`~locirl_hw.learning.curriculum.LayerCurriculum.parked`; 0: the curriculum as shipped)
    parked: float = 0.0
    #: the tables' layout (:data:`locirl_hw.encoding.LAYOUTS`): ``"standing-range"`` gives a
    #: standing robot's object code its coarse range from the ranging (run in training for it)
    #: and whether the way to the goal passes it, where Table 1 (``"table1"``) has its relative
    #: direction
    layout: str = "table1"
    #: degrees beyond a sector boundary the goal's bearing must go before layer 1's goal sector
    #: changes (:class:`locirl_hw.observation.HeldGoal`), in training and in the tables written
    #: (their header's ``goal_hysteresis``, which every controller then applies; 0: none)
    goal_hysteresis: float = 0.0
    #: every validation (checkpoints, candidates, restarts) judges the tables alone, without the
    #: deployment rules (False: behind the rules, as deployed)
    validate_alone: bool = False
    #: the deployed shield's sidestep, in ``shield`` training and in every validation (as deployed)
    sidestep: bool = True
    #: wall following (:mod:`locirl_hw.controllers.wall_follow`) in every validation (as deployed)
    wall_follow: bool = True
    #: the training shield (with ``shield_ranging``) and every validation take the fleet as one of
    #: one body orientation, as the curriculum's robots are: moving robots judged by their tracks
    #: (:attr:`~locirl_hw.pipeline.config.DeploymentRules.common_heading`)
    common_heading: bool = False
    #: whole runs of the curriculum (seeds seed, seed + 1000, ...); the best on held-out scattered
    #: crowds is kept (1: a single run)
    restarts: int = 1
    restart_validation: int = 256
    #: the world model, the decision inputs, the layers' pass and the updates compiled (numba):
    #: the same tables bit for bit where the kernels compute as this CPU's numpy does (checked at
    #: start, :func:`compiled_here`; numpy otherwise), about three times as fast; False: numpy only
    compiled: bool = True

    def training_rules(self) -> DeploymentRules:
        """The rules the explored layer learns behind: the shield alone with ``shield`` (ranging
        with ``shield_ranging``), else none."""
        return DeploymentRules.tables_only().replace(
            shield=self.shield,
            sidestep=self.shield and self.sidestep,
            ranging=self.shield and self.shield_ranging,
            common_heading=self.shield and self.shield_ranging and self.common_heading,
        )

    def validation_rules(self) -> DeploymentRules:
        """The rules of every validation: as deployed, with this config's sidestep and wall
        following (none with ``validate_alone``)."""
        if self.validate_alone:
            return DeploymentRules.tables_only()
        return DeploymentRules(sidestep=self.sidestep, wall_follow=self.wall_follow, common_heading=self.common_heading)

    def curriculum(self, layer: int) -> LayerCurriculum:
        """Layer ``layer``'s curriculum with this config's options (:data:`CURRICULA` when neutral)."""
        cur = CURRICULA[layer]
        if self.parked > 0 and cur.layer >= 2:
            cur = replace(cur, parked=self.parked)
        return cur

    def options(self) -> dict:
        """The trainer's own options (everything but the physical and learning parameters, and
        ``compiled``, which changes the speed, not the tables)."""
        return {
            f.name: (list(v) if isinstance(v, tuple) else v)
            for f in fields(self)
            if f.name not in ("physical", "learning", "compiled")
            for v in [getattr(self, f.name)]
        }


#: the first seed of the default training scenarios: apart from the acceptance seeds 0-19, the
#: development seeds 5000-5059 and the evaluation seeds 100000-100499, 200000-200499, 300000-300499
TRAINING_SEED0 = 400_000

#: what one clean success is worth against one more robot home, and what a contact costs
CLEAN_VALUE = 10.0
CONTACT_COST = 5.0


@dataclass(frozen=True)
class SearchConfig:
    """How much the search tries and what it keeps."""

    #: candidate rows tried, the most promising first (:func:`~locirl_hw.learning.search.candidate_rows`)
    rows: int = 200
    #: per row, the best other behaviours (by the row's scores) tried in place of its choice
    alternatives: int = 3
    #: the summed run value of the affected runs must rise by this much to keep a change
    min_gain: float = CLEAN_VALUE
    #: rows looked up by more than this share of the runs are not tried (the cost of rerunning)
    max_share: float = 0.3
    #: layer 1 (32 rows, looked up by every run) is not searched: from this row on
    first_row: int = SINGLE_OFFSET
    #: passes over the candidates, each from the runs as the last left them (a pass that changes
    #: nothing ends the search); a row is judged again only when one of its runs changed
    passes: int = 1
    #: a run's value loses this much per decision the rules changed (judged behind the rules: so
    #: that the search also lowers how much they steer; 0: not counted)
    override_cost: float = 0.0
    #: a run's value gains this much per robot times the run's efficiency (so that the search also
    #: makes the robots brisker, on the slow clean runs as well as the failed ones; 0: not counted)
    efficiency_weight: float = 0.0

    def __post_init__(self) -> None:
        if self.rows < 0 or self.alternatives < 1 or self.passes < 1 or not 0.0 < self.max_share <= 1.0:
            raise ValueError("rows must be >= 0, alternatives and passes >= 1, and max_share in (0, 1]")
        if not 0.0 <= self.override_cost < float("inf"):
            raise ValueError(f"override_cost must be a finite number >= 0, got {self.override_cost}")
        if not 0.0 <= self.efficiency_weight < float("inf"):
            raise ValueError(f"efficiency_weight must be a finite number >= 0, got {self.efficiency_weight}")
