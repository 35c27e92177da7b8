"""A study's own mixed models against R's: `python tests/against_r_study.py STUDY [--write]`.

`tests/test_against_r.py` checks the models on three generated data sets; this runs the same
comparison on a study's own trials (the confirmation's: `replicate --confirm`), as `analyze
STUDY --model lmm` fits them: every analysable trial, `measure ~ condition + repetition +
position + (1 | participant)` by REML, the protocol's H1 (CommPlan - Silent) and H2 (CommPlan -
Hand-crafted) with Satterthwaite's and Kenward-Roger's df (lmerTest's `contest1D`), and the
two one-sided tests at the protocol's `[analysis] equivalence_margin`, computed in R from R's
estimate, SE and df. It prints a Markdown table, R / ours, and the largest relative difference (an
estimate or SE relative to the SE, df relative to itself, p absolute); `--write` also puts it
into docs/analysis.md's block `against-r-study`. Needs Rscript with lmerTest and pbkrtest.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from analysis import mixed  # noqa: E402
from commplan_study.design.protocol import load_protocol  # noqa: E402
from commplan_study.runner.tables import load  # noqa: E402

MEASURES = ("shared_reward", "task_time_s")
CONDITIONS = ["Silent", "Hand-crafted", "CommPlan"]
R_SCRIPT = r"""
suppressMessages({library(lmerTest); library(pbkrtest)})
args <- commandArgs(TRUE)
d <- read.csv(args[1])
d$condition <- factor(d$condition, levels = c("Silent", "Hand-crafted", "CommPlan"))
d$repetition <- factor(d$repetition)
out <- file(args[2], "w")
ys <- strsplit(args[3], ",")[[1]]
margins <- setNames(as.list(strsplit(args[4], ",")[[1]]), ys)
for (y in ys) {
  m <- lmer(as.formula(paste(y, "~ condition + repetition + position + (1 | participant)")),
            d, REML = TRUE)
  for (ddf in c("Satterthwaite", "Kenward-Roger"))
    for (h in list(c("H1", 0, 0, 1), c("H2", 0, -1, 1))) {
      r <- contest1D(m, c(as.numeric(h[2:4]), 0, 0), ddf = ddf)
      margin <- as.numeric(margins[[y]])  # TOST: the larger one-sided p against +-margin
      tost <- max(pt((r[[1]] + margin) / r[[2]], r[[3]], lower.tail = FALSE),
                  pt((r[[1]] - margin) / r[[2]], r[[3]]))
      writeLines(sprintf("%s,%s,%s,%.10g,%.10g,%.10g,%.10g,%.10g", y, ddf, h[1], r[[1]],
                         r[[2]], r[[3]], r[[5]], tost), out)
    }
}
close(out)
"""
BEGIN = "<!-- begin against-r-study (python tests/against_r_study.py STUDY --write) -->"
END = "<!-- end against-r-study -->"


def compare(study: Path) -> tuple[pd.DataFrame, str]:
    trials = load(study)
    table = trials.table
    protocol = load_protocol(study / "protocol.toml")
    margins = protocol.settings.analysis.equivalence_margin
    with tempfile.TemporaryDirectory() as tmp:
        csv, out = Path(tmp) / "trials.csv", Path(tmp) / "r.csv"
        cols = ["participant", "condition", "repetition", "position", *MEASURES]
        table[cols].to_csv(csv, index=False)
        (Path(tmp) / "fit.R").write_text(R_SCRIPT)
        done = subprocess.run(
            [
                "Rscript",
                str(Path(tmp) / "fit.R"),
                str(csv),
                str(out),
                ",".join(MEASURES),
                ",".join(repr(float(margins[m])) for m in MEASURES),
            ],
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            raise SystemExit(f"Rscript failed:\n{done.stderr}")
        r = pd.read_csv(
            out, names=["measure", "ddf", "hypothesis", "estimate", "se", "df", "p", "tost"]
        )
    rows = []
    for (measure, ddf), part in r.groupby(["measure", "ddf"], sort=False):
        ours = mixed.lmm(table, measure, CONDITIONS, ddf=ddf, margin=margins[measure])
        c = ours.contrasts.set_index("hypothesis")
        eq = ours.equivalence.set_index("hypothesis")
        for _, row in part.iterrows():
            o = c.loc[row["hypothesis"]]
            r_tost = row["tost"]
            diff = max(
                abs(row["estimate"] - o["estimate"]) / row["se"],
                abs(row["se"] - o["se"]) / row["se"],
                abs(row["df"] - o["df"]) / row["df"],
                abs(row["p"] - o["p"]),
                abs(r_tost - eq.loc[row["hypothesis"], "p_tost"]),
            )
            rows.append(
                {
                    "measure": measure,
                    "df": ddf,
                    "hypothesis": row["hypothesis"],
                    "estimate": f"{row['estimate']:.6g} / {o['estimate']:.6g}",
                    "SE": f"{row['se']:.6g} / {o['se']:.6g}",
                    "df R / ours": f"{row['df']:.6g} / {o['df']:.6g}",
                    "p": f"{row['p']:.4g} / {o['p']:.4g}",
                    "TOST p at the margin": f"±{margins[measure]:g}: {r_tost:.4g} / "
                    f"{eq.loc[row['hypothesis'], 'p_tost']:.4g}",
                    "largest rel. difference": f"{diff:.1e}",
                    "_diff": diff,
                }
            )
    df = pd.DataFrame(rows)
    n = f"{len(table)} trials of {table['participant'].nunique()} participants"
    return df, n


def markdown(df: pd.DataFrame) -> str:
    cols = [c for c in df.columns if not c.startswith("_")]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in df[cols].to_numpy()]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--write", action="store_true", help="also write docs/analysis.md's block")
    args = ap.parse_args()
    from commplan_study.errors import BadInput  # analysis's BadInput is the same class

    if shutil.which("Rscript") is None:
        print(
            "against_r_study: Rscript not found (install r-base-core, r-cran-lmertest)",
            file=sys.stderr,
        )
        raise SystemExit(2)
    try:
        df, n = compare(args.study)
    except BadInput as exc:  # one line, exit 2: never a traceback
        print(f"against_r_study: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    text = markdown(df)
    print(f"{n}; largest relative difference {df['_diff'].max():.1e}")
    print(text)
    if args.write:
        page = ROOT / "docs" / "analysis.md"
        doc = page.read_text(encoding="utf-8")
        i, j = doc.index(BEGIN), doc.index(END)
        page.write_text(doc[: i + len(BEGIN)] + "\n" + text + "\n" + doc[j:], encoding="utf-8")
    assert np.isfinite(df["_diff"]).all()


if __name__ == "__main__":
    main()
