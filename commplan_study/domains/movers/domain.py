"""Movers behind `domains.base.Domain`: its models are `planner.movers`'s, its person
`simulated.SimulatedMover`, its robot's model learned from `demonstrations`, its trial
`trial.MoversEnv`. Registered as `[task] domain = "movers"` by one line of
`commplan_study.domains.DOMAINS`."""

from __future__ import annotations

from commplan_study.domains.base import Domain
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

    def robot_settings(self, protocol):
        from planner.movers.human_model import HumanModelParams
        from planner.movers.settings import MoversRobotSettings
        from planner.solver.settings import Budget, DespotSettings

        p, hm = protocol.settings.planner, protocol.settings.human_model
        if hm.model is not None:
            raise BadInput(
                "Movers learns the robot's model from its own demonstrations; a model file is "
                "not read",
                field="human_model.model",
            )
        # the kitchen's own settings, which Movers has not: refused rather than ignored
        unsupported = {
            "planner.cost": (p.cost, None),
            "planner.hand_crafted_ask_once": (p.hand_crafted_ask_once, False),
            "planner.hand_crafted_inform_once": (p.hand_crafted_inform_once, False),
            "robot.personalise": (protocol.settings.robot.personalise, "none"),
            "human_model.untrained_prior": (hm.untrained_prior, "uniform"),
        }
        for name, (value, default) in unsupported.items():
            if value != default:
                raise BadInput(
                    f"Movers has no such setting (the kitchen's); expected {default!r}, got "
                    f"{value!r}",
                    field=name,
                )
        return MoversRobotSettings(
            despot=DespotSettings(
                K=p.scenarios,
                D=p.depth,
                lam=p.regularization,
                xi=p.target_gap,
                budget=Budget(trials=p.budget.trials, time_s=p.budget.time_s),
            ),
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

        if model_path is not None:
            raise BadInput("Movers reads no model file", field="human_model.model")
        if human_model is None and condition != "default":
            human_model = learned_model(task, comm_model, settings.human_model)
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

    def population(self, protocol):
        from commplan_study.domains.movers.simulated import MoverPopulation

        section = protocol.settings.population
        return MoverPopulation(**{name: getattr(section, name) for name in POPULATION_FIELDS})

    def simulated_human(self, task, comm_model, person):
        from commplan_study.domains.movers.simulated import SimulatedMover

        return SimulatedMover(task, person, comm_model)

    def recorded_human(self, task, path):
        raise BadInput(
            f"{path}: Movers has no reader of recorded people yet (not built)", field="human"
        )

    def log_scene(self, metadata: dict):
        from commplan_study.domains.movers.log_scene import MoversScene

        return MoversScene(metadata)

    def env(self, task, comm_model, human, *, max_steps, hold_retreat_steps=None):
        from commplan_study.domains.movers.trial import MoversEnv

        if hold_retreat_steps is not None:
            raise BadInput("Movers has no arm to hold", field="live.hold_retreat_steps")
        return MoversEnv(task, comm_model, human, max_steps=max_steps)


DOMAIN = Movers()
