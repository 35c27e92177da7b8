"""Movers behind `domain.Domain`: its models are `planner.movers`'s, its person
`simulated.SimulatedMover`, its robot's model learned from `demonstrations`, its trial
`trial.MoversEnv`. Registered as `[task] domain = "movers"` by one line of
`commplan_study.registry.BUILTIN_DOMAINS`."""

from __future__ import annotations

from commplan_study.domain import Domain
from commplan_study.domains.movers.schema import POPULATION_FIELDS
from commplan_study.errors import BadInput
from planner.movers.policies import CONDITIONS


class Movers(Domain):
    name = "movers"
    conditions = CONDITIONS

    def task(self, protocol):
        from planner.movers.task import MoversParams, MoversTask

        t = protocol.settings.task
        return MoversTask.build(MoversParams(timestep_s=t.timestep_s, lottery=t.lottery))

    def comm(self, protocol):
        from planner.movers.comm import CommModel, CommParams

        c = protocol.settings.communication
        params = CommParams(
            rho_a=c.rho_a,
            rho_b=c.rho_b,
            h_rc_s=c.h_rc_s,
            commitment_bonus=c.commitment_bonus,
            commitment_penalty=c.commitment_penalty,
        )
        return CommModel(params, timestep_s=protocol.settings.task.timestep_s)

    def model_info(self, task, comm_model) -> dict:
        from planner.movers.comm import ROBOT_MESSAGES
        from planner.movers.task import N_ACTIONS, N_SUBGOALS

        return {
            "mmdp_states": task.n_states,
            "comm_states": comm_model.n_states,
            "subgoals": N_SUBGOALS,
            "pomdp_states": task.n_states * comm_model.n_states * N_SUBGOALS,
            "human_actions": N_ACTIONS,
            "robot_actions": N_ACTIONS,  # the robot is the second mover: the same moves
            "robot_messages": len(ROBOT_MESSAGES),
            "pomdp_actions": N_ACTIONS + len(ROBOT_MESSAGES),
            "timestep_s": task.params.timestep_s,
        }

    def robot_settings(self, protocol):
        from planner.movers.human_model import HumanModelParams
        from planner.movers.settings import MoversRobotSettings

        p, hm = protocol.settings.planner, protocol.settings.human_model
        # the kitchen's own settings, which Movers has not: refused rather than ignored
        unsupported = {
            "planner.cost": (p.cost, None),
            "planner.hand_crafted_ask_once": (p.hand_crafted_ask_once, False),
            "planner.hand_crafted_inform_once": (p.hand_crafted_inform_once, False),
            "robot.personalise": (protocol.settings.robot.personalise, "none"),
        }  # (`[human_model] untrained_prior`, the kitchen's, is not in Movers' table at all)
        for name, (value, default) in unsupported.items():
            if value != default:
                raise BadInput(
                    f"Movers has no such setting (the kitchen's); expected {default!r}, got "
                    f"{value!r}",
                    field=name,
                )
        return MoversRobotSettings(
            despot=p.despot(),
            ambiguity=p.hand_crafted_ask_below,
            prefer_default=p.prefer_default,
            message_margin=p.message_margin,
            human_model=HumanModelParams(
                p_c1=hm.p_c1,
                p_c2=hm.p_c2,
                p_r=hm.p_r,
                p_t=hm.p_t,
                p_a=hm.p_a,
                listen_slowdown=hm.listen_slowdown,
            ),
        )

    def robot(self, condition, task, comm_model, settings, *, human_model=None, model_path=None):
        from commplan_study.domains.movers.demonstrations import learned_model
        from planner.movers.policies import make_policy

        if human_model is None and condition != "default":
            # the model file `[human_model] model` names (a pipeline's learned one), else the
            # model of the embedded demonstrations
            path = None if model_path is None else str(model_path)
            human_model = learned_model(
                task,
                comm_model,
                settings.human_model,
                path=path,
                sha256=None if path is None else _sha256(path),
            )
        return make_policy(
            condition,
            task,
            comm_model,
            human_model,
            settings.despot,
            ambiguity=settings.ambiguity,
            prefer_default=settings.prefer_default,
            message_margin=settings.message_margin,
        )

    # --- the pipeline: demonstrations -> the model file -> the study -> its replay ----------
    @property
    def demonstrations(self) -> dict:
        from commplan_study.domains.movers.demonstrations import (
            DEMONSTRATOR_SEED,
            N_DEMONSTRATIONS,
        )

        return {"people": N_DEMONSTRATIONS, "seed": DEMONSTRATOR_SEED}

    def departures(self, protocol) -> list[dict]:
        """Her ranged parameters (the generic list), each with the conditions it touches
        (`simulated.TOUCHES`)."""
        from commplan_study.domains.movers.simulated import TOUCHES

        return [{**r, "touches": TOUCHES[r["name"]]} for r in super().departures(protocol)]

    def record_demonstrations(self, out, **demos):
        from commplan_study.domains.movers.demonstrations import record_demonstrations

        return record_demonstrations(out, **demos)

    def learning_options(self) -> dict:
        """`demos` records her demonstrations (people, their seed; one trial each, every step
        labelled); `learn` is not one of its commands (`replicate` learns its model)."""
        from commplan_study.domains.movers.demonstrations import DEMO_CONDITION

        return {
            "demos": dict(self.demonstrations),
            "condition": DEMO_CONDITION,
            "learn": {},
            "choices": {},
            "columns": (),
        }

    def learn_model(self, demonstrations, path, demos):
        from commplan_study.domains.movers.demonstrations import learn_model_file

        return learn_model_file(demonstrations, path, demos)

    def rerun_scene(self):
        from commplan_study.domains.movers.replay import make_blueprint, send_trial

        return send_trial, make_blueprint

    def population(self, protocol):
        from commplan_study.domains.movers.simulated import MoverPopulation

        section = protocol.settings.population
        return MoverPopulation(**{name: getattr(section, name) for name in POPULATION_FIELDS})

    def simulated_human(self, task, comm_model, person):
        from commplan_study.domains.movers.simulated import SimulatedMover

        return SimulatedMover(task, person, comm_model)

    def recorded_human(self, task, path):
        from commplan_study.domains.movers.recorded import RecordedMover, load_recording

        return RecordedMover(task, load_recording(path))

    def message_kinds(self) -> dict[str, str]:
        from planner.movers.comm import MESSAGE_TYPE, ROBOT_MESSAGES

        return dict(zip(ROBOT_MESSAGES, MESSAGE_TYPE))

    def log_scene(self, metadata: dict):
        from commplan_study.domains.movers.log_scene import MoversScene

        return MoversScene(metadata)

    # --- a session with a person (`live`: her keys, her page's grid) -------------------------
    live_scene = ("commplan_study.domains.movers", "movers.js")  # beside this module
    live_answers = 4  # "I'm going for box 1..3", "I'm taking it to the truck" (SUBGOALS)
    live_protocol = "movers-live"

    def live_config(self, protocol) -> dict:
        from commplan_study.domains.movers.live import page_config

        return page_config(self.task(protocol))

    def live_state(self, task, s, message):
        from commplan_study.domains.movers.live import page_state

        return page_state(task, s, message)

    def live_human(self, task, channel, live):
        from commplan_study.domains.movers.live import LiveMover

        return LiveMover(task, channel)

    def live_fallback(self, task, s):
        return int(task.default_action[s])  # the POMDP's move of a robot that speaks

    @property
    def max_steps(self) -> int:
        from commplan_study.domains.movers.trial import DEFAULT_MAX_STEPS

        return DEFAULT_MAX_STEPS

    def env(self, task, comm_model, human, *, max_steps, hold_retreat_steps=None):
        from commplan_study.domains.movers.trial import MoversEnv

        if hold_retreat_steps is not None:
            raise BadInput("Movers has no arm to hold", field="live.hold_retreat_steps")
        return MoversEnv(task, comm_model, human, max_steps=max_steps)


DOMAIN = Movers()


def _sha256(path: str) -> str:
    from commplan_study.errors import BadInput
    from commplan_study.files import sha256_file

    try:
        return sha256_file(path)
    except OSError as exc:
        raise BadInput(
            f"{path}: cannot read the model file ({exc.strerror})", field="human_model.model"
        ) from None
