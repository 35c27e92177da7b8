"""Study protocols: a TOML file validated into typed settings.

A protocol says everything a study needs to be rerun: the design (participants, conditions,
repetitions, training trial, counterbalancing, seed), the parameters of the task and of the
communication cost (Sec. 3, Eq. 1), the robot's model of the human (compliance, responsivity:
Sec. 6.2-6.3), the planner's settings (DESPOT K, D, lambda and its budget, Sec. 7) and the
simulated population the participants are drawn from (the robot's model of the human and the
simulated person are two separate things, never one); for sessions with people, the activity
durations of the browser kitchen (`[live]`) and the forms (`[questionnaire]`, defaults in
`commplan_study.design.questionnaire`).

    proto = load_protocol("protocols/hri2020.toml")
    proto.settings.study.conditions      # ['Silent', 'Hand-crafted', 'CommPlan']
    proto.population()                   # humans.simulated.Population
    proto.comm_params(), proto.task_params(), proto.planner_settings(), proto.sha256

Every problem in a file is reported on one line that names the file, the field and what was
expected (`BadInput`), never as a pydantic dump. The built-in protocols are the repository's
`protocols/` folder, which ships with the package as `commplan_study.protocols` (pyproject.toml
maps it), so an installed package runs each of `BUILTIN` by name.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import math
import os
import tomllib
import typing
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import (BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator,
                      model_validator)

from commplan_study.conditions import CONDITIONS
from commplan_study.design.questionnaire import QuestionnaireSection
from commplan_study.errors import BadInput, read_input
from commplan_study.humans import simulated  # the population of simulated participants
from commplan_study.seeds import DEMONSTRATOR_SEED
from planner.kitchen.comm import CommParams
from planner.kitchen.task import TaskParams

BUILTIN = ("hri2020", "hri2020-live", "hri2020-pool", "quick", "demo")
# the study name is written into every log's metadata and the manifest: a plain name
_NAME_RE = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"


class _Section(BaseModel):
    # strict: a TOML string "3" where a number belongs is a typo, not something to coerce
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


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


class TaskSection(_Section):
    """Task MMDP parameters a protocol may set (planner.kitchen.task.TaskParams)."""

    timestep_s: float = Field(gt=0)
    # the arm's speed: steps per waypoint of its path (planner.kitchen.task.TaskParams); 1: the old arm
    steps_per_waypoint: int = Field(default=1, ge=1, le=10)


class CommunicationSection(_Section):
    """Communication cost, Eq. (1) and the commitment reward (planner.kitchen.comm.CommParams)."""

    h_rc_s: float = Field(gt=0)
    rho_a: float = Field(gt=0)
    rho_b: float = Field(ge=1)
    commitment_bonus: float = 0.5
    commitment_penalty: float = -5.0


_Probability = Annotated[float, Field(ge=0.0, le=1.0)]


class HumanModelSection(_Section):
    """What the robot believes about the human (planner side, Sec. 6.2-6.3): compliance to
    command p_c1 and to inform p_c2, responsivity p_r, truthfulness p_t, anticipatory sharing p_a.
    Not the simulated participants: those are `population`."""

    p_c1: _Probability
    p_c2: _Probability
    p_r: _Probability
    p_t: _Probability
    p_a: _Probability
    # the pace she is believed to lose while a message is spoken, priced as a cost of the message
    # (planner.kitchen.human_model.HumanModelParams); 0: the paper's model, which has no such loss
    listen_slowdown: float = Field(default=0.0, ge=0, le=1)
    # the interim model file (from `learn`), relative to the protocol's folder; none: the embedded one
    model: str | None = None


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
        if (self.trials is None) == (self.time_s is None):
            raise ValueError("give exactly one of 'trials' (effort) or 'time_s' (wall clock)")
        return self


class PlannerSection(_Section):
    """DESPOT (Sec. 7) and the Hand-crafted rules' threshold (Sec. 8)."""

    scenarios: int = Field(ge=1)            # K
    depth: int = Field(ge=1)                # D
    regularization: float = Field(ge=0)     # lambda
    budget: BudgetSection
    discount: float = Field(default=1.0, gt=0, le=1)   # gamma, the task MMDP's (Sec. 7)
    target_gap: float = Field(default=0.95, gt=0, le=1)  # DESPOT's xi
    hand_crafted_ask_below: _Probability = 0.35  # ask when max Pr(x_H) is below this
    prefer_default: float = Field(default=0.5, ge=0)  # keep the default action within this margin
    message_margin: float = Field(default=0.5, ge=0)  # CommPlan: a message must beat it by this
    # Hand-crafted's limits beyond the paper's four rules
    hand_crafted_ask_once: bool = False     # ask at most once a trial
    hand_crafted_inform_once: bool = False  # announce each activity once a trial


# --- the simulated population: one distribution per participants.ParticipantParams field ---------

class FixedDist(_Section):
    kind: Literal["fixed"]
    value: float


class UniformDist(_Section):
    kind: Literal["uniform"]
    low: float
    high: float


class BetaDist(_Section):
    kind: Literal["beta"]
    a: float = Field(gt=0)
    b: float = Field(gt=0)
    low: float = 0.0
    high: float = 1.0


class NormalDist(_Section):
    kind: Literal["normal"]
    mean: float
    sd: float = Field(ge=0)
    low: float
    high: float


DistributionSection = Annotated[Union[FixedDist, UniformDist, BetaDist, NormalDist],
                                Field(discriminator="kind")]


def _support(d) -> tuple[float, float]:
    return (d.value, d.value) if d.kind == "fixed" else (d.low, d.high)


def _check_distribution(cls, d, info):
    lo, hi = _support(d)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError("bounds must be finite")
    if lo > hi:
        raise ValueError(f"need low <= high, got low={lo} high={hi}")
    if info.field_name in simulated.ParticipantParams.NON_NEGATIVE:  # steps, seconds, cells
        if lo < 0:
            raise ValueError(f"must be >= 0, the distribution reaches {lo}")
    elif lo < 0 or hi > 1:
        raise ValueError(f"a probability: values must lie in [0, 1], the distribution covers "
                         f"[{lo}, {hi}]")
    return d


_POPULATION_FIELDS = [f.name for f in dataclasses.fields(simulated.Population)]
_OPTIONAL_FIELDS = ("hesitation", "misjudge", "occlusion", "intent_share")
# generated from participants.Population so that a new participant parameter is asked for in
# every protocol at once, with no second list to keep in step. `preset = "model-response"` gives
# her the robot's model's compliance and response and no departures
# (simulated.Population.model_response); `preset = "mirror"` replaces her by the robot's complete
# model (humans.model_sampled; `sweep` and `headroom`), whatever the distributions say.
PopulationSection = create_model(
    "PopulationSection",
    __base__=_Section,
    __validators__={"_distribution": field_validator(*_POPULATION_FIELDS)(classmethod(_check_distribution))},
    preset=(Literal["none", "model-response", "mirror"], "none"),
    **{name: (DistributionSection, ...) for name in _POPULATION_FIELDS
       if name not in _OPTIONAL_FIELDS},
    # the conflict parameters (issue 28): absent, 0 (the participant before them)
    **{name: (DistributionSection, FixedDist(kind="fixed", value=0.0))
       for name in _OPTIONAL_FIELDS},
)


class LiveSection(_Section):
    """A session with a person in a browser (`session --human browser`): how many steps of
    holding the work key each activity takes (the defaults are the middles of the simulated
    population's dwell times), and whether the robot's messages are spoken by default."""

    collect_steps: int = Field(default=16, ge=1)   # at the pantry L5
    cook_steps: int = Field(default=25, ge=1)      # at L1 or L2
    wrap_steps: int = Field(default=20, ge=1)      # at L3 or L4
    speech: bool = True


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


class ProtocolSettings(_Section):
    study: StudySection
    task: TaskSection
    communication: CommunicationSection
    human_model: HumanModelSection
    planner: PlannerSection
    pilot: PilotSection
    population: PopulationSection  # type: ignore[valid-type]
    live: LiveSection = Field(default_factory=LiveSection)
    questionnaire: QuestionnaireSection = Field(default_factory=QuestionnaireSection)
    calibration: CalibrationSection | None = None

    @model_validator(mode="after")
    def _own_seeds(self):
        if self.pilot.seed == self.study.seed:
            raise ValueError("pilot.seed equals study.seed; the pilot must be other people")
        if DEMONSTRATOR_SEED in (self.pilot.seed, self.study.seed):
            raise ValueError(f"seed {DEMONSTRATOR_SEED} is the demonstrators' (seeds.DEMONSTRATOR_SEED); "
                             "use another for study.seed and pilot.seed")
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

    def population(self) -> simulated.Population:
        def dist(d) -> simulated.Distribution:
            return simulated.Distribution(**d.model_dump())

        pop = simulated.Population(**{name: dist(getattr(self.settings.population, name))
                                          for name in _POPULATION_FIELDS})
        if self.settings.population.preset in ("model-response", "mirror"):
            return pop.model_response(self.settings.human_model.model_dump())
        return pop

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

    def task_params(self) -> TaskParams:
        t = self.settings.task
        return TaskParams(timestep_s=t.timestep_s, steps_per_waypoint=t.steps_per_waypoint)

    def comm_params(self) -> CommParams:
        c = self.settings.communication
        return CommParams(rho_a=c.rho_a, rho_b=c.rho_b, h_rc_s=c.h_rc_s,
                          commitment_bonus=c.commitment_bonus,
                          commitment_penalty=c.commitment_penalty,
                          timestep_s=self.settings.task.timestep_s)

    def planner_settings(self) -> dict:
        """The `settings` handed to conditions.make_policy (its DEFAULT_PLANNER keys) and written to
        each log's metadata: DESPOT's K, D, lambda, xi, the discount, the budget (exactly one of
        `trials`, `time_s`), the Hand-crafted ambiguity threshold, and the robot's human model
        parameters (p_c1, p_c2, p_r, p_t, p_a)."""
        p = self.settings.planner
        return {"scenarios": p.scenarios, "depth": p.depth, "lam": p.regularization,
                "xi": p.target_gap, "discount": p.discount,
                "budget": p.budget.model_dump(exclude_none=True),
                "ambiguity": p.hand_crafted_ask_below, "prefer_default": p.prefer_default,
                "message_margin": p.message_margin,
                "ask_once": p.hand_crafted_ask_once, "inform_once": p.hand_crafted_inform_once,
                "human_model": self.settings.human_model.model_dump(exclude={"model"})}


# the sections whose fields `sweep --set` may vary: the simulated person, and the planner's
# settings and the robot's model of her (tuned on the pilot population)
OVERRIDABLE = ("population", "planner", "human_model")


def with_overrides(proto: Protocol, overrides: dict) -> Protocol:
    """`proto` with fields set, {"population.p_c1": 0.5, "planner.regularization": 0.3, ...}: a
    population parameter becomes that fixed value (`population.preset` is the preset's name).
    Validated like the file; BadInput names the field. Its `raw` is the file's bytes and a comment
    line of the overrides, so its sha256 differs from the file's."""
    data = tomllib.loads(proto.raw.decode("utf-8"))
    for key, value in overrides.items():
        section, *path = key.split(".")
        name = path[-1] if path else ""
        if section not in OVERRIDABLE or not all(path) or not path \
                or (section == "population" and len(path) > 1):
            raise BadInput(f"{key!r}: expected SECTION.FIELD (planner's tables too: "
                           f"planner.budget.trials) with SECTION one of "
                           f"{', '.join(OVERRIDABLE)}", field="set")
        if section == "population" and name != "preset":
            if name not in _POPULATION_FIELDS:
                raise BadInput(f"{key!r}: unknown population parameter; expected one of preset, "
                               f"{', '.join(_POPULATION_FIELDS)}", field="set")
            if isinstance(value, dict):   # a whole distribution (calibrate's candidates)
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
        settings = ProtocolSettings.model_validate(data)
    except ValidationError as exc:
        raise BadInput("; ".join(_describe(e) for e in exc.errors()), field="set") from None
    note = "\n# overrides: " + ", ".join(f"{k}={v}" for k, v in overrides.items()) + "\n"
    return Protocol(path=proto.path, raw=proto.raw + note.encode(), settings=settings)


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
    return [(k, fa.get(k), fb.get(k)) for k in sorted(fa.keys() | fb.keys()) if fa.get(k) != fb.get(k)]


def load_protocol(path: str | os.PathLike) -> Protocol:
    """Read and validate a protocol; BadInput (one line naming file and field) if it is wrong."""
    p = resolve(path)
    raw = read_input(p, f"a protocol TOML file or a built-in protocol: {', '.join(BUILTIN)}")
    return parse_protocol(raw, p)


def parse_protocol(raw: bytes, path: str | os.PathLike = "<protocol>") -> Protocol:
    path = Path(path)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise BadInput(f"{path}: not UTF-8 text, expected a protocol TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(f"{path}: not valid TOML ({exc})") from None
    try:
        settings = ProtocolSettings.model_validate(data)
    except ValidationError as exc:
        raise BadInput(f"{path}: " + "; ".join(_describe(e) for e in exc.errors())) from None
    return Protocol(path=path, raw=raw, settings=settings)


# --- one line per problem ---------------------------------------------------------------------

_TAGS = {"fixed", "uniform", "beta", "normal"}
_TYPE_WORDS = {"int_type": "an integer", "float_type": "a number", "bool_type": "true or false",
               "string_type": "a string", "list_type": "a list", "model_type": "a table",
               "dict_type": "a table", "int_from_float": "an integer"}


def _section_at(loc: tuple) -> type[BaseModel] | None:
    """The model class that owns the field at `loc` (for listing the allowed field names)."""
    model: type[BaseModel] | None = ProtocolSettings
    for part in loc:
        if model is None or not isinstance(part, str):
            return None
        if part in _TAGS and part not in model.model_fields:
            model = {"fixed": FixedDist, "uniform": UniformDist, "beta": BetaDist,
                     "normal": NormalDist}[part]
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


def _describe(e: dict) -> str:
    loc = tuple(e["loc"])
    # drop the union tag pydantic puts in the location of a distribution's fields
    shown = [str(x) for i, x in enumerate(loc)
             if not (x in _TAGS and i >= 1 and loc[i - 1] in _POPULATION_FIELDS)]
    kind, value = e["type"], e.get("input")
    if kind == "extra_forbidden":
        owner = _section_at(loc[:-1])
        where = ".".join(shown[:-1])
        return (f"{'field ' + where + ': ' if where else ''}unknown field {shown[-1]!r}; "
                f"expected one of {_fields_of(owner)}")
    where = f"field {'.'.join(shown)}" if shown else "top level"
    if kind == "missing":
        return f"{where}: missing (required)"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        return (f"{where}: distribution kind {e.get('ctx', {}).get('tag', value)!r} unknown; "
                f"expected one of {', '.join(simulated.Distribution.KINDS)}")
    if kind == "literal_error":
        return f"{where}: got {value!r}; expected {e['ctx']['expected']}"
    if kind in _TYPE_WORDS:
        return f"{where}: expected {_TYPE_WORDS[kind]}, got {_show(value)}"
    if kind == "value_error":
        return f"{where}: {e['msg'].removeprefix('Value error, ')}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
              "less_than_equal": "<="}[kind]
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
