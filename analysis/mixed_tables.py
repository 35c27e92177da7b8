"""The mixed model's files (``analyze --model lmm``): per tested measure the fixed effects, the
hypotheses' contrasts (t tests, their df method named) with their equivalence tests (TOST at the
protocol's margin) and the model-based means as Markdown (``lmm.md``), LaTeX booktabs
(``lmm.tex``), CSV (``lmm.csv``: one row per estimate, full precision) and JSON (``lmm.json``),
and one APA-style sentence per measure. Every number comes from
:class:`analysis.mixed.LmmResult`, every format from :mod:`analysis.text`.
"""

from __future__ import annotations

import io
import json

import pandas as pd

from analysis import mixed, text
from analysis.report import Analysis, _plain
from analysis.text import escape, label, number, p_cell

CI = f"{mixed.LEVEL:.0%} CI"


def fitted(analysis: Analysis) -> dict[str, mixed.LmmResult]:
    return {m: res.lmm for m, res in analysis.measures.items() if res.lmm is not None}


def _rows(res: mixed.LmmResult) -> list[tuple[str, str, dict]]:
    """(section, name, estimate) in the order of the tables: fixed effects, contrasts, means."""
    out = [("fixed", r["term"], r) for r in res.fixed.to_dict("records")]
    out += [
        ("contrast", f"{r['hypothesis']}: {r['a']} - {r['b']}", r)
        for r in res.contrasts.to_dict("records")
    ]
    out += [("mean", r["condition"], r) for r in res.means.to_dict("records")]
    return out


def sentence(res: mixed.LmmResult) -> str:
    f = res.fit
    parts = []
    for r in res.contrasts.to_dict("records"):
        # a named hypothesis (H1) says its name; a contrast named by its pair only once
        name = f" ({r['hypothesis']})" if r["hypothesis"] != f"{r['a']} - {r['b']}" else ""
        parts.append(
            f"{r['a']} - {r['b']}{name} b = {number(r['estimate'])}, SE = "
            f"{number(r['se'])}, {CI} {text.interval(r['ci_low'], r['ci_high'])}, "
            f"t({number(r['df'])}) = {number(r['t'])}, p {text.p_apa(r['p'])} (Holm p "
            f"{text.p_apa(r['p_holm'])})"
        )
    means = ", ".join(
        f"{r['condition']} {number(r['estimate'])} {text.interval(r['ci_low'], r['ci_high'])}"
        for r in res.means.to_dict("records")
    )
    terms = res.formula.split("~")[1].split("+ (1")[0].strip().replace(" + ", ", ")
    return (
        f"{label(res.measure)}: linear mixed model (REML; fixed {terms}; random intercept "
        f"per participant; {f.n_obs} trials of {f.n_groups} participants; {res.ddf} df): "
        + "; ".join(parts)
        + "".join(f"; {tost_sentence(r)}" for r in _tost_rows(res))
        + f". Model-based means [{CI}]: {means}. Participant variance "
        f"{number(f.var_group)}, residual variance {number(f.scale)}"
        + ("" if f.converged else "; the fit did not converge")
        + "."
    )


def _tost_rows(res: mixed.LmmResult) -> list[dict]:
    return [] if res.equivalence is None else res.equivalence.to_dict("records")


def tost_sentence(r: dict) -> str:
    """The TOST of one contrast, e.g. "H2 TOST at ±20: t(70.1) = 2.10 and -3.01, p = .020,
    90% CI [-9.4, 14.2]: equivalent within ±20"."""
    return (
        f"{r['hypothesis']} TOST at ±{r['margin']:g}: t({number(r['df'])}) = "
        f"{number(r['t_lower'])} and {number(r['t_upper'])}, p {text.p_apa(r['p_tost'])}, "
        f"{1 - 2 * r['alpha']:.0%} CI {text.interval(r['ci90_low'], r['ci90_high'])}: "
        f"{r['verdict']}"
    )


def sentences(analysis: Analysis) -> list[str]:
    return [sentence(res) for res in fitted(analysis).values()]


def markdown(analysis: Analysis) -> str:
    out = ["# Linear mixed model", ""]
    for measure, res in fitted(analysis).items():
        out += [f"## {label(measure)}", "", f"`{res.formula}`", ""]
        if res.dropped:
            out += [f"Not estimable, left out: {', '.join(res.dropped)}.", ""]
        out += [
            f"| | estimate | SE | df ({res.ddf}) | t | p | " + CI + " |",
            "|---|---|---|---|---|---|---|",
        ]
        section = None
        for kind, name, r in _rows(res):
            if kind != section:
                section = kind
                heading = {
                    "fixed": "fixed effects",
                    "contrast": "contrasts (t)",
                    "mean": "model-based means",
                }[kind]
                out.append(f"| *{heading}* | | | | | | |")
            t, p = (number(r["t"]), text.p_full(r["p"])) if kind != "mean" else ("", "")
            if kind == "contrast":
                p += f" (Holm {text.p_full(r['p_holm'])})"
            out.append(
                f"| {name} | {number(r['estimate'])} | {number(r['se'])} | {number(r['df'])} | "
                f"{t} | {p} | {text.interval(r['ci_low'], r['ci_high'])} |"
            )
        at = "; ".join(
            f"{k}: {number(v) if isinstance(v, float) else v}" for k, v in res.at.items()
        )
        if res.equivalence is not None:
            out += ["", "Equivalence (TOST, the protocol's margin):", ""]
            out += [f"- {tost_sentence(r)}." for r in _tost_rows(res)]
        out += [
            "",
            f"Means at {at}." if at else "",
            "",
            res.convergence() + ".",
            "",
            sentence(res),
            "",
        ]
    return "\n".join(out)


def latex(analysis: Analysis) -> str:
    body, rules = [], []
    for measure, res in fitted(analysis).items():
        if body:
            rules.append(len(body))
        body.append(
            r"\multicolumn{7}{l}{\emph{"
            + escape(label(measure))
            + r"}: \texttt{"
            + escape(res.formula)
            + "}}"
        )
        for kind, name, r in _rows(res):
            t, p = (f"${number(r['t'])}$", f"${p_cell(r['p'])}$") if kind != "mean" else ("", "")
            body.append(
                f"{escape(name)} & ${number(r['estimate'])}$ & ${number(r['se'])}$ & "
                f"${number(r['df'])}$ & {t} & {p} & ${text.interval(r['ci_low'], r['ci_high'])}$"
            )
    lines = [
        "% needs \\usepackage{booktabs}",
        r"\begin{table}[t]",
        r"\centering",
        r"\footnotesize",
        r"\caption{Linear mixed models (REML; participant random intercept): fixed "
        r"effects, contrasts and model-based means, "
        + escape(CI)
        + r"; $t$ tests with "
        + escape(_methods(analysis))
        + " degrees of freedom.}",
        r"\label{tab:lmm}",
        r"\begin{tabular}{lrrrrrl}",
        r"\toprule",
        r"Term & Estimate & SE & df & $t$ & $p$ & " + escape(CI) + r" \\",
        r"\midrule",
    ]
    for i, row in enumerate(body):
        if i in rules:
            lines.append(r"\midrule")
        lines.append(row + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def _methods(analysis: Analysis) -> str:
    return " and ".join(dict.fromkeys(res.ddf for res in fitted(analysis).values()))


def csv(analysis: Analysis) -> str:
    rows = []
    for measure, res in fitted(analysis).items():
        for kind, name, r in _rows(res):
            rows.append(
                {
                    "measure": measure,
                    "kind": kind,
                    "name": name,
                    "estimate": r["estimate"],
                    "se": r["se"],
                    "df": r["df"],
                    "ddf": res.ddf,
                    "t": r["t"] if kind != "mean" else None,
                    "p": r["p"] if kind != "mean" else None,
                    "p_holm": r.get("p_holm") if kind == "contrast" else None,
                    "ci_low": r["ci_low"],
                    "ci_high": r["ci_high"],
                    "converged": res.fit.converged,
                }
            )
    buf = io.StringIO()
    pd.DataFrame(rows).to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def files(analysis: Analysis) -> dict[str, str]:
    """``{name: text}`` of the mixed model's files; empty when no model was fitted."""
    if not fitted(analysis):
        return {}
    doc = {m: res.to_json() for m, res in fitted(analysis).items()}
    return {
        "lmm.md": markdown(analysis),
        "lmm.tex": latex(analysis),
        "lmm.csv": csv(analysis),
        "lmm.json": json.dumps(_plain(doc), indent=2, allow_nan=False) + "\n",
    }


def report_lines(res: mixed.LmmResult) -> list[str]:
    """What the terminal report adds to a measure: the contrasts and the convergence line."""
    out = [f"Mixed model ({res.formula}):"]
    for r in res.contrasts.to_dict("records"):
        out.append(
            f"  {r['hypothesis']}: {r['a']} - {r['b']} = {number(r['estimate'])}, "
            f"SE = {number(r['se'])}, t({number(r['df'])}) = {number(r['t'])}, "
            f"{text.p_is(r['p'])}, {CI} {text.interval(r['ci_low'], r['ci_high'])}"
        )
    out += [f"  {tost_sentence(r)}" for r in _tost_rows(res)]
    return out + ["  " + res.convergence() + "."]
