"""Simulated participants: the ground-truth human of a simulated study.

This is *not* the robot's model of the human (planner.kitchen.human_model): it is the person the robot
works with, drawn from a population written in the protocol. Keeping the two apart is what lets a
simulated study measure the planner against model mismatch, as a study with people does. She is a
`HumanSource` (humans.base).

Behaviour is landmark driven, as in the paper: pantry L5 -> L1 or L2 -> L3 (after L1) or L4 (after
L2) -> pantry, four times. She walks cell by cell along a shortest path (moving on a given step with
probability `speed`, with a small chance `motion_noise` of a random step), dwells at each landmark
for a per-visit number of steps around her own means (a random step off the landmark does not end
her stay), keeps clear of the robot's end effector (and, while the arm works at her own landmark,
of its way out), and reacts to the robot's messages:

- command "make the next sandwich at L_k": obeyed with probability p_c1, and only when she chooses
  her station, which she does at the pantry (Sec. 6.2: a command acts only at the pantry);
- inform "I am going to L_k": with probability p_c2 she avoids the robot's subgoal: she does not
  choose the station whose wrapping station is L_k, and does not head for L_k while the robot is
  committed to it;
- ask "where are you going?": answered with probability p_r, truthfully with probability p_t (else a
  uniformly drawn other landmark), `answer_delay_s` after the question (0: in the same step, as the
  robot's model assumes); unasked, she volunteers her subgoal with probability p_a per step.

Where she departs from the robot's model (planner.kitchen.human_model assumes none of this; each is a
participant parameter, 0 = as the model):

- listening costs time: while a message is being spoken (comm.speech_steps: the message's own
  duration) she moves with probability speed * (1 - listen_slowdown) and her stay at a landmark
  runs at (1 - listen_slowdown) of its pace;
- a message costs her a resumption lag: one heard in the middle of an activity (walking, cooking,
  wrapping) stops her for `resumption_lag_s` once it has been spoken; at a breakpoint (at the
  pantry, or within `breakpoint_window_s` of finishing an activity) for `breakpoint_lag_share` of it;
- interruptions annoy: each message that starts within h_RC of the previous one multiplies her
  compliance (p_c1, p_c2) for the rest of the trial by (1 - annoyance);
- an inform cures (`intent_share` of) her hesitation near the arm only while it is true: while
  the arm is on its way to, or working at, the landmark it named. An inform that is broken (the
  arm finished another activity while it was open) or contradicted (another inform replaced it
  before it was kept) lowers her reliance on informs by the factor (1 - trust_loss): the cure and
  her inform compliance p_c2 are scaled by it. Commands keep their own compliance;
- she keeps her own margin from the arm: she does not step into a cell within `arm_margin` cells
  (Manhattan, rounded) of the end effector, beyond the task's safety radius (0: she may walk into
  the radius and the robot holds, as in the lab).

Each magnitude's value, range and source are in the protocol (`[population]`, each table's
`range` and `source`); `departures_table` lists them, with the conditions each can touch.

The preset `model-response` (design.protocol) sets all of these to 0 and her compliance and response
to the robot's model's values; the preset `mirror` replaces her with the robot's complete model
itself (domains.kitchen.model_sampled): the sanity end of the scale.

A population is a set of distributions, one per parameter; participant k's parameter X is drawn
from its own generator, seeded by (population seed, k, X's name) alone: adding participants never
changes earlier ones, and changing one parameter's distribution changes no other draw of anyone
(a sweep's points are the same people but for the swept parameter).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from commplan_study import seeds, vocabulary
from commplan_study.humans.distributions import Distribution, beta, fixed, uniform
from planner.kitchen import comm
from planner.kitchen.task import (
    COOKED_AT_L1,
    COOKED_AT_L2,
    HAVE_INGREDIENTS,
    HUMAN_DOWN,
    HUMAN_LEFT,
    HUMAN_MOVES,
    HUMAN_RIGHT,
    HUMAN_UP,
    HUMAN_WAIT,
    N_MEALS,
    POUR,
    NEED_INGREDIENTS,
    KitchenTask,
)

SUBGOAL_INDEX = {name: i for i, name in enumerate(comm.SUBGOALS)}  # L1..L5 -> 0..4


@dataclass(frozen=True)
class ParticipantParams:
    """One simulated person. Dwell means are in timesteps; probabilities per step or per event."""

    speed: float = 0.9  # P(move on a step while walking)
    pref_l1: float = 0.5  # P(choose L1 over L2) at the pantry
    dwell_pantry: float = 14.0
    dwell_cook: float = 20.0
    dwell_wrap: float = 16.0
    dwell_sd: float = 3.0
    motion_noise: float = 0.02  # P(a random step instead of the intended one)
    p_c1: float = 0.9  # compliance to command (at the pantry)
    p_c2: float = 0.8  # compliance to inform (avoid the robot's subgoal)
    p_r: float = 0.9  # responsivity
    p_t: float = 0.9  # truthfulness of the sensed answer
    p_a: float = 0.01  # anticipatory sharing of intent, per step
    listen_slowdown: float = 0.0  # fraction of her pace lost while a message is spoken
    resumption_lag_s: float = 0.0  # seconds stopped after a message heard mid-activity
    breakpoint_lag_share: float = 0.0  # share of that lag for a message heard at a breakpoint
    breakpoint_window_s: float = 0.0  # seconds after finishing an activity that are a breakpoint
    annoyance: float = 0.0  # compliance lost (multiplicatively) per interrupting message
    trust_loss: float = 0.0  # reliance on informs lost (multiplicatively) per broken inform
    answer_delay_s: float = 0.0  # seconds from "Where are you going?" to her answer
    arm_margin: float = 0.0  # cells she keeps from the end effector (rounded)
    # conflicts with the arm (issue 28), none in the robot's model; 0: the old participant
    hesitation: float = 0.0  # fraction of her pace lost while the arm moves or pours near her
    misjudge: float = 0.0  # P(a step near the arm ignores it: into its cell, a collision)
    occlusion: float = 0.0  # P(per step near the arm) the sensing loses her hand
    intent_share: float = 0.0  # share of her hesitation that knowing the arm's destination
    # from a message removes (the rest: not knowing is not the cause)

    # the parameters that are not probabilities: steps, seconds, cells (>= 0)
    NON_NEGATIVE = (
        "dwell_pantry",
        "dwell_cook",
        "dwell_wrap",
        "dwell_sd",
        "answer_delay_s",
        "arm_margin",
        "resumption_lag_s",
        "breakpoint_window_s",
    )

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"{f.name} must be finite")
            if f.name in self.NON_NEGATIVE:
                if v < 0:
                    raise ValueError(f"{f.name} must be >= 0, got {v}")
            elif not 0.0 <= v <= 1.0:
                raise ValueError(f"{f.name} must be a probability in [0, 1], got {v}")


# the parameters the robot's model also has (planner.kitchen.human_model.HumanModelParams), and those it
# has not: how she departs from it
MODEL_RESPONSE = ("p_c1", "p_c2", "p_r", "p_t", "p_a")
DEPARTURES = (
    "listen_slowdown",
    "resumption_lag_s",
    "breakpoint_lag_share",
    "breakpoint_window_s",
    "annoyance",
    "trust_loss",
    "answer_delay_s",
    "arm_margin",
    "hesitation",
    "misjudge",
    "occlusion",
    "intent_share",
)
# within this many cells (Manhattan) of the end effector the arm is near her: she hesitates while
# it moves, may misjudge a step, and the sensing may lose her hand (the task's safety radius + 1)
NEAR_CELLS = 2
# the conditions a departure can change: "talking" (only a robot that speaks: the messages' costs
# and benefits) or "all" (the conflicts with the arm, met by every robot)
TOUCHES = {
    "listen_slowdown": "talking",
    "resumption_lag_s": "talking",
    "breakpoint_lag_share": "talking",
    "breakpoint_window_s": "talking",
    "annoyance": "talking",
    "trust_loss": "talking",
    "answer_delay_s": "talking",
    "intent_share": "talking",
    "arm_margin": "all",
    "hesitation": "all",
    "misjudge": "all",
    "occlusion": "all",
}


@dataclass(frozen=True)
class Population:
    """Distributions of every ParticipantParams field."""

    speed: Distribution = uniform(0.8, 0.95)
    pref_l1: Distribution = beta(2.0, 2.0, low=0.0, high=1.0)
    dwell_pantry: Distribution = uniform(12.0, 20.0)
    dwell_cook: Distribution = uniform(20.0, 30.0)
    dwell_wrap: Distribution = uniform(16.0, 24.0)
    dwell_sd: Distribution = fixed(3.0)
    motion_noise: Distribution = uniform(0.0, 0.04)
    p_c1: Distribution = uniform(0.8, 1.0)
    p_c2: Distribution = uniform(0.7, 0.95)
    p_r: Distribution = uniform(0.8, 1.0)
    p_t: Distribution = uniform(0.85, 1.0)
    p_a: Distribution = uniform(0.0, 0.02)
    # departures from the robot's model: off here (the old participant); protocols set them
    listen_slowdown: Distribution = fixed(0.0)
    resumption_lag_s: Distribution = fixed(0.0)
    breakpoint_lag_share: Distribution = fixed(0.0)
    breakpoint_window_s: Distribution = fixed(0.0)
    annoyance: Distribution = fixed(0.0)
    trust_loss: Distribution = fixed(0.0)
    answer_delay_s: Distribution = fixed(0.0)
    arm_margin: Distribution = fixed(0.0)
    hesitation: Distribution = fixed(0.0)
    misjudge: Distribution = fixed(0.0)
    occlusion: Distribution = fixed(0.0)
    intent_share: Distribution = fixed(0.0)

    def model_response(self, human_model: dict) -> "Population":
        """The `model-response` preset: her compliance and response are the robot's model's
        values (`human_model`: p_c1, p_c2, p_r, p_t, p_a) and every departure from the model is
        off; she is still this simulated participant (the `mirror` preset is the robot's model
        itself: domains.kitchen.model_sampled)."""
        return dataclasses.replace(
            self,
            **{k: fixed(float(human_model[k])) for k in MODEL_RESPONSE},
            **{k: fixed(0.0) for k in DEPARTURES},
        )

    def participant(self, study_seed: int, k: int) -> ParticipantParams:
        """Participant k's parameters: each a function of (study_seed, k, its name) alone, drawn
        from a stream of its own, so that another distribution for one parameter (a sweep's
        point, a calibration's candidate) leaves every other parameter of every person as it was."""
        return ParticipantParams(
            **{
                f.name: getattr(self, f.name).draw(
                    np.random.default_rng(
                        [int(study_seed), int(k), vocabulary.PARTICIPANT, seeds.name_key(f.name)]
                    )
                )
                for f in fields(self)
            }
        )

    def demonstrator(self, seed: int, k: int) -> ParticipantParams:
        """Demonstrator k of `seed` (domains.kitchen.learning.demonstrations): her parameters drawn as they were
        when the embedded model's demonstrations were recorded, one stream in field order, so that
        the shipped model and the kitchen DESPOT cases recorded with it (by a search no longer in
        the tree) are rebuilt exactly. A demonstrator is never a study's or a pilot's person, and
        no sweep varies her, so the pairing across settings that `participant` gives is not
        needed here."""
        rng = np.random.default_rng([int(seed), int(k), vocabulary.PARTICIPANT])
        return ParticipantParams(**{f.name: getattr(self, f.name).draw(rng) for f in fields(self)})


def departures_table(population: Population) -> list[dict]:
    """Every departure of the simulated person from the robot's model: its name, the value the
    population gives (the distribution), the range it is swept over and its source (from the
    protocol's table; "unsourced" where it names none), and the conditions it can touch."""
    rows = []
    for name in DEPARTURES:
        d = getattr(population, name)
        rows.append(
            {
                "name": name,
                "value": d.describe(),
                "range": None if d.range is None else list(d.range),
                "source": d.source or "unsourced",
                "touches": TOUCHES[name],
            }
        )
    return rows


class SimulatedHuman:
    """One simulated participant, as a `HumanSource`."""

    source = "simulated"
    can_be_influenced = True

    def __init__(self, task: KitchenTask, params: ParticipantParams, comm_model: comm.CommModel):
        self.task = task
        self.p = params
        self.comm = comm_model
        nx, ny = task.nx, task.ny
        self._lm_xy = {k: np.array(v) for k, v in task.landmarks.items()}
        self._landmark_at = {tuple(v): k for k, v in task.landmarks.items()}
        # where she keeps clear while the arm works at a landmark: within the safety radius of
        # the end effector there or of any waypoint of the arm's path to it (its way out)
        r = task.params.safety_radius
        self._keep_clear = {
            tuple(task.landmarks[name]): {
                (x, y)
                for x in range(nx)
                for y in range(ny)
                if any(abs(x - wx) + abs(y - wy) <= r for wx, wy in path)
            }
            for name, path in task.robot_paths.items()
        }
        self._grid = (nx, ny)
        dt = comm_model.timestep_s
        self._speech = [comm.speech_steps(m, dt) for m in range(len(comm.ROBOT_MESSAGES))]
        self._h_rc_steps = comm_model.params.h_rc_s / dt
        self._answer_delay = int(round(params.answer_delay_s / dt))
        self._lag_steps = params.resumption_lag_s / dt
        # a message within this long after she finished an activity comes at a breakpoint (Iqbal
        # & Bailey: between subtasks); so does one at the pantry, between sandwiches
        self._breakpoint_steps = params.breakpoint_window_s / dt
        self._margin = int(round(params.arm_margin))

    # visits per landmark kind and draws per sandwich held in advance (more wrap around)
    _N_VISITS = 64
    _N_CHOICES = 4  # per sandwich: preference, command compliance, inform compliance, hold back
    _ACTIVITY = {"L5": 0, "L1": 1, "L2": 1, "L3": 2, "L4": 2}  # collect, cook, wrap

    def reset(self, rng: np.random.Generator) -> None:
        # Common random numbers: what she does at the n-th visit of a landmark (dwell) and at the
        # k-th sandwich (station choice, compliance) is drawn in advance, indexed by n and k, not
        # from one stream in the order things happen. Two conditions run with one seed then give
        # her the same dwell times and preferences, so a paired comparison measures the robot,
        # not a reshuffled participant. Step-level draws (walking, talking) have their own streams.
        dwell_rng, choice_rng, self._talk_rng, self.rng, self._conflict_rng = rng.spawn(5)
        self._dwell_z = dwell_rng.standard_normal((3, self._N_VISITS))
        self._choice_u = choice_rng.random((N_MEALS + 1, self._N_CHOICES))
        self._visits = [0] * 3
        self.subgoal = "L5"  # the landmark she is heading to or working at (true x_H)
        self.dwell_left = None  # steps still to stay at the current landmark (None: not arrived)
        self.station = None  # L1/L2 chosen at the pantry for the current sandwich
        self._held_back = 0  # steps she has given way to the robot's announced subgoal
        self._t = 0  # steps of this trial so far
        self._last_message_t = None  # the step the robot's previous message began
        self._speaking_left = 0  # steps of the current message still being spoken
        self._interruptions = 0  # interrupting messages so far (her annoyance)
        self._lag_left = 0.0  # steps of resumption lag still to come (after the speech)
        self._since_finish = math.inf  # steps since she last finished an activity
        self._told = 0  # the open inform she has heard (s_RI's index; 0: none)
        self._reliance = 1.0  # her reliance on informs, lowered by each broken one
        self._answer = None  # (step due, utterance): her answer to an ask, not yet given
        self._last_rpos = None  # the arm's configuration she saw last step (is it moving?)
        self._hand_lost = False  # the robot's sensing has lost her hand: the arm holds
        self._misjudged = False  # this step she misjudges the arm

    def _hear(self, message: int, at_breakpoint: bool) -> None:
        """The robot starts saying `message` at this step."""
        t = self._t
        self._interruptions += (
            self._last_message_t is not None and t - self._last_message_t < self._h_rc_steps
        )
        self._last_message_t = t
        self._speaking_left = self._speech[message]
        self._lag_left += self._lag_steps * (self.p.breakpoint_lag_share if at_breakpoint else 1.0)

    def pace(self) -> float:
        """Her pace this step: slowed while a message is spoken, stopped while she resumes after
        it (the resumption lag, in steps, whole or a fraction of this one), else 1."""
        if self._speaking_left > 0:
            return 1.0 - self.p.listen_slowdown
        if self._lag_left > 0:
            stall = min(1.0, self._lag_left)
            self._lag_left -= stall
            return 1.0 - stall
        return 1.0

    def compliance(self, p: float) -> float:
        """A compliance probability after the interruptions so far."""
        return p * (1.0 - self.p.annoyance) ** self._interruptions

    def _track_inform(self, intent: int, message: int, target: str | None) -> bool:
        """Follow the inform she relies on (`intent`: s_RI after this step's message; `target`:
        the landmark the arm is on its way to or at, None at home). An open inform that ends
        without the arm at its landmark (another activity finished), or that another inform
        replaces, is broken: her reliance drops. True while the open inform is true: the arm is
        on its way to, or at, the landmark it named."""
        told = self._told
        if told and intent != told:
            kept = message not in comm.INFORMS and target == comm.INTENTS[told]
            if not kept:
                self._reliance *= 1.0 - self.p.trust_loss
        self._told = intent
        return bool(intent) and target == comm.INTENTS[intent]

    # --- decisions ------------------------------------------------------------------------

    def _draw_dwell(self, subgoal: str) -> int:
        mean = {
            "L5": self.p.dwell_pantry,
            "L1": self.p.dwell_cook,
            "L2": self.p.dwell_cook,
            "L3": self.p.dwell_wrap,
            "L4": self.p.dwell_wrap,
        }[subgoal]
        kind = self._ACTIVITY[subgoal]  # by activity, so that a changed station keeps her pace
        z = self._dwell_z[kind, self._visits[kind] % self._N_VISITS]
        self._visits[kind] += 1
        return max(1, int(round(mean + self.p.dwell_sd * z)))

    def _choice(self, s: int, which: int) -> float:
        """The uniform draw `which` for the sandwich under way in state s."""
        return float(self._choice_u[int(self.task.sandwiches_done(s)), which])

    def _choose_station(self, s: int, pending: int, intent: int) -> str:
        """At the pantry: command compliance (p_c1), else inform compliance (p_c2), else preference."""
        own = "L1" if self._choice(s, 0) < self.p.pref_l1 else "L2"
        if pending > 0 and self._choice(s, 1) < self.compliance(self.p.p_c1):
            return comm.PENDING[pending]
        avoid = {1: "L1", 2: "L2"}.get(intent)  # robot going to L3 (after L1) or L4 (after L2)
        if avoid is not None and own == avoid and self._choice(s, 2) < self._inform_compliance():
            return "L2" if avoid == "L1" else "L1"
        return own

    def _inform_compliance(self) -> float:
        """Inform compliance p_c2 after the interruptions and the broken informs so far."""
        return self.compliance(self.p.p_c2) * self._reliance

    def _next_subgoal(self, s: int, stage: int, pending: int, intent: int) -> str | None:
        if stage == NEED_INGREDIENTS:
            return "L5"
        if stage == HAVE_INGREDIENTS:
            return self._choose_station(s, pending, intent)
        if stage == COOKED_AT_L1:
            return "L3"
        if stage == COOKED_AT_L2:
            return "L4"
        return "L5"  # all sandwiches made: she steps back to the pantry, out of the robot's way

    def _step_toward(self, here: np.ndarray, goal: np.ndarray, robot_xy: np.ndarray) -> int:
        """A human action along a shortest path that does not step into the robot's cell.

        She may walk into the safety radius (the robot then holds, as in the lab); when the robot
        blocks her way she waits, or, if she is inside its safety radius and so holds it up, backs
        off half the time so that it can move on. When the arm is at her own landmark she keeps
        clear of it and of its way out (stepping out if she is in the way) until it has gone.
        """
        d = goal - here
        options = []
        if d[0]:
            options.append(HUMAN_RIGHT if d[0] > 0 else HUMAN_LEFT)
        if d[1]:
            options.append(HUMAN_UP if d[1] > 0 else HUMAN_DOWN)
        self.rng.shuffle(options)
        if options and self._misjudged:
            return options[0]  # she misjudges the arm: the step may be into it (a collision)
        radius = self.task.params.safety_radius
        gap = np.abs(here - robot_xy).sum()
        # the arm is working at her landmark: she waits clear of it and of its way out until it
        # leaves (stepping in would only stop it there)
        clear = self._keep_clear.get(tuple(goal)) if np.array_equal(goal, robot_xy) else None
        moves = [
            a
            for a in (HUMAN_UP, HUMAN_DOWN, HUMAN_LEFT, HUMAN_RIGHT)
            if self._on_grid(here + HUMAN_MOVES[a])
        ]
        away = [a for a in moves if np.abs(here + HUMAN_MOVES[a] - robot_xy).sum() > gap]
        if clear is not None and tuple(here) in clear:
            # out of the keep-clear cells (the robot's cell is one of them), else farther away
            out = [a for a in moves if tuple(here + HUMAN_MOVES[a]) not in clear] or away
            if out:
                return int(self.rng.choice(out))
        for a in options:
            nxt = here + HUMAN_MOVES[a]
            if np.array_equal(nxt, robot_xy) or (clear is not None and tuple(nxt) in clear):
                continue
            if self._margin and np.abs(nxt - robot_xy).sum() <= self._margin:
                continue  # her own margin from the arm
            return a
        if gap <= self._margin and away:
            return int(self.rng.choice(away))
        if gap <= radius and (clear is not None or self.rng.random() < 0.5):
            if away:
                return int(self.rng.choice(away))
        return HUMAN_WAIT

    def _on_grid(self, xy) -> bool:
        return 0 <= xy[0] < self._grid[0] and 0 <= xy[1] < self._grid[1]

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        """(a_H, a_HC) for task state s, comm state s_rc (before this step) and this step's message."""
        task, rng = self.task, self.rng
        _, _, intent, pending = (int(v) for v in self.comm.decode(s_rc))
        if message in comm.COMMANDS:
            pending = 1 + comm.COMMANDS.index(message)
        elif message in comm.INFORMS:
            intent = 1 + comm.INFORMS.index(message)
        stage = int(task.stage(s))
        here = np.array(task.human_xy(s)).reshape(2)
        robot_xy = task.robot_xy(s)

        if message != comm.NO_MESSAGE:
            # a breakpoint: at the pantry, or just after finishing an activity
            at_pantry = np.array_equal(here, self._lm_xy["L5"]) and stage in (NEED_INGREDIENTS, -1)
            self._hear(message, at_pantry or self._since_finish <= self._breakpoint_steps)
        pace = self.pace()
        # the arm near her: what she sees is where it is and whether it moves; where it is going
        # she knows only from a message (the open commitment of an inform)
        rpos = int(task.robot_pos[s])
        t_index = int(task.robot_pos_target[rpos])
        informed = self._track_inform(
            intent, message, None if t_index < 0 else task.robot_targets[t_index]
        )
        gap = int(np.abs(here - robot_xy).sum())
        near = gap <= NEAR_CELLS
        moving = self._last_rpos is not None and rpos != self._last_rpos
        self._last_rpos = rpos
        # pouring: at a cup (or the refill) whose work is not done, and not held for her (the
        # safety radius, an occlusion stop): it moves its wrist next to her
        pouring = (
            bool(task.legal_robot[s, POUR])
            and gap > task.params.safety_radius
            and not self._hand_lost
        )
        u_misjudge, u_lost = self._conflict_rng.random(2)  # every step: common random numbers
        if near and (moving or pouring):
            cure = self.p.intent_share * self._reliance * informed
            pace *= 1.0 - self.p.hesitation * (1.0 - cure)
        if self._hand_lost and not near:
            self._hand_lost = False  # she has left: the arm may move again
        elif near and u_lost < self.p.occlusion:
            self._hand_lost = True
        self._misjudged = near and u_misjudge < self.p.misjudge
        a_h = HUMAN_WAIT
        if self.subgoal is not None:
            goal = self._lm_xy[self.subgoal]
            at_goal = np.array_equal(here, goal)
            # her subgoal's activity is done once the stage has moved past it (normally by her
            # wait at the goal; motion noise can also complete it elsewhere)
            done_here = not self._stage_needs(self.subgoal, stage)
            if at_goal:
                if self.dwell_left is None:
                    self.dwell_left = self._draw_dwell(self.subgoal)
                self.dwell_left = max(0.0, self.dwell_left - pace)
            # she moves on once the activity is done and she has stayed her time there: a random
            # step off the landmark does not end her stay (she walks back), and holding back
            # does not start a new one. Done without her having arrived: she moves on at once.
            if done_here and not self.dwell_left:
                nxt = self._next_subgoal(s, stage, pending, intent)
                if not (at_goal and nxt is not None and self._avoids(s, nxt, intent)):
                    # else she waits while the robot works there
                    if nxt != self.subgoal:
                        self._since_finish = 0
                    self.subgoal, self.dwell_left = nxt, None
            if self.subgoal is not None and not at_goal and rng.random() < self.p.speed * pace:
                a_h = self._step_toward(here, self._lm_xy[self.subgoal], robot_xy)
            if rng.random() < self.p.motion_noise:
                a_h = int(rng.integers(0, len(HUMAN_MOVES)))
            if a_h == HUMAN_WAIT and self._hand_lost and (not at_goal or stage < 0):
                # the arm holds for her and she is only waiting (on her way, or resting at the
                # pantry with every sandwich made): she steps back so that it can go
                away = [
                    a
                    for a in (HUMAN_UP, HUMAN_DOWN, HUMAN_LEFT, HUMAN_RIGHT)
                    if self._on_grid(here + HUMAN_MOVES[a])
                    and np.abs(here + HUMAN_MOVES[a] - robot_xy).sum() > gap
                ]
                if away:
                    a_h = int(self._conflict_rng.choice(away))
            if a_h == HUMAN_WAIT:
                a_h = self._no_unmeant_work(here, stage, robot_xy)
        utterance = self._utter(message)
        self._speaking_left -= 1
        self._since_finish += 1
        self._t += 1
        return a_h, utterance

    def _no_unmeant_work(self, here: np.ndarray, stage: int, robot_xy: np.ndarray) -> int:
        """A wait on a landmark whose activity the stage needs finishes that activity (the task's
        rule). Unless it is the landmark she is working at, she did not mean it (a random step
        took her there, or the arm blocks her way back): she steps on instead, toward her
        subgoal, else anywhere but into the arm, so that no activity is done without her dwell."""
        name = self._landmark_at.get(tuple(here))
        if stage < 0 or name is None or name == self.subgoal or not self._stage_needs(name, stage):
            return HUMAN_WAIT
        if self.subgoal is not None:
            a = self._step_toward(here, self._lm_xy[self.subgoal], robot_xy)
            if a != HUMAN_WAIT:
                return a
        moves = [
            a
            for a in (HUMAN_UP, HUMAN_DOWN, HUMAN_LEFT, HUMAN_RIGHT)
            if self._on_grid(here + HUMAN_MOVES[a])
            and not np.array_equal(here + HUMAN_MOVES[a], robot_xy)
        ]
        return int(self.rng.choice(moves)) if moves else HUMAN_WAIT

    @staticmethod
    def _stage_needs(subgoal: str, stage: int) -> bool:
        """Is `subgoal` the landmark (or one of the stations) that the current stage needs?"""
        return (
            (subgoal == "L5" and stage in (NEED_INGREDIENTS, -1))
            or (subgoal in ("L1", "L2") and stage == HAVE_INGREDIENTS)
            or (subgoal == "L3" and stage == COOKED_AT_L1)
            or (subgoal == "L4" and stage == COOKED_AT_L2)
        )

    # how long she holds back for a robot that announced her next landmark but is not done there:
    # people give way, they do not wait forever (15 steps = 4.5 s, past the interruption interval)
    AVOID_PATIENCE_STEPS = 15

    def _avoids(self, s: int, nxt: str, intent: int) -> bool:
        """Inform compliance for a subgoal that is the robot's announced one (L3 or L4)."""
        announced = {1: "L3", 2: "L4"}.get(intent)
        if nxt != announced:
            self._held_back = 0
            return False
        if self._held_back == 0 and self._choice(s, 3) >= self._inform_compliance():
            return False
        self._held_back += 1
        return self._held_back <= self.AVOID_PATIENCE_STEPS

    def _utter(self, message: int) -> int:
        if self.subgoal is None:
            return comm.NO_UTTERANCE
        truth = SUBGOAL_INDEX[self.subgoal]
        rng = self._talk_rng
        if message == comm.ASK:
            answer = self._answer_to_ask(truth)
            if self._answer_delay == 0 or answer == comm.NO_UTTERANCE:
                return answer
            # she answers what she meant when asked, a moment later (by then it may be stale)
            self._answer = (self._t + self._answer_delay, answer)
            return comm.NO_UTTERANCE
        if self._answer is not None and self._t >= self._answer[0]:
            answer, self._answer = self._answer[1], None
            return answer
        if rng.random() < self.p.p_a:
            return truth
        return comm.NO_UTTERANCE

    def _answer_to_ask(self, truth: int) -> int:
        rng = self._talk_rng
        if rng.random() >= self.p.p_r:
            return comm.NO_UTTERANCE
        if rng.random() < self.p.p_t:
            return truth
        others = [k for k in range(len(comm.SUBGOALS)) if k != truth]
        return int(rng.choice(others))

    def hand_lost(self) -> bool:
        """Has the robot's sensing lost her hand this step (an occlusion, Appendix D: the arm is
        stopped and stays static until she leaves)? The environment holds the arm."""
        return self._hand_lost

    def true_subgoal(self) -> int | None:
        """x_H as an index into SUBGOALS, or None when she has finished."""
        return None if self.subgoal is None else SUBGOAL_INDEX[self.subgoal]

    def describe(self) -> dict:
        return {"source": self.source, **asdict(self.p)}


DEFAULT_POPULATION = Population()
