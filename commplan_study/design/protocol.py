"""Study protocols: a TOML file validated into typed settings.

A protocol says everything a study needs to be rerun: the design (participants, conditions,
repetitions, training trial, counterbalancing, seed), the parameters of the task and of the
communication cost (Sec. 3, Eq. 1), the robot's model of the human (compliance, responsivity:
Sec. 6.2-6.3), the planner's settings (DESPOT K, D, lambda and its budget, Sec. 7; CommPlan's own
price of a message, `[planner.cost]`, apart from the reported reward) and the
simulated population the participants are drawn from (the robot's model of the human and the
simulated person are two separate things, never one); for sessions with people, the activity
durations of the browser kitchen (`[live]`) and the forms (`[questionnaire]`, defaults in
`commplan_study.design.questionnaire`).

    proto = load_protocol("protocols/hri2020.toml")
    proto.settings.study.conditions      # ['Silent', 'Hand-crafted', 'CommPlan']
    proto.domain                         # its [task] domain's Domain (the kitchen by default)
    proto.population()                   # the domain's population (domains.kitchen.simulated.Population)
    proto.domain.robot_settings(proto), proto.sha256

Every problem in a file is reported on one line that names the file, the field and what was
expected (`BadInput`), never as a pydantic dump. The built-in protocols are the repository's
`protocols/` folder, which ships with the package as `commplan_study.protocols` (pyproject.toml
maps it), so an installed package runs each of `BUILTIN` by name.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.resources
import json
import math
import os
import tomllib
import typing
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from commplan_study.design import BUILTIN  # noqa: F401 - also read as protocol.BUILTIN
from commplan_study import registry
from commplan_study.design import hypotheses as _hypotheses
from commplan_study.design.questionnaire import ExclusionsSection, QuestionnaireSection
from commplan_study.design.section import HumanModelSectionBase, Section, TaskSectionBase
from commplan_study.design.section import Probability as _Probability
from commplan_study.errors import BadInput, read_input
from commplan_study.humans.distributions import BY_KIND, KINDS
from commplan_study.vocabulary import CONDITIONS, DEMONSTRATOR_SEED, PERSONALISE, PROBED
from planner.solver.settings import Budget, DespotSettings

# the study name is written into every log's metadata and the manifest: a plain name
_NAME_RE = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"


_Section = Section  # every table of the protocol (domains.section)


def _check_condition(name: str) -> str:
    if name not in CONDITIONS:
        raise ValueError(f"unknown condition {name!r}; expected one of {', '.join(CONDITIONS)}")
    return name


class StudySection(_Section):
    """The within-subject design (Sec. 8, Appendix D)."""

    name: str = Field(pattern=_NAME_RE)
    description: str = ""
    participants: int = Field(ge=1, le=9999)
    seed: int = Field(ge=0)
    conditions: list[str] = Field(min_length=1)
    repetitions: int = Field(ge=1)
    training: bool = True
    training_condition: str = "Silent"
    counterbalancing: Literal["williams", "random", "fixed"] = "williams"
    max_steps: int = Field(default=1500, ge=1)

    @field_validator("conditions")
    @classmethod
    def _known_unique(cls, v: list[str]) -> list[str]:
        for name in v:
            _check_condition(name)
        dup = sorted({c for c in v if v.count(c) > 1})
        if dup:
            raise ValueError(f"condition(s) {', '.join(dup)} listed twice; each condition once")
        return v

    @field_validator("training_condition")
    @classmethod
    def _known(cls, v: str) -> str:
        return _check_condition(v)


class CommunicationSection(_Section):
    """Communication cost, Eq. (1) and the commitment reward (planner.kitchen.comm.CommParams)."""

    h_rc_s: float = Field(gt=0)
    rho_a: float = Field(gt=0)
    rho_b: float = Field(ge=1)
    commitment_bonus: float = 0.5
    commitment_penalty: float = -5.0


class PilotSection(_Section):
    """The pilot population every setting chosen by trying values is tuned on (`sweep`): its own
    seed, never the study's participants nor the model's demonstrators."""

    seed: int = Field(ge=0)
    participants: int = Field(default=30, ge=1, le=9999)


class BudgetSection(_Section):
    """Exactly one: `time_s` per decision (live, the paper's 0.3 s) or `trials` of DESPOT search
    per decision (an effort budget: the same decisions on any machine, for simulated studies)."""

    trials: int | None = Field(default=None, ge=1)
    time_s: float | None = Field(default=None, gt=0)

    @model_validator(mode="after")
    def _exactly_one(self):
        self.budget()  # planner.solver.settings.Budget says what a budget is, once
        return self

    def budget(self) -> Budget:
        return Budget(trials=self.trials, time_s=self.time_s)


class MessagePriceSection(_Section):
    """Eq. (1)'s rho_a and rho_b of one message kind in CommPlan's planner (absent: [communication]'s)."""

    rho_a: float | None = Field(default=None, gt=0)
    rho_b: float | None = Field(default=None, ge=1)


class PlannerCostSection(_Section):
    """`[planner.cost]`: what CommPlan's planner believes communication costs (Eq. 1's rho_a and
    rho_b per message kind, h_RC, the commitment bonus and penalty), read by the planner alone:
    the shared reward a trial reports stays Eq. 1 with `[communication]`'s values. Every field
    left out is `[communication]`'s. The price of the speech time a message takes is the robot's
    model of her, `[human_model] listen_slowdown`, and is not repeated here."""

    h_rc_s: float | None = Field(default=None, gt=0)
    commitment_bonus: float | None = None
    commitment_penalty: float | None = None
    command: MessagePriceSection = Field(default_factory=MessagePriceSection)
    inform: MessagePriceSection = Field(default_factory=MessagePriceSection)
    ask: MessagePriceSection = Field(default_factory=MessagePriceSection)


class PlannerSection(_Section):
    """DESPOT (Sec. 7), the Hand-crafted rules' threshold (Sec. 8) and CommPlan's price of a
    message (`cost`; none: the reported reward's)."""

    scenarios: int = Field(ge=1)  # K
    depth: int = Field(ge=1)  # D
    regularization: float = Field(ge=0)  # lambda
    budget: BudgetSection
    discount: float = Field(default=1.0, gt=0, le=1)  # gamma, the task MMDP's (Sec. 7)
    target_gap: float = Field(default=0.95, gt=0, le=1)  # DESPOT's xi
    hand_crafted_ask_below: _Probability = 0.35  # ask when max Pr(x_H) is below this
    prefer_default: float = Field(default=0.5, ge=0)  # keep the default action within this margin
    message_margin: float = Field(default=0.5, ge=0)  # CommPlan: a message must beat it by this
    # Hand-crafted's limits beyond the paper's four rules
    hand_crafted_ask_once: bool = False  # ask at most once a trial
    hand_crafted_inform_once: bool = False  # announce each activity once a trial
    cost: PlannerCostSection | None = None

    def despot(self) -> DespotSettings:
        """DESPOT's settings of this table (K, D, lambda, xi and the budget), every domain's."""
        return DespotSettings(
            K=self.scenarios,
            D=self.depth,
            lam=self.regularization,
            xi=self.target_gap,
            budget=self.budget.budget(),
        )


class LiveSection(_Section):
    """A session with a person in a browser (`session --human browser`): how many steps of
    holding the work key each activity takes (the defaults are the middles of the simulated
    population's dwell times), and whether the robot's messages are spoken by default."""

    collect_steps: int = Field(default=16, ge=1)  # at the pantry L5
    cook_steps: int = Field(default=25, ge=1)  # at L1 or L2
    wrap_steps: int = Field(default=20, ge=1)  # at L3 or L4
    speech: bool = True
    # The arm held for her (the safety stop) this many steps in a row, and she is not working:
    # her page tells her to step back and the experimenter's page alerts (10 = 3 s)
    hold_warn_steps: int = Field(default=10, ge=1)
    # ... this many: the arm retreats home (domains.kitchen.trial; a departure from the paper's "static until
    # the human leaves", for a person who waits for the arm). None: the paper's arm. It applies
    # to every trial of the protocol, a person's or a simulated one's
    hold_retreat_steps: int | None = Field(default=None, ge=1)
    # a recruiting panel's completion link (Prolific's https://app.prolific.com/submissions/
    # complete?cc=CODE): her page sends her there once her session is done; "": the thanks only
    completion_url: str = ""
    # ... and its link for one who quits the study (her page's "Quit the study": Prolific's
    # no-consent or return code, complete?cc=CODE); "": her page thanks her and says she may
    # close it
    return_url: str = ""

    @field_validator("completion_url", "return_url")
    @classmethod
    def _web_address(cls, v: str) -> str:
        if v and not v.startswith(("https://", "http://")):
            raise ValueError(f"expected an http(s):// address, got {v!r}")
        return v

    @model_validator(mode="after")
    def _warn_before_retreat(self):
        if self.hold_retreat_steps is not None and self.hold_retreat_steps <= self.hold_warn_steps:
            raise ValueError(
                f"hold_retreat_steps ({self.hold_retreat_steps}) must be more than "
                f"hold_warn_steps ({self.hold_warn_steps}): she is told to step back first"
            )
        return self


class ReportingSection(_Section):
    """What a paper's participants section reports and no trial records: how people were
    recruited and what they were paid (the reporting appendix of `analyze` prints them)."""

    recruitment: str = ""  # e.g. "university mailing lists and flyers"
    compensation: str = ""  # e.g. "a $15 gift card for a 60-minute session"


class AnalysisSection(_Section):
    """The analysis fixed before the study (`prereg` states it): the equivalence margin of each
    measure, in its own units, for the two one-sided tests of the mixed model's contrasts
    (`analyze --model lmm`: H2 "equivalent within ±margin" only when both reject), and why that
    margin (a source, or the convention that sets it: a smallest effect size of interest)."""

    equivalence_margin: dict[str, float] = Field(default_factory=dict)
    margin_rationale: str = ""

    @field_validator("equivalence_margin")
    @classmethod
    def _positive(cls, v: dict[str, float]) -> dict[str, float]:
        from analysis.trials import FLUENCY_FIELDS, SUMMARY_MEASURES

        known = (*SUMMARY_MEASURES, *FLUENCY_FIELDS)
        for measure, margin in v.items():
            if measure not in known:  # a typo would leave the TOST silently undone
                raise ValueError(f"{measure}: not a measure; expected one of {', '.join(known)}")
            if not (margin > 0 and math.isfinite(margin)):
                raise ValueError(f"{measure}: expected a positive margin, not {margin}")
        return v


class CalibrationResult(_Section):
    """What `calibrate` found (written by it): the fitted mean, the objective there, the pilot
    people it ran on and their Silent figures."""

    fitted: float
    objective: float
    pilot_seed: int
    participants: int
    trials: int
    evaluations: int
    silent_task_time_s: float
    silent_task_time_se: float
    silent_shared_reward: float
    silent_shared_reward_se: float
    z_task_time: float
    z_shared_reward: float
    package_version: str = ""


class CalibrationSection(_Section):
    """`calibrate`: which population parameter is fitted (one value for everyone) to which
    Table 1 row, on how many pilot people at what effort (benchmarks.calibrate)."""

    parameter: Literal["hesitation", "misjudge", "occlusion"] = "hesitation"
    bounds: list[float] = [0.0, 1.0]
    condition: Literal["Silent"] = "Silent"
    task_time_s: float = Field(gt=0)
    task_time_se: float = Field(gt=0)
    shared_reward: float
    shared_reward_se: float = Field(gt=0)
    participants: int = Field(default=12, ge=2)
    trials: int = Field(default=40, ge=1)
    xatol: float = Field(default=0.02, gt=0)
    maxiter: int = Field(default=10, ge=1)
    result: CalibrationResult | None = None

    @model_validator(mode="after")
    def _bounds(self):
        if len(self.bounds) != 2 or not 0 <= self.bounds[0] < self.bounds[1] <= 1:
            raise ValueError(f"bounds: expected 0 <= low < high <= 1, got {list(self.bounds)}")
        return self


class TuningSection(_Section):
    """Where a protocol's `[planner.cost]` comes from (written by `tune`): the search's command,
    objective, space, seeds, trials, and its gain over Silent on the search's people and on
    fresh validation people, beside the paper cost's (paired means and 95 % CIs)."""

    command: str
    objective: str
    space: list[str]
    sets: list[str] = []
    search_seed: int
    search_people: int
    rungs: list[int]
    sampler_seed: int
    trials: int
    completed: int
    pruned: int
    best_trial: int
    search_gain: float
    search_gain_ci95: list[float]
    search_paper_gain: float
    search_paper_gain_ci95: list[float]
    validation_seed: int
    validation_people: int
    validation_gain: float
    validation_gain_ci95: list[float]
    validation_paper_gain: float
    validation_paper_gain_ci95: list[float]
    validation_tuned_vs_paper: float
    validation_tuned_vs_paper_ci95: list[float]
    package_version: str = ""


class BetaPriorSection(_Section):
    """A Beta(a, b) prior of the probe's estimate."""

    a: float = Field(gt=0)
    b: float = Field(gt=0)


def _default_priors():  # domains.kitchen.learning.personalise.Priors' values, stated here for the protocol
    return {
        "p_c1": BetaPriorSection(a=1.0, b=1.0),
        "p_c2": BetaPriorSection(a=1.0, b=1.0),
        "p_r": BetaPriorSection(a=4.5, b=0.5),
        "p_t": BetaPriorSection(a=4.5, b=0.5),
        "pref_l1": BetaPriorSection(a=1.0, b=1.0),
    }


class ProbePriorSection(_Section):
    """`[robot.probe.prior]`: the stated priors of the probe's estimate (domains.kitchen.learning.personalise:
    compliance and preference uniform, p_r and p_t centred on the paper's 0.9; assumptions)."""

    p_c1: BetaPriorSection = Field(default_factory=lambda: _default_priors()["p_c1"])
    p_c2: BetaPriorSection = Field(default_factory=lambda: _default_priors()["p_c2"])
    p_r: BetaPriorSection = Field(default_factory=lambda: _default_priors()["p_r"])
    p_t: BetaPriorSection = Field(default_factory=lambda: _default_priors()["p_t"])
    pref_l1: BetaPriorSection = Field(default_factory=lambda: _default_priors()["pref_l1"])


_Meal = Annotated[int, Field(ge=1, le=4)]


class ProbeSection(_Section):
    """`[robot.probe]`: the training trial's script (domains.kitchen.learning.personalise.ProbeScript): the meals
    (1..4) at whose pantry visit the robot commands a station or informs its cup, and those in
    which it asks her where she is going once she has left the pantry."""

    commands: list[_Meal] = [2, 4]
    informs: list[_Meal] = [3]
    asks: list[_Meal] = [1, 3]
    ask_cells: int = Field(default=2, ge=1, le=4)
    answer_window_s: float = Field(default=2.0, gt=0)
    prior: ProbePriorSection = Field(default_factory=ProbePriorSection)


class RobotSection(_Section):
    """`[robot]`: how each person's robot is made. `personalise = "none"`: one model for everyone
    (the paper's robot); "probe": her training trial is a probe (`[robot.probe]`) and every
    condition's robot for her plans with her posterior (domains.kitchen.learning.personalise); "online": every
    condition's robot plans with the typed model (planner.kitchen.typed_model), whose belief
    learns her type during each trial; "probe+online": the typed model with her probe's
    posterior over the types as its prior."""

    personalise: Literal[PERSONALISE] = "none"
    probe: ProbeSection = Field(default_factory=ProbeSection)


class ConfirmationSection(_Section):
    """`[confirmation]`: the sealed population of a confirmatory run (pipeline.prediction). Its
    people are drawn by `replicate --confirm` alone, once, after a prediction record of this
    exact protocol, model and source exists; every other use of the seed is refused. `of` is
    set only in the protocol that run writes (study.seed = seed): the sha256 of the protocol
    it confirms."""

    seed: int = Field(ge=0)
    participants: int | None = Field(default=None, ge=1, le=9999)  # none: study.participants
    of: str = ""


class ProtocolSettings(_Section):
    """A protocol's tables. `[task]` and `[population]` are its domain's (`settings_model`):
    these two annotations are the part every domain shares."""

    study: StudySection
    task: TaskSectionBase
    communication: CommunicationSection
    human_model: HumanModelSectionBase
    planner: PlannerSection
    pilot: PilotSection
    population: Section
    live: LiveSection = Field(default_factory=LiveSection)
    questionnaire: QuestionnaireSection = Field(default_factory=QuestionnaireSection)
    # whom the analysis leaves out (failed attention checks, incomplete, returned)
    exclusions: ExclusionsSection = Field(default_factory=ExclusionsSection)
    reporting: ReportingSection = Field(default_factory=ReportingSection)
    analysis: AnalysisSection = Field(default_factory=AnalysisSection)
    calibration: CalibrationSection | None = None
    tuning: TuningSection | None = None
    robot: RobotSection = Field(default_factory=RobotSection)
    confirmation: ConfirmationSection | None = None
    # the hypotheses prereg states and the analysis tests (design.hypotheses); none: the paper's
    hypotheses: dict[str, _hypotheses.Hypothesis] | None = None

    @field_validator("hypotheses")
    @classmethod
    def _hypotheses_run(cls, v, info):
        if v is not None:  # [study] comes first: its conditions, when it is valid
            study = info.data.get("study")
            _hypotheses.check(v, None if study is None else study.conditions)
        return v

    @model_validator(mode="after")
    def _attention_rule_can_apply(self):
        k = self.exclusions.attention_failed
        n = len(self.questionnaire.attention_checks()) * len(self.study.conditions)
        if k is not None and k > n:
            raise ValueError(
                f"exclusions.attention_failed = {k}, but a participant answers {n} attention "
                "check(s) (questionnaire items with expect, once per condition)"
            )
        return self

    @model_validator(mode="after")
    def _sealed(self):
        c = self.confirmation
        if c is None:
            return self
        if c.seed in (self.pilot.seed, DEMONSTRATOR_SEED):
            raise ValueError(
                f"confirmation.seed {c.seed} is the pilot's or the demonstrators'; the "
                "confirmation's people must be people no one has run"
            )
        if (self.study.seed == c.seed) != bool(c.of):
            raise ValueError(
                f"study.seed {self.study.seed} is the sealed confirmation seed; its people are "
                "drawn only by `replicate --confirm`"
                if not c.of
                else "confirmation.of is set only with study.seed = confirmation.seed"
            )
        return self

    @model_validator(mode="after")
    def _probe_needs_training(self):
        if self.robot.personalise in PROBED and not self.study.training:
            raise ValueError(
                f'robot.personalise = "{self.robot.personalise}" needs study.training = true '
                "(the training trial is the probe)"
            )
        return self

    @model_validator(mode="after")
    def _own_seeds(self):
        if self.pilot.seed == self.study.seed:
            raise ValueError("pilot.seed equals study.seed; the pilot must be other people")
        if DEMONSTRATOR_SEED in (self.pilot.seed, self.study.seed):
            raise ValueError(
                f"seed {DEMONSTRATOR_SEED} is the demonstrators' (vocabulary.DEMONSTRATOR_SEED); "
                "use another for study.seed and pilot.seed"
            )
        cost = self.planner.cost
        if cost is not None and cost.h_rc_s is not None and cost.h_rc_s > self.communication.h_rc_s:
            raise ValueError(
                f"planner.cost.h_rc_s ({cost.h_rc_s} s) is longer than "
                f"communication.h_rc_s ({self.communication.h_rc_s} s); s_RC "
                f"remembers the time since a message only that long"
            )
        # a live step is paced at task.timestep_s and its decision must come within it
        t_max, step = self.planner.budget.time_s, self.task.timestep_s
        if t_max is not None and t_max > step:
            raise ValueError(
                f"planner.budget.time_s ({t_max} s) is longer than a step "
                f"(task.timestep_s = {step} s); a decision must fit in its step"
            )
        return self


# --- loading ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Protocol:
    """A validated protocol file: its settings, exact bytes and their sha256."""

    path: Path
    raw: bytes
    settings: ProtocolSettings

    @cached_property
    def sha256(self) -> str:
        return hashlib.sha256(self.raw).hexdigest()

    @property
    def study(self) -> StudySection:
        return self.settings.study

    @property
    def questionnaire(self) -> QuestionnaireSection:
        return self.settings.questionnaire

    @property
    def domain(self):
        """The protocol's domain (`domain.Domain`, `[task] domain`)."""
        return registry.get(self.settings.task.domain)

    def population(self):
        """The simulated population of `[population]` (its domain's: the kitchen's is
        `domains.kitchen.simulated.Population`): `participant(seed, k)` is person k."""
        return self.domain.population(self)

    @property
    def true_mirror(self) -> bool:
        """`population.preset = "mirror"`: the participants are the robot's complete model."""
        return self.settings.population.preset == "mirror"

    def model_path(self) -> Path | None:
        """The interim model file the robot uses (relative to the protocol's folder), or None for
        the embedded default."""
        m = self.settings.human_model.model
        # normalised: "../model/x.npz" from a study folder not created yet still names the file
        return None if m is None else Path(os.path.normpath(self.path.parent / m))

    def require_model(self) -> Path | None:
        """`model_path`, which must exist now (a trial is about to use it): BadInput naming the
        protocol, the field and the path resolved, if not."""
        path = self.model_path()
        if path is not None and not path.is_file():
            raise BadInput(
                f"{self.path}: field human_model.model: no such model file "
                f"{path.resolve()} (given {self.settings.human_model.model!r}, "
                "relative to the protocol's folder)"
            )
        return path

    def planner_settings(self) -> dict:
        """The robot's settings as each log's metadata records them (its domain's
        `robot_settings(protocol).record()`)."""
        return self.domain.robot_settings(self).record()


# the sections whose fields `sweep --set` may vary: the simulated person, the planner's settings
# and the robot's model of her (tuned on the pilot population), and the pilot's own seed (`tune`
# validates on a fresh one; the study's seed is refused by ProtocolSettings)
OVERRIDABLE = ("population", "planner", "human_model", "pilot")


def with_overrides(proto: Protocol, overrides: dict) -> Protocol:
    """`proto` with fields set, {"population.p_c1": 0.5, "planner.regularization": 0.3, ...}: a
    population parameter becomes that fixed value (`population.preset` is the preset's name).
    Validated like the file; BadInput names the field. Its `raw` is the file's bytes and a comment
    line of the overrides, so its sha256 differs from the file's."""
    data = tomllib.loads(proto.raw.decode("utf-8"))
    for key, value in overrides.items():
        section, *path = key.split(".")
        name = path[-1] if path else ""
        if (
            section not in OVERRIDABLE
            or not all(path)
            or not path
            or (section == "population" and len(path) > 1)
        ):
            raise BadInput(
                f"{key!r}: expected SECTION.FIELD (planner's tables too: "
                f"planner.budget.trials) with SECTION one of "
                f"{', '.join(OVERRIDABLE)}",
                field="set",
            )
        if section == "population" and name != "preset":
            known = population_parameters(proto.settings.task.domain)
            if name not in known:
                raise BadInput(
                    f"{key!r}: unknown population parameter; expected one of preset, "
                    f"{', '.join(known)}",
                    field="set",
                )
            if isinstance(value, dict):  # a whole distribution (calibrate's candidates)
                value = dict(value)
            elif isinstance(value, bool) or not isinstance(value, (int, float)):
                raise BadInput(f"{key}={value!r}: expected a number", field="set")
            else:
                value = {"kind": "fixed", "value": float(value)}
        table = data.setdefault(section, {})
        for part in path[:-1]:
            table = table.setdefault(part, {})
            if not isinstance(table, dict):
                raise BadInput(f"{key!r}: {part} is not a table of [{section}]", field="set")
        table[name] = value
    try:
        settings = _validated(data)
    except ValidationError as exc:
        model = settings_model(_domain_of(data))
        raise BadInput("; ".join(_describe(e, model) for e in exc.errors()), field="set") from None
    note = "\n# overrides: " + ", ".join(f"{k}={v}" for k, v in overrides.items()) + "\n"
    return Protocol(path=proto.path, raw=proto.raw + note.encode(), settings=settings)


@functools.cache
def settings_model(domain: str) -> type[ProtocolSettings]:
    """The settings of a protocol of `domain`: its own `[task]`, `[human_model]` and
    `[population]` tables (`registry.schema`) in the tables every protocol has."""
    schema = registry.schema(domain)
    return create_model(
        f"ProtocolSettings[{domain}]",
        __base__=ProtocolSettings,
        task=(schema.TaskSection, ...),
        human_model=(schema.HumanModelSection, ...),
        population=(schema.PopulationSection, ...),
    )


def population_parameters(domain: str) -> list[str]:
    """The parameters of `domain`'s simulated person, as `[population]` names them."""
    fields = settings_model(domain).model_fields["population"].annotation.model_fields
    return [name for name in fields if name != "preset"]


def _domain_of(data: dict) -> str:
    task = data.get("task")
    name = task.get("domain", registry.DEFAULT) if isinstance(task, dict) else registry.DEFAULT
    return registry.check(name)


def _validated(data: dict) -> ProtocolSettings:
    """The settings of a protocol's TOML `data` (pydantic's ValidationError if invalid; a
    BadInput naming task.domain if it names no registered domain)."""
    return settings_model(_domain_of(data)).model_validate(data)


def builtin_path(name: str) -> Path:
    """The file of a built-in protocol, from an editable install or from a wheel alike."""
    return Path(str(importlib.resources.files("commplan_study.protocols") / f"{name}.toml"))


def resolve(path: str | os.PathLike) -> Path:
    """A protocol file path, or the name of a protocol shipped with the package."""
    p = Path(path)
    if p.exists() or str(path) not in BUILTIN:
        return p
    return builtin_path(str(path))


def setting_differences(a: Protocol, b: Protocol) -> list[tuple[str, object, object]]:
    """(dotted field, value in a, value in b) for every setting in which two protocols differ."""

    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    fa, fb = flat(a.settings.model_dump()), flat(b.settings.model_dump())
    return [
        (k, fa.get(k), fb.get(k)) for k in sorted(fa.keys() | fb.keys()) if fa.get(k) != fb.get(k)
    ]


def load_protocol(path: str | os.PathLike) -> Protocol:
    """Read and validate a protocol; BadInput (one line naming file and field) if it is wrong."""
    p = resolve(path)
    raw = read_input(p, f"a protocol TOML file or a built-in protocol: {', '.join(BUILTIN)}")
    return parse_protocol(raw, p)


def _toml_data(raw: bytes, path: Path) -> dict:
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise BadInput(f"{path}: not UTF-8 text, expected a protocol TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(f"{path}: not valid TOML ({exc})") from None


# tables that an extending protocol states whole: a distribution (`kind` and its parameters) and
# the planner's budget (exactly one of trials, time_s)
_WHOLE_TABLES = (("planner", "budget"),)


def _merged(base: dict, over: dict, at: tuple = ()) -> dict:
    """`base` with the settings of `over`: tables merge field by field, except those stated whole
    (a distribution, the budget), which replace the base's; any other value replaces it."""
    out = dict(base)
    for key, value in over.items():
        whole = at + (key,) in _WHOLE_TABLES or (isinstance(value, dict) and "kind" in value)
        if isinstance(value, dict) and isinstance(base.get(key), dict) and not whole:
            out[key] = _merged(base[key], value, at + (key,))
        else:
            out[key] = value
    return out


def _resolved(data: dict, path: Path, seen: tuple = ()) -> dict:
    """The settings of a protocol whose top-level `extends` names another (a built-in name, or a
    file relative to this one): the other's settings, resolved in turn, with this file's over
    them."""
    base_name = data.pop("extends")
    if not isinstance(base_name, str):
        raise BadInput(
            f"{path}: field extends: expected a protocol name or file, got {_show(base_name)}"
        )
    base_path = Path(base_name) if str(base_name) in BUILTIN else path.parent / base_name
    base_path = resolve(base_path if base_path.exists() else base_name)
    if base_path.resolve() in seen:
        raise BadInput(f"{path}: field extends: {base_name} extends {path.name} in turn (a cycle)")
    if not base_path.is_file():  # said as the file that holds the field, not as the other one
        raise BadInput(
            f"{path}: field extends: no protocol {base_name!r}; expected a built-in name "
            f"({', '.join(BUILTIN)}) or a protocol file beside {path.name}"
        )
    base = _toml_data(read_input(base_path, "the protocol it extends"), base_path)
    if "extends" in base:
        base = _resolved(base, base_path, seen + (path.resolve(), base_path.resolve()))
    return _merged(base, data)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table (an item of a list of tables)
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {v!r}")


def _toml_text(data: dict, prefix: str = "") -> str:
    """`data` as TOML (the values of a protocol: strings, numbers, booleans, lists of them,
    tables), tables after the values of their parent."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{prefix}{k}]")
            lines.append(_toml_text(v, f"{prefix}{k}.").rstrip("\n"))
    return "\n".join(x for x in lines if x) + "\n"


def parse_protocol(raw: bytes, path: str | os.PathLike = "<protocol>") -> Protocol:
    """A protocol from its bytes. One that `extends` another is resolved, and its `raw` is the
    resolved protocol written out whole (what a study directory stores, and its sha256 is of
    those bytes), so that it reads alone, without the file it extended."""
    path = Path(path)
    data = _toml_data(raw, path)
    if "extends" in data:
        base = data["extends"]
        data = _resolved(data, path)
        raw = (
            f"# {path.name}: protocol {base} with this file's settings over it, resolved\n"
            + _toml_text(data)
        ).encode("utf-8")
    try:
        settings = _validated(data)
    except BadInput as exc:
        raise BadInput(f"{path}: {exc}") from None
    except ValidationError as exc:
        model = settings_model(_domain_of(data))
        raise BadInput(f"{path}: " + "; ".join(_describe(e, model) for e in exc.errors())) from None
    return Protocol(path=path, raw=raw, settings=settings)


# --- one line per problem ---------------------------------------------------------------------

_TAGS = set(KINDS)
_TYPE_WORDS = {
    "int_type": "an integer",
    "float_type": "a number",
    "bool_type": "true or false",
    "string_type": "a string",
    "list_type": "a list",
    "model_type": "a table",
    "dict_type": "a table",
    "int_from_float": "an integer",
}


def _section_at(loc: tuple, settings: type[BaseModel]) -> type[BaseModel] | None:
    """The model class that owns the field at `loc` of `settings` (for listing the allowed
    field names)."""
    model: type[BaseModel] | None = settings
    for part in loc:
        if model is None or not isinstance(part, str):
            return None
        if part in _TAGS and part not in model.model_fields:
            model = BY_KIND[part]
            continue
        field = model.model_fields.get(part)
        if field is None:
            return model
        model = _model_of(field.annotation)
    return model


def _model_of(annotation) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        m = _model_of(arg)
        if m is not None:
            return m
    return None


def _fields_of(model: type[BaseModel] | None) -> str:
    return ", ".join(model.model_fields) if model else "?"


def _describe(e: dict, settings: type[BaseModel]) -> str:
    loc = tuple(e["loc"])
    # drop the union tag pydantic puts in the location of a distribution's fields
    # (population.NAME.KIND...)
    shown = [
        str(x) for i, x in enumerate(loc) if not (x in _TAGS and i == 2 and loc[0] == "population")
    ]
    kind, value = e["type"], e.get("input")
    if kind == "extra_forbidden":
        owner = _section_at(loc[:-1], settings)
        where = ".".join(shown[:-1])
        return (
            f"{'field ' + where + ': ' if where else ''}unknown field {shown[-1]!r}; "
            f"expected one of {_fields_of(owner)}"
        )
    where = f"field {'.'.join(shown)}" if shown else "top level"
    if kind == "missing":
        return f"{where}: missing (required)"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        return (
            f"{where}: distribution kind {e.get('ctx', {}).get('tag', value)!r} unknown; "
            f"expected one of {', '.join(KINDS)}"
        )
    if kind == "literal_error":
        return f"{where}: got {value!r}; expected {e['ctx']['expected']}"
    if kind in _TYPE_WORDS:
        return f"{where}: expected {_TYPE_WORDS[kind]}, got {_show(value)}"
    if kind == "value_error":
        return f"{where}: {e['msg'].removeprefix('Value error, ')}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {
            "greater_than": ">",
            "greater_than_equal": ">=",
            "less_than": "<",
            "less_than_equal": "<=",
        }[kind]
        bound = next(iter(e["ctx"].values()))
        return f"{where}: must be {op} {bound}, got {_show(value)}"
    if kind == "too_short":
        return f"{where}: must not be empty"
    if kind == "string_pattern_mismatch":
        return f"{where}: {_show(value)} is not a plain name (letters, digits, '-', '_', '.')"
    return f"{where}: {e['msg']}, got {_show(value)}"


def _show(value) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
