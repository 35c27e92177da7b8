"""No-communication demonstrations: recorded as ordinary trial logs, read back as AMM sequences.

`record_demonstrations` runs trials of simulated participants with the `greedy` robot (it never
talks) into DIR/P01/trial-01.mcap ...; the subgoal labels are the participant's true x_H
(`human.subgoal`), kept on a fraction of steps only if asked (the others are stored as null).
`load_demonstrations` turns such logs into the sequences `planner.amm` learns from.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from commplan_study import seeds, vocabulary
from commplan_study.domains.kitchen import models
from commplan_study.errors import BadInput
from commplan_study.files import sha256_file
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.domains.kitchen.trial import DEFAULT_MAX_STEPS
from commplan_study.trial.loop import run_trial, trial_metadata
from planner import amm as A
from planner.kitchen import comm
from planner.kitchen.human_model import KitchenFeatures
from planner.kitchen.policies import GreedyNoComm
from planner.kitchen.task import HUMAN_ACTIONS, STAGE_NAMES

# The embedded default: the paper's data size (3 people, 12 training and 3 test sequences). The
# demonstrators are drawn from their own population seed (vocabulary.DEMONSTRATOR_SEED), which no
# protocol uses, so the model is tested against people it has not seen; the model file records
# them and `run` refuses a study that would include them.
DEFAULT_DEMOS = {
    "participants": 3,
    "trials": 5,
    "seed": vocabulary.DEMONSTRATOR_SEED,
    "label_fraction": 1.0,
}
# the demonstrations' robot: the planner's default policy (GreedyNoComm), which never talks; the
# shipped model was learned from its trials
DEMO_CONDITION = "greedy"
_STAGE_INDEX = {**{name: i for i, name in enumerate(STAGE_NAMES)}, "all-done": -1}
_ACTION_INDEX = {name: i for i, name in enumerate(HUMAN_ACTIONS)}
_SUBGOAL_INDEX = {name: i for i, name in enumerate(comm.SUBGOALS)}


def demonstration_seed(seed: int, participant: int, trial: int) -> int:
    """The seed of trial j of participant k: a function of (seed, k, j) alone."""
    return seeds.trial_seed(seed, participant, trial, vocabulary.DEMONSTRATIONS)


class LabelBlankingWriter(TrialLogWriter):
    """A trial log writer that keeps `human.subgoal` on a random fraction of the steps only."""

    def __init__(self, path, metadata: dict, *, label_fraction: float, rng: np.random.Generator):
        super().__init__(path, metadata)
        self.label_fraction, self.rng = label_fraction, rng

    def write_step(self, record: dict, *, flush: bool = False) -> None:
        if self.rng.random() >= self.label_fraction:
            record = {**record, "human": {**record["human"], "subgoal": None}}
        super().write_step(record, flush=flush)


def record_demonstrations(
    out: Path,
    *,
    participants: int,
    trials: int,
    seed: int,
    label_fraction: float = 1.0,
    max_steps: int | None = None,
    progress=None,
) -> list[Path]:
    """Record `trials` no-communication trials of each of `participants` simulated people."""
    if not 0.0 <= label_fraction <= 1.0:
        raise BadInput(f"expected a number in [0, 1], got {label_fraction}", field="label_fraction")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(
            f"cannot create the directory ({exc.strerror})", field="out", value=out
        ) from None
    task, comm_model = models.default_task(), models.default_comm()
    paths = []
    for k in range(1, participants + 1):
        pid = f"P{k:02d}"
        (out / pid).mkdir(exist_ok=True)
        params = DEFAULT_POPULATION.demonstrator(seed, k)
        for j in range(1, trials + 1):
            path = out / pid / f"trial-{j:02d}.mcap"
            ts = demonstration_seed(seed, k, j)
            human = SimulatedHuman(task, params, comm_model)
            meta = trial_metadata(
                condition=DEMO_CONDITION,
                seed=ts,
                task=task,
                comm_model=comm_model,
                human=human,
                study="demonstrations",
                participant=pid,
                repetition=j,
                position=j,
            )
            meta["demonstration"] = {
                "seed": seed,
                "participant_index": k,
                "label_fraction": label_fraction,
            }
            label_rng = np.random.default_rng([ts, vocabulary.LABELS])
            writer = LabelBlankingWriter(path, meta, label_fraction=label_fraction, rng=label_rng)
            run_trial(
                task,
                comm_model,
                GreedyNoComm(task),
                human,
                ts,
                writer=writer,
                max_steps=max_steps or DEFAULT_MAX_STEPS,
            )
            paths.append(path)
            if progress is not None:
                progress(path)
    return paths


# --- logs -> sequences ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Demonstration:
    path: Path
    participant: str
    order: int
    sha256: str
    sequence: A.Sequence
    demonstrator: tuple[int, int] | None = None  # (population seed, k) of a simulated demonstrator


def find_logs(directory: Path) -> list[Path]:
    if not directory.exists():
        raise BadInput(f"{directory}: no such directory")
    if not directory.is_dir():
        raise BadInput(f"{directory}: expected a directory of trial logs (.mcap)")
    logs = sorted(directory.rglob("*.mcap"))
    if not logs:
        raise BadInput(f"{directory}: no trial logs (*.mcap) found")
    return logs


def sequence_of_records(
    path: Path, records: list[dict], features: KitchenFeatures
) -> A.Sequence | None:
    """The demonstration in a trial's steps: (feature, action, label) while she has meals to make.
    None if she had finished before the first step."""
    task = features.task
    cells, stages, arms, actions, labels = [], [], [], [], []
    for k, rec in enumerate(records):
        field = "state.human_stage"
        try:
            stage = _STAGE_INDEX[rec["state"]["human_stage"]]
            if stage < 0:
                break  # all sandwiches made: the AMM ends here (planner.kitchen.human_model)
            field = "state.human_cell"
            x, y = rec["state"]["human_cell"]
            if not (0 <= x < task.nx and 0 <= y < task.ny):
                raise ValueError
            field = "state.robot.end_effector"
            ex, ey = rec["state"]["robot"]["end_effector"]
            arms.append((int(ex), int(ey)))
            field = "human.action"
            actions.append(_ACTION_INDEX[rec["human"]["action"]])
            field = "human.subgoal"
            g = rec["human"]["subgoal"]
            labels.append(-1 if g is None else _SUBGOAL_INDEX[g])
        except (KeyError, TypeError, ValueError):
            raise BadInput(
                f"{path}: step {k}: field {field}: missing or not a value of log schema v1 "
                f"for this kitchen"
            ) from None
        cells.append(y * task.nx + x)
        stages.append(stage)
    if not actions:
        return None
    return A.Sequence(
        features.index(np.array(cells), np.array(stages), np.array(arms, np.int64)),
        np.array(actions, np.int64),
        np.array(labels, np.int64),
    )


def load_demonstrations(directory: Path, features: KitchenFeatures) -> list[Demonstration]:
    demos = []
    for path in find_logs(directory):
        log = read_trial(path)
        if not log.complete:
            raise BadInput(
                f"{path}: damaged or incomplete trial log ({'; '.join(log.problems)}); "
                f"expected a complete log"
            )
        if (log.summary or {}).get("n_robot_comm"):
            raise BadInput(
                f"{path}: field robot.message: the robot communicated; the interim model "
                f"learns from no-communication trials only"
            )
        seq = sequence_of_records(path, log.records, features)
        if seq is None:
            continue
        participant = str(log.metadata.get("participant") or path.parent.name)
        order = log.metadata.get("position")
        demo = log.metadata.get("demonstration") or {}
        who = (
            (int(demo["seed"]), int(demo["participant_index"]))
            if isinstance(demo.get("seed"), int) and isinstance(demo.get("participant_index"), int)
            else None
        )
        demos.append(
            Demonstration(
                path,
                participant,
                int(order) if isinstance(order, int) else 0,
                sha256_file(path),
                seq,
                who,
            )
        )
    if not demos:
        raise BadInput(f"{directory}: field human.action: no steps of a human with meals to make")
    return demos


def demonstrators(demos: list[Demonstration]) -> dict | None:
    """{"population_seed": s, "participants": [k, ...]} of simulated demonstrators of one
    population; None when a log does not say who demonstrated (a recorded person) or they come
    from several populations."""
    who = {d.demonstrator for d in demos}
    if None in who or len({s for s, _ in who}) != 1:
        return None
    return {"population_seed": next(iter(who))[0], "participants": sorted(k for _, k in who)}


def split_heldout(demos: list[Demonstration], n_heldout: int) -> tuple[list, list]:
    """Held out: the last `n_heldout` trials (by position, then path) of every participant."""
    by_person: dict[str, list[Demonstration]] = {}
    for d in demos:
        by_person.setdefault(d.participant, []).append(d)
    train, test = [], []
    for person in sorted(by_person):
        ds = sorted(by_person[person], key=lambda d: (d.order, str(d.path)))
        cut = max(len(ds) - n_heldout, 0)
        train += ds[:cut]
        test += ds[cut:]
    return train, test
