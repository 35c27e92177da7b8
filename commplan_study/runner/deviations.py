"""The deviations report of a study (``analyze STUDY`` writes ``deviations.md``): what the run
did that the plan did not say. Against a preregistration written by `commplan-study prereg`
(``analyze --prereg FILE``) it also lists every setting of the study's protocol that differs
from the preregistered one, and the planned against the enrolled N.

Read from the study directory (the manifest's trials: attempts, status, error; the
``.partial/`` logs of attempts that did not finish) and from the analysis (exclusions).
"""

from __future__ import annotations

from pathlib import Path

from commplan_study.design.prereg import BLOCK, read_block
from commplan_study.errors import BadInput, read_input
from commplan_study.runner.directory import PROTOCOL_COPY
from commplan_study.runner.manifest import MANIFEST, read_aborts, read_returned, read_trials


def _error(row) -> str:
    """`` (why)`` when the manifest recorded an error (a NULL reads as NaN)."""
    e = row.get("error")
    return f" ({e})" if isinstance(e, str) and e else ""


def _trial(row) -> str:
    return f"{row['participant']} #{int(row['position'])} {row['condition']}"


def load_prereg(prereg: str | Path) -> dict:
    """The machine-readable block of a preregistration file (BadInput naming the file if it is
    not one), read before any work starts."""
    text = read_input(prereg, "a preregistration written by `commplan-study prereg`")
    block = read_block(text.decode("utf-8", "replace"), str(prereg))
    if not {"participants", "protocol_sha256", "protocol_toml"} <= set(block):
        raise BadInput(
            f"{prereg}: the '{BLOCK}' block lacks participants, protocol_sha256 or protocol_toml"
        )
    return block


def history(study: Path, trials=None) -> list[str]:
    """Markdown list items: trials started more than once (reruns), trials not completed, the
    kept logs of attempts that did not finish; ``- none`` when there are none."""
    if trials is None:
        trials = read_trials(study / MANIFEST)
    lines = []
    for a in read_aborts(study / MANIFEST):  # an abort is an abort, not only "started twice"
        row = trials[
            (trials["participant"] == a["participant"]) & (trials["position"] == a["position"])
        ]
        what = _trial(row.iloc[0]) if len(row) else f"{a['participant']} #{a['position']}"
        kept = f"; its log kept as `{a['partial_log']}`" if a["partial_log"] else ""
        lines.append(
            f"- aborted by the experimenter: trial {what}, attempt {a['attempt']}, after "
            f"{a['step']} steps ({a['utc']}){kept}"
        )
    if "attempts" in trials:
        for r in trials[trials["attempts"] > 1].to_dict("records"):
            lines.append(
                f"- rerun: trial {_trial(r)} started {int(r['attempts'])} times, "
                f"now {r['status']}" + _error(r)
            )
    for r in trials[trials["status"] != "completed"].to_dict("records"):
        lines.append(f"- not completed: trial {_trial(r)} is {r['status']}" + _error(r))
    partial = sorted(
        p.relative_to(study).as_posix()
        for p in (study / "logs").glob("*/.partial/*")
        if p.is_file()
    )
    lines += [f"- log of an attempt that did not finish, kept: `{p}`" for p in partial]
    return lines or ["- none"]


def exclusions(analysis) -> list[str]:
    """Markdown list items: excluded participants and trials, with the reasons (training
    trials, excluded by design, are not listed)."""
    people = [e for e in analysis.excluded if "measure" not in e]
    out = [f"- participant {e['participant']}: {e['reason']}" for e in people]
    ex = analysis.excluded_trials
    unplanned = ex[ex["reason"] != "training"] if len(ex) else ex
    out += [f"- trial {_trial(r)}: {r['reason']}" for r in unplanned.to_dict("records")]
    return out or ["- none (training trials are not analysed, as planned)"]


def rules(study: Path) -> list[str]:
    """Markdown list item: the exclusion rules the study's protocol states (`[exclusions]`)."""
    from commplan_study.design.protocol import load_protocol

    path = study / PROTOCOL_COPY
    if not path.is_file():
        return []
    r = load_protocol(path).settings.exclusions
    stated = [f"{r.attention_failed} or more failed attention checks"] if r.attention_failed else []
    stated += ["an incomplete session"] if r.incomplete else []
    stated += ["a participant who returned"] if r.returned else []
    return [
        "- the protocol's rules (`[exclusions]`) leave out of every test: "
        + ("; ".join(stated) if stated else "nobody")
    ]


def returns(study: Path, trials) -> list[str]:
    """Markdown list items: who returned (quit the study), when, with how many trials done, and
    the slot her order of conditions went to."""
    out = []
    for p, r in read_returned(study / MANIFEST).items():
        mine = trials[trials["participant"] == p]
        done = int((mine["status"] == "completed").sum())
        how = "quit the study on her page" if r["how"] == "page" else "returned on the panel"
        then = f"; her order of conditions went to {r['replaced_by']}" if r["replaced_by"] else ""
        out.append(
            f"- {p} {how} ({r['returned_utc']}) with {done} of {len(mine)} trials completed, "
            f"kept in the study{then}"
        )
    return out


def report(study: str | Path, analysis, prereg: str | Path | None = None) -> str:
    """Markdown. ``analysis``: the `analysis.report.Analysis` of the study's trials."""
    from commplan_study.design.protocol import load_protocol, parse_protocol, setting_differences

    study = Path(study)
    trials = read_trials(study / MANIFEST)
    out = ["# Deviations from the plan", "", f"Study `{study.name}`.", ""]

    out += ["## Sample", ""]
    enrolled = trials["participant"].nunique()
    planned = None
    block = by_design = None
    if prereg is not None:
        prereg = Path(prereg)
        block = load_prereg(prereg)
        planned = block["participants"]
        ran = load_protocol(study / PROTOCOL_COPY)
        if ran.sha256 != block["protocol_sha256"]:
            planned_protocol = parse_protocol(
                block["protocol_toml"].encode("utf-8"), f"{prereg} (its protocol)"
            )
            by_design = _confirmation_of(planned_protocol, ran)
            # a confirmation's N is its [confirmation] participants, planned with it
            planned = by_design.get("study.participants", planned)
    out.append(
        f"- planned N: {planned if planned is not None else 'no preregistration given'}"
        f"; enrolled: {enrolled}; analysed: {analysis.n_participants}."
    )
    out.append("")

    out += ["## Exclusions", ""] + rules(study) + exclusions(analysis) + [""]
    gone = returns(study, trials)
    if gone:
        out += ["## Returned participants", ""] + gone + [""]

    out += ["## Reruns and aborted trials", ""] + history(study, trials) + [""]

    out += ["## Settings", ""]
    if block is None:
        out.append(
            "- no preregistration given (`analyze STUDY --prereg FILE`): settings not compared"
        )
    elif by_design is None:
        out.append(f"- the study ran the preregistered protocol (sha256 `{ran.sha256[:12]}`)")
    else:
        differ = setting_differences(planned_protocol, ran)
        planned_ones = [d for d in differ if d[0] in by_design and by_design[d[0]] == d[2]]
        changed = [d for d in differ if d not in planned_ones]
        out.append(
            f"- protocol sha256 `{ran.sha256[:12]}`, preregistered "
            f"`{block['protocol_sha256'][:12]}`: "
            + (
                f"{len(changed)} setting(s) changed"
                if changed or planned_ones
                else "the same settings (the file differs in comments or layout)"
            )
            + (
                f"; the study is the confirmation of the preregistered protocol "
                f"(`replicate --confirm`), which differs from it in {len(planned_ones)} "
                "setting(s) by design"
                if planned_ones
                else ""
            )
        )
        out += [f"  - `{k}`: preregistered {then!r}, ran {now!r}" for k, then, now in changed]
        out += [
            f"  - `{k}`: preregistered {then!r}, ran {now!r} (planned for a confirmation)"
            for k, then, now in planned_ones
        ]
    return "\n".join(out) + "\n"


def _confirmation_of(planned, ran) -> dict[str, object]:
    """The settings a confirmation of `planned` has by design (`confirmatory_settings`) when
    `ran` is one (its `confirmation.of` is the preregistered protocol's sha256); else none."""
    from commplan_study.design.sealed import confirmatory_settings

    by_design = confirmatory_settings(planned)
    c = ran.settings.confirmation
    return by_design if c is not None and c.of and c.of == planned.sha256 else {}
