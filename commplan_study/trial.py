"""One trial: the step of DESIGN.md, logged as it runs.

    policy.act(observation) -> (a_R, a_RC)
    human.act(state, s_RC, a_RC) -> (a_H, a_HC)
    task: s' ~ T(.|s, a_H, a_R), task reward, collision / safety stop
    comm cost and commitment reward, s_RC update, policy.update(next observation)
    log.write(step record)

A trial ends when all four meals are done (terminated) or at the step limit (truncated: then it
is not completed). Randomness: one generator from the trial seed, split into independent streams
for the task, the human and the policy, so a policy that draws more or fewer numbers cannot change
what the human or the task do.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from commplan_study import __version__
from commplan_study.errors import BadInput
from commplan_study.log import TrialLogWriter, summarize_steps
from planner import comm
from planner.policies import Decision, GreedyNoComm, Observation, Policy
from planner.task import (COOKED_AT_L1, COOKED_AT_L2, HAVE_INGREDIENTS, HUMAN_ACTIONS, LANDMARKS,
                          POUR, ROBOT_ACTIONS, KitchenTask)

DEFAULT_MAX_STEPS = 1500  # 450 s: three times the paper's slowest mean task time


def available_conditions() -> list[str]:
    """The study conditions of Sec. 8, the Oracle reference, and the placeholder greedy robot."""
    return ["Silent", "Hand-crafted", "CommPlan", "Oracle", "greedy"]


# planner settings a protocol can set (DESPOT, Sec. 7): the reference's K, D, lambda and xi; the
# effort budget keeps trials reproducible and is what a 0.3 s search achieves (`bench planner`)
DEFAULT_PLANNER = {"scenarios": 500, "depth": 90, "lam": 0.0, "xi": 0.95, "discount": 1.0,
                   "budget": {"trials": 60}, "ambiguity": 0.35, "prefer_default": 0.5,
                   "message_margin": 0.5}


def make_policy(condition: str, task: KitchenTask, comm_model: comm.CommModel,
                settings: dict | None = None, human_model=None) -> Policy:
    """The robot of `condition`. `settings` overrides DEFAULT_PLANNER; `human_model` is the robot's
    model of the human (default: the embedded default interim model + compliance + response)."""
    if condition == "greedy":
        return GreedyNoComm(task)
    if condition not in available_conditions():
        raise BadInput(f"--condition: unknown condition {condition!r}; expected one of "
                       f"{', '.join(available_conditions())}")
    from planner.despot import Despot
    from planner.policies import HandCrafted, PlannedPolicy
    from planner.pomdp import KitchenPOMDP

    cfg = {**DEFAULT_PLANNER, **(settings or {})}
    if human_model is None:
        from commplan_study import models

        human_model = models.default_human_model(tuple(sorted(cfg.get("human_model", {}).items())))
    messages = tuple(range(len(comm.ROBOT_MESSAGES))) if condition == "CommPlan" else ()
    pomdp = KitchenPOMDP(task, comm_model, human_model, discount=cfg["discount"], messages=messages)
    # a message must beat the default (silent) action by `message_margin`, a task action by
    # `prefer_default`: a message's cost is certain, its gain a K-scenario estimate
    margin = [cfg["prefer_default"]] * len(ROBOT_ACTIONS) + [cfg["message_margin"]] * len(messages)
    solver = Despot(pomdp, n_scenarios=cfg["scenarios"], depth=cfg["depth"], lam=cfg["lam"],
                    xi=cfg["xi"], rollout_depth=0, prefer_default=cfg["prefer_default"],
                    action_margin=margin)
    kw = dict(budget=cfg["budget"], n_scenarios=cfg["scenarios"])
    if condition == "Hand-crafted":
        return HandCrafted(condition, pomdp, solver, ambiguity=cfg["ambiguity"], **kw)
    return PlannedPolicy(condition, pomdp, solver, oracle=condition == "Oracle", **kw)


@dataclass
class StepOutcome:
    record: dict
    next_state: int
    next_comm_state: int
    terminated: bool


def _human_activity(task: KitchenTask, s: int, s2: int, a_h: int) -> str:
    if task.human_cell[s2] != task.human_cell[s]:
        return "moving"
    at_landmark = int(task.human_cell[s]) in {task.landmark_cell[k] for k in LANDMARKS[:5]}
    return "working" if a_h == 0 and at_landmark else "idle"


def _robot_activity(task: KitchenTask, s: int, s2: int, a_r: int) -> str:
    if a_r == POUR and task.p_finish[s, a_r] > 0:
        return "refilling" if task.robot_at_landmark(s) == 5 else "pouring"
    return "moving" if task.robot_pos[s2] != task.robot_pos[s] else "idle"


def _finished_activity(task: KitchenTask, s: int, s2: int) -> int:
    """Landmark index where the robot finished a pour or refill in s -> s2, else -1."""
    new = int(task.cups_mask[s2]) & ~int(task.cups_mask[s])
    if new:
        return int(new.bit_length() - 1)
    if task.pitcher[s2] > task.pitcher[s]:
        return 5
    return -1


def _cooked(task: KitchenTask, s: int, s2: int) -> bool:
    return int(task.stage(s)) == HAVE_INGREDIENTS and int(task.stage(s2)) in (COOKED_AT_L1, COOKED_AT_L2)


def run_trial(task: KitchenTask, comm_model: comm.CommModel, policy: Policy, human, seed: int, *,
              writer: TrialLogWriter | None = None, max_steps: int = DEFAULT_MAX_STEPS,
              pace_s: float | None = None, progress=None) -> dict:
    """Run one trial and return its summary. `pace_s` paces steps in wall time (live sessions)."""
    if seed < 0:
        raise BadInput(f"--seed: must be a non-negative integer, got {seed}")
    task_rng, human_rng, policy_rng = np.random.default_rng(seed).spawn(3)
    # Common random numbers for the arm, as for the participant: the n-th pour or refill of a
    # trial draws its per-step finishing uniforms from its own stream (task_rng's n-th child), so
    # in every condition it finishes after the same number of steps of work. With one shared
    # stream a pour's geometric duration (mean 24, sd 23.5 steps) was drawn afresh per condition
    # and swamped the paired differences.
    arm_streams: list[np.random.Generator] = []
    n_finished = 0
    dt = task.params.timestep_s
    s, s_rc = task.start, comm_model.initial
    human.reset(human_rng)
    truth = getattr(human, "true_subgoal", lambda: None)
    obs = Observation(step=0, state=s, comm_state=s_rc, true_subgoal=truth())
    policy.reset(obs, policy_rng)
    records: list[dict] = []
    next_tick = time.monotonic()
    try:
        for k in range(max_steps):
            t0 = time.perf_counter()
            decision: Decision = policy.act(obs)
            plan_s = time.perf_counter() - t0
            a_r, msg = int(decision.robot_action), int(decision.message)
            subgoal = truth()
            a_h, utter = human.act(s, s_rc, msg)
            u = 1.0  # not working on a pour or refill: nothing can finish
            if task.p_finish[s, a_r] > 0:
                while len(arm_streams) <= n_finished:
                    arm_streams.extend(task_rng.spawn(1))
                u = arm_streams[n_finished].random()
            s2 = int(task.sample_next(np.array([s]), np.array([a_h]), np.array([a_r]),
                                      np.array([u]))[0])
            finished = _finished_activity(task, s, s2)
            n_finished += finished >= 0
            cost = float(comm_model.cost(s_rc, msg))
            s_rc2, bonus = comm_model.step(s_rc, msg, finished, _cooked(task, s, s2))
            s_rc2 = int(s_rc2)
            r_task = float(task.reward[s, a_h, a_r])
            r_comm = cost + float(bonus)
            terminated = bool(task.done[s2])
            rec = {
                "step": k,
                "t_s": round(k * dt, 9),
                "state": task.describe(s),
                "next_state": s2,
                "human": {"action": HUMAN_ACTIONS[a_h],
                          "utterance": None if utter < 0 else comm.SUBGOALS[utter],
                          "subgoal": None if subgoal is None else comm.SUBGOALS[subgoal],
                          "activity": _human_activity(task, s, s2, a_h)},
                "robot": {"action": ROBOT_ACTIONS[a_r],
                          "message": None if msg < 0 else comm.ROBOT_MESSAGES[msg],
                          "activity": _robot_activity(task, s, s2, a_r)},
                "comm_state": comm_model.describe(s_rc),
                "belief": None if decision.belief is None else {
                    g: float(p) for g, p in zip(comm.SUBGOALS, decision.belief)},
                "reward": {"task": r_task, "comm": r_comm, "total": r_task + r_comm},
                "collision": bool(task.collision[s, a_h, a_r]),
                "safety_stop": bool(task.safety_stop[s, a_r]),
                "terminated": terminated,
                "planner": {"time_s": plan_s, "effort": int(decision.stats.get("effort", 0)),
                            **{k2: v for k2, v in decision.stats.items() if k2 != "effort"}},
            }
            records.append(rec)
            if writer is not None:
                if msg >= 0:
                    writer.write_utterance(k * dt, "robot", comm.MESSAGE_TEXT[msg])
                if utter >= 0:
                    writer.write_utterance(k * dt, "human", comm.utterance_text(utter))
                writer.write_step(rec, flush=pace_s is not None)
            if progress is not None:
                progress(k + 1)
            s, s_rc = s2, s_rc2
            obs = Observation(step=k + 1, state=s, comm_state=s_rc, human_action=a_h,
                              utterance=utter, robot_action=a_r, message=msg, true_subgoal=truth())
            policy.update(obs)
            if terminated:
                break
            if pace_s is not None:
                next_tick += pace_s
                time.sleep(max(0.0, next_tick - time.monotonic()))
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    summary = summarize_steps(records, dt)
    if writer is not None:
        writer.finish(summary, len(records) * dt)
    return summary


def trial_metadata(*, condition: str, seed: int, task: KitchenTask, comm_model: comm.CommModel,
                   human, study: str = "", participant: str = "", repetition: int = 1,
                   position: int = 1, training: bool = False, protocol_sha256: str = "",
                   planner_settings: dict | None = None) -> dict:
    """The `trial` metadata record of log schema v1."""
    return {
        "study": study,
        "participant": participant,
        "condition": condition,
        "repetition": repetition,
        "position": position,
        "training": training,
        "seed": seed,
        "human_source": getattr(human, "source", "unknown"),
        "human": human.describe() if hasattr(human, "describe") else {},
        "protocol_sha256": protocol_sha256,
        "planner_settings": planner_settings or {},
        "package_version": __version__,
        "timestep_s": task.params.timestep_s,
        "task": task.info(),
        "comm": {k: getattr(comm_model.params, k) for k in comm_model.params.__dataclass_fields__},
    }
