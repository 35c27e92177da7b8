"""Golden trials: the same seeds give the same trials, step record for step record.

`tests/data/golden/trials.jsonl.gz` holds every record of a few short trials of each condition
(Silent, Hand-crafted, CommPlan, the Oracle, the greedy robot) and of a recorded human, run at a
small effort budget and read back from their MCAP logs. A fresh run must give the same records,
serialised byte for byte, apart from the planner's wall-clock times (which no run repeats) and
`truncated` (not logged when the first golden records were made, before the restructuring).

Regenerate (only when a change of behaviour is intended, and say so in the commit):

    python tests/test_golden.py
"""

from __future__ import annotations

import gzip
import json
import sys
from pathlib import Path

GOLDEN = Path(__file__).parent / "data" / "golden" / "trials.jsonl.gz"
SETTINGS = {"scenarios": 8, "depth": 8, "budget": {"trials": 4}}
MAX_STEPS = 80
CASES = [
    (condition, participant, seed)
    for condition in ("Silent", "Hand-crafted", "CommPlan", "Oracle", "greedy")
    for participant, seed in ((1, 11), (2, 12))
]
RECORDED = ("Silent", "CommPlan", 1)  # robot, the condition whose human is replayed, participant
WALL_CLOCK = ("time_s", "search_s")  # planner statistics measured on the clock


def _run(task, comm_model, condition, human, seed, path, participant):
    from commplan_study.domains.kitchen.conditions import make_policy
    from commplan_study.log import TrialLogWriter, read_trial
    from commplan_study.trial.loop import run_trial, trial_metadata

    policy = make_policy(condition, task, comm_model, SETTINGS)
    meta = trial_metadata(
        condition=condition,
        seed=seed,
        task=task,
        comm_model=comm_model,
        human=human,
        participant=f"P{participant:02d}",
        planner_settings=SETTINGS,
    )
    run_trial(
        task,
        comm_model,
        policy,
        human,
        seed,
        writer=TrialLogWriter(path, meta),
        max_steps=MAX_STEPS,
    )
    return read_trial(path)


def _lines(name: str, log) -> list[str]:
    """The log as JSON lines: its metadata, each step (wall-clock times dropped), each utterance
    and the summary."""
    meta = {
        k: v for k, v in log.metadata.items() if k not in ("package_version", "human", "started_at")
    }  # started_at: wall clock
    if log.metadata.get("human_source") == "recorded":  # the recording's path is a temporary one
        meta["human"] = {k: v for k, v in log.metadata["human"].items() if k != "recording"}
    else:
        meta["human"] = log.metadata["human"]
    out = [{"trial": name, "kind": "metadata", "value": meta}]
    for rec in log.records:
        rec = {**rec, "planner": {k: v for k, v in rec["planner"].items() if k not in WALL_CLOCK}}
        out.append({"trial": name, "kind": "step", "value": rec})
    out += [{"trial": name, "kind": "utterance", "value": u} for u in log.utterances]
    out.append({"trial": name, "kind": "summary", "value": log.summary})
    return [json.dumps(x, sort_keys=True, separators=(",", ":")) for x in out]


def golden_lines(tmp: Path) -> list[str]:
    from commplan_study.domains.kitchen import models
    from commplan_study.domains.kitchen.recorded import RecordedHuman, load_recording
    from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman

    task, comm_model = models.default_task(), models.default_comm()
    lines = []
    for condition, participant, seed in CASES:
        human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, participant), comm_model)
        path = tmp / f"{condition}-P{participant:02d}.mcap"
        lines += _lines(
            path.stem, _run(task, comm_model, condition, human, seed, path, participant)
        )
    robot, replayed, participant = RECORDED
    source = tmp / f"{replayed}-P{participant:02d}.mcap"
    human = RecordedHuman(task, load_recording(source))
    path = tmp / f"{robot}-recorded-{source.stem}.mcap"
    seed = dict(((c, p), s) for c, p, s in CASES)[replayed, participant]
    lines += _lines(path.stem, _run(task, comm_model, robot, human, seed, path, participant))
    return lines


def _without_truncated(line: str) -> str:
    """A step record as it was before `truncated` was logged."""
    x = json.loads(line)
    if x["kind"] == "step":
        x["value"].pop("truncated", None)
    return json.dumps(x, sort_keys=True, separators=(",", ":"))


def test_golden_trials_are_reproduced_record_for_record(tmp_path):
    with gzip.open(GOLDEN, "rt", encoding="utf-8") as f:
        golden = f.read().splitlines()
    fresh = golden_lines(tmp_path)
    assert len(fresh) == len(golden)
    for i, (a, b) in enumerate(zip(fresh, golden)):
        assert _without_truncated(a) == _without_truncated(b), f"line {i}: {b[:120]}"
    # `truncated` is logged: true at the step limit of a trial that did not complete, else false
    steps = [json.loads(line)["value"] for line in fresh if '"kind":"step"' in line]
    assert [r["truncated"] for r in steps] == [
        r["step"] == MAX_STEPS - 1 and not r["terminated"] for r in steps
    ]
    assert sum(r["truncated"] for r in steps) == len(CASES) + 1
    # the recording really did cover every condition, with messages and a belief
    kinds = [json.loads(line) for line in golden]
    said = {x["trial"] for x in kinds if x["kind"] == "step" and x["value"]["robot"]["message"]}
    assert {"Hand-crafted-P01", "Hand-crafted-P02", "CommPlan-P01", "CommPlan-P02"} <= said


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        lines = golden_lines(Path(tmp))
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    with gzip.GzipFile(GOLDEN, "wb", mtime=0) as f:
        f.write(("\n".join(lines) + "\n").encode("utf-8"))
    print(f"{len(lines)} lines written to {GOLDEN}", file=sys.stderr)
