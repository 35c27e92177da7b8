"""`bench study`: the study runner's throughput and overhead."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from commplan_study.design.protocol import load_protocol
from commplan_study.runner.study import run_study


def bench_study(protocol_path: str | os.PathLike, workers_list=(1, 2), json: bool = False) -> dict:
    """Trials per minute and the runner's overhead for each worker count, each on a fresh study
    in a temporary directory. `overhead` is what the runner adds on top of the trials:
    wall * workers / (sum of in-worker time) - 1; `driver_overhead` only the driver's own
    bookkeeping (manifest, hashing, renames) over the in-worker time. With `json` False a table
    is printed to stderr as well."""
    protocol = load_protocol(protocol_path)
    out = {"protocol": str(protocol.path), "trials": None, "runs": []}
    for w in workers_list:
        with tempfile.TemporaryDirectory(prefix="commplan-bench-") as tmp:
            r = run_study(protocol, Path(tmp) / "study", workers=w, progress=False)
        work = r["trial_s"] + r["setup_s"]
        out["trials"] = r["planned"]
        out["runs"].append(
            {
                "workers": w,
                "trials": r["ran_now"],
                "wall_s": round(r["wall_s"], 3),
                "in_trial_s": round(work, 3),
                "trials_per_min": round(60.0 * r["ran_now"] / r["wall_s"], 2),
                "overhead": round(r["wall_s"] * w / work - 1.0, 4) if work else None,
                "driver_overhead": round(r["driver_s"] / work, 4) if work else None,
            }
        )
    if not json:
        lines = ["workers  trials  wall_s  in_trial_s  trials/min  overhead  driver"]
        lines += [
            f"{r['workers']:>7}  {r['trials']:>6}  {r['wall_s']:>6.1f}  {r['in_trial_s']:>10.1f}"
            f"  {r['trials_per_min']:>10.1f}  {100 * (r['overhead'] or 0):>7.1f}%"
            f"  {100 * (r['driver_overhead'] or 0):>5.2f}%"
            for r in out["runs"]
        ]
        print("\n".join(lines), file=sys.stderr)
    return out
