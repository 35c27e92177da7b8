"""pomdp_py's POMCP on the kitchen's derived POMDP, side by side with our DESPOT (`bench planner`'s
last figures, `domains.kitchen.bench`).

The POMDP is the *same object*: `make_policy("CommPlan", ...).pomdp`, a `KitchenPOMDP`.
It is wrapped for pomdp_py (1.3.5) as

    KitchenState(s, s_rc, x)   hashable pomdp_py.State (the particle row of ours)
    KitchenAction(a)           POMDP action id 0..12 (0..6 task actions, 7..12 messages)
    KitchenObservation(code)   the int observation code of `KitchenPOMDP.step`
                               (`planner.kitchen.pomdp.encode_observation`)
    KitchenBlackbox            pomdp_py.BlackboxModel: `sample(state, action)` calls `pomdp.step` on
                               a 1-particle batch with uniforms from a seeded numpy Generator
    GreedyRollout              the rollout policy and policy model: our greedy `default_action`,
                               the legal actions of `pomdp.legal_actions`

and `POMCPPolicy` puts `pomdp_py.POMCP` behind the trial loop's Policy interface (reset/act/update).
Its belief is rebuilt at every decision from the same exact belief over x_H that our CommPlan
keeps (`SubgoalUpdater`, inherited from `PlannedPolicy`), so both planners start each search
from the same belief and only the search differs.

`compare(task, cm, time_budget=..., trials=..., seed=..., log=...)` runs paired simulated trials
(same participants, same trial seeds as `bench planner`) of ours and of POMCP at the same wall-clock
budget per decision and returns rewards and simulation speeds, and their ratios.

"Simulation" means one generative step of one state for both planners (our DESPOT steps a batch of
particles per call; each row counts), so `speed_ratio` compares like with like. POMCP's own
`last_num_sims` counts root-to-leaf episodes (a tree descent plus a rollout, up to max_depth + 1
steps each); it is reported too, as `pomcp_episodes_per_s`.

What differs besides the search algorithm (read the figures with these in mind):
- leaves: our DESPOT values a leaf by the bound tables (the greedy robot's value to the end of the
  task, the x_H-observed MDP's value above); POMCP only sees the depth-D rollout return, so costs
  beyond D steps are invisible to it;
- our root rule prefers the default action within `prefer_default` of the best lower bound;
  POMCP takes the best mean;
- POMCP's UCB constant comes from a rule (see `calibrate_exploration`), not from tuning; our
  DESPOT's settings are the project's;
- pomdp_py steps one state per Python call; our DESPOT steps a node's particles in one compiled
  call: the speed ratio is mostly that, not the algorithms.
"""

from __future__ import annotations

import contextlib
import io
import math
import random
import time

import numpy as np
import pomdp_py

from commplan_study import seeds
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.trial.loop import run_trial
from planner.kitchen import comm
from planner.kitchen.policies import PlannedPolicy
from planner.kitchen.pomdp import encode_observation, observed_task_state
from planner.solver.despot import PlanStats
from planner.solver.settings import Budget, DespotSettings

DEFAULT_MAX_STEPS = 400
TERMINAL_OBSERVATION = -1  # what a finished task "observes" when POMCP keeps simulating past it


# --- the problem, in pomdp_py's terms -------------------------------------------------------------


class KitchenState(pomdp_py.State):
    """s_p = (s, s_RC, x_H). Immutable and hashable: POMCP keys particles and compares histories."""

    __slots__ = ("s", "s_rc", "x", "_hash")

    def __init__(self, s: int, s_rc: int, x: int):
        self.s, self.s_rc, self.x = int(s), int(s_rc), int(x)
        self._hash = hash((self.s, self.s_rc, self.x))

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return (
            isinstance(other, KitchenState)
            and self.s == other.s
            and self.s_rc == other.s_rc
            and self.x == other.x
        )

    def __repr__(self):
        return f"KitchenState({self.s}, {self.s_rc}, {self.x})"

    # POMCP deep-copies its Particles at every new root; these are immutable, so a copy is the
    # object itself (and rebuilding it through __slots__ would hash it before it has fields)
    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):
        return KitchenState, (self.s, self.s_rc, self.x)


class KitchenAction(pomdp_py.Action):
    __slots__ = ("id",)

    def __init__(self, action_id: int, name: str = ""):
        self.id = int(action_id)
        self.name = name or str(action_id)

    def __hash__(self):
        return self.id

    def __eq__(self, other):
        return isinstance(other, KitchenAction) and self.id == other.id

    def __repr__(self):
        return f"KitchenAction({self.id}:{self.name})"

    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):
        return KitchenAction, (self.id, self.name)


class KitchenObservation(pomdp_py.Observation):
    __slots__ = ("code",)

    def __init__(self, code: int):
        self.code = int(code)

    def __hash__(self):
        return self.code

    def __eq__(self, other):
        return isinstance(other, KitchenObservation) and self.code == other.code

    def __repr__(self):
        return f"KitchenObservation({self.code})"

    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):
        return KitchenObservation, (self.code,)


def observation_code(state: int, human_action: int, utterance: int) -> int:
    """The code `KitchenPOMDP.step` gives for what the trial loop shows the robot
    (utterance None or comm.NO_UTTERANCE: none)."""
    u = comm.NO_UTTERANCE if utterance is None else int(utterance)
    return int(encode_observation(int(state), int(human_action), int(comm.utterance_slot(u))))


class _Uniforms:
    """Rows of `n_random` uniforms from a seeded Generator, drawn in blocks: the same stream as
    per-call draws would be, without ~1 us of Generator overhead on every one of POMCP's calls."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 8192):
        self.rng, self.width, self.block = rng, width, block
        self._buf = np.empty((0, width))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i >= len(self._buf):
            self._buf = self.rng.random((self.block, self.width))
            self._i = 0
        row = self._buf[self._i : self._i + 1]
        self._i += 1
        return row


class KitchenBlackbox(pomdp_py.BlackboxModel):
    """G(s, a) -> (s', o, r, n_steps) through `KitchenPOMDP.step` on one particle.

    pomdp_py's POUCT has no notion of a terminal state: it simulates to max_depth. A finished
    task is absorbing with reward 0 here (our DESPOT stops at `terminal` instead, which values it
    the same); n_steps stays 1 because POUCT's rollout loop advances depth by n_steps (0 would
    loop forever). `n_steps` counts the generative steps for the speed figures."""

    def __init__(self, pomdp, rng: np.random.Generator):
        self.pomdp = pomdp
        self.done = pomdp.task.done
        self.uniforms = _Uniforms(rng, pomdp.n_random)
        self.n_steps = 0
        self._terminal_obs = KitchenObservation(TERMINAL_OBSERVATION)

    def sample(self, state, action):
        if self.done[state.s]:
            return state, self._terminal_obs, 0.0, 1
        self.n_steps += 1
        row = np.array([[state.s, state.s_rc, state.x]], dtype=np.int64)
        nxt, obs, rew, _ = self.pomdp.step(row, action.id, self.uniforms.next())
        n = nxt[0]
        return (KitchenState(n[0], n[1], n[2]), KitchenObservation(obs[0]), float(rew[0]), 1)


class GreedyRollout(pomdp_py.RolloutPolicy):
    """Policy model and rollout policy: legal actions and our greedy default action.

    Legality depends on the task state s only, which is observed: inside the tree it is read off
    the last observation of the history (`observed_task_state`), at the root from the real state - so
    every node is offered the same actions our DESPOT offers there."""

    def __init__(self, pomdp):
        self.pomdp = pomdp
        self.actions = [KitchenAction(a, pomdp.action_name(a)) for a in range(pomdp.n_actions)]
        n_s = pomdp.task.n_states
        legal = pomdp.legal_actions(
            np.stack([np.arange(n_s), np.zeros(n_s, np.int64), np.zeros(n_s, np.int64)], axis=1)
        )
        # the legal set of every task state, built once (a lookup per node expansion after that)
        self._legal = {}
        self._legal_mask = legal
        self.greedy = pomdp.task.greedy_action
        self.root_s = int(pomdp.task.start)

    def legal(self, s: int) -> list:
        got = self._legal.get(s)
        if got is None:
            got = [self.actions[a] for a in np.flatnonzero(self._legal_mask[s])]
            self._legal[s] = got
        return got

    def _task_state(self, state, history) -> int:
        if state is not None:
            return state.s
        if history:
            code = history[-1][1].code
            if code >= 0:
                return int(observed_task_state(code))
            # past the end of the task: any legal set will do (the blackbox ignores the action)
        return self.root_s

    def get_all_actions(self, state=None, history=None):
        return self.legal(self._task_state(state, history))

    def rollout(self, state, history=None):
        return self.actions[int(self.greedy[state.s])]

    # pomdp_py's PolicyModel interface, for completeness (POMCP only uses the two above)
    def sample(self, state):
        return self.rollout(state)


# --- the robot behind the trial loop's Policy interface -------------------------------------------


class POMCPPolicy(PlannedPolicy):
    """pomdp_py's POMCP on `pomdp`, with the exact belief over x_H of `PlannedPolicy`.

    Every decision: the Particles belief is `n_particles` draws of (s, s_RC, x_H) from the exact
    belief (`pomdp.particles`, as our DESPOT samples its scenarios), and the search tree is fresh
    (our DESPOT does not reuse its tree either). With `reuse_tree`, POMCP's own `planner.update`
    re-roots the tree at the real (action, observation) instead, and only the belief is replaced.

    `max_depth` defaults to our DESPOT's depth D; `exploration_const` to the spread of depth-D
    default-policy returns (the POMCP paper's c = R_hi - R_lo), see `calibrate_exploration`.
    """

    def __init__(
        self,
        pomdp,
        *,
        time_s: float,
        max_depth: int = 30,
        discount: float = 1.0,
        exploration_const: float | None = None,
        n_particles: int = 500,
        reuse_tree: bool = False,
        name: str = "POMCP",
    ):
        super().__init__(
            name,
            pomdp,
            solver=None,
            settings=DespotSettings(K=n_particles, budget=Budget(time_s=float(time_s))),
        )
        # the search's share of the decision's time, as our DESPOT's (`Budget.search_s`: the
        # rest is the belief update's), so both searches get the same time
        self.time_s = float(self.budget.search_s)
        self.max_depth, self.discount = int(max_depth), float(discount)
        self.exploration_const = exploration_const
        self.reuse_tree = bool(reuse_tree)
        self.policy_model = GreedyRollout(pomdp)
        if self.exploration_const is None:
            # fixed seed: the same constant for every trial and run
            self.exploration_const = calibrate_exploration(
                pomdp, self.max_depth, np.random.default_rng(0)
            )
        self.search_s = self.episodes = self.model_steps = 0.0
        self.n_decisions = 0
        self.illegal = 0

    def reset(self, observation, rng):
        super().reset(observation, rng)
        # streams for the model's uniforms and for pomdp_py's own (Python `random`) draws, both
        # from the trial's policy stream: same seed, same draws (the wall-clock budget still
        # makes the number of simulations machine-dependent)
        model_rng, py_seed = rng.spawn(1)[0], int(rng.integers(2**63))
        random.seed(py_seed)
        self.blackbox = KitchenBlackbox(self.pomdp, model_rng)
        self.planner = pomdp_py.POMCP(
            max_depth=self.max_depth,
            discount_factor=self.discount,
            planning_time=self.time_s,
            exploration_const=self.exploration_const,
            rollout_policy=self.policy_model,
            num_visits_init=0,
            value_init=0,
        )
        self.agent = None
        self._action = None

    def _belief_particles(self, s, s_rc):
        rows = self.pomdp.particles(s, s_rc, self.belief, self.K, self.rng)
        by_x = {x: KitchenState(s, s_rc, x) for x in np.unique(rows[:, 2])}
        return pomdp_py.Particles([by_x[x] for x in rows[:, 2]])

    def _plan(self, observation):
        s, s_rc = observation.state, observation.comm_state
        self.policy_model.root_s = int(s)
        belief = self._belief_particles(s, s_rc)
        if self.agent is None or not self.reuse_tree or getattr(self.agent, "tree", None) is None:
            self.agent = pomdp_py.Agent(belief, self.policy_model, blackbox_model=self.blackbox)
        else:
            self.agent.set_belief(belief)
            self.agent.tree.belief = belief
        steps0 = self.blackbox.n_steps
        t0 = time.perf_counter()
        action = self.planner.plan(self.agent)
        wall = time.perf_counter() - t0
        steps = self.blackbox.n_steps - steps0
        legal = self.pomdp.legal_actions(np.array([[s, s_rc, 0]]))[0]
        if action is None or not legal[action.id]:
            # cannot happen with the policy model above; counted, and replaced, so a bug shows up
            # in the figures instead of as an exception deep inside a trial
            self.illegal += 1
            action = self.policy_model.actions[
                int(self.pomdp.default_action(np.array([[s, s_rc, 0]]))[0])
            ]
        self._action = action
        self.search_s += float(self.planner.last_planning_time)
        self.episodes += int(self.planner.last_num_sims)
        self.model_steps += steps
        self.n_decisions += 1
        root = self.agent.tree
        value = float(root[action].value) if root is not None and root[action] is not None else 0.0
        # a search's record as our DESPOT's (`PlanStats.record`): POMCP's simulations are its
        # trials, it keeps no node count nor depth in this form
        stats = PlanStats(
            trials=int(self.planner.last_num_sims),
            nodes_expanded=0,
            wall_s=wall,
            root_lower=value,
            root_upper=value,
            depth_reached=0,
            simulations=steps,
        )
        a_r, msg = self.pomdp.split_action(action.id, np.array([s]))
        return int(a_r[0]), int(msg), stats

    def update(self, observation):
        super().update(observation)  # the exact belief over x_H
        if not self.reuse_tree or self._action is None or observation.human_action is None:
            return
        o = KitchenObservation(
            observation_code(observation.state, observation.human_action, observation.utterance)
        )
        self.agent.update_history(self._action, o)
        try:
            # pomdp_py prints a line per reinvigoration; the belief is replaced anyway
            with contextlib.redirect_stdout(io.StringIO()):
                self.planner.update(self.agent, self._action, o)
        except ValueError:
            # POMCP's "particle deprivation": the real observation was never simulated; the next
            # decision starts a fresh tree from the exact belief
            self.agent.tree = None
        if self.agent.tree is None:
            self.agent = None

    def speed(self) -> dict:
        t = max(self.search_s, 1e-12)
        return {
            "steps_per_s": self.model_steps / t,
            "episodes_per_s": self.episodes / t,
            "decisions": self.n_decisions,
            "illegal_actions": self.illegal,
        }


def calibrate_exploration(pomdp, depth: int, rng: np.random.Generator, n: int = 512) -> float:
    """UCB's c by the rule of Silver & Veness (2010), c = R_hi - R_lo of sample returns: here the
    returns of depth-`depth` rollouts of the rollout policy (greedy default action) from the start
    belief, the scale POMCP's values live on. The 5th-95th percentile range, not max - min: one
    collision in 512 rollouts (-150 where the median is -31) would otherwise set c fourfold and
    make UCB explore uniformly at every node. pomdp_py's default sqrt(2) is for returns in [0, 1];
    with returns of about -31 it makes UCB greedy after one visit."""
    task, cm = pomdp.task, pomdp.comm
    states = pomdp.particles(
        task.start, cm.initial, np.asarray(pomdp.human_model.b_x0, float), n, rng
    )
    total = np.zeros(n)
    alive = np.ones(n, dtype=bool)
    for _ in range(depth + 1):  # POUCT simulates depths 0..max_depth
        acts = pomdp.default_action(states)
        nxt = states.copy()
        for a in np.unique(acts):
            idx = np.flatnonzero(acts == a)
            ns, _, r, term = pomdp.step(states[idx], int(a), rng.random((len(idx), pomdp.n_random)))
            total[idx] += np.where(alive[idx], r, 0.0)
            nxt[idx] = ns
            alive[idx] &= ~term
        states = nxt
    lo, hi = np.percentile(total, [5, 95])
    return float(max(hi - lo, 1.0))


# --- our DESPOT, counted --------------------------------------------------------------------------


class _SearchTimer:
    """Policy wrapper summing our search time (DESPOT's PlanStats.wall_s) per decision."""

    def __init__(self, policy):
        self.policy, self.name = policy, policy.name
        self.search_s = 0.0
        self.trials = 0
        self.simulations = 0  # scenario steps the compiled search simulated
        self.decisions = 0

    def reset(self, obs, rng):
        self.policy.reset(obs, rng)

    def act(self, obs):
        d = self.policy.act(obs)
        self.search_s += float(d.stats.get("search_s", 0.0))
        self.trials += int(d.stats.get("effort", 0))
        self.simulations += int(d.stats.get("simulations", 0))
        self.decisions += 1
        return d

    def update(self, obs):
        self.policy.update(obs)


# --- the side-by-side -----------------------------------------------------------------------------


def _mean_se(xs) -> tuple[float, float]:
    a = np.asarray(xs, dtype=float)
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else 0.0


def compare(
    task,
    cm,
    *,
    time_budget: float,
    trials: int,
    seed: int,
    log=None,
    max_steps: int = DEFAULT_MAX_STEPS,
    pomcp_options: dict | None = None,
) -> dict:
    """Paired trials of our CommPlan (DESPOT) and pomdp_py's POMCP on the same derived POMDP.

    Participant k = 1..trials is `DEFAULT_POPULATION.participant(seed, k)` with trial seed
    `seeds.benchmark_seed(seed, k)` for both planners (as `bench planner`), so the human and the task draw the
    same numbers; each decision gets `time_budget` seconds of search. Trials stop at `max_steps`
    (then the shared reward is that of the first max_steps steps, for both).

    Returns n, the shared rewards (mean, SE, per trial) of POMCP (`mean_shared_reward`, `se`,
    `rewards`) and of ours (`ours_*`), simulations per second of each (one simulation = one
    generative step of one state), and

        reward_ratio = mean(-R_ours) / mean(-R_pomcp)   the cost ratio: < 1 = ours costs less
        speed_ratio  = ours_sims_per_s / sims_per_s
    """
    if time_budget <= 0:
        raise ValueError(f"time_budget must be > 0 s, got {time_budget}")
    say = log or (lambda msg: None)
    ours = make_policy("CommPlan", task, cm, settings={"budget": {"time_s": float(time_budget)}})
    ours_timed = _SearchTimer(ours)
    opts = {"max_depth": ours.solver.D, **(pomcp_options or {})}
    pomcp = POMCPPolicy(ours.pomdp, time_s=time_budget, **opts)  # the same KitchenPOMDP object

    rows = {"ours": [], "pomcp": []}
    say(
        f"pomdp_py: POMCP vs our DESPOT, {trials} paired trials, {time_budget} s per decision, "
        f"at most {max_steps} steps per trial"
    )
    for k in range(1, trials + 1):
        params = DEFAULT_POPULATION.participant(seed, k)
        trial_seed = seeds.benchmark_seed(seed, k)
        for key, pol in (("ours", ours_timed), ("pomcp", pomcp)):
            human = SimulatedHuman(task, params, cm)
            t0 = time.perf_counter()
            s = run_trial(task, cm, pol, human, trial_seed, max_steps=max_steps)
            rows[key].append({**s, "wall_s": time.perf_counter() - t0})
            say(
                f"pomdp_py: {'CommPlan' if key == 'ours' else 'POMCP':<8} trial {k}/{trials}: "
                f"reward {s['shared_reward']:.1f}, {s['steps']} steps"
                f"{'' if s['completed'] else ' (truncated)'}, {s['n_robot_comm']} messages "
                f"({rows[key][-1]['wall_s']:.1f} s)"
            )

    r_p = [r["shared_reward"] for r in rows["pomcp"]]
    r_o = [r["shared_reward"] for r in rows["ours"]]
    m_p, se_p = _mean_se(r_p)
    m_o, se_o = _mean_se(r_o)
    sp = pomcp.speed()
    ours_sims = ours_timed.simulations / max(ours_timed.search_s, 1e-12)
    d_mean, d_se = _mean_se(np.asarray(r_o) - np.asarray(r_p))
    out = {
        "n": trials,
        "time_budget_s": float(time_budget),
        "max_steps": int(max_steps),
        "simulation_unit": "one generative step of one state",
        # POMCP
        "mean_shared_reward": m_p,
        "se": se_p,
        "rewards": r_p,
        "completed": sum(r["completed"] for r in rows["pomcp"]),
        "steps": [r["steps"] for r in rows["pomcp"]],
        "messages": [r["n_robot_comm"] for r in rows["pomcp"]],
        "sims_per_s": sp["steps_per_s"],
        "pomcp_episodes_per_s": sp["episodes_per_s"],
        "pomcp_illegal_actions": sp["illegal_actions"],
        "pomcp_settings": {
            "max_depth": pomcp.max_depth,
            "discount": pomcp.discount,
            "exploration_const": pomcp.exploration_const,
            "n_particles": pomcp.K,
            "reuse_tree": pomcp.reuse_tree,
        },
        # ours
        "ours_mean_shared_reward": m_o,
        "ours_se": se_o,
        "ours_rewards": r_o,
        "ours_completed": sum(r["completed"] for r in rows["ours"]),
        "ours_steps": [r["steps"] for r in rows["ours"]],
        "ours_messages": [r["n_robot_comm"] for r in rows["ours"]],
        "ours_sims_per_s": ours_sims,
        "ours_trials_per_s": ours_timed.trials / max(ours_timed.search_s, 1e-12),
        # paired
        "reward_difference": {"mean": d_mean, "se": d_se},  # ours - POMCP, per trial
        "reward_ratio": (-m_o) / (-m_p) if m_p != 0 else float("nan"),
        "speed_ratio": ours_sims / sp["steps_per_s"] if sp["steps_per_s"] > 0 else float("inf"),
    }
    say(
        f"pomdp_py: POMCP {m_p:.1f} ± {se_p:.1f}, ours {m_o:.1f} ± {se_o:.1f} "
        f"(trials capped at {max_steps} steps); simulations/s POMCP {out['sims_per_s']:,.0f} "
        f"({out['pomcp_episodes_per_s']:,.0f} episodes/s), ours {ours_sims:,.0f}; "
        f"cost ratio ours/POMCP {out['reward_ratio']:.2f}, speed ratio {out['speed_ratio']:.1f}x"
    )
    return out
