"""The forms of a session with a person (Sec. 8): consent, a demographic form, one questionnaire
on the collaboration after each condition, an open-ended survey at the end, and where their
answers are kept.

The items and their Likert scale are protocol settings (`[questionnaire]`); the defaults are the
subjective fluency measures of Hoffman (IEEE THMS 2019), re-worded here, each item with the scale
it belongs to. Only the fields a protocol defines are stored: an answer with any other field is
refused, so nothing identifying (a name, an e-mail) is kept unless the protocol asks for it.

An item with `expect` (the answer it asks for, "please choose 5 here") is an attention check: it
is asked among the items of every questionnaire, belongs to no scale, and is never sent to her
page with its expected answer. The protocol's `[exclusions]` (`ExclusionsSection`) say whom the
analysis leaves out: who failed that many attention checks, whose session is incomplete, who
returned (quit the study); `runner.tables.rule_exclusions` applies them.

Answers live in the study manifest (`runner.manifest`: table `answers`, one row per participant,
form and condition, written in one transaction: a form is stored whole or not at all, and never
only in the browser); the experimenter's notes on a trial go to its table `annotations`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from commplan_study.errors import BadInput

FORMS = ("consent", "demographics", "questionnaire", "open-ended")
MAX_TEXT = 4000  # characters of one free-text answer
MAX_DESCRIBE = 200  # characters of a self-description beside a choice (the page's box too)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


_ID = Field(pattern=r"^[a-z][a-z0-9_]*$")


class Item(_Model):
    """One Likert item; `reverse` items are scored points + 1 - answer. An item with `expect`
    is an attention check (the answer it asks for), in no scale."""

    id: str = _ID
    scale: str = Field(default="", pattern=r"^([a-z][a-z0-9_]*)?$")
    text: str = Field(min_length=1)
    reverse: bool = False
    expect: int | None = None

    @model_validator(mode="after")
    def _scale_or_check(self):
        if self.expect is None and not self.scale:
            raise ValueError(
                f"item {self.id!r}: expected a scale (or, for an attention check, expect = "
                "the answer it asks for)"
            )
        if self.expect is not None and (self.scale or self.reverse):
            raise ValueError(
                f"item {self.id!r}: an attention check (expect) belongs to no scale and is "
                "not reversed"
            )
        return self


class FormField(_Model):
    """A question of the demographic form or of the open-ended survey. A choice in `describe`
    ("Prefer to self-describe") comes with a text box; its text is stored as `<id>_text`."""

    id: str = _ID
    text: str = Field(min_length=1)
    kind: Literal["choice", "number", "text"] = "text"
    choices: list[str] = []
    describe: list[str] = []
    low: float | None = None
    high: float | None = None
    required: bool = False

    @model_validator(mode="after")
    def _choices(self):
        if (self.kind == "choice") != bool(self.choices):
            raise ValueError(
                f"field {self.id!r}: 'choices' belong to (and are needed by) kind = \"choice\" only"
            )
        stray = [c for c in self.describe if c not in self.choices]
        if stray:
            raise ValueError(
                f"field {self.id!r}: 'describe' names choice(s) it does not have: "
                f"{', '.join(stray)}"
            )
        return self


def _fluency_items() -> list[Item]:
    # Hoffman (2019), "Evaluating fluency in human-robot collaboration", subjective measures:
    # human-robot fluency, robot contribution, trust, positive teammate traits; in our words
    text = {
        "fluency": [
            "The robot and I worked together fluently.",
            "The robot contributed to the fluency of our work.",
            "We coordinated our actions well.",
            "Working with the robot felt awkward.",  # reverse
        ],
        "contribution": [
            "The robot did its share of the work.",
            "I had to carry the weight to make the team better.",  # reverse
            "The robot contributed equally to the team's performance.",
        ],
        "trust": [
            "I trusted the robot to do the right thing at the right time.",
            "The robot was trustworthy.",
        ],
        "teammate": [
            "The robot was intelligent.",
            "The robot was committed to the task.",
            "The robot understood what I was trying to do.",
        ],
    }
    reverse = {("fluency", 3), ("contribution", 1)}
    return [
        Item(id=f"{scale}_{i + 1}", scale=scale, text=t, reverse=(scale, i) in reverse)
        for scale, items in text.items()
        for i, t in enumerate(items)
    ]


def _demographics() -> list[FormField]:
    return [
        FormField(
            id="age_group",
            text="Your age",
            kind="choice",
            choices=[
                "18-24",
                "25-34",
                "35-44",
                "45-54",
                "55-64",
                "65 or older",
                "Prefer not to say",
            ],
            required=True,
        ),
        FormField(
            id="gender",
            text="Your gender",
            kind="choice",
            choices=["Woman", "Man", "Non-binary", "Prefer to self-describe", "Prefer not to say"],
            describe=["Prefer to self-describe"],
        ),
        FormField(
            id="robot_experience",
            text="How much have you worked with robots before?",
            kind="choice",
            choices=["Never", "A few times", "Regularly"],
            required=True,
        ),
        FormField(
            id="game_experience",
            text="How often do you play video games?",
            kind="choice",
            choices=["Never", "Less than once a month", "Monthly", "Weekly", "Daily"],
        ),
    ]


def _open_ended() -> list[FormField]:
    return [
        FormField(
            id="communication",
            text="What did you think of how the robot communicated "
            "with you? What would you have liked it to say or ask?",
        ),
        FormField(
            id="differences",
            text="Did the robot behave differently between the parts of the session? How?",
        ),
        FormField(id="other", text="Anything else you would like to tell us?"),
    ]


class QuestionnaireSection(_Model):
    """The session's forms: what the participant consents to, the demographic form, the
    questionnaire given once after each condition (Likert items, 1..points) and the open-ended
    survey at the end."""

    consent: str = Field(
        default=(
            "I have read the briefing above. I take part voluntarily and may stop at any time "
            "without giving a reason. I agree that my key presses, my answers and the robot's "
            "actions are recorded for research, without my name."
        ),
        min_length=1,
    )
    points: int = Field(default=7, ge=2, le=11)
    low_label: str = "Strongly disagree"
    high_label: str = "Strongly agree"
    items: list[Item] = Field(default_factory=_fluency_items, min_length=1)
    demographics: list[FormField] = Field(default_factory=_demographics)
    open_ended: list[FormField] = Field(default_factory=_open_ended)

    @model_validator(mode="after")
    def _unique(self):
        for name, fields in (
            ("items", self.items),
            ("demographics", self.demographics),
            ("open_ended", self.open_ended),
        ):
            ids = [f.id for f in fields]
            dup = sorted({i for i in ids if ids.count(i) > 1})
            if dup:
                raise ValueError(f"{name}: id(s) {', '.join(dup)} used twice")
        for item in self.attention_checks():
            if not 1 <= item.expect <= self.points:
                raise ValueError(
                    f"item {item.id!r}: expect = {item.expect}, expected an answer "
                    f"1..{self.points} (points)"
                )
        if not self.scored_items():
            raise ValueError("items: every item is an attention check; no scale is measured")
        return self

    def scored_items(self) -> list[Item]:
        """The items of the scales (every item but the attention checks), in protocol order."""
        return [i for i in self.items if i.expect is None]

    def attention_checks(self) -> list[Item]:
        return [i for i in self.items if i.expect is not None]

    def scales(self) -> dict[str, list[Item]]:
        """Scale name -> its items, in protocol order."""
        out: dict[str, list[Item]] = {}
        for item in self.scored_items():
            out.setdefault(item.scale, []).append(item)
        return out

    def as_page(self) -> dict:
        """What the participant's page needs to show the forms (and the lengths it allows);
        never an attention check's expected answer."""
        page = self.model_dump(exclude={"items": {"__all__": {"expect"}}})
        return {**page, "max_text": MAX_TEXT, "max_describe": MAX_DESCRIBE}


# --- checking an answer -------------------------------------------------------------------------


def validate(section: QuestionnaireSection, form: str, answers) -> dict:
    """The answers of `form` as stored; BadInput naming the field for anything else."""
    if form not in FORMS:
        raise BadInput(f"form {form!r}: expected one of {', '.join(FORMS)}")
    if not isinstance(answers, dict):
        raise BadInput(f"form {form}: answers must be an object of field: value")
    if form == "consent":
        if answers != {"agree": True}:
            raise BadInput("form consent: field 'agree' must be true (and nothing else given)")
        return {"agree": True}
    if form == "questionnaire":
        fields = {i.id: i for i in section.items}
    else:
        fields = {
            f.id: f
            for f in (section.demographics if form == "demographics" else section.open_ended)
        }
    # a choice's own words ("Prefer to self-describe": `gender_text`), only beside that choice
    described = {
        f"{f.id}_text": f for f in fields.values() if isinstance(f, FormField) and f.describe
    }
    unknown = sorted(set(answers) - set(fields) - set(described))
    if unknown:
        raise BadInput(
            f"form {form}: unknown field(s) {', '.join(unknown)}; the protocol asks "
            f"for {', '.join(fields) or 'nothing'}"
        )
    out = {}
    for fid, spec in fields.items():
        value = answers.get(fid)
        if value is None or value == "":
            if form == "questionnaire" or spec.required:
                raise BadInput(f"form {form}: field {fid!r} is required")
            continue
        out[fid] = _check(section, form, fid, spec, value)
    for tid, spec in described.items():
        text = answers.get(tid)
        if text is None or text == "":
            continue
        if out.get(spec.id) not in spec.describe:
            raise BadInput(
                f"form {form}: field {tid!r} goes with {spec.id!r} = "
                f"{' or '.join(repr(c) for c in spec.describe)} only"
            )
        if not isinstance(text, str) or len(text) > MAX_DESCRIBE:
            raise BadInput(
                f"form {form}: field {tid!r}: expected text of at most {MAX_DESCRIBE} characters"
            )
        out[tid] = text
    return out


def _check(section, form, fid, spec, value):
    where = f"form {form}: field {fid!r}"
    if isinstance(spec, Item):
        if (
            not isinstance(value, int)
            or isinstance(value, bool)
            or not 1 <= value <= section.points
        ):
            raise BadInput(f"{where}: expected an integer 1..{section.points}, got {value!r}")
        return value
    if spec.kind == "choice":
        if value not in spec.choices:
            raise BadInput(f"{where}: expected one of {', '.join(spec.choices)}, got {value!r}")
        return value
    if spec.kind == "number":
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise BadInput(f"{where}: expected a number, got {value!r}")
        if (spec.low is not None and value < spec.low) or (
            spec.high is not None and value > spec.high
        ):
            raise BadInput(f"{where}: expected a number in [{spec.low}, {spec.high}], got {value}")
        return value
    if not isinstance(value, str) or len(value) > MAX_TEXT:
        raise BadInput(f"{where}: expected text of at most {MAX_TEXT} characters")
    return value


def scale_scores(section: QuestionnaireSection, rows: list[dict]):
    """Per-participant, per-condition score of each scale: the mean of its items, reverse items
    scored points + 1 - answer. Returns (scores: participant, condition, one column per scale;
    items: participant, condition, one column per item, reverse-scored)."""
    import pandas as pd

    records = []
    scored = section.scored_items()
    for r in rows:
        if r["form"] != "questionnaire":
            continue
        rec = {"participant": r["participant"], "condition": r["condition"]}
        for item in scored:
            v = r["answers"].get(item.id)
            rec[item.id] = (
                float("nan") if v is None else float(section.points + 1 - v if item.reverse else v)
            )
        records.append(rec)
    items = pd.DataFrame.from_records(
        records, columns=["participant", "condition"] + [i.id for i in scored]
    )
    scores = items[["participant", "condition"]].copy()
    for scale, its in section.scales().items():
        scores[scale] = items[[i.id for i in its]].mean(axis=1, skipna=False)
    return scores, items


def attention_failures(section: QuestionnaireSection, rows: list[dict]) -> dict[str, tuple]:
    """Per participant with a stored questionnaire: (attention checks failed, checks answered),
    over every questionnaire she stored (each asks every check once)."""
    checks = section.attention_checks()
    out: dict[str, tuple[int, int]] = {}
    for r in rows:
        if r["form"] != "questionnaire" or not checks:
            continue
        failed, asked = out.get(r["participant"], (0, 0))
        for item in checks:
            asked += 1
            failed += r["answers"].get(item.id) != item.expect
        out[r["participant"]] = (failed, asked)
    return out


class ExclusionsSection(_Model):
    """`[exclusions]`: the rules that leave a participant out of every test `analyze` makes, each
    exclusion reported with who and why (`deviations.md`). A rule left at its default excludes
    nobody but those who returned."""

    # she failed this many of her attention checks or more (items with `expect`); none: no rule
    attention_failed: int | None = Field(default=None, ge=1)
    # her session is not complete: a planned trial not completed, or a form owed
    incomplete: bool = False
    # she returned: quit the study on her page, or through the panel's return (`serve`); her
    # finished trials are kept in the study, and left out of the analysis
    returned: bool = True
