"""Per-condition distributions with each participant's paired values joined (matplotlib, Agg).

Figures are rendered to bytes so that the caller writes them atomically with the tables: an error
half-way leaves no half-written file.
"""

from __future__ import annotations

import io

import numpy as np

from analysis.report import Analysis
from analysis.text import axis_label, friedman_apa, label
from analysis.trials import FLUENCY_FIELDS


#: which way is better, for the figure's note (Hoffman 2019's fluency measures: idle time and
#: functional delay are costs, concurrent activity is a gain); a measure not named gets no note
BETTER = {
    "shared_reward": "higher",
    "task_time_s": "lower",
    "human_idle": "lower",
    "robot_idle": "lower",
    "functional_delay": "lower",
    "concurrent_activity": "higher",
}


def paired_figure(analysis: Analysis, measure: str):
    """Box plot per condition (median and quartiles), beside it the mean ± SE that Table 1
    reports (a black diamond with its bar), every participant's per-condition mean as a dot, a
    participant's dots joined by a line (the pairing is what the within-subject tests use), and
    which way is better."""
    from matplotlib.figure import Figure  # no pyplot: no global state, Agg by default
    from matplotlib.ticker import PercentFormatter

    res = analysis.measures.get(measure) or analysis.table1[measure]
    conditions = analysis.conditions
    wide = res.means.pivot(index="participant", columns="condition", values=measure)
    wide = wide.reindex(columns=conditions)
    x = np.arange(len(conditions))

    fig = Figure(figsize=(1.6 + 1.3 * len(conditions), 3.8), layout="constrained")
    ax = fig.add_subplot()
    ax.boxplot(
        [wide[c].dropna().to_numpy() for c in conditions],
        positions=x,
        widths=0.45,
        showfliers=False,
        medianprops={"color": "black"},
        boxprops={"color": "0.35"},
        whiskerprops={"color": "0.35"},
        capprops={"color": "0.35"},
    )
    # a small deterministic jitter keeps coincident participants visible
    jitter = np.linspace(-0.08, 0.08, len(wide)) if len(wide) > 1 else np.zeros(1)
    for offset, (_, values) in zip(jitter, wide.iterrows()):
        ax.plot(
            x + offset,
            values.to_numpy(dtype=float),
            color="tab:blue",
            alpha=0.35,
            linewidth=0.9,
            marker="o",
            markersize=3.5,
        )
    if analysis.keep_censored and len(analysis.censored):
        # a mean that includes a trial stopped at max_steps is a bound, not a value: ring it
        offsets = dict(zip(wide.index, jitter))
        censored = analysis.censored
        cells = dict.fromkeys(zip(censored["participant"], censored["condition"]))
        rings = [
            (conditions.index(c) + offsets[p], wide.at[p, c]) for p, c in cells if p in offsets
        ]
        if rings:
            ax.scatter(
                *zip(*rings),
                s=55,
                facecolors="none",
                edgecolors="tab:red",
                linewidths=1.1,
                zorder=3,
                label="includes a trial stopped at max_steps",
            )
    # Table 1's statistic, from the same per-participant means: mean ± SE (SD / sqrt(n))
    cols = [wide[c].dropna().to_numpy(dtype=float) for c in conditions]
    mean = np.array([v.mean() if len(v) else np.nan for v in cols])
    se = np.array([v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0 for v in cols])
    ax.errorbar(
        x + 0.3,
        mean,
        yerr=se,
        fmt="D",
        color="black",
        markersize=5,
        capsize=3,
        linewidth=1.2,
        zorder=4,
        label="mean ± SE (Table 1)",
    )
    # below the axes, so that it never covers a participant's values
    fig.legend(
        *ax.get_legend_handles_labels(),
        loc="outside lower center",
        fontsize=7,
        frameon=False,
        ncols=2,
    )
    ax.set_xticks(x, conditions)
    ax.set_xlim(-0.6, len(conditions) - 0.25)
    better = BETTER.get(measure)
    ax.set_ylabel(axis_label(measure) + (f"  ({better} is better)" if better else ""))
    if measure in FLUENCY_FIELDS:  # shares of task time, shown as percentages
        low, high = ax.get_ylim()
        ax.yaxis.set_major_formatter(
            PercentFormatter(xmax=1.0, decimals=0 if high - low >= 0.1 else 1)
        )
    title = f"{label(measure)}, N = {res.n}; box: median and quartiles"
    if res.friedman is not None:
        title += f"\nFriedman {friedman_apa(res.friedman.to_dict('records')[0])}"
    ax.set_title(title, fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    return fig


def render(analysis: Analysis) -> dict[str, bytes]:
    """``{file name: bytes}``: ``{measure}.png`` and ``{measure}.pdf`` for every tested measure."""
    out = {}
    for measure in analysis.measures:
        fig = paired_figure(analysis, measure)
        for fmt, meta in (("png", {"Software": None}), ("pdf", {"CreationDate": None})):
            buf = io.BytesIO()
            # fixed metadata: the same analysis gives the same bytes
            fig.savefig(buf, format=fmt, dpi=150, metadata=meta)
            out[f"{measure}.{fmt}"] = buf.getvalue()
    return out
