"""A study's tidy tables for other tools (`export STUDY --format csv|parquet`): one row per
planned trial (the manifest's row and its summary: psychds' trial table) and one row per step
of every completed trial (its log's step records flattened with dotted names, as
docs/log-schema.md lists them). The logs are verified first (runner.integrity): a table is
exported only when every completed trial's log is as recorded."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pandas as pd

from commplan_study.errors import BadInput, require_extra
from commplan_study.runner.integrity import verify
from commplan_study.runner.psychds import tables

FORMATS = ("csv", "parquet")
# a step row names its trial by these columns of the trial table
TRIAL_KEYS = ("participant", "position", "condition", "repetition", "training")


def trial_table(study: Path) -> pd.DataFrame:
    return tables(study)["trials"][0]


def step_table(study: Path, trials: pd.DataFrame) -> pd.DataFrame:
    """Every completed trial's steps, each row led by its trial's keys. Lists and objects that
    are values (a cell's [x, y]) are JSON text, so every column has one type."""
    from commplan_study.log import read_trial
    from commplan_study.runner.manifest import read_completed

    frames = []
    for t in read_completed(study):
        steps = read_trial(study / t["log_path"]).steps
        for i, key in enumerate(TRIAL_KEYS):
            steps.insert(i, key, t[key])
        frames.append(steps)
    if not frames:
        return pd.DataFrame(columns=list(TRIAL_KEYS))
    out = pd.concat(frames, ignore_index=True, sort=False)
    for col in out.columns:
        if out[col].map(lambda v: isinstance(v, (list, dict))).any():
            out[col] = out[col].map(lambda v: json.dumps(v) if isinstance(v, (list, dict)) else v)
    return out


def export_tables(study: str | Path, fmt: str) -> dict[str, bytes]:
    """{file name: bytes}: trials.FMT and steps.FMT (nothing written). BadInput if a completed
    trial's log is missing, truncated or altered (`commplan-study verify` names each)."""
    study = Path(study)
    if fmt not in FORMATS:
        raise BadInput(f"expected one of {', '.join(FORMATS)}", field="format", value=fmt)
    if fmt == "parquet":  # before any log is read
        require_extra("pyarrow", "parquet", "--format parquet")
    checked = verify(study)
    if checked["bad"]:
        first = checked["bad"][0]
        raise BadInput(
            f"{first.line()}"
            + (f" (and {len(checked['bad']) - 1} more)" if len(checked["bad"]) > 1 else "")
            + "; `commplan-study verify` names each; refusing to export them"
        )
    trials = trial_table(study)
    frames = {"trials": trials, "steps": step_table(study, trials)}
    files = {}
    for name, frame in frames.items():
        if fmt == "csv":
            buf = io.StringIO()
            frame.to_csv(buf, index=False, lineterminator="\n")
            files[f"{name}.csv"] = buf.getvalue().encode("utf-8")
        else:
            buf = io.BytesIO()
            frame.to_parquet(buf, index=False)
            files[f"{name}.parquet"] = buf.getvalue()
    return files
