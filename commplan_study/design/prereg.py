"""A preregistration of a study defined by a protocol file, under the headings of the OSF
Preregistration template (Study Information, Design Plan, Sampling Plan, Variables, Analysis
Plan, Other), written before anyone is run: the protocol's hypotheses (`design.hypotheses`: by
default the paper's; the very contrasts `analyze` tests), its conditions and
counterbalancing, the planned N and, from a `power` result, the power of each test at that N,
the measures, the tests, alpha, the exclusion rules the analysis applies.

Every value comes from the protocol, the power result or the analysis package's constants.
The document ends with a machine-readable block (an HTML comment, invisible when rendered):
the protocol's sha256 and its resolved text, whose settings `analyze STUDY --prereg FILE` compares with the
study's own protocol (`commplan_study.runner.deviations`).
"""

from __future__ import annotations

import json
import re

from commplan_study.errors import BadInput


def _own_description(protocol) -> str:
    """`[study] description` as the protocol's own file states it: none when it only inherits
    its base's (`extends`), which describes the base's study."""
    import tomllib

    try:
        data = tomllib.loads(protocol.path.read_text(encoding="utf-8"))
    except (OSError, ValueError):  # no file (a protocol given as bytes): the resolved one's
        return protocol.settings.study.description
    if "extends" not in data:
        return protocol.settings.study.description
    return str(data.get("study", {}).get("description", ""))


#: the robots as the paper's Sec. 8 words its hypotheses
ROBOTS = {
    "CommPlan": "a robot that reasons about its multiple communications",
    "Silent": "a robot that does not communicate",
    "Hand-crafted": "a robot that uses a developer-specified communication policy",
}
#: a measure as the paper's hypotheses word it ("results in a shared team reward higher than")
MEASURE_WORDS = {"shared_reward": "a shared team reward"}


def _robot(condition: str) -> str:
    return ROBOTS.get(condition, f"the {condition} robot")


def _names(names: list[str]) -> str:
    """ "H1", "H1 and H2", "H1, H2 and H3"."""
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _hypothesis_lines(hypotheses: dict, label) -> list[str]:
    """Each hypothesis in the paper's words (Sec. 8)."""
    if not hypotheses:
        return ["None: the protocol states no hypothesis whose conditions it runs."]
    out = []
    for h, hyp in hypotheses.items():
        a, b = hyp.conditions
        said = " and ".join(
            f"{MEASURE_WORDS.get(m, 'a ' + label(m).lower())} {d}" for m, d in hyp.measures.items()
        )
        out.append(f"- **{h}**: {_robot(a)} ({a}) results in {said} than {_robot(b)} ({b}).")
    return out


def _criteria(hypotheses: dict, alpha, label) -> str:
    """When each hypothesis is supported: the paper's test, in the direction it states."""
    if not hypotheses:
        return f"alpha = {alpha}, two-sided."
    firsts = {h.conditions[0] for h in hypotheses.values()}
    measures = {tuple(h.measures.items()) for h in hypotheses.values()}
    if len(firsts) == 1 and len(measures) == 1:  # the paper's: one robot against each other
        (a,), (stated,) = firsts, measures
        said = " and ".join(f"{label(m).lower()} {d}" for m, d in stated)
        return (
            f"alpha = {alpha}, two-sided; {_names(list(hypotheses))} "
            f"{'is' if len(hypotheses) == 1 else 'are'} supported when the Holm-adjusted "
            f"Wilcoxon test of {a} against that condition has p < alpha with {a}'s {said}."
        )
    each = "; ".join(
        f"{h} when that of {hyp.conditions[0]} against {hyp.conditions[1]} has p < alpha with "
        f"{hyp.conditions[0]}'s "
        + " and ".join(f"{label(m).lower()} {d}" for m, d in hyp.measures.items())
        for h, hyp in hypotheses.items()
    )
    return f"alpha = {alpha}, two-sided; supported, by the Holm-adjusted Wilcoxon test: {each}."


#: the opening of the machine-readable block (what `read_block` looks for)
BLOCK = "commplan-prereg"
_BLOCK_RE = re.compile(r"<!-- " + BLOCK + r" (\{.*?\}) -->", re.S)


def read_block(text: str, source: str) -> dict:
    """The machine-readable block of a preregistration written by :func:`render`."""
    m = _BLOCK_RE.search(text)
    if not m:
        raise BadInput(
            f"{source}: no '{BLOCK}' block: expected a file written by `commplan-study prereg`"
        )
    try:
        return json.loads(m.group(1))
    except json.JSONDecodeError as exc:
        raise BadInput(f"{source}: the '{BLOCK}' block is not JSON ({exc.msg})") from None


def _power_lines(power: dict | None, n: int) -> list[str]:
    if power is None:
        return [
            "No power analysis was given (`prereg PROTOCOL --power POWER.json`, the "
            "output of `commplan-study power STUDY --json`)."
        ]
    rows = {int(r["n"]): r["tests"] for r in power.get("power", [])}
    lines = [
        f"Power by resampling a simulated pool (`{power.get('command', 'power')}`): "
        f"{power.get('resamples')} resamples of the {power.get('pool')} participants of "
        f"study `{power.get('study_name', power.get('study'))}`, measure "
        f"`{power.get('measure')}`, alpha = {power.get('alpha')}, "
        f"{power.get('adjustment', '')}.",
        "",
    ]
    lines += [
        "| N | " + " | ".join(t["test"] for t in next(iter(rows.values()), [])) + " |",
        "|---|" + "---|" * len(next(iter(rows.values()), [])),
    ]
    for size, tests in sorted(rows.items()):
        mark = " (planned)" if size == n else ""
        lines.append(f"| {size}{mark} | " + " | ".join(f"{t['power']:.3f}" for t in tests) + " |")
    if n not in rows:
        lines += [
            "",
            f"The planned N = {n} is not among the N of the power result "
            f"({', '.join(map(str, sorted(rows)))}).",
        ]
    return lines


def _equivalence_lines(analysis, label, hypotheses: dict) -> list[str]:
    """The equivalence margins of the protocol's `[analysis]`, with their rationale, and the
    hypotheses whose contrast is read as an equivalence (`equivalence = true`)."""
    from analysis.power import ALPHA

    read = [h for h, hyp in hypotheses.items() if hyp.equivalence]
    whose = (
        f"{read[0]}'s contrast"
        if len(read) == 1
        else f"the contrasts of {_names(read)}"
        if read
        else "no contrast"
    )
    margins = analysis.equivalence_margin
    if not margins:
        return [f"No equivalence margin is stated: {whose} gets no equivalence test.", ""]
    stated = ", ".join(f"±{v:g} for {label(m)} (`{m}`)" for m, v in margins.items())
    why = analysis.margin_rationale
    reading = (
        f'; {whose} {"is" if len(read) == 1 else "are each"} "equivalent within ±Δ" only when '
        f"both one-sided tests reject (its {1 - 2 * ALPHA:.0%} interval inside ±Δ)"
        if read
        else ""
    )
    return [
        f"Equivalence: two one-sided tests (TOST, alpha = {ALPHA} each) of every mixed-model "
        f"contrast against the margin {stated}{reading}."
        + (f" Why this margin: {why}." if why else ""),
        "",
    ]


def render(protocol, power: dict | None = None) -> str:
    """The preregistration of ``protocol`` (a `design.protocol.Protocol`) as Markdown."""
    from analysis.power import ALPHA
    from analysis.report import DEFAULT_MEASURES, TABLE1_MEASURES
    from analysis.text import label
    from commplan_study.design.hypotheses import of_settings

    s = protocol.settings
    hypotheses = of_settings(s)
    st = s.study
    n = st.participants
    k = len(st.conditions)
    per = k * st.repetitions + (1 if st.training else 0)
    alpha = power.get("alpha", ALPHA) if power else ALPHA
    hyp = _hypothesis_lines(hypotheses, label)
    q = s.questionnaire
    scales = q.scales()
    out = [
        f"# Preregistration: {st.name}",
        "",
        f"Written by `commplan-study prereg` from protocol `{protocol.path.name}` (sha256 "
        f"`{protocol.sha256[:12]}`) before the study is run. Headings: the OSF Preregistration "
        "template.",
        "",
        "## Study Information",
        "",
        "### Title",
        "",
        # from the resolved protocol: an extending file's description is its base's, whose
        # numbers (hri2020's "15 participants") need not be this study's
        f"{st.name}: {' vs '.join(st.conditions)}, {n} participants, "
        f"{st.repetitions} consecutive repetition(s) each",
        "",
        "### Authors",
        "",
        "(to fill in)",
        "",
        "### Description",
        "",
        "A within-subject replication of CommPlan (Unhelkar, Li, Shah, HRI 2020): a robot that "
        "decides if, when and what to communicate by planning in a POMDP, compared with a "
        "silent robot and a hand-crafted communication policy in a collaborative kitchen task."
        + (
            f" The protocol's own description: {own}."
            if (own := _own_description(protocol))
            else ""
        ),
        "",
        "### Hypotheses",
        "",
        *hyp,
        "",
        "## Design Plan",
        "",
        "### Study type",
        "",
        "Experiment: participants are assigned to every condition (within-subject).",
        "",
        "### Blinding",
        "",
        "Participants are not told which robot policy a trial uses; the "
        "conditions are named neutrally to them.",
        "",
        "### Study design",
        "",
        f"Within-subject, {k} conditions ({', '.join(st.conditions)}), "
        f"{st.repetitions} consecutive repetition(s) of each"
        + (f", after one training trial ({st.training_condition})" if st.training else "")
        + f": {per} trials a participant, at most {st.max_steps} steps "
        f"({st.max_steps * s.task.timestep_s:g} s) a trial.",
        "",
        "### Randomization",
        "",
        f"Condition order counterbalanced by a {st.counterbalancing} design"
        + (
            " (Williams Latin square: each condition precedes each other equally often)"
            if st.counterbalancing == "williams"
            else ""
        )
        + f"; trial seeds derived from study seed {st.seed}.",
        "",
        "## Sampling Plan",
        "",
        "### Existing data",
        "",
        "Registration prior to creation of data.",
        "",
        "### Data collection procedures",
        "",
        "Simulated participants run the trials of the schedule; with people, each "
        "participant's session follows the protocol: consent, demographics, "
        + ("training, " if st.training else "")
        + "the trials in her counterbalanced order, a "
        "questionnaire after each condition, an open-ended survey.",
        "",
        "### Sample size",
        "",
        f"N = {n} participants ({n * per} trials).",
        "",
        "### Sample size rationale",
        "",
        *_power_lines(power, n),
        "",
        "### Stopping rule",
        "",
        f"Data collection stops when {n} participants have completed their sessions.",
        "",
        "## Variables",
        "",
        "### Manipulated variables",
        "",
        f"The robot's communication policy: {', '.join(st.conditions)}.",
        "",
        "### Measured variables",
        "",
        *[f"- {label(m)} (`{m}`), per trial" for m in TABLE1_MEASURES],
        *[
            f"- questionnaire scale {sc}: {len(its)} items on 1-{q.points}"
            for sc, its in scales.items()
        ],
        "",
        "### Indices",
        "",
        "Per participant and condition, the mean over repetitions (the rank tests); a scale's "
        "score is the mean of its items, reverse items reversed.",
        "",
        "## Analysis Plan",
        "",
        "### Statistical models",
        "",
        f"Primary, for {' and '.join(label(m) for m in DEFAULT_MEASURES)}: Friedman test over "
        "the conditions, then pairwise Wilcoxon signed-rank tests (R's conventions: exact p "
        "without ties or zeros below 50 pairs), Holm-adjusted over the pairs; effect sizes "
        "Kendall's W, r and the rank-biserial correlation with 95% percentile bootstrap "
        "intervals over participants.",
        "",
        "Secondary: the linear mixed model on every analysable trial (REML; condition, "
        "repetition and position fixed, a random intercept per participant) with t tests of "
        + (f"the {_names(list(hypotheses))} contrasts" if hypotheses else "no contrast")
        + " on Satterthwaite's degrees of freedom; the counts (messages, "
        "collisions) as Poisson mixed models; the questionnaire's items and scales as "
        "cumulative link mixed models (a random intercept per participant) and as cumulative "
        "logit models with participant-clustered standard errors.",
        "",
        *_equivalence_lines(s.analysis, label, hypotheses),
        "### Inference criteria",
        "",
        _criteria(hypotheses, alpha, label),
        "",
        "### Data exclusion",
        "",
        "- training trials are not analysed;",
        "- a trial that did not run to its end (status other than completed) is excluded;",
        f"- a trial that reached max_steps ({st.max_steps}) without finishing the task is "
        "excluded (censored), and counted;",
        "- a participant without a usable trial of every condition is excluded from the tests.",
        "",
        "### Missing data",
        "",
        "A trial that fails is rerun with the same seed; a "
        "questionnaire item left unanswered leaves that scale's score missing for the "
        "condition.",
        "",
        "### Exploratory analysis",
        "",
        "Hoffman's fluency measures (`analyze --fluency`); "
        "the order check (position in the session).",
        "",
        "## Other",
        "",
        f"Planner: DESPOT K = {s.planner.scenarios}, D = {s.planner.depth}, "
        f"budget {_budget(s.planner.budget)}. The full protocol is attached; any setting that "
        "differs at analysis is listed by the deviations report.",
        "",
    ]
    block = {
        "protocol": protocol.path.name,
        "protocol_sha256": protocol.sha256,
        "participants": n,
        "protocol_toml": protocol.raw.decode("utf-8"),
    }
    out.append(f"<!-- {BLOCK} {json.dumps(block, sort_keys=True)} -->")
    return "\n".join(out) + "\n"


def _budget(b) -> str:
    return f"{b.trials} DESPOT trials a decision" if b.trials else f"{b.time_s} s a decision"
