"""The interim model's file, read, and the robot's default complete human model built from it.

A model file is an .npz of the interim AMM (`b_x`, `pi_H`, `T_X`) and `meta`, a JSON record of
what data and settings made it (its `format` is MODEL_FORMAT). The package ships one,
`data/default_interim_model.npz` beside this module: the robot's default human model, with the
compliance and response of `HumanModelParams` (`load_human_model`). It lives here, not in the
study package that learns and writes such files (`commplan_study.domains.kitchen.learning`), so
that the planner alone can build the CommPlan robot.
"""

from __future__ import annotations

from pathlib import Path

# the file's format is any domain's (planner.amm); re-exported for the kitchen's readers
from planner.amm import MODEL_FORMAT, AMM, DirichletPrior, ModelFileError, read_model  # noqa: F401
from planner.kitchen import comm
from planner.kitchen.human_model import CompleteHumanModel, HumanModelParams, KitchenFeatures
from planner.kitchen.task import KitchenTask

DEFAULT_MODEL_PATH = Path(__file__).parent / "data" / "default_interim_model.npz"


def learning_prior(meta: dict) -> DirichletPrior:
    """The Dirichlet prior the file's model was learned with (its `settings`)."""
    s = meta["settings"]
    return DirichletPrior(alpha=float(s["prior_alpha"]), stickiness=float(s["prior_stickiness"]))


def load_human_model(
    task: KitchenTask,
    comm_model: comm.CommModel,
    params: HumanModelParams | None = None,
    path: Path | None = None,
) -> CompleteHumanModel:
    """The complete human model of the interim model at `path` (None: the embedded default) over
    `task`'s states, with compliance and response `params` (None: HumanModelParams(), the paper's
    p_r, p_t, p_a); the rows of the interim model that no demonstration reached are read with
    `params.untrained_prior` (KitchenFeatures.with_untrained_prior)."""
    params = params or HumanModelParams()
    amm, features = read_interim(task, params, path)
    return CompleteHumanModel(amm, features, comm_model, params)


def read_interim(
    task: KitchenTask, params: HumanModelParams, path: Path | None = None
) -> tuple[AMM, KitchenFeatures]:
    """(the interim AMM of the model file at `path` (None: the embedded default), its rows
    without data read with `params.untrained_prior`; its feature map over `task`'s states)."""
    amm, meta = read_model(DEFAULT_MODEL_PATH if path is None else Path(path))
    features = KitchenFeatures(task, meta["settings"]["feature_map"])
    return features.with_untrained_prior(
        amm, learning_prior(meta), params.untrained_prior
    ), features
