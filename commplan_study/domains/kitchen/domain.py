"""The kitchen behind `domain.Domain`: its models are `planner.kitchen`'s, its person
`domains.kitchen.simulated`'s, its robots `conditions.make_policy`'s (Hand-crafted's rules are the
kitchen's, `planner.kitchen.policies.HandCrafted`), and its robot can be personalised to each
person (`domains.kitchen.learning.personalise`: a probe training trial, an online person type)."""

from __future__ import annotations

from pathlib import Path

from commplan_study.domains.kitchen import models
from commplan_study.domain import Domain
from commplan_study.domains.kitchen import settings
from commplan_study.domains.kitchen.schema import POPULATION_FIELDS
from commplan_study.errors import BadInput
from commplan_study.vocabulary import CONDITIONS, NEEDS_TRUE_PARAMS, PROBED


class Kitchen(Domain):
    name = "kitchen"
    conditions = CONDITIONS
    paper_task = True  # the paper's kitchen: its Table 1 stands beside a study's

    def task(self, protocol):
        return models.default_task(settings.task_params(protocol))

    def comm(self, protocol):
        return models.default_comm(
            settings.comm_params(protocol), protocol.settings.task.timestep_s
        )

    def model_info(self, task, comm_model) -> dict:
        from planner.kitchen import comm
        from planner.kitchen.task import HUMAN_ACTIONS, ROBOT_ACTIONS

        return {
            "mmdp_states": task.n_states,
            "comm_states": comm_model.n_states,
            "subgoals": len(comm.SUBGOALS),
            "pomdp_states": task.n_states * comm_model.n_states * len(comm.SUBGOALS),
            "human_actions": len(HUMAN_ACTIONS),
            "robot_actions": len(ROBOT_ACTIONS),
            "robot_messages": len(comm.ROBOT_MESSAGES),
            "pomdp_actions": len(ROBOT_ACTIONS) + len(comm.ROBOT_MESSAGES),
            "timestep_s": task.params.timestep_s,
        }

    def robot_settings(self, protocol):
        return settings.robot_settings(protocol)

    def robot(self, condition, task, comm_model, settings, *, human_model=None, model_path=None):
        from commplan_study.domains.kitchen.conditions import make_policy

        return make_policy(
            condition, task, comm_model, settings, human_model=human_model, model_path=model_path
        )

    def study_robot(
        self, protocol, trial, task, comm_model, settings, human, personal, *, model_path=None
    ):
        """A personalised protocol's training trial is the probe (`[robot.probe]`); after it
        every condition plans with her model (`personal`), or with the online model
        (`personalise = "online"`); Oracle-params with her own parameters."""
        from commplan_study.domains.kitchen.conditions import make_probe_policy
        from commplan_study.domains.kitchen.learning.personalise import (
            oracle_record,
            protocol_probe,
            robot_human_model,
        )

        if model_path is None:
            model_path = protocol.model_path()
        personalise = protocol.settings.robot.personalise
        if trial.condition in NEEDS_TRUE_PARAMS:
            personal = oracle_record(human.p, settings.human_model)
        if trial.training and personalise in PROBED:
            script = protocol_probe(protocol)
            policy = make_probe_policy(
                trial.condition, task, comm_model, settings, script, model_path=model_path
            )
            return policy, None
        model = robot_human_model(
            personalise, task, comm_model, settings.human_model, personal, model_path
        )
        policy = self.robot(
            trial.condition, task, comm_model, settings, human_model=model, model_path=model_path
        )
        return policy, personal

    def probe_record(self, protocol, task, records, **extra) -> dict:
        """Her p_c1, p_c2, p_r, p_t and side preference estimated from the probe
        (`domains.kitchen.learning.personalise.estimate`); probe+online: the online model's prior over the
        person types is the estimate's posterior."""
        from commplan_study.domains.kitchen.learning.personalise import (
            estimate,
            online_record,
            probe_record,
            protocol_priors,
            protocol_probe,
        )

        est = estimate(records, task, protocol_priors(protocol), protocol_probe(protocol))
        base = self.robot_settings(protocol).human_model
        if protocol.settings.robot.personalise == "probe+online":
            return online_record(est.chosen, est.priors, base, estimate=est.record(), **extra)
        return probe_record(est, base, **extra)

    def live_robot(self, protocol, condition, task, comm_model, settings):
        """`personalise = "online"`: the typed model, the same prior for everyone (a probe is
        refused live)."""
        from commplan_study.domains.kitchen.learning.personalise import robot_human_model

        model = robot_human_model(
            protocol.settings.robot.personalise,
            task,
            comm_model,
            settings.human_model,
            model_path=protocol.model_path(),
        )
        return self.robot(
            condition,
            task,
            comm_model,
            settings,
            human_model=model,
            model_path=protocol.model_path(),
        )

    def model_sha256(self, path) -> str:
        from commplan_study.domains.kitchen.learning.model_file import model_sha256

        return model_sha256(path)  # None: the embedded planner/kitchen/data model file

    def check_not_demonstrators(self, path, study_seed: int, participants, what: str) -> None:
        from commplan_study.domains.kitchen.learning.model_file import check_not_demonstrators

        check_not_demonstrators(path, study_seed, participants, what)

    def population(self, protocol):
        from commplan_study.domains.kitchen import simulated

        section = protocol.settings.population
        pop = simulated.Population(**{name: getattr(section, name) for name in POPULATION_FIELDS})
        if section.preset in ("model-response", "mirror"):
            return pop.model_response(protocol.settings.human_model.model_dump())
        return pop

    def departures(self, protocol) -> list[dict]:
        """The person's departures from the robot's model (`domains.kitchen.simulated.DEPARTURES`),
        each with the conditions it touches."""
        from commplan_study.domains.kitchen.simulated import departures_table

        return departures_table(self.population(protocol))

    def simulated_human(self, task, comm_model, person):
        from commplan_study.domains.kitchen.simulated import SimulatedHuman

        return SimulatedHuman(task, person, comm_model)

    def mirror_human(self, protocol, task, comm_model, settings):
        """`population.preset = "mirror"`: she is the robot's complete model
        (`domains.kitchen.model_sampled`), with the protocol's model file and task."""
        if not protocol.true_mirror:
            return None
        from commplan_study.domains.kitchen.model_sampled import ModelSampledHuman
        from commplan_study.domains.kitchen.learning.model_file import default_human_model
        from planner.kitchen.task import TaskParams

        path = protocol.model_path()
        model = default_human_model(
            settings.human_model,
            None if path is None else str(path),
            None if task.params == TaskParams() else task.params,
        )
        return ModelSampledHuman(task, model, comm_model)

    def recorded_human(self, task, path):
        from commplan_study.domains.kitchen.recorded import RecordedHuman, load_recording

        return RecordedHuman(task, load_recording(path))

    def message_kinds(self) -> dict[str, str]:
        from planner.kitchen.comm import MESSAGE_TYPE, ROBOT_MESSAGES

        return dict(zip(ROBOT_MESSAGES, MESSAGE_TYPE))

    def her_own_pace(self, task, comm_model, person, seed: int, max_steps: int) -> int | None:
        from commplan_study.domains.kitchen.bench import her_own_pace

        return her_own_pace(task, comm_model, person, seed, max_steps)

    def bench_planner(self, protocol, **options) -> dict:
        """Silent, Hand-crafted, CommPlan and the Oracle paired, CommPlan's latency, and
        pomdp_py's POMCP beside it (`domains.kitchen.bench`)."""
        from commplan_study.domains.kitchen.bench import bench_planner

        return bench_planner(protocol=protocol, **options)

    def personalise_benchmark(self):
        """The probe's recovery and the personalised robots paired
        (`domains.kitchen.personalise`)."""
        from commplan_study.domains.kitchen import personalise

        return personalise

    def rerun_scene(self):
        from commplan_study.domains.kitchen.replay import make_blueprint, send_trial

        return send_trial, make_blueprint

    def log_scene(self, metadata: dict):
        from commplan_study.domains.kitchen.log_scene import FoxgloveScene

        return FoxgloveScene(metadata)

    def log_scene_reference(self) -> list[str]:
        from commplan_study.domains.kitchen.log_scene import reference

        return reference()

    # --- a session with a person (`domains.kitchen.live`: her keys, her page's words) -----------------
    live_scene = ("commplan_study.web", "static/kitchen.js")
    live_answers = 5  # "I am going to L1" .. "L5"
    live_protocol = "hri2020-live"  # hri2020 with the wall-clock budget

    def live_config(self, protocol) -> dict:
        from commplan_study.domains.kitchen.live import page_text
        from planner.kitchen import comm

        tp = settings.task_params(protocol)
        return {
            "grid": list(tp.grid),
            "landmarks": {n: list(xy) for n, xy in tp.landmarks},
            "robot_home": list(tp.robot_home),
            "pitcher_capacity": tp.pitcher_capacity,
            "messages": {m: page_text(m) for m in comm.ROBOT_MESSAGES},
        }

    def live_state(self, task, s, message):
        from commplan_study.domains.kitchen.live import page_state

        return page_state(task, s, message)

    def live_human(self, task, channel, live):
        from commplan_study.domains.kitchen.live import LiveHuman

        return LiveHuman(task, channel, live)

    def live_fallback(self, task, s):
        return int(task.greedy_action[s])

    def first_run_work(self) -> list[str]:
        """The planner's bound tables, when none is cached yet (`BoundTables`: minutes)."""
        from planner.kitchen.bounds import bounds_cache

        return [] if any(bounds_cache().glob("bounds-*.npz")) else ["building bound tables"]

    @property
    def max_steps(self) -> int:
        from commplan_study.domains.kitchen.trial import DEFAULT_MAX_STEPS

        return DEFAULT_MAX_STEPS

    def env(self, task, comm_model, human, *, max_steps, hold_retreat_steps=None):
        from commplan_study.domains.kitchen.trial import KitchenEnv

        return KitchenEnv(
            task, comm_model, human, max_steps=max_steps, hold_retreat_steps=hold_retreat_steps
        )

    # the embedded model's demonstrations (the paper's data size, their own population seed)
    @property
    def demonstrations(self) -> dict:
        from commplan_study.domains.kitchen.learning.demonstrations import DEFAULT_DEMOS

        return dict(DEFAULT_DEMOS)

    def record_demonstrations(self, out: Path, **demos) -> list[Path]:
        from commplan_study.domains.kitchen.learning.demonstrations import record_demonstrations

        if "people" in demos:  # the interface's word; the library's: participants
            demos["participants"] = demos.pop("people")
        return record_demonstrations(out, **demos)

    def learning_options(self) -> dict:
        from commplan_study.domains.kitchen.learning.demonstrations import (
            DEFAULT_DEMOS,
            DEMO_CONDITION,
        )
        from commplan_study.domains.kitchen.learning.fitting import (
            DEFAULT_HELDOUT,
            DEFAULT_PRIOR,
            FIGURE_COLUMNS,
        )
        from planner.kitchen.human_model import DEFAULT_FEATURE_MAP, FEATURE_MAPS

        return {
            "demos": {
                "people": DEFAULT_DEMOS["participants"],
                "trials": DEFAULT_DEMOS["trials"],
                "seed": DEFAULT_DEMOS["seed"],
                "label_fraction": DEFAULT_DEMOS["label_fraction"],
                "max_steps": None,
            },
            "condition": DEMO_CONDITION,
            "learn": {
                "prior": DEFAULT_PRIOR.alpha,
                "stickiness": DEFAULT_PRIOR.stickiness,
                "features": DEFAULT_FEATURE_MAP,
                "method": "auto",
                "heldout": DEFAULT_HELDOUT,
            },
            # labelled: the conjugate posterior; em: MAP-EM; auto: labelled if every step is
            "choices": {"features": tuple(FEATURE_MAPS), "method": ("auto", "labelled", "em")},
            "columns": FIGURE_COLUMNS,
        }

    def learn_demonstrations(self, directory: Path, *, compare=(), **options):
        from commplan_study.domains.kitchen.learning.fitting import learn, provenance
        from commplan_study.domains.kitchen.learning.model_file import save_model
        from planner.amm import DirichletPrior

        try:
            prior = DirichletPrior(alpha=options["prior"], stickiness=options["stickiness"])
        except ValueError as exc:
            raise BadInput(str(exc), field="prior") from None
        amm, report = learn(
            directory,
            feature_map=options["features"],
            prior=prior,
            method=options["method"],
            heldout=options["heldout"],
            compare=list(compare),
        )
        return (lambda path: save_model(path, amm, provenance(report))), report

    def learn_model(self, demonstrations: Path, path: Path, demos: dict) -> dict:
        from commplan_study.domains.kitchen.learning.fitting import learn, provenance
        from commplan_study.domains.kitchen.learning.model_file import save_model

        amm, report = learn(demonstrations)
        report["data"] = {**report["data"], "directory": demonstrations.name}
        path.parent.mkdir(parents=True, exist_ok=True)
        save_model(path, amm, provenance(report, demos=demos))
        return {
            "heldout": report["heldout"],
            "training": {k: v for k, v in report["training"].items() if k != "fit_time_s"},
        }


DOMAIN = Kitchen()
