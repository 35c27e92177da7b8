"""Demonstrations of Movers without communication, and the robot's model learned from them.

CommPlan's interim model is learned from people doing the task with a robot that does not talk
(Sec. 6.2). Here they are simulated demonstrators: people of the Movers population drawn with a
seed of their own (`DEMONSTRATOR_SEED`, never a study's or a pilot's), each working one trial
with the task's default robot (`MoversTask.default_action`) in the trial environment, her
subgoal logged at every step as the paper's labels are.

- `demonstrations`: the trials' (task states, her actions, her subgoals), run in memory;
- `record_demonstrations`: the same trials written as trial logs (what `demo` and `replicate`
  record), so a model learned from the logs (`learn_model_file`) is the embedded one;
- `learned_model`: the robot's complete model of her, from the embedded demonstrations or from a
  model file (`[human_model] model`), with the compliance and response of `[human_model]`.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from commplan_study import seeds, vocabulary
from commplan_study.domains.movers.simulated import (
    DEFAULT_POPULATION,
    MoverPopulation,
    SimulatedMover,
)
from commplan_study.domains.movers.trial import MoversEnv
from commplan_study.domains.movers.trial import run_trial as run_movers_trial
from commplan_study.errors import BadInput
from commplan_study.files import write_atomic
from planner import amm as A
from planner.movers import comm
from planner.movers.human_model import (
    DEFAULT_PRIOR,
    CompleteHumanModel,
    HumanModelParams,
    MoversFeatures,
    fit_interim,
)
from planner.movers.policies import DefaultRobot
from planner.movers.task import ACTIONS, N_ACTIONS, SUBGOALS, MoversTask

# the Movers demonstrators' seed: not the study's people (2020, 4420), not the kitchen's (1616)
DEMONSTRATOR_SEED = 4404
N_DEMONSTRATIONS = 48  # the paper had twelve; 784 features x 4 subgoals need more
MAX_STEPS = 600
DEMO_CONDITION = "default"  # the robot of the demonstrations: it never talks
# a held-out figure of `learn_model_file`: the last quarter of the demonstrators, the model
# fitted on the others (the file's model is fitted on all)
HELDOUT_SHARE = 0.25


def demonstration_seed(seed: int, k: int) -> int:
    """The trial seed of demonstrator k (1, 2, ...): a function of (seed, k) alone."""
    return seeds.trial_seed(seed, k, 1, vocabulary.DEMONSTRATIONS)


def _demonstrator(task, comm_model, population, seed, k):
    return SimulatedMover(task, population.participant(seed, k), comm_model)


def demonstrations(
    task: MoversTask,
    comm_model: comm.CommModel,
    population: MoverPopulation = DEFAULT_POPULATION,
    *,
    n: int = N_DEMONSTRATIONS,
    seed: int = DEMONSTRATOR_SEED,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """n trials of (task states, her actions, her subgoals), each up to the end of the task."""
    out = []
    for k in range(1, n + 1):
        human = _demonstrator(task, comm_model, population, seed, k)
        _, records = run_movers_trial(
            task,
            comm_model,
            DefaultRobot(task),
            human,
            demonstration_seed(seed, k),
            max_steps=MAX_STEPS,
        )
        out.append(sequence_arrays(records))
    return out


def sequence_arrays(records: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(states, her actions, her subgoals) of a trial's step records."""
    return (
        np.array([r["state"]["index"] for r in records], dtype=np.int64),
        np.array([ACTIONS.index(r["human"]["action"]) for r in records], dtype=np.int64),
        np.array([SUBGOALS.index(r["human"]["subgoal"]) for r in records], dtype=np.int64),
    )


def record_demonstrations(
    out: Path,
    *,
    people: int = N_DEMONSTRATIONS,
    seed: int = DEMONSTRATOR_SEED,
    progress=None,
) -> list[Path]:
    """Log the `demonstrations` trials into out/Pkk/trial-01.mcap; returns the logs."""
    from commplan_study.log import TrialLogWriter
    from commplan_study.trial.loop import run_trial, trial_metadata

    if not (isinstance(people, int) and people >= 2):
        raise BadInput(f"expected an integer >= 2, got {people!r}", field="demonstrations.people")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(
            f"cannot create the directory ({exc.strerror})", field="out", value=out
        ) from None
    task, comm_model = MoversTask.build(), comm.CommModel()
    paths = []
    for k in range(1, people + 1):
        pid = f"P{k:02d}"
        (out / pid).mkdir(exist_ok=True)
        human = _demonstrator(task, comm_model, DEFAULT_POPULATION, seed, k)
        ts = demonstration_seed(seed, k)
        meta = trial_metadata(
            condition=DEMO_CONDITION,
            seed=ts,
            task=task,
            comm_model=comm_model,
            human=human,
            study="movers-demonstrations",
            participant=pid,
        )
        meta["demonstration"] = {"seed": seed, "participant_index": k}
        path = out / pid / "trial-01.mcap"
        run_trial(
            task,
            comm_model,
            DefaultRobot(task),
            human,
            ts,
            writer=TrialLogWriter(path, meta),
            max_steps=MAX_STEPS,
            make_env=_env,
        )
        paths.append(path)
        if progress is not None:
            progress(path)
    return paths


def _env(task, comm_model, human, *, max_steps, hold_retreat_steps=None):
    return MoversEnv(task, comm_model, human, max_steps=max_steps)


def logged_sequences(directory: Path) -> tuple[list[tuple], list[dict]]:
    """The (states, actions, subgoals) of every Movers demonstration log in `directory` (its
    Pkk/*.mcap, in order) and their metadata; BadInput for a log of another task."""
    from commplan_study.log import read_trial

    paths = sorted(Path(directory).glob("P*/*.mcap"))
    if not paths:
        raise BadInput(f"{directory}: no demonstration logs (P*/*.mcap)", field="demonstrations")
    seqs, metas = [], []
    for p in paths:
        log = read_trial(p)
        if (log.metadata.get("task") or {}).get("domain") != "movers":
            raise BadInput(f"{p}: field task.domain: expected a Movers trial log")
        if not log.completed:
            raise BadInput(f"{p}: an incomplete demonstration (the task was not finished)")
        seqs.append(sequence_arrays(log.records))
        metas.append(log.metadata)
    return seqs, metas


def fit(task: MoversTask, seqs: list[tuple]) -> A.AMM:
    features = MoversFeatures(task)
    return fit_interim([features.sequence(*d) for d in seqs], features)


def heldout_figures(task: MoversTask, seqs: list[tuple]) -> dict:
    """The model fitted on the first demonstrators, scored on the last HELDOUT_SHARE: action
    log-likelihood a step (and a uniform guess's) and next-subgoal accuracy."""
    features = MoversFeatures(task)
    n_out = max(1, int(round(len(seqs) * HELDOUT_SHARE)))
    amm = fit(task, seqs[:-n_out])
    held = [features.sequence(*d) for d in seqs[-n_out:]]
    ll, n = A.action_log_likelihood(amm, held)
    pred, truth = A.next_subgoal_predictions(amm, held)
    return {
        "sequences": n_out,
        "log_likelihood_per_step": {"model": ll / n, "uniform": float(np.log(1.0 / N_ACTIONS))},
        "next_subgoal_accuracy": {"model": A.argmax_accuracy(pred, truth) if len(truth) else None},
    }


def learn_model_file(directory: Path, path: Path, demos: dict) -> dict:
    """The interim AMM learned from the demonstration logs in `directory` into the model file
    `path` (what `[human_model] model` names); returns its held-out figures and training."""
    task = MoversTask.build()
    seqs, metas = logged_sequences(directory)
    amm = fit(task, seqs)
    report = {
        "heldout": heldout_figures(task, seqs),
        "training": {"sequences": len(seqs), "steps": int(sum(len(s[0]) for s in seqs))},
    }
    provenance = {
        "domain": "movers",
        "data": {"directory": Path(directory).name, "logs": len(seqs), **demos},
        "demonstrators": {
            "population_seed": int(metas[0]["demonstration"]["seed"]),
            "participants": [int(m["demonstration"]["participant_index"]) for m in metas],
        },
        "settings": {
            "prior_alpha": DEFAULT_PRIOR.alpha,
            "prior_stickiness": DEFAULT_PRIOR.stickiness,
        },
        **report,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        write_atomic(path, A.model_file_bytes(amm, provenance))
    except OSError as exc:
        raise BadInput(
            f"cannot write the model ({exc.strerror})", field="out", value=path
        ) from None
    return report


def read_model_file(task: MoversTask, path: Path) -> A.AMM:
    """The interim AMM of a Movers model file; BadInput naming the file if it is not one."""
    try:
        amm, meta = A.read_model(Path(path))
    except A.ModelFileError as exc:
        raise BadInput(str(exc), field="human_model.model") from None
    if meta.get("domain") != "movers":
        raise BadInput(
            f"{path}: field domain is {meta.get('domain')!r}: not a Movers model (expected "
            "'movers')",
            field="human_model.model",
        )
    if amm.pi_H.shape != (MoversFeatures(task).n_features, len(SUBGOALS), N_ACTIONS):
        raise BadInput(f"{path}: its AMM's shape is not this map's", field="human_model.model")
    return amm


@functools.lru_cache(maxsize=4)
def interim_model(
    task: MoversTask,
    comm_model: comm.CommModel,
    n: int = N_DEMONSTRATIONS,
    seed: int = DEMONSTRATOR_SEED,
) -> A.AMM:
    """The interim AMM learned from `demonstrations` (cached per process)."""
    return fit(task, demonstrations(task, comm_model, n=n, seed=seed))


@functools.lru_cache(maxsize=8)
def learned_model(
    task: MoversTask,
    comm_model: comm.CommModel,
    params: HumanModelParams | None = None,
    *,
    n: int = N_DEMONSTRATIONS,
    seed: int = DEMONSTRATOR_SEED,
    path: str | None = None,
    sha256: str | None = None,
) -> CompleteHumanModel:
    """The robot's complete model of her: the interim AMM (of the embedded demonstrations, or of
    the model file at `path`, whose `sha256` keys the cache so a file rewritten in place is read
    again), compliance and response (cached: one object per settings and file, so that the
    POMDP's bound tables are computed once)."""
    interim = interim_model(task, comm_model, n, seed) if path is None else _file_model(task, path)
    return CompleteHumanModel(
        interim, MoversFeatures(task), comm_model, params or HumanModelParams()
    )


def _file_model(task: MoversTask, path: str) -> A.AMM:
    return read_model_file(task, Path(path))
