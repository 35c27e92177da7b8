"""`demos` and `learn`: no-communication demonstrations and Bayesian learning of the interim AMM.

`demos` records trials of simulated participants with the robot silent (the `greedy` placeholder
until the Silent policy lands) as ordinary trial logs, DIR/P01/trial-01.mcap ...; the subgoal
labels are the participant's true x_H (`human.subgoal`), kept on a fraction of steps only if asked
(the others are stored as null). `learn` turns such logs into the interim model of planner.human,
scores it on held-out trials against baselines, and writes it as an .npz that records what data
(log paths and sha256) and settings made it. The package ships one such model, made by
`build_default_model` from demonstrations it regenerates from a fixed seed.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from commplan_study.commands import emit
from commplan_study.errors import BadInput
from commplan_study.log import TrialLogWriter
from planner import comm
from planner import human as H
from planner.task import HUMAN_ACTIONS, STAGE_NAMES

MODEL_FORMAT = "commplan-study/interim-amm/1"
DEFAULT_MODEL_PATH = Path(__file__).parent / "data" / "default_interim_model.npz"
# The embedded default: the paper's data size (3 people, 12 training and 3 test sequences). The
# demonstrators are drawn with their own seed, so they are not the participants of a study run
# with the protocols' seeds: the model is tested against people it has not seen.
DEFAULT_DEMOS = {"participants": 3, "trials": 5, "seed": 2020, "label_fraction": 1.0}
DEFAULT_FEATURE_MAP = H.DEFAULT_FEATURE_MAP
DEFAULT_PRIOR = H.DirichletPrior(alpha=0.5, stickiness=1.0)
DEFAULT_HELDOUT = 1
DEMO_CONDITION = "greedy"  # the only no-communication policy so far; Silent replaces it
_STAGE_INDEX = {**{name: i for i, name in enumerate(STAGE_NAMES)}, "all-done": -1}
_ACTION_INDEX = {name: i for i, name in enumerate(HUMAN_ACTIONS)}
_SUBGOAL_INDEX = {name: i for i, name in enumerate(comm.SUBGOALS)}


# --- demonstrations -------------------------------------------------------------------------------


def trial_seed(seed: int, participant: int, trial: int) -> int:
    """The seed of trial j of participant k: a function of (seed, k, j) alone."""
    return int(np.random.SeedSequence([seed, participant, trial, 0xDE05]).generate_state(1)[0])


class LabelBlankingWriter(TrialLogWriter):
    """A trial log writer that keeps `human.subgoal` on a random fraction of the steps only."""

    def __init__(self, path, metadata: dict, *, label_fraction: float, rng: np.random.Generator):
        super().__init__(path, metadata)
        self.label_fraction, self.rng = label_fraction, rng

    def write_step(self, record: dict, *, flush: bool = False) -> None:
        if self.rng.random() >= self.label_fraction:
            record = {**record, "human": {**record["human"], "subgoal": None}}
        super().write_step(record, flush=flush)


def record_demonstrations(out: Path, *, participants: int, trials: int, seed: int,
                          label_fraction: float = 1.0, max_steps: int | None = None,
                          progress=None) -> list[Path]:
    """Record `trials` no-communication trials of each of `participants` simulated people."""
    from commplan_study import models
    from commplan_study.participants import DEFAULT_POPULATION, SimulatedHuman
    from commplan_study.trial import DEFAULT_MAX_STEPS, make_policy, run_trial, trial_metadata

    if not 0.0 <= label_fraction <= 1.0:
        raise BadInput(f"--label-fraction: expected a number in [0, 1], got {label_fraction}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot create the directory ({exc.strerror})") from None
    task, comm_model = models.default_task(), models.default_comm()
    paths = []
    for k in range(1, participants + 1):
        pid = f"P{k:02d}"
        (out / pid).mkdir(exist_ok=True)
        params = DEFAULT_POPULATION.participant(seed, k)
        for j in range(1, trials + 1):
            path = out / pid / f"trial-{j:02d}.mcap"
            ts = trial_seed(seed, k, j)
            human = SimulatedHuman(task, params, comm_model)
            meta = trial_metadata(condition=DEMO_CONDITION, seed=ts, task=task, comm_model=comm_model,
                                  human=human, study="demonstrations", participant=pid,
                                  repetition=j, position=j)
            meta["demonstration"] = {"seed": seed, "label_fraction": label_fraction}
            label_rng = np.random.default_rng([ts, 0x1ABE1])
            writer = LabelBlankingWriter(path, meta, label_fraction=label_fraction, rng=label_rng)
            run_trial(task, comm_model, make_policy(DEMO_CONDITION, task, comm_model), human, ts,
                      writer=writer, max_steps=max_steps or DEFAULT_MAX_STEPS)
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
    sequence: H.Sequence


def find_logs(directory: Path) -> list[Path]:
    if not directory.exists():
        raise BadInput(f"{directory}: no such directory")
    if not directory.is_dir():
        raise BadInput(f"{directory}: expected a directory of trial logs (.mcap)")
    logs = sorted(directory.rglob("*.mcap"))
    if not logs:
        raise BadInput(f"{directory}: no trial logs (*.mcap) found")
    return logs


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sequence_of_records(path: Path, records: list[dict], features: H.KitchenFeatures) -> H.Sequence | None:
    """The demonstration in a trial's steps: (feature, action, label) while she has meals to make.
    None if she had finished before the first step."""
    task = features.task
    cells, stages, actions, labels = [], [], [], []
    for k, rec in enumerate(records):
        field = "state.human_stage"
        try:
            stage = _STAGE_INDEX[rec["state"]["human_stage"]]
            if stage < 0:
                break  # all sandwiches made: the AMM ends here (planner.human)
            field = "state.human_cell"
            x, y = rec["state"]["human_cell"]
            if not (0 <= x < task.nx and 0 <= y < task.ny):
                raise ValueError
            field = "human.action"
            actions.append(_ACTION_INDEX[rec["human"]["action"]])
            field = "human.subgoal"
            g = rec["human"]["subgoal"]
            labels.append(-1 if g is None else _SUBGOAL_INDEX[g])
        except (KeyError, TypeError, ValueError):
            raise BadInput(f"{path}: step {k}: field {field}: missing or not a value of log schema v1 "
                           f"for this kitchen") from None
        cells.append(y * task.nx + x)
        stages.append(stage)
    if not actions:
        return None
    return H.Sequence(features.index(np.array(cells), np.array(stages)), np.array(actions, np.int64),
                      np.array(labels, np.int64))


def load_demonstrations(directory: Path, features: H.KitchenFeatures) -> list[Demonstration]:
    from commplan_study.log import read_trial

    demos = []
    for path in find_logs(directory):
        log = read_trial(path)
        if not log.complete:
            raise BadInput(f"{path}: damaged or incomplete trial log ({'; '.join(log.problems)}); "
                           f"expected a complete log")
        if (log.summary or {}).get("n_robot_comm"):
            raise BadInput(f"{path}: field robot.message: the robot communicated; the interim model "
                           f"learns from no-communication trials only")
        seq = sequence_of_records(path, log.records, features)
        if seq is None:
            continue
        participant = str(log.metadata.get("participant") or path.parent.name)
        order = log.metadata.get("position")
        demos.append(Demonstration(path, participant, int(order) if isinstance(order, int) else 0,
                                   _sha256(path), seq))
    if not demos:
        raise BadInput(f"{directory}: field human.action: no steps of a human with meals to make")
    return demos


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


# --- learning and evaluation -----------------------------------------------------------------------


def _data_sha256(seqs: list[H.Sequence]) -> str:
    """A hash of the learning data itself (the log bytes also hold wall-clock planner times)."""
    h = hashlib.sha256()
    for q in seqs:
        for arr in (q.features, q.actions, q.labels):
            h.update(np.ascontiguousarray(arr, dtype="<i8").tobytes())
        h.update(b"|")
    return h.hexdigest()


def fit(seqs: list[H.Sequence], features: H.KitchenFeatures, prior: H.DirichletPrior,
        method: str = "auto") -> tuple[H.AMM, dict]:
    """The interim model from sequences: conjugate posterior mean, or MAP-EM (module doc of
    planner.human). Returns (model with the finished feature specified, facts about the fit)."""
    all_labelled = all(np.all(q.labels >= 0) for q in seqs)
    if method == "auto":
        method = "labelled" if all_labelled else "em"
    t0 = time.perf_counter()
    info = {"method": method}
    if method == "labelled":
        amm = H.fit_labelled(seqs, features.n_features, prior)
    else:
        any_label = any(np.any(q.labels >= 0) for q in seqs)
        init = None if any_label else features.landmark_guided_model()
        res = H.fit_em(seqs, features.n_features, prior, init=init)
        amm = res.model
        info.update(em_iterations=res.iterations, em_converged=res.converged,
                    em_init="labelled steps" if any_label else "landmark-guided")
    info["fit_time_s"] = time.perf_counter() - t0
    return features.specify_finished(amm), info


def evaluate(amm: H.AMM, features: H.KitchenFeatures, prior: H.DirichletPrior,
             train: list[H.Sequence], test: list[H.Sequence]) -> dict:
    """Held-out figures of the model beside baselines.

    log_likelihood_per_step: mean over held-out steps of log P(a_t | f_0..t, a_0..t-1), x_H
    filtered (labels unused). next_subgoal_accuracy: at every step t whose successor is labelled,
    the filtering belief at t pushed through T_X (P(x_{t+1} | f_0..t, a_0..t), the robot's belief
    when it decides at t+1) predicts x_{t+1} by its argmax (ties split evenly). Baselines:
    uniform (every action 1/5, a uniformly random subgoal), prior (the Dirichlet prior mean, no
    data; under a symmetric prior its action predictions are uniform too) and marginal (the
    training frequencies of actions and the most frequent training subgoal, context ignored).
    """
    prior_model = features.specify_finished(
        H.posterior_mean(H.Counts.zeros(features.n_features), prior))
    ll, acc = {}, {}
    for name, m in (("model", amm), ("prior", prior_model)):
        total, n = H.action_log_likelihood(m, test)
        ll[name] = total / n
        acc[name] = H.argmax_accuracy(*H.next_subgoal_predictions(m, test))
    ll["uniform"] = math.log(1.0 / H.N_ACTIONS)
    _, truth = H.next_subgoal_predictions(amm, test)
    acc["uniform"] = 1.0 / H.N_SUBGOALS if len(truth) else None
    a_train = np.concatenate([q.actions for q in train])
    p_a = (np.bincount(a_train, minlength=H.N_ACTIONS) + prior.alpha)
    p_a = p_a / p_a.sum()
    a_test = np.concatenate([q.actions for q in test])
    ll["marginal"] = float(np.log(p_a[a_test]).mean())
    x_train = np.concatenate([q.labels for q in train])
    x_train = x_train[x_train >= 0]
    acc["marginal"] = (float(np.mean(truth == np.bincount(x_train, minlength=H.N_SUBGOALS).argmax()))
                       if len(x_train) and len(truth) else float("nan"))
    order = ("model", "uniform", "prior", "marginal")

    def number(v):  # no labelled held-out step: no accuracy (null in JSON, not NaN)
        return None if v is None or not math.isfinite(v) else float(v)

    return {"log_likelihood_per_step": {k: number(ll[k]) for k in order},
            "next_subgoal_accuracy": {k: number(acc[k]) for k in order},
            "steps": int(sum(len(q) for q in test)), "predicted_subgoals": int(len(truth))}


def learn(directory: Path, *, feature_map: str = DEFAULT_FEATURE_MAP,
          prior: H.DirichletPrior = DEFAULT_PRIOR, method: str = "auto",
          heldout: int = DEFAULT_HELDOUT) -> tuple[H.AMM, dict]:
    """Learn the interim model from the logs under `directory`; returns (model, report)."""
    from commplan_study import models

    features = H.KitchenFeatures(models.default_task(), feature_map)  # builds the MMDP once
    t0 = time.perf_counter()
    demos = load_demonstrations(directory, features)
    train, test = split_heldout(demos, heldout)
    if not train:
        raise BadInput(f"--heldout {heldout}: leaves no training trials ({len(demos)} logs in {directory})")
    if method == "labelled":
        for d in train:
            missing = np.flatnonzero(d.sequence.labels < 0)
            if missing.size:
                raise BadInput(f"{d.path}: step {int(missing[0])}: field human.subgoal: is null; the "
                               f"labelled fit needs every step labelled (use --method em or auto)")
    t_load = time.perf_counter() - t0
    seqs = [d.sequence for d in train]
    amm, info = fit(seqs, features, prior, method)
    labels = np.concatenate([q.labels for q in seqs])
    report = {
        "heldout": (evaluate(amm, features, prior, seqs, [d.sequence for d in test]) if test else None),
        "training": {"sequences": len(train), "steps": int(labels.size),
                     "labelled_fraction": float(np.mean(labels >= 0)), **info},
        "settings": {"feature_map": feature_map, "prior_alpha": prior.alpha,
                     "prior_stickiness": prior.stickiness, "method": method, "heldout": heldout,
                     "n_features": features.n_features},
        "data": {"directory": str(directory),
                 "train": [{"path": str(d.path.relative_to(directory)), "sha256": d.sha256} for d in train],
                 "test": [{"path": str(d.path.relative_to(directory)), "sha256": d.sha256} for d in test],
                 "train_data_sha256": _data_sha256(seqs)},
        "timing_s": {"load": t_load, "fit": info["fit_time_s"], "total": time.perf_counter() - t0},
    }
    return amm, report


# --- model files ------------------------------------------------------------------------------------


def save_model(path: Path, amm: H.AMM, provenance: dict) -> None:
    """Write the model atomically (a temporary file renamed into place: nothing half-written)."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise BadInput(f"--out {path}: is a directory, expected a model file path (.npz)")
    if not parent.is_dir():
        raise BadInput(f"--out {path}: directory {parent} does not exist")
    meta = {"format": MODEL_FORMAT, **provenance}
    buf = io.BytesIO()
    np.savez(buf, b_x=amm.b_x, pi_H=amm.pi_H, T_X=amm.T_X, meta=np.array(json.dumps(meta, sort_keys=True)))
    try:
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getvalue())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a model is an ordinary data file
        os.replace(tmp, path)
    except OSError as exc:
        raise BadInput(f"--out {path}: cannot write the model ({exc.strerror})") from None


def load_model(path: Path) -> tuple[H.AMM, dict]:
    """(interim AMM, its provenance) from a file that `learn` wrote."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("b_x", "pi_H", "T_X")}
    except FileNotFoundError:
        raise BadInput(f"{path}: no such model file") from None
    except (OSError, ValueError, KeyError) as exc:
        raise BadInput(f"{path}: not a model file of `learn` ({type(exc).__name__})") from None
    if meta.get("format") != MODEL_FORMAT:
        raise BadInput(f"{path}: field format is {meta.get('format')!r}, expected {MODEL_FORMAT!r}")
    try:
        return H.AMM(**arrays), meta
    except ValueError as exc:
        raise BadInput(f"{path}: {exc}") from None


def load_default_model(params: H.HumanModelParams | None = None,
                       path: Path = DEFAULT_MODEL_PATH) -> H.CompleteHumanModel:
    """The complete human model of the embedded default interim model, with `params`
    (default HumanModelParams(): the paper's p_r, p_t, p_a)."""
    from commplan_study import models

    amm, meta = load_model(path)
    features = H.KitchenFeatures(models.default_task(), meta["settings"]["feature_map"])
    return H.CompleteHumanModel(amm, features, models.default_comm(), params or H.HumanModelParams())


def build_default_model(workdir: Path, out: Path = DEFAULT_MODEL_PATH) -> dict:
    """Regenerate the embedded default: record DEFAULT_DEMOS into workdir, learn, write `out`."""
    record_demonstrations(workdir, **DEFAULT_DEMOS)
    amm, report = learn(workdir)
    # the embedded file is shipped: record the directory by name, not by this machine's path
    report["data"] = {**report["data"], "directory": Path(workdir).name}
    save_model(out, amm, _provenance(report, demos=DEFAULT_DEMOS))
    return report


def _provenance(report: dict, demos: dict | None = None) -> dict:
    from commplan_study import __version__

    prov = {k: report[k] for k in ("settings", "data", "training", "heldout")}
    prov["training"] = {k: v for k, v in prov["training"].items() if k != "fit_time_s"}
    prov["package_version"] = __version__
    if demos is not None:
        prov["demonstrations"] = demos
    return prov


# --- CLI ----------------------------------------------------------------------------------------


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {v}")
        return v
    return parse


def _number(expected: str, ok):
    """An argparse type for a finite float that satisfies `ok`; the error says what was expected."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number {expected}, got {text!r}") from None
        if not (math.isfinite(v) and ok(v)):
            raise argparse.ArgumentTypeError(f"expected a number {expected}, got {text}")
        return v
    return parse


_fraction = _number("in [0, 1]", lambda v: 0.0 <= v <= 1.0)
_positive = _number("> 0", lambda v: v > 0)
_nonneg = _number(">= 0", lambda v: v >= 0)


def add_parser(sub) -> None:
    p = sub.add_parser("demos", help="record no-communication demonstrations of simulated participants")
    p.add_argument("--participants", type=_int_at_least(1), default=DEFAULT_DEMOS["participants"],
                   help=f"simulated demonstrators (default {DEFAULT_DEMOS['participants']})")
    p.add_argument("--trials", type=_int_at_least(1), default=DEFAULT_DEMOS["trials"],
                   help=f"trials per demonstrator (default {DEFAULT_DEMOS['trials']})")
    p.add_argument("--seed", type=_int_at_least(0), default=DEFAULT_DEMOS["seed"],
                   help=f"draws the demonstrators and every trial (default {DEFAULT_DEMOS['seed']})")
    p.add_argument("--label-fraction", type=_fraction, default=1.0,
                   help="fraction of steps that keep their subgoal label; the rest are null (default 1)")
    p.add_argument("--max-steps", type=_int_at_least(1), default=None, help="step limit per trial")
    p.add_argument("--out", required=True, help="directory to write DIR/P01/trial-01.mcap ... into")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_demos)

    p = sub.add_parser("learn", help="learn the interim human model (AMM) from demonstration logs")
    p.add_argument("directory", help="directory of no-communication trial logs (searched recursively)")
    p.add_argument("--out", required=True, help="the model file to write (.npz)")
    p.add_argument("--prior", type=_positive, default=DEFAULT_PRIOR.alpha,
                   help=f"Dirichlet concentration alpha on every row, > 0 (default {DEFAULT_PRIOR.alpha})")
    p.add_argument("--stickiness", type=_nonneg, default=DEFAULT_PRIOR.stickiness,
                   help="extra prior mass on keeping the subgoal in T_X, >= 0 "
                        f"(default {DEFAULT_PRIOR.stickiness})")
    p.add_argument("--features", choices=H.FEATURE_MAPS, default=DEFAULT_FEATURE_MAP,
                   help=f"interim feature map s_F (default {DEFAULT_FEATURE_MAP})")
    p.add_argument("--method", choices=("auto", "labelled", "em"), default="auto",
                   help="labelled: conjugate posterior (every step labelled); em: MAP-EM with "
                        "labelled steps clamped; auto: labelled if every step is (default)")
    p.add_argument("--heldout", type=_int_at_least(0), default=DEFAULT_HELDOUT,
                   help=f"last N trials of each participant held out for the figures (default {DEFAULT_HELDOUT})")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_learn)


def run_demos(args) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: exists and is not a directory")
    t0 = time.perf_counter()
    paths = record_demonstrations(
        out, participants=args.participants, trials=args.trials, seed=args.seed,
        label_fraction=args.label_fraction, max_steps=args.max_steps,
        progress=lambda p: print(f"wrote {p}", file=sys.stderr))
    payload = {"out": str(out), "logs": [str(p) for p in paths], "participants": args.participants,
               "trials": args.trials, "seed": args.seed, "label_fraction": args.label_fraction,
               "condition": DEMO_CONDITION, "wall_s": time.perf_counter() - t0}
    emit(args, payload, [f"{len(paths)} demonstration logs in {out}/ "
                          f"({args.participants} participants x {args.trials} trials, "
                          f"labels on {args.label_fraction:.0%} of steps)"])
    return 0


def run_learn(args) -> int:
    directory, out = Path(args.directory), Path(args.out)
    try:
        prior = H.DirichletPrior(alpha=args.prior, stickiness=args.stickiness)
    except ValueError as exc:
        raise BadInput(f"--prior: {exc}") from None
    amm, report = learn(directory, feature_map=args.features, prior=prior, method=args.method,
                        heldout=args.heldout)
    save_model(out, amm, _provenance(report))
    payload = {**report, "model": str(out)}
    tr, st = report["training"], report["settings"]
    lines = [f"interim model ({st['feature_map']} features, {tr['method']}, prior alpha "
             f"{st['prior_alpha']:g}, stickiness {st['prior_stickiness']:g}) written to {out}",
             f"trained on {tr['sequences']} sequences, {tr['steps']} steps, "
             f"{tr['labelled_fraction']:.0%} labelled, in {report['timing_s']['fit']:.2f} s"
             + (f" ({tr['em_iterations']} EM iterations)" if "em_iterations" in tr else "")]
    ho = report["heldout"]
    if ho is None:
        lines.append("no held-out trials (--heldout 0): no figures")
    else:
        lines.append(f"held out: {len(report['data']['test'])} sequences, {ho['steps']} steps")
        lines.append(f"{'':<30}{'model':>9}{'uniform':>9}{'prior':>9}{'marginal':>9}")
        for key, label in (("log_likelihood_per_step", "action log-likelihood / step"),
                           ("next_subgoal_accuracy", "next-subgoal accuracy")):
            row = ho[key]
            lines.append(f"{label:<30}" + "".join(
                f"{'n/a' if row[k] is None else format(row[k], '.3f'):>9}"
                for k in ("model", "uniform", "prior", "marginal")))
    emit(args, payload, lines)
    return 0
