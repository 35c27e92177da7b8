"""The trial environment as a PettingZoo ParallelEnv (`commplan_study.trial.parallel`): PettingZoo's
own API test in both of the human's modes, the paper's robots driven through it give
`run_trial`'s trial reward for reward, seeded determinism, her subgoal never observed, bad
actions refused in one line, and the wrapper's independence of the kitchen (a second toy
domain's environment gets the same wrapper)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from parallel_checks import observation, strict_api_test

from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.domains.kitchen.trial import KitchenEnv
from commplan_study.trial.loop import run_trial
from commplan_study.trial.parallel import ExternalHuman, ParallelTrialEnv
from planner.kitchen import comm
from planner.kitchen.policies import Observation

SETTINGS = {"scenarios": 8, "depth": 8, "budget": {"trials": 4}}  # the golden trials' effort
SEED = 11


def _person(task, comm_model, participant=3):
    return SimulatedHuman(task, DEFAULT_POPULATION.participant(0, participant), comm_model)


def test_parallel_api_test_with_a_simulated_person_inside(task, comm_model):
    # a short step limit, so each of its resets runs trials to their truncation
    env = ParallelTrialEnv(KitchenEnv(task, comm_model, _person(task, comm_model), max_steps=60))
    assert not env.human_external
    strict_api_test(env)
    assert env.agents == []  # the last trial ran to its end


def test_parallel_api_test_with_the_human_driven_from_outside(task, comm_model):
    env = ParallelTrialEnv(KitchenEnv(task, comm_model, ExternalHuman(), max_steps=60))
    assert env.human_external
    strict_api_test(env)


def test_parallel_api_test_at_the_full_step_limit(task, comm_model):
    strict_api_test(
        ParallelTrialEnv(KitchenEnv(task, comm_model, _person(task, comm_model))), num_cycles=300
    )


def _through_parallel(task, comm_model, condition, seed, max_steps):
    env = ParallelTrialEnv(
        KitchenEnv(task, comm_model, _person(task, comm_model), max_steps=max_steps)
    )
    policy = make_policy(condition, task, comm_model, SETTINGS)
    observations, infos = env.reset(seed=seed)
    policy.reset(observation(env, observations["robot"]), infos["robot"]["policy_rng"])
    n_task = env._base.robot_action_names.index(comm.ROBOT_MESSAGES[0])
    rewards, ended = [], None
    while env.agents:
        decision = policy.act(observation(env, observations["robot"]))
        index = (
            decision.robot_action
            if decision.message == comm.NO_MESSAGE
            else n_task + decision.message
        )
        assert infos["robot"]["action_mask"][index] == 1
        observations, reward, terminations, truncations, infos = env.step({"robot": index})
        assert reward["human"] == reward["robot"]  # the team's reward, to both
        rewards.append(reward["robot"])
        ended = (terminations["robot"], truncations["robot"])
        policy.update(observation(env, observations["robot"]))
    return rewards, ended


@pytest.mark.parametrize("condition", ["Silent", "CommPlan"])
@pytest.mark.parametrize("max_steps", [300, 120])  # the task done (253, 239 steps); truncated
def test_a_robot_driven_through_it_gets_run_trials_rewards(task, comm_model, condition, max_steps):
    """Silent's (and CommPlan's, whose messages are the A_RC half of the action index) actions
    through the ParallelEnv: the same trial as `run_trial` on the same seed, reward for reward."""
    records: list[dict] = []
    summary = run_trial(
        task,
        comm_model,
        make_policy(condition, task, comm_model, SETTINGS),
        _person(task, comm_model),
        SEED,
        max_steps=max_steps,
        on_step=records.append,
    )
    rewards, (terminated, truncated) = _through_parallel(
        task, comm_model, condition, SEED, max_steps
    )
    assert rewards == [r["reward"]["total"] for r in records]
    assert len(rewards) == summary["steps"]
    assert terminated == summary["completed"] and truncated == (not summary["completed"])
    assert summary["completed"] == (max_steps == 300)
    if condition == "CommPlan":
        assert summary["n_robot_comm"] > 0  # the message half of the index was exercised


def _random_trial(env: ParallelTrialEnv, seed, n=80, action_seed=5):
    rng = np.random.default_rng(action_seed)
    observations, infos = env.reset(seed=seed)
    out = [observations]
    for _ in range(n):
        if not env.agents:
            break
        legal = np.flatnonzero(infos["robot"]["action_mask"])
        actions = {"robot": int(rng.choice(legal))}
        if env.human_external:
            actions["human"] = {"action": int(rng.integers(5)), "utterance": int(rng.integers(6))}
        observations, rewards, _, _, infos = env.step(actions)
        out.append((observations, rewards))
    return out


def test_seeded_determinism(task, comm_model):
    def make():
        return ParallelTrialEnv(KitchenEnv(task, comm_model, _person(task, comm_model)))

    a, b = make(), make()
    assert _random_trial(a, 7) == _random_trial(b, 7)
    assert _random_trial(a, 7) != _random_trial(a, 8)  # another trial: her draws differ
    # unseeded resets: the trial after the last one (8 + 1); in a fresh environment, 0
    assert _random_trial(a, None) == _random_trial(make(), 9)
    assert _random_trial(make(), None) == _random_trial(make(), 0)
    assert _random_trial(make(), None) != _random_trial(make(), 9)


def test_observations_are_in_their_space_and_never_hold_her_subgoal(task, comm_model):
    env = ParallelTrialEnv(KitchenEnv(task, comm_model, _person(task, comm_model), max_steps=60))
    for item in _random_trial(env, SEED):
        observations = item if isinstance(item, dict) else item[0]
        for agent, seen in observations.items():
            assert env.observation_space(agent).contains(seen)
            assert not any("subgoal" in k for k in seen)
    assert env.last_record["human"]["subgoal"] is not None  # the log has it; the agents not
    # the observation is the same whatever her subgoal: two people of different subgoal
    # sequences in the same state give the same dict (observe reads no human source)
    base = env._base
    seen = base.observe(Observation(step=3, state=base.task.start, comm_state=0, true_subgoal=2))
    assert seen == base.observe(Observation(step=3, state=base.task.start, comm_state=0))


def test_her_action_from_outside_is_the_one_taken(task, comm_model):
    env = ParallelTrialEnv(KitchenEnv(task, comm_model, ExternalHuman()))
    env.reset(seed=SEED)
    names = env._base.human_action_names
    said = []
    for a_h, k in ((1, 5), (3, 0), (0, 4)):  # up, silent; left, "L1"; wait, "L5"
        observations, *_ = env.step({"robot": 0, "human": {"action": a_h, "utterance": k}})
        assert env.last_record["human"]["action"] == names[a_h]
        assert observations["robot"]["human_action"] == a_h
        said.append(env.last_record["human"]["utterance"])
    assert said == [None, comm.SUBGOALS[0], comm.SUBGOALS[4]]
    assert env.last_record["human"]["subgoal"] is None  # nobody inside knows it


def test_a_simulated_person_inside_does_what_she_does(task, comm_model):
    """With a person inside, an action given for her is checked and does not change her."""

    def run(with_human):
        env = ParallelTrialEnv(KitchenEnv(task, comm_model, _person(task, comm_model)))
        env.reset(seed=SEED)
        out = []
        for _ in range(40):
            actions = {"robot": 0}
            if with_human:
                actions["human"] = {"action": 2, "utterance": 1}
            out.append(env.step(actions)[0]["robot"])
        return out

    assert run(False) == run(True)


@pytest.mark.parametrize(
    "actions, field, text",
    [
        ({}, "actions", "expected the robot's action"),
        ({"robot": 13}, "actions['robot']", "expected an integer 0..12"),
        ({"robot": 1.5}, "actions['robot']", "expected an integer 0..12"),
        ({"robot": 6}, "actions['robot']", "expected a legal action"),  # pour, with no cup there
        ({"robot": 0, "dog": 1}, "actions", "expected actions of human and robot"),
        (
            {"robot": 0, "human": {"action": 5, "utterance": 0}},
            "actions['human']",
            "expected {'action': 0..4, 'utterance': 0..5 (5: silence)}",
        ),
        ({"robot": 0, "human": 2}, "actions['human']", "expected {'action'"),
    ],
)
def test_bad_actions_are_refused_in_one_line(task, comm_model, actions, field, text):
    env = ParallelTrialEnv(KitchenEnv(task, comm_model, _person(task, comm_model)))
    env.reset(seed=SEED)
    with pytest.raises(BadInput) as err:
        env.step(actions)
    assert err.value.field == field and text in err.value.message
    assert "\n" not in str(err.value)
    env.step({"robot": 0})  # nothing half-done: the trial goes on


def test_an_external_human_needs_her_action_and_an_ended_trial_a_reset(task, comm_model):
    env = ParallelTrialEnv(KitchenEnv(task, comm_model, ExternalHuman(), max_steps=2))
    env.reset(seed=SEED)
    with pytest.raises(BadInput, match="expected the human's action"):
        env.step({"robot": 0})
    silent = {"action": 0, "utterance": 5}
    env.step({"robot": 0, "human": silent})
    _, _, _, truncations, _ = env.step({"robot": 0, "human": silent})
    assert truncations == {"human": True, "robot": True} and env.agents == []
    with pytest.raises(BadInput, match="the trial has ended"):
        env.step({"robot": 0, "human": silent})
    with pytest.raises(BadInput, match="expected one of human, robot"):
        env.action_space("dog")


# --- a second domain's environment gets the same wrapper ---------------------------------------


class _Hallway:
    """A toy domain with KitchenEnv's interface and nothing of the kitchen: she walks a hallway of
    five cells to its end, the robot opens the door (task action) or says "come" (its one
    message); the trial ends when she is at the end with the door open."""

    max_steps = 30

    def __init__(self, human):
        self.human = human

    @property
    def unwrapped(self):
        return self

    robot_action_names = ("wait", "open", "come")
    human_action_names = ("stay", "walk")
    utterance_names = ("coming",)

    def reset(self, seed):
        rng = np.random.default_rng(seed)
        self.cell, self.open, self.k = 0, False, 0
        self.human.reset(rng)
        return self._obs(None, -1, None, -1), {"policy_rng": rng}

    def robot_action(self, index):
        return (0, 0) if index == 2 else (index, -1)

    def human_action(self, action, utterance):
        return action, -1 if utterance is None else utterance

    def robot_action_mask(self):
        return np.array([True, not self.open, True])

    def observation_sizes(self):
        return {"step": self.max_steps + 1, "cell": 5, "open": 2, "heard": 2, "said": 2}

    def observe(self, o):
        return o

    def _obs(self, a_h, utter, a_r, msg):
        return {
            "step": self.k,
            "cell": self.cell,
            "open": int(self.open),
            "heard": int(msg == 0),
            "said": int(utter == 0),
        }

    def step(self, robot_action, message, robot=None):
        a_h, utter = self.human.act(self.cell, 0, message)
        self.cell = min(4, self.cell + a_h)
        self.open |= robot_action == 1
        self.k += 1
        terminated = self.cell == 4 and self.open
        truncated = not terminated and self.k >= self.max_steps
        obs = self._obs(a_h, utter, robot_action, message)
        return obs, -1.0, terminated, truncated, {"record": {"step": self.k - 1}}

    def close(self):
        pass


class _Walker:
    source = "simulated"

    def reset(self, rng):
        self.rng = rng

    def act(self, state, comm_state, message):
        return int(message == 0 or self.rng.random() < 0.5), -1

    def true_subgoal(self):
        return None


@pytest.mark.parametrize("human", [_Walker, ExternalHuman])
def test_a_second_domains_env_gets_the_same_wrapper(human):
    env = ParallelTrialEnv(_Hallway(human()))
    strict_api_test(env)
    assert env.action_space("robot").n == 3
    assert set(env.observation_space("human").spaces) == {"step", "cell", "open", "heard", "said"}


def test_the_wrapper_names_nothing_of_the_kitchen():
    """parallel.py imports no planner module and no kitchen name: all it knows of a domain comes
    from the environment object."""
    path = Path(__file__).resolve().parents[1] / "commplan_study" / "trial" / "parallel.py"
    tree = ast.parse(path.read_text(encoding="utf-8"))
    modules = {
        n.module if isinstance(n, ast.ImportFrom) else a.name
        for n in ast.walk(tree)
        if isinstance(n, (ast.Import, ast.ImportFrom))
        for a in n.names
    }
    assert not any(m.startswith("planner") or "kitchen" in m for m in modules), modules
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} | {
        n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)
    }
    assert not [n for n in names if "kitchen" in n.lower()]
