"""The files and terminal lines of the generalised mixed models: the Poisson GLMM of the counts
(``analyze --model glmm``: ``counts_glmm.md``, ``counts_glmm.csv``) and the cumulative link
mixed model of the questionnaire (``analyze --model clmm``: ``questionnaire_clmm.md``,
``questionnaire_clmm.csv``). Their full results are in ``stats.json`` (``counts``,
``questionnaire.clmm``). Every number comes from :mod:`analysis.glmm` and :mod:`analysis.clmm`.
"""

from __future__ import annotations

import io

import pandas as pd

from analysis import glmm, text
from analysis.report import Analysis
from analysis.text import label, number

CI = text.CI


def _title(measure: str) -> str:
    return label(measure).rstrip(".")  # "Number of Robot Comm." ends with its own period


def _md(headers: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)] + [
        "| " + " | ".join(r) + " |" for r in rows
    ]


def count_rows(res: glmm.CountResult) -> list[tuple[str, str, dict]]:
    out = [("fixed", r["term"], r) for r in res.fixed.to_dict("records")]
    for r in res.contrasts.to_dict("records"):
        pair = f"{r['a']} - {r['b']}"  # a named hypothesis (H1) says its pair too
        out.append(
            ("contrast", pair if r["hypothesis"] == pair else f"{r['hypothesis']}: {pair}", r)
        )
    return out


def counts_markdown(analysis: Analysis) -> str:
    out = [
        "# Counts: Poisson mixed models",
        "",
        "Poisson GLMM (log link, a random intercept per participant; lme4's glmer) of each "
        "count per trial, on every analysable trial; estimates are log rate ratios, RR the rate "
        f"ratio with its {CI} (Wald z).",
        "",
    ]
    for res in _with_per_trial(analysis):
        measure = res.measure
        extra = " (overdispersed: a random effect per trial)" if res.fit.tau is not None else ""
        out += [f"## {label(measure)}{extra}", "", f"`{res.formula}`", ""]
        if res.dropped:
            out += [f"Left out: {', '.join(res.dropped)}.", ""]
        rows = []
        for kind, name, r in count_rows(res):
            p = text.p_full(r["p"])
            if kind == "contrast":
                p += f" (Holm {text.p_full(r['p_holm'])})"
            rows.append(
                [
                    name,
                    number(r["estimate"], 3),
                    number(r["se"], 3),
                    number(r["z"]),
                    p,
                    f"{number(r['rate_ratio'])} "
                    f"{text.interval(_exp(r['ci_low']), _exp(r['ci_high']))}",
                ]
            )
        out += _md(["", "estimate", "SE", "z", "p", f"RR [{CI}]"], rows)
        rates = ", ".join(
            f"{m['condition']} {number(m['rate'])} {text.interval(m['ci_low'], m['ci_high'])}"
            for m in res.means.to_dict("records")
        )
        out += ["", f"Rate per trial of a typical participant [{CI}]: {rates}.", ""]
        out += [res.summary() + ".", ""]
    for f in analysis.counts_failed:
        out += [f"- {label(f['measure'])}: not fitted ({f['reason']})"]
    return "\n".join(out) + "\n"


def _with_per_trial(analysis: Analysis) -> list[glmm.CountResult]:
    """Each count's model, its overdispersed one's per-trial model right after it."""
    out = []
    for res in analysis.counts.values():
        out += [res] + ([res.per_trial] if res.per_trial is not None else [])
    return out


def _exp(x: float) -> float:
    import math

    return math.exp(x)


def counts_csv(analysis: Analysis) -> str:
    rows = []
    for res in _with_per_trial(analysis):
        for kind, name, r in count_rows(res):
            rows.append(
                {
                    "measure": res.measure,
                    "model": "poisson + trial" if res.fit.tau is not None else "poisson",
                    "kind": kind,
                    "name": name,
                    **{k: r[k] for k in ("estimate", "se", "z", "p", "ci_low", "ci_high")},
                    "p_holm": r.get("p_holm"),
                    "rate_ratio": r["rate_ratio"],
                    "participant_sd": res.fit.sigma,
                    "dispersion": res.dispersion,
                    "converged": res.fit.converged,
                }
            )
    buf = io.StringIO()
    pd.DataFrame(rows).to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def count_lines(res: glmm.CountResult) -> list[str]:
    """What the terminal report adds for a count: the contrasts and the fit's line (and the
    overdispersed count's model with a random effect per trial after it)."""
    out = [f"{_title(res.measure)}. Poisson GLMM ({res.formula}):"]
    for r in res.contrasts.to_dict("records"):
        out.append(
            f"  {r['hypothesis']}: {r['a']} / {r['b']} rate ratio {number(r['rate_ratio'])} "
            f"{text.interval(_exp(r['ci_low']), _exp(r['ci_high']))}, z = {number(r['z'])}, "
            + text.p_is(r["p"])
        )
    if res.dropped:
        out.append(f"  left out: {', '.join(res.dropped)}")
    out.append("  " + res.summary() + ".")
    return out + (count_lines(res.per_trial) if res.per_trial is not None else [])


def clmm_markdown(result) -> str:
    """``questionnaire_clmm.md`` of a :class:`analysis.clmm.ClmmResult`."""
    lines = [
        "# Questionnaire: cumulative link mixed models",
        "",
        "Cumulative logit mixed model (ordinal::clmm) per item (a random intercept per "
        f"participant, {glmm.approximation(result.nagq)}) and per scale (its items stacked, one "
        "fixed effect per item, a random intercept per participant and per questionnaire, "
        "Laplace); OR: odds ratio of a higher answer under a than b, "
        f"with its {CI} (Wald z).",
        "",
    ]
    rows = [
        [
            r["target"],
            r["kind"],
            r["contrast"],
            str(r["n_answers"]),
            number(r["log_or"]),
            number(r["se"]),
            number(r["z"]),
            text.p_full(r["p"]),
            text.p_full(r["p_holm"]),
            f"{number(r['odds_ratio'])} {text.interval(r['ci_low'], r['ci_high'])}",
            r["note"],
        ]
        for r in result.rows.to_dict("records")
    ]
    lines += _md(
        ["target", "kind", "contrast", "n", "log OR", "SE", "z", "p", "p (Holm)", "OR", "note"],
        rows,
    )
    lines += ["", "## Thresholds and the participant variance", ""]
    rows = [
        [
            m["target"],
            ", ".join(
                # "2|3": its bar escaped, a table cell's
                f"{t['name'].replace('|', chr(92) + '|')} {number(t['estimate'])} ({number(t['se'])})"
                for t in m["thresholds"]
            ),
            number(m["participant_variance"], 3),
            "" if m["questionnaire_variance"] is None else number(m["questionnaire_variance"], 3),
            m["approximation"],
            number(m["loglik"]),
        ]
        for m in result.models
    ]
    lines += _md(
        [
            "target",
            "thresholds (SE)",
            "participant variance",
            "questionnaire variance",
            "approximation",
            "log-likelihood",
        ],
        rows,
    )
    lines += [""] + [
        f"- {f['kind']} {f['target']}: not fitted ({f['reason']})" for f in result.failed
    ]
    return "\n".join(lines) + "\n"


def clmm_lines(result) -> list[str]:
    """The terminal report's lines of the scales' cumulative link mixed models."""
    out = [
        "Questionnaire scales, cumulative link mixed model (items stacked; random intercepts "
        "per participant and per questionnaire; Laplace):"
    ]
    models = {m["target"]: m for m in result.models if m["kind"] == "scale"}
    for target, m in models.items():
        rows = result.rows[
            (result.rows["target"] == target) & result.rows["contrast"].isin(result.tested)
        ]
        parts = [
            f"{r['contrast']} log OR {number(r['log_or'])} (SE {number(r['se'])}), "
            f"OR {number(r['odds_ratio'])} {text.interval(r['ci_low'], r['ci_high'])}, "
            + text.p_is(r["p"])
            + (f" [{r['note']}]" if r["note"] else "")
            for r in rows.to_dict("records")
        ]
        out.append(
            f"  {target} ({m['n_answers']} answers, {m['n_participants']} participants; "
            f"variance: participant {number(m['participant_variance'], 3)}, questionnaire "
            f"{number(m['questionnaire_variance'], 3)}): " + "; ".join(parts)
        )
    out += [
        f"  {f['target']}: not fitted ({f['reason']})"
        for f in result.failed
        if f["kind"] == "scale"
    ]
    return out


def files(analysis: Analysis) -> dict[str, str]:
    out = {}
    if analysis.counts or analysis.counts_failed:
        out["counts_glmm.md"] = counts_markdown(analysis)
        out["counts_glmm.csv"] = counts_csv(analysis)
    q = analysis.questionnaire
    if q is not None and getattr(q, "clmm", None) is not None:
        buf = io.StringIO()
        q.clmm.rows.to_csv(buf, index=False, lineterminator="\n")
        out["questionnaire_clmm.csv"] = buf.getvalue()
        out["questionnaire_clmm.md"] = clmm_markdown(q.clmm)
    return out


def report_lines(analysis: Analysis) -> list[str]:
    out = []
    for res in analysis.counts.values():
        out += count_lines(res)
    for f in analysis.counts_failed:
        out.append(f"{_title(f['measure'])}: no Poisson GLMM ({f['reason']})")
    q = analysis.questionnaire
    if q is not None and getattr(q, "clmm", None) is not None:
        out += clmm_lines(q.clmm)
    return out
