"""Table 1 of the paper (rows = conditions, cells "mean ± SE") as Markdown, LaTeX and CSV, and
the statistics table for the terminal.

Every number comes from :class:`analysis.report.Analysis`; this module only formats.
"""

from __future__ import annotations

import io
import math

import pandas as pd

from analysis.report import Analysis

#: the paper's column headings (Table 1); other measures are shown by their column name
LABELS = {"shared_reward": "Shared Reward", "task_time_s": "Task Time (s)",
          "n_robot_comm": "Number of Robot Comm.", "collisions": "Collisions",
          "human_idle": "Human Idle", "robot_idle": "Robot Idle",
          "concurrent_activity": "Concurrent Activity", "functional_delay": "Functional Delay"}


def label(measure: str) -> str:
    return LABELS.get(measure, measure)


def _decimals(summary: pd.DataFrame) -> int:
    """One decimal as in the paper; three for measures that live in [0, 1) (shares)."""
    means = summary["mean"].dropna().abs()
    return 3 if len(means) and (means < 1).all() and (means > 0).any() else 1


def _number(x: float, decimals: int) -> str:
    if x is None or not math.isfinite(x):
        return "NA"
    text = f"{x:.{decimals}f}"
    return "0" + text[2:] if text.startswith("-0") and float(text) == 0 else text  # no "-0.0"


def cells(analysis: Analysis) -> pd.DataFrame:
    """Table 1 as strings: index = conditions, columns = measure labels, cells (mean, se)."""
    data = {}
    for measure, res in analysis.table1.items():
        d = _decimals(res.summary)
        s = res.summary.set_index("condition")
        data[label(measure)] = [(_number(s.at[c, "mean"], d), _number(s.at[c, "se"], d))
                                for c in analysis.conditions]
    return pd.DataFrame(data, index=analysis.conditions)


def _caption(analysis: Analysis, pm: str) -> str:
    return (f"Summary statistics (mean {pm} SE over per-participant means, "
            f"N = {analysis.n_participants}).")


def _scales(analysis: Analysis) -> Analysis | None:
    """The tested questionnaire scales (an Analysis of their scores), if the study has them."""
    q = analysis.questionnaire
    return q.analysis if q is not None and q.analysis is not None else None


def _scale_cells(analysis: Analysis) -> pd.DataFrame:
    """Table 1b: the questionnaire scales, columns named with their alpha."""
    q, scales = analysis.questionnaire, _scales(analysis)
    table = cells(scales)
    table.columns = [f"{s} (α = {_f(q.alpha[s])})" for s in scales.table1]
    return table


def _scale_caption(analysis: Analysis, pm: str, alpha: str = "α") -> str:
    q, scales = analysis.questionnaire, _scales(analysis)
    return (f"Questionnaire scales (1-{q.points}; mean {pm} SE over participants, "
            f"N = {scales.n_participants}; Cronbach's {alpha} over the {q.n_responses} "
            "questionnaires given).")


def markdown(analysis: Analysis) -> str:
    out = []
    for table, caption in _tables(analysis, "±"):
        lines = ["| | " + " | ".join(table.columns) + " |",
                 "|---|" + "---|" * len(table.columns)]
        for condition, row in table.iterrows():
            lines.append(f"| {condition} | " + " | ".join(f"{m} ± {se}" for m, se in row) + " |")
        out.append("\n".join(lines) + f"\n\n{caption}\n")
    return "\n".join(out)


def _tables(analysis: Analysis, pm: str, alpha: str = "α") -> list[tuple[pd.DataFrame, str]]:
    tables = [(cells(analysis), f"Table 1: {_caption(analysis, pm)}")]
    if _scales(analysis) is not None:
        tables.append((_scale_cells(analysis), f"Table 1b: {_scale_caption(analysis, pm, alpha)}"))
    return tables


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}"}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in str(text))


def latex(analysis: Analysis) -> str:
    """A ``table`` float with a plain ``tabular`` (no packages needed) per table."""
    out = []
    for (table, caption), label_ in zip(_tables(analysis, "PM", "ALPHA"),
                                        ("tab:summary", "tab:questionnaire")):
        spec = "l" + "c" * len(table.columns)
        caption = latex_escape(caption).replace("PM", r"$\pm$").replace("ALPHA", r"$\alpha$")
        out += [r"\begin{table}[t]", r"\centering", r"\caption{" + caption + "}",
                r"\label{" + label_ + "}", r"\begin{tabular}{" + spec + "}", r"\hline",
                " & " + " & ".join(latex_escape(c).replace("α", r"$\alpha$")
                                   for c in table.columns) + r" \\", r"\hline"]
        for condition, row in table.iterrows():
            out.append(latex_escape(condition) + " & "
                       + " & ".join(f"${m} \\pm {se}$" for m, se in row) + r" \\")
        out += [r"\hline", r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"


def csv(analysis: Analysis) -> str:
    """One row per condition, like the tables: ``{measure}_mean``, ``{measure}_se`` (full
    precision) and ``{measure}_n``, for the task measures and then the questionnaire scales."""
    rows = []
    scales = _scales(analysis)
    columns = dict(analysis.table1) | (scales.table1 if scales is not None else {})
    for c in analysis.conditions:
        row = {"condition": c}
        for measure, res in columns.items():
            s = res.summary.set_index("condition")
            row.update({f"{measure}_mean": s.at[c, "mean"], f"{measure}_se": s.at[c, "se"],
                        f"{measure}_n": s.at[c, "n"]})
        rows.append(row)
    buf = io.StringIO()
    pd.DataFrame(rows).to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def scores_csv(analysis: Analysis) -> str:
    """Each participant's score on each questionnaire scale, per condition."""
    buf = io.StringIO()
    analysis.questionnaire.scores.to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def _p(p: float) -> str:
    if p is None or not math.isfinite(p):
        return "NA"
    return "< 0.001" if p < 0.001 else f"{p:.4f}"


def _f(x: float, d: int = 2) -> str:
    return "NA" if x is None or not math.isfinite(x) else f"{x:.{d}f}"


def rich_tables(analysis: Analysis):
    """Table 1 and the statistics table as ``rich`` renderables."""
    from rich.table import Table

    out = []
    for table, caption in _tables(analysis, "±"):
        t1 = Table(title=caption, title_justify="left")
        t1.add_column("")
        for c in table.columns:
            t1.add_column(c, justify="right")
        for condition, row in table.iterrows():
            t1.add_row(condition, *(f"{m} ± {se}" for m, se in row))
        out.append(t1)

    st = Table(title="Friedman test and pairwise Wilcoxon signed-rank tests (Holm)",
               title_justify="left")
    for name in ("measure", "test", "method", "n", "statistic", "p", "p (Holm)", "effect"):
        st.add_column(name, justify="left" if name in ("measure", "test", "method") else "right",
                      no_wrap=name != "measure")
    scales = _scales(analysis)
    tested = list(analysis.measures.items()) + (list(scales.measures.items()) if scales else [])
    for measure, res in tested:
        f = res.friedman.to_dict("records")[0]
        st.add_row(label(measure), "Friedman", "chi-squared", str(f["n"]),
                   f"chi2({f['df']}) = {_f(f['chi2'])}", _p(f["p"]), "",
                   f"W = {_f(f['kendall_w'])}")
        for row in res.pairwise.to_dict("records"):
            st.add_row("", f"{row['a']} vs {row['b']}", row["method"], str(row["n"]),
                       f"V = {_f(row['V'], 1)}", _p(row["p"]), _p(row["p_holm"]),
                       f"r = {_f(row['r'])}, rbc = {_f(row['rbc'])}")
        if res.order_effect is not None:
            o = res.order_effect.to_dict("records")[0]
            st.add_row("", "order effect", "MixedLM position", str(o["n_trials"]),
                       f"b = {_f(o['position_coef'], 3)}", _p(o["p"]), "",
                       "" if o["converged"] else "not converged")
    q = analysis.questionnaire
    if q is not None and scales is None:
        st.caption = f"questionnaire scales not tested: {q.not_tested}"
    return (*out, st)
