"""The simulated mover: the ground-truth person of a simulated Movers study, and her population.

She is not the robot's model of her (`planner.movers.human_model`, which this module never
imports, nor it this one): she is the person the robot works with, drawn from a population the
protocol writes, so that a simulated study measures the planner against a person it does not
know exactly. She is a `humans.base.HumanSource`.

Her behaviour, in the task's rules (`planner.movers.task`):
- she goes for one box at a time: at the start and after each delivery she chooses the box at
  its place nearest to her with probability `nearest_first` (ties evenly), else one of the
  other boxes left, evenly; on a step she walks with probability `speed` (times her pace,
  below), along a shortest walk (ties evenly), with a small chance `motion_noise` of a random
  action;
- on her box's cell she holds (a hold alone is a stay: the box needs both); if the robot has
  not joined her within `patience_s` and it stands on another box at its place, she goes there;
- carrying, she makes a shortest move to the truck (ties evenly) and drops it there.

What the robot's messages do to her:
- a command "Let's take box k." heard while she goes for a box: she switches to box k with
  probability p_c1 (one draw per command); heard while she carries, it waits for her next
  choice, which follows it with p_c1;
- an inform "I'm going for box k." likewise, with p_c2 (her reliance on the robot's word):
  she joins the robot's box, since the box needs them both;
- an ask "Which box are you going for?": answered with probability p_r, truthfully with p_t
  (else another subgoal, evenly), on the step it is asked; unasked she says her subgoal with
  probability p_a a step.
Where she departs from the robot's model (0 = as the model): while a message is spoken
(comm.speech_steps) she walks at (1 - listen_slowdown) of her pace, and after it she stops for
`resumption_lag_s` (a message costs her time, as interruptions do).

Every parameter's distribution has a `range` and a `source` (or "unsourced: ..." with what
gives its direction); a fixed value is its range's centre. Person k's parameter X is drawn from a
stream of its own, seeded by (population seed, k, X's name), so another distribution for one
parameter changes no other draw of anyone (the kitchen's rule, `domains.kitchen.simulated`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from commplan_study import seeds, vocabulary
from commplan_study.humans.distributions import Distribution, FixedDist, UniformDist
from planner.movers import comm
from planner.movers.task import (
    AT_PLACE,
    DOWN,
    HOLD,
    LEFT,
    N_ACTIONS,
    N_BOXES,
    RIGHT,
    STAY,
    TRUCK,
    UP,
    MoversTask,
)

WALKS = (UP, DOWN, LEFT, RIGHT)


@dataclass(frozen=True)
class MoverParams:
    """One simulated mover; each default is the centre of her population's range."""

    speed: float = 0.875  # P(she walks on a step)
    nearest_first: float = 0.7  # P(she chooses the nearest box left)
    motion_noise: float = 0.02  # P(a random action instead of hers)
    patience_s: float = 6.0  # seconds she waits on her box for the robot
    p_c1: float = 0.85  # command compliance
    p_c2: float = 0.725  # reliance on an inform (she joins the robot's box)
    p_r: float = 0.9  # responsivity to an ask
    p_t: float = 0.9  # truthfulness of the sensed answer
    p_a: float = 0.01  # her subgoal said unasked, per step
    listen_slowdown: float = 0.08  # pace lost while a message is spoken
    resumption_lag_s: float = 0.95  # seconds stopped after a message

    NON_NEGATIVE = ("patience_s", "resumption_lag_s")

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
            if f.name in self.NON_NEGATIVE:
                if v < 0:
                    raise ValueError(f"{f.name} must be >= 0, got {v}")
            elif not 0.0 <= v <= 1.0:
                raise ValueError(f"{f.name} must be a probability in [0, 1], got {v}")


def _u(low: float, high: float, source: str) -> Distribution:
    """A trait people differ in: uniform over its range."""
    return UniformDist(kind="uniform", low=low, high=high, range=(low, high), source=source)


def _f(low: float, high: float, source: str) -> Distribution:
    """A departure from the robot's model: its range's centre for everyone."""
    return FixedDist(kind="fixed", value=(low + high) / 2, range=(low, high), source=source)


@dataclass(frozen=True)
class MoverPopulation:
    """Distributions of every MoverParams field: people differ in the traits (uniform over the
    range), the departures from the robot's model are the range's centre for everyone."""

    speed: Distribution = _u(
        0.8, 0.95, "unsourced: the kitchen population's walking range (hri2020), a step a cell"
    )
    nearest_first: Distribution = _u(
        0.5,
        0.9,
        "unsourced: direction from the lab's Movers demonstrations (BTIL, Seo & Unhelkar 2022: "
        "teams mostly take the box nearest to them, not always); the range is ours",
    )
    motion_noise: Distribution = _u(0.0, 0.04, "unsourced: the kitchen population's range")
    patience_s: Distribution = _u(
        3.0,
        9.0,
        "unsourced: a person waiting for a partner at a heavy box gives up after seconds, not "
        "minutes; the range is ours",
    )
    p_c1: Distribution = _u(
        0.7,
        1.0,
        "unsourced: CommPlan's model assumes 0.9 for commands (Unhelkar et al. 2020, Sec. 6.2); "
        "a range around it",
    )
    p_c2: Distribution = _u(
        0.5,
        0.95,
        "unsourced: direction from Nikolaidis et al. 2018 (THRI 7(3): a robot's state messages "
        "are followed less than its commands); the range is ours",
    )
    p_r: Distribution = _u(0.8, 1.0, "Unhelkar et al. 2020 Sec. 6.3: p_r = 0.9, the centre")
    p_t: Distribution = _u(0.8, 1.0, "Unhelkar et al. 2020 Sec. 6.3: p_t = 0.9, the centre")
    p_a: Distribution = _u(0.0, 0.02, "Unhelkar et al. 2020 Sec. 6.3: p_a = 0.01, the centre")
    listen_slowdown: Distribution = _f(
        0.0,
        0.16,
        "walking while listening: young adults unaffected (J Mot Behav 2019, 51(4):416) to 16 % "
        "in older adults under a cognitive dual task (Smith et al., Gait & Posture 44:250); the "
        "range's centre",
    )
    resumption_lag_s: Distribution = _f(
        0.0,
        1.9,
        "resumption lag 3.8 s against 1.9 s between uninterrupted actions (Altmann & Trafton "
        "2004, CogSci 26): 1.9 s lost, an upper bound for a short message; the range's centre",
    )

    def participant(self, seed: int, k: int) -> MoverParams:
        """Person k: each parameter from its own stream of (seed, k, its name)."""
        return MoverParams(
            **{
                f.name: getattr(self, f.name).draw(
                    np.random.default_rng(
                        [int(seed), int(k), vocabulary.PARTICIPANT, seeds.name_key(f.name)]
                    )
                )
                for f in fields(self)
            }
        )

    def table(self) -> list[dict]:
        """Every parameter: its distribution, range and source."""
        return [
            {
                "name": f.name,
                "value": getattr(self, f.name).describe(),
                "range": list(getattr(self, f.name).range),
                "source": getattr(self, f.name).source,
            }
            for f in fields(self)
        ]


DEFAULT_POPULATION = MoverPopulation()

# which conditions each of her parameters can touch: "talking", only a robot that speaks
# (Hand-crafted and CommPlan: what she does with a message, and what hearing one costs her);
# "all", every robot (her pace, her choices, and what she says unasked, which every robot's
# belief reads)
TOUCHES = {
    "speed": "all",
    "nearest_first": "all",
    "motion_noise": "all",
    "patience_s": "all",
    "p_c1": "talking",
    "p_c2": "talking",
    "p_r": "talking",
    "p_t": "talking",
    "p_a": "all",
    "listen_slowdown": "talking",
    "resumption_lag_s": "talking",
}


class SimulatedMover:
    """One simulated mover, as a `HumanSource`."""

    source = "simulated"
    can_be_influenced = True

    def __init__(self, task: MoversTask, params: MoverParams, comm_model: comm.CommModel):
        self.task, self.p, self.comm = task, params, comm_model
        dt = comm_model.timestep_s
        self._speech = [comm.speech_steps(m, dt) for m in range(comm.N_MESSAGES)]
        self._lag_steps = params.resumption_lag_s / dt
        self._patience_steps = int(round(params.patience_s / dt))

    def reset(self, rng: np.random.Generator) -> None:
        # her choices (which box, whether she follows a message) come from one stream, her
        # steps from another, her words from a third: a robot that talks more or less does not
        # reshuffle where she walks
        self._choice_rng, self.rng, self._talk_rng = rng.spawn(3)
        self.subgoal: int | None = None  # the box she goes for, TRUCK carrying, None: done
        self._pending: int | None = None  # a command heard while carrying, for her next choice
        self._told: int | None = None  # an inform heard while carrying, likewise
        self._waited = 0  # steps on her box without the robot
        self._speaking_left = 0
        self._lag_left = 0.0
        self._last_mask = None

    # --- her choices ------------------------------------------------------------------------

    def _boxes_left(self, s: int) -> list[int]:
        return [k for k in range(N_BOXES) if self.task.box_status[s, k] == AT_PLACE]

    def _choose(self, s: int) -> int:
        """Her next box: a message's box if she follows it, else nearest first (module doc)."""
        left = self._boxes_left(s)
        rng = self._choice_rng
        for said, p in ((self._pending, self.p.p_c1), (self._told, self.p.p_c2)):
            u = rng.random()
            if said is not None and said in left and u < p:
                self._pending = self._told = None
                return said
        self._pending = self._told = None
        h = int(self.task.human_cell[s])
        d = np.array([self.task.walk_distance[h, self.task.box_cell[k]] for k in left])
        nearest = [k for k, dk in zip(left, d) if dk == d.min()]
        others = [k for k in left if k not in nearest]
        u, pick = rng.random(), rng.random()
        pool = nearest if (u < self.p.nearest_first or not others) else others
        return pool[min(int(pick * len(pool)), len(pool) - 1)]

    def _hear(self, s: int, message: int) -> None:
        self._speaking_left = self._speech[message]
        self._lag_left += self._lag_steps
        box = comm.box_of(message)
        if box < 0:
            return
        p = self.p.p_c1 if message in comm.COMMANDS else self.p.p_c2
        u = self._choice_rng.random()
        if self.subgoal == TRUCK:  # for her next choice
            if message in comm.COMMANDS:
                self._pending = box
            else:
                self._told = box
        elif self.subgoal is not None and u < p and box in self._boxes_left(s):
            if box != self.subgoal:
                self._waited = 0
            self.subgoal = box

    def pace(self) -> float:
        """Slowed while a message is spoken, stopped during the resumption lag after it."""
        if self._speaking_left > 0:
            return 1.0 - self.p.listen_slowdown
        if self._lag_left > 0:
            stall = min(1.0, self._lag_left)
            self._lag_left -= stall
            return 1.0 - stall
        return 1.0

    # --- a step -----------------------------------------------------------------------------

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        """(a_H, utterance) in task state s, comm state s_rc before this step, and this step's
        robot message."""
        task = self.task
        if task.done[s]:
            self.subgoal = None
        elif task.carrying[s]:
            self.subgoal = TRUCK
        elif (
            self.subgoal is None or self.subgoal == TRUCK or self.subgoal not in self._boxes_left(s)
        ):
            self.subgoal = self._choose(s)
            self._waited = 0
        if message != comm.NO_MESSAGE:
            self._hear(s, message)
        pace = self.pace()
        a_h = STAY
        if self.subgoal is not None:
            a_h = self._intended(s, pace)
        if self.rng.random() < self.p.motion_noise:
            a_h = int(self.rng.integers(0, N_ACTIONS))
        utterance = self._utter(message)
        self._speaking_left -= 1
        return a_h, utterance

    def _intended(self, s: int, pace: float) -> int:
        task = self.task
        h, r = int(task.human_cell[s]), int(task.robot_cell[s])
        if self.subgoal == TRUCK:
            if h == task.truck_cell:
                return HOLD
            cd = task.carry_distance[int(task.at_place_mask[s])]
            status = task.box_status[s]
            closer = [a for a in WALKS if cd[int(task.carry_to(h, a, status))] < cd[h]]
            return self._walk(closer, pace)
        goal = int(task.box_cell[self.subgoal])
        if h == goal:
            if r != goal:
                self._waited += 1
                if self._waited > self._patience_steps:
                    # the robot stands on another box: she goes there
                    there = [k for k in self._boxes_left(s) if task.box_cell[k] == r]
                    if there:
                        self.subgoal, self._waited = there[0], 0
                        return self._intended(s, pace)
            return HOLD
        wd = task.walk_distance
        closer = [a for a in WALKS if wd[int(task.walk_to(h, a)), goal] < wd[h, goal]]
        return self._walk(closer, pace)

    def _walk(self, closer: list[int], pace: float) -> int:
        if not closer or self.rng.random() >= self.p.speed * pace:
            return STAY
        return int(closer[min(int(self.rng.random() * len(closer)), len(closer) - 1)])

    def _utter(self, message: int) -> int:
        if self.subgoal is None:
            return comm.NO_UTTERANCE
        rng = self._talk_rng
        if message == comm.ASK:
            if rng.random() >= self.p.p_r:
                return comm.NO_UTTERANCE
            if rng.random() < self.p.p_t:
                return self.subgoal
            others = [k for k in range(len(comm.SUBGOALS)) if k != self.subgoal]
            return int(others[min(int(rng.random() * len(others)), len(others) - 1)])
        if rng.random() < self.p.p_a:
            return self.subgoal
        return comm.NO_UTTERANCE

    def true_subgoal(self) -> int | None:
        return self.subgoal

    def describe(self) -> dict:
        return {"source": self.source, "domain": "movers", **asdict(self.p)}
