"""Who she is, from the training trial: the probe, its estimate and her robot's model (issue 31).

The paper's robot plans with one response model for everyone and names "approaches that can
estimate these parameters prior to task execution" as what would personalise it (Sec. 9). Here
the training trial becomes a probe the protocol scripts (`[robot.probe]`): the training
condition's robot (`ProbePolicy` wraps it) also says, at set moments,

- a command "make the next sandwich at L_k" (k drawn from the policy's stream) as she arrives at
  the pantry of the meals in `commands`;
- an inform "I am going to L3 / L4" at the pantry of the meals in `informs`, the first step the
  robot heads for that cup (it informs only where it is going: an honest message);
- an ask "where are you going?" in the meals of `asks`, once she has left the pantry with her
  ingredients (`ask_cells` away: a random step off the landmark is not a departure).

`estimate(records)` reads the probe's log (the step records of `log.read_trial`) and nothing
else: the task state (her cell, stage, sandwiches done), the comm state, the robot's messages and
her utterances, i.e. what the robot senses. It never reads a step's `human.subgoal` (the
simulator's true x_H) nor the log's `human` metadata (the simulated person's parameters): those
are ground truth (`observations` is the one reader, and the tests alter both to show it).

The posterior, under the robot's own model of her (planner.kitchen.human_model, `comply` and
the response model of Sec. 6.3), with the priors the protocol states (`Priors`):

- p_r and p_t are conjugate: an ask answered within `answer_window_s` is a success of p_r, an
  answer equal to her next observed subgoal (the landmark of the next activity she finishes) a
  success of p_t: Beta(a + successes, b + failures), exact;
- p_c1, p_c2 and her side preference q = P(L1 over L2 at the pantry) are not: a command to L1
  that she follows may be compliance or her own choice, P = p_c1 + (1 - p_c1) q. Their joint
  posterior is computed exactly on a grid (`GRID` points a side) and summarised per parameter
  by its mean, its 90 % equal-tailed interval and the Beta of the same mean and variance.

Her robot's model (`personal_human_model`) is the interim model with the posterior means of
p_c1, p_c2, p_r, p_t (a plug-in: the robot plans with the means, not over the posterior) and its
pantry rows (L5 -> L1 / L2) re-weighted to her preference (`reweight_pantry`); p_a, the pace lost
to speech and the untrained prior stay the protocol's (the probe says nothing of them).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from planner.amm import AMM
from planner.kitchen import comm
from planner.kitchen.human_model import CompleteHumanModel, HumanModelParams, KitchenFeatures
from planner.kitchen.model_file import DEFAULT_MODEL_PATH, learning_prior, read_model
from planner.kitchen.policies import Decision, Observation
from planner.kitchen.task import GO_CUP, HAVE_INGREDIENTS, L1, L2, L5, STAGE_NAMES, KitchenTask
from planner.kitchen.typed_model import (
    PersonType,
    TypedHumanModel,
    bin_edges,
    load_online_model,
    type_grid,
)

# the parameters the probe estimates; "pref_l1" is the simulated population's name for q
ESTIMATED = ("p_c1", "p_c2", "p_r", "p_t", "pref_l1")
# points a side of the (pref_l1, p_c1, p_c2) grid: 1e6 cells, a 0.01 step (a posterior of a
# handful of choices is far wider than that)
GRID = 100
LEVEL = 0.90  # the intervals reported (the recovery asks for their coverage)
# the grid of a personal model's parameters (`rounded`): every model needs its own DESPOT bound
# tables (planner.kitchen.bounds: about 11 s on the reference machine, two minutes on the shared
# 2-core one), and people with the same rounded model share them. 0.05: our choice, a tenth of
# the width of the probe's typical 90 % interval of p_c1
MODEL_STEP = 0.05


@dataclass(frozen=True)
class BetaPrior:
    a: float
    b: float

    def __post_init__(self):
        if not (self.a > 0 and self.b > 0):
            raise ValueError(f"a Beta prior needs a > 0 and b > 0, got a={self.a} b={self.b}")

    @property
    def mean(self) -> float:
        return self.a / (self.a + self.b)


@dataclass(frozen=True)
class Priors:
    """The stated priors of the probe's estimate. Our assumptions, no source: compliance and
    preference uniform (nothing is known of her before she starts); p_r and p_t centred on the
    paper's 0.9 with the weight of 5 asks, the robot's model's belief held loosely."""

    p_c1: BetaPrior = BetaPrior(1.0, 1.0)
    p_c2: BetaPrior = BetaPrior(1.0, 1.0)
    p_r: BetaPrior = BetaPrior(4.5, 0.5)
    p_t: BetaPrior = BetaPrior(4.5, 0.5)
    pref_l1: BetaPrior = BetaPrior(1.0, 1.0)

    def record(self) -> dict:
        return {k: [getattr(self, k).a, getattr(self, k).b] for k in ESTIMATED}

    @classmethod
    def from_record(cls, rec: dict) -> "Priors":
        return cls(**{k: BetaPrior(*map(float, v)) for k, v in rec.items()})


@dataclass(frozen=True)
class ProbeScript:
    """What the probe robot says and when (module doc); meals are 1..4."""

    commands: tuple[int, ...] = (2, 4)
    informs: tuple[int, ...] = (3,)
    asks: tuple[int, ...] = (1, 3)
    # cells (Manhattan) from the pantry at which she is asked: 2, since her random steps
    # (motion noise) rarely take her two cells off a landmark she is still working at
    ask_cells: int = 2
    # seconds after an ask within which an utterance is her answer. Assumption: turn-taking gaps
    # are ~0.2 s (Stivers et al. 2009), longer while busy; 2 s, so a volunteered utterance (the
    # paper's p_a = 0.01 a step) rarely falls inside the window
    answer_window_s: float = 2.0

    def record(self) -> dict:
        return dataclasses.asdict(self)


# --- the probe robot -------------------------------------------------------------------------------


class ProbePolicy:
    """The training condition's robot (`inner`) with the probe's scripted messages (module doc).
    Its actions are the inner robot's; the inner robot's belief is updated with what was said
    (`Observation.message`), so it plans knowing the probe's messages."""

    def __init__(self, inner, task: KitchenTask, script: ProbeScript):
        self.inner, self.task, self.script = inner, task, script
        self.name = inner.name
        self.pantry = task.landmark_cell["L5"]
        self.px, self.py = self.pantry % task.nx, self.pantry // task.nx

    @property
    def search_budget_s(self):
        return getattr(self.inner, "search_budget_s", None)

    def reset(self, observation: Observation, rng: np.random.Generator) -> None:
        self.inner.reset(observation, rng)
        # the script's own stream, spawned (not drawn) from the policy's: the inner robot's
        # draws are the same as without the probe
        (self._rng,) = rng.spawn(1)
        self._said: set = set()

    def _scripted(self, observation: Observation, robot_action: int) -> int:
        task, s = self.task, observation.state
        stage = int(task.stage(s))
        if stage != HAVE_INGREDIENTS:
            return comm.NO_MESSAGE
        meal = int(task.sandwiches_done(s)) + 1
        cell = int(task.human_cell[s])
        at_pantry = cell == self.pantry
        far = abs(cell % task.nx - self.px) + abs(cell // task.nx - self.py)
        sc = self.script
        if at_pantry and meal in sc.commands and ("command", meal) not in self._said:
            self._said.add(("command", meal))
            return comm.COMMANDS[int(self._rng.integers(2))]
        if at_pantry and meal in sc.informs and ("inform", meal) not in self._said:
            cup = robot_action - GO_CUP  # 2, 3: the cups at L3, L4
            if robot_action in (GO_CUP + 2, GO_CUP + 3):
                self._said.add(("inform", meal))
                return comm.INFORM_L3 if cup == 2 else comm.INFORM_L4
        if far >= sc.ask_cells and meal in sc.asks and ("ask", meal) not in self._said:
            self._said.add(("ask", meal))
            return comm.ASK
        return comm.NO_MESSAGE

    def act(self, observation: Observation) -> Decision:
        d = self.inner.act(observation)
        msg = self._scripted(observation, d.robot_action)
        if msg == comm.NO_MESSAGE:
            return d
        return Decision(d.robot_action, msg, belief=d.belief, stats=d.stats)

    def skip(self, observation: Observation) -> None:
        self.inner.skip(observation)

    def update(self, observation: Observation) -> None:
        self.inner.update(observation)


# --- what the log says -----------------------------------------------------------------------------

_STAGE = {name: i for i, name in enumerate(STAGE_NAMES)}
_ACTIVITY_LANDMARK = {  # the stage a step began in -> the landmark whose activity ended it
    ("need-ingredients", "have-ingredients"): "L5",
    ("have-ingredients", "cooked-at-L1"): "L1",
    ("have-ingredients", "cooked-at-L2"): "L2",
    ("cooked-at-L1", "need-ingredients"): "L3",
    ("cooked-at-L2", "need-ingredients"): "L4",
}


def observations(records: list[dict]) -> list[dict]:
    """The fields of a log's step records the robot senses, and only those: her cell and stage,
    sandwiches done, the comm state, the robot's message and her utterance. The simulator's
    `human.subgoal` and the log's metadata are never read."""
    return [
        {
            "step": int(r["step"]),
            "cell": tuple(r["state"]["human_cell"]),
            "stage": r["state"]["human_stage"],
            "done": int(r["state"]["sandwiches_done"]),
            "pending": r["comm_state"].get("pending_command"),
            "intent": r["comm_state"].get("committed_intent"),
            "message": r["robot"]["message"],
            "utterance": r["human"]["utterance"],
        }
        for r in records
    ]


def _finished(obs: list[dict]) -> list[tuple[int, str]]:
    """(step, landmark) of every activity she finished: the step whose next record's stage moved
    on (the last step's successor is not in the log: its activity, if any, is not counted)."""
    out = []
    for a, b in zip(obs, obs[1:]):
        lm = _ACTIVITY_LANDMARK.get((a["stage"], b["stage"]))
        if lm is not None:
            out.append((a["step"], lm))
    return out


def choices(obs: list[dict], pantry_xy: tuple[int, int]) -> list[dict]:
    """Her station choices: for each meal that reached a station, the station she cooked at and
    the context of her choice, read at the last step she stood at the pantry before she cooked
    (she chooses at the end of her stay there): the pending command and the robot's committed
    intent (L3 / L4: the station whose wrapping station the robot announced is the one to avoid),
    from the comm state before that step and the message said at it."""
    out = []
    before = {"pending": None, "intent": None}
    last_at_pantry = None
    for a, b in zip(obs, obs[1:]):
        if a["stage"] == "have-ingredients" and a["cell"] == tuple(pantry_xy):
            msg = a["message"]
            pending, intent = before["pending"], before["intent"]
            if msg in ("command-sandwich-L1", "command-sandwich-L2"):
                pending = msg[-2:]
            elif msg in ("inform-L3", "inform-L4", "inform-L6"):
                intent = msg[-2:]
            last_at_pantry = {"meal": a["done"] + 1, "pending": pending, "intent": intent}
        lm = _ACTIVITY_LANDMARK.get((a["stage"], b["stage"]))
        if lm in ("L1", "L2") and last_at_pantry is not None:
            avoid = {"L3": "L1", "L4": "L2"}.get(last_at_pantry["intent"])
            out.append(
                {
                    "meal": last_at_pantry["meal"],
                    "station": lm,
                    "command": last_at_pantry["pending"],
                    "avoid": avoid,
                }
            )
            last_at_pantry = None
        before = {"pending": a["pending"], "intent": a["intent"]}
    return out


def answers(obs: list[dict], window_steps: int) -> list[dict]:
    """Each ask: her answer (the first utterance within `window_steps` of it, or None) and her
    next observed subgoal (the landmark of the next activity she finished after it, or None if
    the log ends first)."""
    done = _finished(obs)
    out = []
    for i, o in enumerate(obs):
        if o["message"] != "ask-where":
            continue
        window = obs[i : i + window_steps + 1]
        answer = next((w["utterance"] for w in window if w["utterance"] is not None), None)
        later = next((lm for step, lm in done if step >= o["step"]), None)
        out.append({"step": o["step"], "answer": answer, "subgoal": later})
    return out


# --- the posterior ---------------------------------------------------------------------------------


def beta_summary(a: float, b: float, level: float = LEVEL) -> dict:
    """Mean, equal-tailed interval and the Beta itself."""
    lo, hi = stats.beta.ppf([(1 - level) / 2, (1 + level) / 2], a, b)
    return {"mean": a / (a + b), "low": float(lo), "high": float(hi), "beta": [a, b]}


def _grid_summary(p: np.ndarray, w: np.ndarray, level: float = LEVEL) -> dict:
    """A marginal on the grid's cell midpoints `p` with weights `w`: mean, equal-tailed interval
    (the cell-wise CDF interpolated linearly inside each cell) and the Beta of the same mean and
    variance."""
    w = w / w.sum()
    mean = float((p * w).sum())
    var = float(((p - mean) ** 2 * w).sum())
    edges = np.linspace(0.0, 1.0, len(p) + 1)
    cdf = np.concatenate([[0.0], np.cumsum(w)])
    lo, hi = np.interp([(1 - level) / 2, (1 + level) / 2], cdf, edges)
    # the Beta of the same moments (a summary: the posterior itself is the grid's)
    nu = mean * (1 - mean) / var - 1 if var > 0 else float("inf")
    return {
        "mean": mean,
        "low": float(lo),
        "high": float(hi),
        "beta": [mean * nu, (1 - mean) * nu],
    }


def _choice_weights(chosen: list[dict], priors: Priors, grid: int = GRID):
    """The exact joint posterior of (pref_l1, p_c1, p_c2) on a grid, from her station choices
    (`choices`), under the robot's model of compliance (human_model.comply): her own choice is L1
    with q; an announced station is dropped with p_c2; a pending command is then followed with
    p_c1, else her (informed) own choice stands. (the cells' midpoints, the unnormalised
    weights indexed [pref_l1, p_c1, p_c2])."""
    p = (np.arange(grid) + 0.5) / grid
    q, c1, c2 = np.meshgrid(p, p, p, indexing="ij")
    logpost = (
        stats.beta.logpdf(q, priors.pref_l1.a, priors.pref_l1.b)
        + stats.beta.logpdf(c1, priors.p_c1.a, priors.p_c1.b)
        + stats.beta.logpdf(c2, priors.p_c2.a, priors.p_c2.b)
    )
    for ch in chosen:
        own1 = q
        if ch["avoid"] == "L1":
            own1 = q * (1 - c2)
        elif ch["avoid"] == "L2":
            own1 = q + (1 - q) * c2
        p1 = own1
        if ch["command"] == "L1":
            p1 = c1 + (1 - c1) * own1
        elif ch["command"] == "L2":
            p1 = (1 - c1) * own1
        like = p1 if ch["station"] == "L1" else 1 - p1
        logpost = logpost + np.log(np.maximum(like, 1e-300))
    return p, np.exp(logpost - logpost.max())


def choice_posterior(chosen: list[dict], priors: Priors, grid: int = GRID) -> dict:
    """Each parameter's marginal summary of the joint posterior of her choices
    (`_choice_weights`)."""
    p, w = _choice_weights(chosen, priors, grid)
    return {
        "pref_l1": _grid_summary(p, w.sum(axis=(1, 2))),
        "p_c1": _grid_summary(p, w.sum(axis=(0, 2))),
        "p_c2": _grid_summary(p, w.sum(axis=(0, 1))),
    }


def type_posterior(chosen: list[dict], priors: Priors, types, grid: int = GRID) -> np.ndarray:
    """P(theta | her choices) over the online model's person types (planner.kitchen.typed_model:
    each type the midpoint of a bin of p_c1 and of pref_l1, `bin_edges`): the joint posterior of
    (pref_l1, p_c1) (`_choice_weights`, p_c2 integrated out) summed over each type's bins. It is
    the prior of a "probe+online" robot: what the probe learnt, carried into the task."""
    _, w = _choice_weights(chosen, priors, grid)
    joint = w.sum(axis=2)  # [pref_l1, p_c1]
    c1_vals, q_vals = sorted({t.p_c1 for t in types}), sorted({t.pref_l1 for t in types})
    # the share of each grid cell in each bin (a cell a bin edge cuts is split by length: the
    # density is taken as constant within a cell, as the grid's midpoint rule does)
    cells = np.linspace(0.0, 1.0, grid + 1)

    def overlap(edges):
        lo = np.maximum(cells[:-1, None], edges[None, :-1])
        hi = np.minimum(cells[1:, None], edges[None, 1:])
        return np.clip(hi - lo, 0.0, None) * grid  # (cells, bins)

    by_bin = overlap(bin_edges(q_vals)).T @ joint @ overlap(bin_edges(c1_vals))  # [q bin, c1 bin]
    mass = np.array([by_bin[q_vals.index(t.pref_l1), c1_vals.index(t.p_c1)] for t in types])
    return mass / mass.sum()


@dataclass(frozen=True)
class Estimate:
    """The probe's posterior of one person (module doc) and what it was read from."""

    posterior: dict  # parameter -> {"mean", "low", "high", "beta"}
    counts: dict  # what the log held: choices by kind, asks, answers, true answers
    priors: Priors
    script: ProbeScript
    chosen: tuple = ()  # her station choices (`choices`), which the type posterior reads

    def means(self) -> dict:
        return {k: self.posterior[k]["mean"] for k in ESTIMATED}

    def record(self) -> dict:
        return {
            "method": "probe",
            "level": LEVEL,
            "posterior": self.posterior,
            "counts": self.counts,
            "priors": self.priors.record(),
            "script": self.script.record(),
        }


def protocol_probe(protocol) -> ProbeScript:
    """The training trial's probe script of a protocol (`[robot.probe]`)."""
    pr = protocol.settings.robot.probe
    return ProbeScript(
        commands=tuple(pr.commands),
        informs=tuple(pr.informs),
        asks=tuple(pr.asks),
        ask_cells=pr.ask_cells,
        answer_window_s=pr.answer_window_s,
    )


def protocol_priors(protocol) -> Priors:
    """The probe estimate's priors of a protocol (`[robot.probe.prior]`)."""
    pr = protocol.settings.robot.probe.prior
    return Priors.from_record(
        {k: [getattr(pr, k).a, getattr(pr, k).b] for k in type(pr).model_fields}
    )


def estimate(
    records: list[dict],
    task: KitchenTask,
    priors: Priors = Priors(),
    script: ProbeScript = ProbeScript(),
) -> Estimate:
    """The probe's posterior from a trial log's step records (`log.read_trial(path).records`)."""
    obs = observations(records)
    pantry = task.landmarks["L5"]
    chosen = choices(obs, (int(pantry[0]), int(pantry[1])))
    window = max(1, math.ceil(script.answer_window_s / task.params.timestep_s - 1e-9))
    asked = answers(obs, window)
    answered = [a for a in asked if a["answer"] is not None]
    judged = [a for a in answered if a["subgoal"] is not None]
    true = sum(a["answer"] == a["subgoal"] for a in judged)
    posterior = choice_posterior(chosen, priors)
    posterior["p_r"] = beta_summary(
        priors.p_r.a + len(answered), priors.p_r.b + len(asked) - len(answered)
    )
    posterior["p_t"] = beta_summary(priors.p_t.a + true, priors.p_t.b + len(judged) - true)
    counts = {
        "choices": len(chosen),
        "commanded": sum(c["command"] is not None for c in chosen),
        "followed": sum(c["command"] == c["station"] for c in chosen),
        "informed": sum(c["avoid"] is not None for c in chosen),
        "avoided": sum(c["avoid"] is not None and c["avoid"] != c["station"] for c in chosen),
        "free": sum(c["command"] is None and c["avoid"] is None for c in chosen),
        "free_l1": sum(
            c["command"] is None and c["avoid"] is None and c["station"] == "L1" for c in chosen
        ),
        "asks": len(asked),
        "answered": len(answered),
        "true_answers": int(true),
        "judged_answers": len(judged),
    }
    return Estimate({k: posterior[k] for k in ESTIMATED}, counts, priors, script, tuple(chosen))


# --- her robot's model -------------------------------------------------------------------------------


def _odds_factor(w: np.ndarray, odds: np.ndarray, share: float) -> float:
    """The factor k by which multiplying every action's odds of L1 (`odds`) makes the
    `w`-weighted share of L1 equal to `share`: the share rises with k, so bisection on log k."""

    def gap(log_k: float) -> float:
        k = math.exp(log_k)
        return float((w * (k * odds / (k * odds + 1))).sum() / w.sum()) - share

    lo, hi = -50.0, 50.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(mid) < 0 else (lo, mid)
    return math.exp(0.5 * (lo + hi))


def reweight_pantry(amm: AMM, features: KitchenFeatures, pref_l1: float) -> AMM:
    """The interim model with its pantry rows re-weighted to her side preference: at every
    feature that puts her at the pantry, the move from x = L5 to a station, P(x' in {L1, L2} |
    L5, f, a), keeps its mass and each action's odds of L1 over L2 are multiplied by one factor,
    so that the pi_H-weighted share of L1 is `pref_l1`; what the demonstrations say of how the
    action goes with the station is kept. A row that puts all its mass on one station (odds 0 or
    infinite) takes her share outright."""
    pref = float(np.clip(pref_l1, 1e-6, 1 - 1e-6))
    T = amm.T_X.copy()
    rows = np.flatnonzero(features.at_pantry())
    for f in rows:
        t1, t2 = T[f, L5, :, L1], T[f, L5, :, L2]  # (A,)
        mass = t1 + t2
        w = amm.pi_H[f, L5] * mass  # each action's weight in the station move
        if w.sum() <= 0:
            continue
        if np.all((t1 > 0) & (t2 > 0)):
            k = _odds_factor(w, t1 / t2, pref)
            s1 = k * (t1 / t2) / (k * (t1 / t2) + 1)
        else:
            s1 = np.full_like(mass, pref)
        T[f, L5, :, L1], T[f, L5, :, L2] = mass * s1, mass * (1 - s1)
    return AMM(amm.b_x.copy(), amm.pi_H.copy(), T)


def rounded(values: dict, step: float = MODEL_STEP) -> dict:
    """`values` on the grid of `step`, kept inside [step/2, 1 - step/2] (no certainty)."""
    return {
        k: round(float(np.clip(round(v / step) * step, step / 2, 1 - step / 2)), 10)
        for k, v in values.items()
    }


def probe_record(est: Estimate, base: HumanModelParams, **extra) -> dict:
    """Her robot's model from her probe: the posterior means, rounded (`rounded`)."""
    return personal_record("probe", rounded(est.means()), base, estimate=est.record(), **extra)


def oracle_record(person, base: HumanModelParams) -> dict:
    """The model of Oracle-params: a simulated person's own p_c1, p_c2, p_r, p_t, p_a and
    preference (`person`: her domains.kitchen.simulated.ParticipantParams), rounded (`rounded`)."""
    true = {n: float(getattr(person, n)) for n in (*ESTIMATED, "p_a")}
    return personal_record("oracle", rounded(true), base)


def model_params(values: dict, base: HumanModelParams) -> HumanModelParams:
    """The robot's HumanModelParams with p_c1, p_c2, p_r, p_t from `values` (an estimate's means,
    or a simulated person's own), and p_a too when it is given (Oracle-params), the rest
    `base`'s."""
    keep = {k: float(values[k]) for k in ("p_c1", "p_c2", "p_r", "p_t", "p_a") if k in values}
    return dataclasses.replace(base, **keep)


@functools.lru_cache(maxsize=4)
def _interim(path: str):
    amm, meta = read_model(DEFAULT_MODEL_PATH if path is None else path)
    return amm, meta


def personal_human_model(
    task: KitchenTask,
    comm_model: comm.CommModel,
    params: HumanModelParams,
    pref_l1: float,
    model_path=None,
) -> CompleteHumanModel:
    """Her robot's complete human model: the interim model (at `model_path`, None: the embedded
    one) read with `params.untrained_prior`, its pantry rows re-weighted to `pref_l1`, with the
    compliance and response of `params`."""
    amm, meta = _interim(None if model_path is None else str(model_path))
    features = KitchenFeatures(task, meta["settings"]["feature_map"])
    amm = features.with_untrained_prior(amm, learning_prior(meta), params.untrained_prior)
    return CompleteHumanModel(reweight_pantry(amm, features, pref_l1), features, comm_model, params)


def personal_record(method: str, values: dict, base: HumanModelParams, **extra) -> dict:
    """What the manifest and every trial log of hers record of her robot's model: the method
    ("probe" or "oracle"), the parameters it plans with, and `extra` (the probe's estimate);
    `sha256` of the rest, canonical JSON."""
    p = model_params(values, base)
    body = {
        "method": method,
        "human_model": dataclasses.asdict(p),
        "pref_l1": float(values["pref_l1"]),
        **extra,
    }
    return {**body, "sha256": record_sha256(body)}


def record_sha256(body: dict) -> str:
    text = json.dumps({k: v for k, v in body.items() if k != "sha256"}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def online_record(chosen, priors: Priors, base: HumanModelParams, **extra) -> dict:
    """Her "probe+online" robot's model: the online model (every parameter but the types' the
    protocol's `base`: each distinct value would need nine bound tables of its own) with the
    posterior over the types of her probe's station choices (`chosen`, `type_posterior`) as its
    prior; `extra`: the probe's estimate and log."""
    types = type_grid()
    prior = type_posterior(list(chosen), priors, types)
    body = {
        "method": "probe+online",
        "human_model": dataclasses.asdict(base),
        "types": [t.record() for t in types],
        "prior": [round(float(v), 12) for v in prior],
        **extra,
    }
    return {**body, "sha256": record_sha256(body)}


def human_model_of_record(
    task, comm_model, record: dict, model_path=None
) -> CompleteHumanModel | TypedHumanModel:
    """The human model a personal record describes (`personal_record`, `online_record`)."""
    params = HumanModelParams(**record["human_model"])
    if record["method"] == "probe+online":
        types = tuple(PersonType(**t) for t in record["types"])
        prior = np.asarray(record["prior"], dtype=float)
        return load_online_model(task, comm_model, params, model_path, types, prior / prior.sum())
    return personal_human_model(task, comm_model, params, record["pref_l1"], model_path)


def robot_human_model(personalise: str, task, comm_model, params, record=None, model_path=None):
    """The human model every condition's robot of hers plans with (`make_policy(human_model=)`):
    her record's (probe, oracle, probe+online), the online model with its uniform prior for
    `personalise = "online"`, else None (the protocol's one model, the paper's robot)."""
    if record is not None:
        return human_model_of_record(task, comm_model, record, model_path)
    if personalise == "online":
        return load_online_model(task, comm_model, params, model_path)
    return None
