"""The planned robots of every domain (Sec. 7-8): DESPOT on the derived POMDP
(`planner.pomdp.DerivedPOMDP`) with the exact belief over x_H.

`PlannedPolicy` is Silent (A_RC empty, it never talks), CommPlan (actions and messages planned
jointly) and the Oracle (told x_H each step: a reference for what partial observability costs,
not a condition); a domain's Hand-crafted robot is a `PlannedPolicy` that plans as Silent and
adds the domain's rules. `SubgoalUpdater` is the belief they keep, behind
`planner.solver.belief.BeliefUpdater`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from planner.robot import Decision, Observation
from planner.solver.settings import DespotSettings


class Belief(NamedTuple):
    """The robot's belief: s and s_RC are observed, x_H is not."""

    state: int
    comm_state: int
    subgoal: np.ndarray  # Pr over the model's latent values: x_H (SUBGOALS), or (theta, x_H)


class SubgoalUpdater:
    """The planned robots' `planner.solver.belief.BeliefUpdater`: exact Bayes over x_H with the
    robot's model of the human (`human_model.belief_update`), in the communication context its
    message made.
    `action` is the robot's (a_R, a_RC) of the step, `observation` the next `Observation`."""

    def __init__(self, human_model, comm_model):
        self.human_model, self.comm_model = human_model, comm_model

    def initial(self, observation: Observation) -> Belief:
        return Belief(
            observation.state,
            observation.comm_state,
            np.asarray(self.human_model.b_x0, dtype=float).copy(),
        )

    def update(self, belief: Belief, action: tuple[int, int], observation: Observation) -> Belief:
        _, message = action
        s = np.array([belief.state])
        heard = self.comm_model.apply_message(np.array([belief.comm_state]), np.array([message]))
        subgoal = self.human_model.belief_update(
            belief.subgoal[None, :],
            s,
            heard,
            np.array([observation.human_action]),
            np.array([observation.utterance]),
            np.array([message]),
        )[0]
        return Belief(observation.state, observation.comm_state, subgoal)


class PlannedPolicy:
    """The robot of the study conditions: DESPOT on the derived POMDP, exact belief over x_H.

    Silent plans with A_RC empty and never talks; CommPlan plans actions and messages jointly;
    an Oracle is told x_H each step (a reference for what partial observability costs, not a
    condition). `settings` (default: the solver's) give K and the budget: trials (search
    effort: the same seed gives the same decision on any machine) or time_s (wall clock, live
    sessions).
    """

    def __init__(
        self,
        name: str,
        pomdp,
        solver,
        *,
        settings: DespotSettings | None = None,
        oracle: bool = False,
    ):
        settings = settings or solver.settings
        self.name, self.pomdp, self.solver = name, pomdp, solver
        self.human_model = pomdp.human_model
        self.updater = SubgoalUpdater(pomdp.human_model, pomdp.comm)
        # a wall-clock budget covers the search (`Budget.search_s`), the particle draw and
        # the belief update that follows the decision
        self.budget, self.K, self.oracle = settings.budget, int(settings.K), oracle
        if solver is not None:
            self._warm_up()

    @property
    def search_budget_s(self) -> float | None:
        """The seconds a decision's search may take (None: an effort budget)."""
        return self.budget.search_s

    def _warm_up(self) -> None:
        """Compile the solver's and the model's kernels now, not in the first decision of a trial."""
        task = self.pomdp.task
        rng = np.random.default_rng(0)
        particles = self.pomdp.particles(
            task.start, self.pomdp.comm.initial, self.human_model.b_x0, 4, rng
        )
        self.solver.plan(particles, rng, trials=1)
        if self.budget.time_s is not None:  # a wall-clock planner: no page's first touch in a step
            self.solver.prefault(self.K, particles.reshape(len(particles), -1).shape[1])

    def reset(self, observation: Observation, rng: np.random.Generator) -> None:
        self.rng = rng
        self.belief = self.updater.initial(observation).subgoal
        self._last = None

    def _plan(self, observation: Observation):
        s, s_rc = observation.state, observation.comm_state
        if self.oracle and observation.true_subgoal is not None:
            self.belief = self._told(observation.true_subgoal)
        particles = self.pomdp.particles(s, s_rc, self.belief, self.K, self.rng)
        action, stats = self.solver.plan(particles, self.rng, **self.budget.search)
        a_r, msg = self.pomdp.split_action(action, np.array([s]))
        return int(a_r[0]), int(msg), stats

    def _told(self, x: int) -> np.ndarray:
        """The belief once x_H = x is known: the latent values with subgoal x, weighted by the
        belief (a typed model keeps its posterior over theta); the untyped one-hot as before."""
        sub = self.human_model.subgoal_of
        if np.array_equal(sub, np.arange(len(self.belief))):
            return np.eye(len(self.belief))[x]
        on = sub == x
        b = np.where(on, self.belief, 0.0)
        return b / b.sum() if b.sum() > 0 else on / on.sum()

    @property
    def subgoal_belief(self) -> np.ndarray:
        """Pr(x_H): the belief's marginal over the subgoals (the belief itself, untyped)."""
        return self.human_model.subgoal_marginal(self.belief)

    def act(self, observation: Observation) -> Decision:
        a_r, msg, stats = self._plan(observation)
        return self._decide(observation, a_r, msg, stats)

    def _decide(self, observation, a_r, msg, stats) -> Decision:
        self.skip(observation)
        return Decision(
            a_r,
            msg,
            belief=self.subgoal_belief.copy(),
            theta_belief=self.human_model.theta_record(self.belief),
            stats=stats.record(),
        )

    def skip(self, observation: Observation) -> None:
        """A step this policy does not decide (a live step whose request came too late to plan,
        `web.planner_process`): keep its s and s_RC for the belief update that follows."""
        self._last = (observation.state, observation.comm_state)

    def update(self, observation: Observation) -> None:
        if self._last is None or observation.human_action is None:
            return
        # what the robot did and said, which is not what it planned when a live step's decision
        # missed its deadline (web.planner_process)
        s, s_rc = self._last
        done = (observation.robot_action, observation.message)
        self.belief = self.updater.update(Belief(s, s_rc, self.belief), done, observation).subgoal
