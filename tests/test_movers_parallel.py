"""Each domain's trial environment is a PettingZoo ParallelEnv: a Movers trial through
`trial.parallel.ParallelTrialEnv` passes PettingZoo's own API test with her simulated inside
and driven from outside, and the Silent robot driven through it gives the trial loop's
rewards step for step on the same seed."""

from __future__ import annotations


from parallel_checks import observation, strict_api_test

from commplan_study.assembly import assemble
from commplan_study.design.protocol import load_protocol
from commplan_study.domains.movers.trial import MoversEnv
from commplan_study.trial.parallel import ExternalHuman, ParallelTrialEnv
from planner.movers import comm

SEED = 6


def _assembly():
    return assemble(load_protocol("movers"))


def test_a_movers_trial_passes_the_api_test_with_her_inside_and_from_outside():
    a = _assembly()
    person = a.simulated_human(a.person(a.protocol.settings.pilot.seed, 1))
    inside = ParallelTrialEnv(MoversEnv(a.task, a.comm, person, max_steps=80))
    assert not inside.human_external
    strict_api_test(inside)
    outside = ParallelTrialEnv(MoversEnv(a.task, a.comm, ExternalHuman(), max_steps=80))
    assert outside.human_external
    strict_api_test(outside)


def test_a_robot_through_the_parallel_env_gets_the_trial_loops_rewards():
    """CommPlan's moves and messages (the A_RC half of the index) through the ParallelEnv: the
    same trial as the trial loop's on the same seed, reward for reward."""
    a = _assembly()
    k, pilot = 1, a.protocol.settings.pilot.seed  # a person and seed at which CommPlan talks
    records: list[dict] = []
    summary = a.run(
        a.robot("CommPlan"), a.simulated_human(a.person(pilot, k)), SEED, on_step=records.append
    )
    env = ParallelTrialEnv(
        MoversEnv(a.task, a.comm, a.simulated_human(a.person(pilot, k)), max_steps=600)
    )
    policy = a.robot("CommPlan")
    seen, infos = env.reset(seed=SEED)
    policy.reset(observation(env, seen["robot"]), infos["robot"]["policy_rng"])
    n_task = env._base.robot_action_names.index(comm.ROBOT_MESSAGES[0])
    rewards = []
    while env.agents:
        decision = policy.act(observation(env, seen["robot"]))
        index = (
            decision.robot_action
            if decision.message == comm.NO_MESSAGE
            else n_task + decision.message
        )
        assert infos["robot"]["action_mask"][index] == 1
        seen, reward, _, _, infos = env.step({"robot": index})
        assert reward["human"] == reward["robot"]
        rewards.append(reward["robot"])
        policy.update(observation(env, seen["robot"]))
    assert rewards == [r["reward"]["total"] for r in records]
    assert len(rewards) == summary["steps"] and summary["completed"]
    assert summary["n_robot_comm"] > 0  # the message half of the index was exercised
