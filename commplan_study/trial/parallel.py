"""A trial environment as a PettingZoo `ParallelEnv`, agents "human" and "robot", so that an RL
or LLM robot policy (or her policy) can be plugged in from outside:

    env = ParallelTrialEnv(KitchenEnv(task, comm_model, human, max_steps=1500))
    observations, infos = env.reset(seed=11)
    while env.agents:
        actions = {"robot": my_robot(observations["robot"], infos["robot"]["action_mask"])}
        observations, rewards, terminations, truncations, infos = env.step(actions)

A simulated person of a protocol's population inside (the pilot's people: the study's and a
confirmation's stay unseen):

    person = protocol.population().participant(protocol.settings.pilot.seed, k)
    env = ParallelTrialEnv(KitchenEnv(task, comm_model, SimulatedHuman(task, person, comm_model)))

or her driven from outside: `KitchenEnv(task, comm_model, ExternalHuman())`.

It wraps any environment with `domains.kitchen.trial.KitchenEnv`'s interface (`reset(seed)`, `step(robot_action,
message, robot)`, its `human`, `max_steps` and its agents' view: `robot_action_names`,
`human_action_names`, `utterance_names`, `robot_action`, `human_action`, `robot_action_mask`,
`observation_sizes`, `observe`), and names nothing of the kitchen, so a second domain's
environment gets the same wrapper. The environment's behaviour is its own: the same seed and
the same robot actions give the trial `run_trial` gives, draw for draw.

The two agents:

- "robot": `Discrete(len(robot_action_names))`, the POMDP's action index over A_R u A_RC (the task
  actions, then the messages; while it speaks the arm carries on, as in the POMDP). Its info
  holds `action_mask` (int8, 1 where the action is legal now; `parallel_api_test` samples with
  it) and, after reset, `policy_rng` (the trial's policy stream, as `KitchenEnv.reset` gives it).
  A robot that moves otherwise while it speaks (Hand-crafted: Silent's move plus a rule's
  message) is outside A_R u A_RC: drive it through `KitchenEnv.step`.
- "human", in one of two modes, chosen by the environment's human source:
  - driven from outside: the environment was built with an `ExternalHuman`. Her action is
    `{"action": a_H, "utterance": k}` (k an index of `utterance_names`, or its length for
    silence), required each step, validated and used as her move and words of the step. The
    two act at once, so she hears the robot's message of a step in the next observation
    (`message`), where a simulated person inside hears it within the step;
  - inside: any other source (a simulated person from the protocol's population, a recorded
    one) chooses her action, and the caller may pass only the robot's. An action given for her
    is still checked against her action space (a caller's bug is caught), and then not used:
    she does what she does, and her move and words are in the next observation.

Both observe the same `Dict` of `Discrete` fields (`observe`: the task state and its factors,
s_RC, her motion and utterance, the robot's action and message of the step before): what the
robot senses in the paper, never her subgoal x_H. The step's reward (task + communication) is
the team's and given to both; terminations and truncations are the environment's (all meals
done; the step limit), and then `agents` is empty. `last_record` is the step's log record, which
holds the ground truth (her subgoal): for a log, never for a policy.

Seeds: `reset(seed=n)` runs trial n; `reset()` without a seed runs the trial after the last one
(n + 1; 0 first), so an unseeded sequence of trials is still deterministic. `options` are
accepted (PettingZoo's signature) and none is read.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from commplan_study.errors import BadInput

AGENTS = ("human", "robot")


class ExternalHuman:
    """The human source of an environment whose "human" agent is driven from outside: each step's
    action is the one `ParallelTrialEnv.step` was given for her (`humans.base.HumanSource`)."""

    source = "external"
    can_be_influenced = True  # whoever drives her may react to what the robot says

    def __init__(self) -> None:
        self._next: tuple[int, int] | None = None

    def reset(self, rng: np.random.Generator) -> None:
        self._next = None

    def set_next(self, action: tuple[int, int]) -> None:
        self._next = action

    def act(self, state: int, comm_state: int, message: int) -> tuple[int, int]:
        if self._next is None:
            raise BadInput("no action was given for the human this step", field="actions")
        action, self._next = self._next, None
        return action

    def true_subgoal(self) -> None:
        return None  # whoever drives her knows it; the environment does not

    def describe(self) -> dict:
        return {"source": self.source}


class ParallelTrialEnv(ParallelEnv):
    """A trial environment (module doc) as a PettingZoo `ParallelEnv`."""

    metadata = {"name": "commplan_trial_v0", "render_modes": []}

    def __init__(self, env):
        self.env = env  # may be wrapped (`trial.wrappers`): steps go through its wrappers
        self._base = base = env.unwrapped
        self.human_external = isinstance(base.human, ExternalHuman)
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        sizes = base.observation_sizes()
        self.observation_spaces = {
            a: spaces.Dict({k: spaces.Discrete(n) for k, n in sizes.items()}) for a in AGENTS
        }
        self.action_spaces = {
            "human": spaces.Dict(
                {
                    "action": spaces.Discrete(len(base.human_action_names)),
                    "utterance": spaces.Discrete(len(base.utterance_names) + 1),
                }
            ),
            "robot": spaces.Discrete(len(base.robot_action_names)),
        }
        self._next_seed = 0
        self.last_record: dict | None = None

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[self._agent(agent)]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[self._agent(agent)]

    def _agent(self, agent: str) -> str:
        if agent not in AGENTS:
            raise BadInput(f"expected one of {', '.join(AGENTS)}, got {agent!r}", field="agent")
        return agent

    def reset(self, seed: int | None = None, options: dict | None = None):
        seed = self._next_seed if seed is None else seed
        observation, info = self.env.reset(seed)  # checks the seed
        self._next_seed = int(seed) + 1
        self.agents = list(AGENTS)
        self.last_record = None
        infos = {
            "human": {},
            "robot": {"action_mask": self._mask(), "policy_rng": info["policy_rng"]},
        }
        return self._observations(observation), infos

    def step(self, actions: dict, robot: dict | None = None):
        """One step; `robot` is what the robot adds to the step's record (`KitchenEnv.step`: its
        belief and planner statistics), for a logged trial."""
        if not self.agents:
            raise BadInput("the trial has ended: reset before the next step", field="actions")
        unknown = sorted(set(actions) - set(AGENTS))
        if unknown:
            raise BadInput(
                f"expected actions of {' and '.join(AGENTS)}, got {unknown}", field="actions"
            )
        if "robot" not in actions:
            raise BadInput("expected the robot's action", field="actions")
        index = actions["robot"]
        if not self.action_spaces["robot"].contains(index):
            raise BadInput(
                f"expected an integer 0..{self.action_spaces['robot'].n - 1}, got {index!r}",
                field="actions['robot']",
            )
        if not self._mask()[int(index)]:
            raise BadInput(
                f"expected a legal action (infos['robot']['action_mask']), got {int(index)} "
                f"({self._base.robot_action_names[int(index)]})",
                field="actions['robot']",
            )
        if self.human_external and "human" not in actions:
            raise BadInput(
                "expected the human's action: she is driven from outside", field="actions"
            )
        if "human" in actions:
            her = self._human(actions["human"])
            if self.human_external:
                self._base.human.set_next(her)
        a_r, message = self._base.robot_action(int(index))
        observation, reward, terminated, truncated, info = self.env.step(a_r, message, robot)
        self.last_record = info["record"]
        live = self.agents
        if terminated or truncated:
            self.agents = []
        infos = {a: {} for a in live}
        if "robot" in infos and self.agents:
            infos["robot"]["action_mask"] = self._mask()
        return (
            self._observations(observation, live),
            {a: float(reward) for a in live},
            {a: bool(terminated) for a in live},
            {a: bool(truncated) for a in live},
            infos,
        )

    def _human(self, action) -> tuple[int, int]:
        space = self.action_spaces["human"]
        if not (isinstance(action, dict) and space.contains(action)):
            raise BadInput(
                f"expected {{'action': 0..{space['action'].n - 1}, 'utterance': "
                f"0..{space['utterance'].n - 1} ({space['utterance'].n - 1}: silence)}}, "
                f"got {action!r}",
                field="actions['human']",
            )
        utterance = int(action["utterance"])
        silent = utterance == len(self._base.utterance_names)
        return self._base.human_action(int(action["action"]), None if silent else utterance)

    def _mask(self) -> np.ndarray:
        return np.asarray(self._base.robot_action_mask(), dtype=np.int8)

    def _observations(self, observation, agents=AGENTS) -> dict:
        seen = self._base.observe(observation)
        return {a: dict(seen) for a in agents}

    def close(self) -> None:
        self.env.close()
