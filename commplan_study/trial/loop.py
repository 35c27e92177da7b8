"""`run_trial`: a robot policy in its domain's trial environment, for one trial, and the log's
`trial` metadata. Generic: the environment and the step limit are the task's domain's
(`domain.Domain.env`, `max_steps`)."""

from __future__ import annotations

import time

from commplan_study import __version__, registry
from commplan_study.humans.base import HumanSource
from commplan_study.log import TrialLogWriter, summarize_steps, timing_summary
from commplan_study.trial.wrappers import RealTimePacing, TrialLogging
from planner.robot import Decision, Policy


def run_trial(
    task,
    comm_model,
    policy: Policy,
    human: HumanSource,
    seed: int,
    *,
    writer: TrialLogWriter | None = None,
    max_steps: int | None = None,
    pace_s: float | None = None,
    progress=None,
    on_step=None,
    on_log_open=None,
    timing=None,
    hold_retreat_steps: int | None = None,
    make_env=None,
) -> dict:
    """Run one trial and return its summary. `writer` logs it as it runs; `pace_s` paces steps in
    wall time (live sessions), and then the log and the summary also get the measured wall clock
    (`log.timing_summary`); `progress(n)` is called after each of the n steps, `on_step(record)`
    with each step's record once it is logged (a live participant's page). A live session's
    hooks: `on_log_open(log_event)` gets the function that writes an event into the log (her
    pauses and reloads), `timing()` what the summary's `timing` adds (her page's latency).
    `hold_retreat_steps`: the arm's hold limit (the kitchen's `domains.kitchen.trial`; None: the paper's
    arm). `max_steps`: the step limit (None: the task's domain's, `Domain.max_steps`).
    `make_env(task, comm_model, human, max_steps=, hold_retreat_steps=)`: the trial
    environment (None: the task's domain's, `Domain.env`)."""
    if make_env is None or max_steps is None:
        domain = registry.get(registry.of_task(task))
        make_env = make_env or domain.env
        max_steps = domain.max_steps if max_steps is None else max_steps
    env = logging = make_env(
        task, comm_model, human, max_steps=max_steps, hold_retreat_steps=hold_retreat_steps
    )
    if writer is not None:
        env = logging = TrialLogging(
            env, writer, flush_every_step=pace_s is not None, wall_clock=pace_s is not None
        )
    if pace_s is not None:
        env = RealTimePacing(env, pace_s)
    records: list[dict] = []
    try:
        observation, info = env.reset(seed)
        if on_log_open is not None and writer is not None:
            on_log_open(logging.log_event)
        policy.reset(observation, info["policy_rng"])
        ended = False
        while not ended:
            t0 = time.perf_counter()
            decision: Decision = policy.act(observation)
            planner = {
                "time_s": time.perf_counter() - t0,
                "effort": int(decision.stats.get("effort", 0)),
                **{k: v for k, v in decision.stats.items() if k != "effort"},
            }
            observation, _, terminated, truncated, info = env.step(
                decision.robot_action,
                decision.message,
                {
                    "belief": decision.belief,
                    "planner": planner,
                    # a typed robot's posterior over the person type (only then in the record)
                    **(
                        {}
                        if decision.theta_belief is None
                        else {"theta_belief": decision.theta_belief}
                    ),
                },
            )
            records.append(info["record"])
            if progress is not None:
                progress(len(records))
            if on_step is not None:
                on_step(info["record"])
            policy.update(observation)
            ended = terminated or truncated
    except BaseException:
        env.close()
        raise
    summary = summarize_steps(records, task.params.timestep_s)
    if writer is not None and pace_s is not None:
        summary["timing"] = {
            **timing_summary(records, logging.events),
            **(timing() if timing is not None else {}),
        }
    if writer is not None:
        logging.finish(summary)
    return summary


def comm_record(comm_model) -> dict:
    """The log's `comm` record: Eq. 1's parameters, and the step t_RC is counted in."""
    return {
        **{k: getattr(comm_model.params, k) for k in comm_model.params.__dataclass_fields__},
        "timestep_s": comm_model.timestep_s,
    }


def trial_metadata(
    *,
    condition: str,
    seed: int,
    task,
    comm_model,
    human: HumanSource,
    study: str = "",
    participant: str = "",
    repetition: int = 1,
    position: int = 1,
    training: bool = False,
    protocol_sha256: str | None = None,
    planner_settings: dict | None = None,
    personal: dict | None = None,
) -> dict:
    """The `trial` metadata record of log schema v1. `protocol_sha256` is None for a trial run
    with the package's defaults rather than a protocol; `planner_settings` are those its planner ran with (None: no planner);
    `personal`: the record of her robot's personal model (domains.kitchen.learning.personalise, with its
    sha256), only in a personalised trial (an older log has no such key)."""
    extra = {} if personal is None else {"personal": personal}
    return {
        "study": study,
        "participant": participant,
        "condition": condition,
        "repetition": repetition,
        "position": position,
        "training": training,
        "seed": seed,
        "human_source": human.source,
        "human": human.describe(),
        "protocol_sha256": protocol_sha256,
        "planner_settings": planner_settings,
        "package_version": __version__,
        "timestep_s": task.params.timestep_s,
        "task": task.info(),
        "comm": comm_record(comm_model),
        **extra,
    }
