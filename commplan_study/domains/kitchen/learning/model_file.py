"""Model files: the interim AMM as an .npz that records what data and settings made it.

Writing one is here (`save_model`, from `learn`); reading one and building the robot's complete
human model from it is the planner's (`planner.kitchen.model_file`), so that the planner alone can
build the CommPlan robot. The package ships one, `planner/kitchen/data/default_interim_model.npz`,
made by `domains.kitchen.learning.fitting.build_default_model` from demonstrations it regenerates from a fixed
seed; with hand-set compliance and response it is the robot's default human model
(`default_human_model`). Here a file that is not a model file is a BadInput.
"""

from __future__ import annotations

import functools
from pathlib import Path


from commplan_study.domains.kitchen import models
from commplan_study.errors import BadInput
from commplan_study.files import sha256_file, write_atomic
from planner import amm as A
from planner.kitchen.human_model import CompleteHumanModel, HumanModelParams
from planner.kitchen.model_file import (
    DEFAULT_MODEL_PATH,
    ModelFileError,
    load_human_model,
    read_model,
)


def save_model(path: Path, amm: A.AMM, provenance: dict) -> None:
    """Write the model atomically (a temporary file renamed into place: nothing half-written)."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise BadInput("is a directory, expected a model file path (.npz)", field="out", value=path)
    if not parent.is_dir():
        raise BadInput(f"directory {parent} does not exist", field="out", value=path)
    try:
        write_atomic(path, A.model_file_bytes(amm, provenance))
    except OSError as exc:
        raise BadInput(
            f"cannot write the model ({exc.strerror})", field="out", value=path
        ) from None


def load_model(path: Path) -> tuple[A.AMM, dict]:
    """(interim AMM, its provenance) from a file that `learn` wrote (planner.kitchen.model_file)."""
    try:
        return read_model(path)
    except ModelFileError as exc:
        raise BadInput(str(exc)) from None


def load_default_model(
    task, comm_model, params: HumanModelParams | None = None, path: Path = DEFAULT_MODEL_PATH
) -> CompleteHumanModel:
    """The complete human model of the interim model at `path` (default: the embedded one), with
    `params` (default HumanModelParams(): the paper's p_r, p_t, p_a)."""
    try:
        return load_human_model(task, comm_model, params, path)
    except ModelFileError as exc:
        raise BadInput(str(exc)) from None


@functools.lru_cache(maxsize=8)
def default_human_model(
    params: HumanModelParams | None = None, path: str | None = None, task_params=None
) -> CompleteHumanModel:
    """The robot's complete human model: the interim model at `path` (None: the embedded one) with
    compliance and response parameters `params` (None: HumanModelParams()), over the states of
    the task with `task_params` (None: the default task; the model's features are the task
    state's)."""
    task = models.default_task(task_params)
    return load_default_model(
        task,
        models.default_comm(timestep_s=task.params.timestep_s),
        params,
        DEFAULT_MODEL_PATH if path is None else Path(path),
    )


def model_sha256(path: Path | None = None) -> str:
    """The sha256 of the model file at `path` (None: the embedded one)."""
    return sha256_file(DEFAULT_MODEL_PATH if path is None else Path(path))


def model_demonstrators(path: Path | None = None) -> dict | None:
    """Who the model at `path` (None: the embedded one) learned from: {"population_seed": s,
    "participants": [k, ...]}, or None if its file does not say."""
    _, meta = load_model(DEFAULT_MODEL_PATH if path is None else Path(path))
    return meta.get("demonstrators")


def check_not_demonstrators(path: Path | None, study_seed: int, participants, what: str) -> None:
    """BadInput if participants k (of population `study_seed`) include the model's demonstrators:
    the robot would be tested on the people it learned from."""
    demo = model_demonstrators(path)
    if not demo or int(demo["population_seed"]) != int(study_seed):
        return
    shared = sorted(set(int(k) for k in participants) & set(int(k) for k in demo["participants"]))
    if shared:
        name = "the embedded model" if path is None else str(path)
        raise BadInput(
            f"{what}: field study.seed: participants {', '.join(f'P{k:02d}' for k in shared)} "
            f"of population seed {study_seed} are the demonstrators {name} learned from; "
            f"expected a study seed other than {study_seed}"
        )
