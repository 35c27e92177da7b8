"""`Domain`: what a task brings to CommPlan, and nothing more.

The paper presents CommPlan as a framework (Sec. 4-7): given a task MMDP, a communication model
(the messages, their effect on the communication state s_RC, and Eq. 1's cost with rho_a, rho_b
and h_RC) and demonstrations of people doing the task, it derives the POMDP a robot plans in and
decides if, when and what to say. A domain supplies exactly those pieces, plus what a study of
it needs around them: a simulated person and her population (the ground truth of a simulated
study, never the robot's model), a reader of recorded people, the Hand-crafted rules of its
task, and the trial environment. Everything else (the protocol, the schedule, the runner, the
logs, the analysis, `commplan_study.assembly`) is generic and reaches the task only through
this interface.

A domain registers in `commplan_study.registry` (one line) and lives in its own folder
`commplan_study/domains/NAME/`: `schema.py` (its protocol tables, no solver) and `domain.py`
(`DOMAIN = MyDomain()`).
"""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from pathlib import Path

from commplan_study.errors import BadInput


class Domain(ABC):
    name: str  # the protocol's `[task] domain`
    # the robots its `robot` builds (a protocol's conditions are checked against them)
    conditions: tuple[str, ...]

    # the paper's own task: its published Table 1 and tests stand beside a study's results
    paper_task = False

    # --- the task and communication models (Sec. 3, 5) ----------------------------------------
    @abstractmethod
    def task(self, protocol):
        """The task MMDP of the protocol's `[task]` table (built once a process)."""

    @abstractmethod
    def comm(self, protocol):
        """The communication model of `[communication]`: the messages, s_RC, Eq. 1's cost."""

    def model_info(self, task, comm_model) -> dict:
        """Sizes of the task MMDP and of the derived POMDP s_p = (s, s_RC, x_H), A_p = A_R u
        A_RC (`model-info`): mmdp_states, comm_states, subgoals, pomdp_states, human_actions,
        robot_actions, robot_messages, pomdp_actions, timestep_s."""
        raise self._no("report its model's sizes")

    def first_run_work(self) -> list[str]:
        """What a first run on this machine does before its first step that a later one does
        not (a study's progress says so: minutes of it look like a hang): [] by default."""
        return []

    # --- the robot (Sec. 6-8) ---------------------------------------------------------------
    @abstractmethod
    def robot_settings(self, protocol):
        """The settings of a condition's robot, from `[planner]` and `[human_model]`; its
        `record()` is the log's `planner_settings`."""

    @abstractmethod
    def robot(self, condition, task, comm_model, settings, *, human_model=None, model_path=None):
        """The robot of `condition` (a `Policy`: reset / act / skip / update): Silent and
        CommPlan plan in the derived POMDP, Hand-crafted follows the domain's own rules.
        `human_model`: the robot's model of her (default: the one learned from the
        domain's demonstrations, or the file at `model_path`)."""

    def study_robot(
        self, protocol, trial, task, comm_model, settings, human, personal, *, model_path=None
    ):
        """(policy, personal record or None) of one trial of a study: by default the
        condition's robot with the protocol's model (or the file at `model_path`). A domain
        that personalises its robot to each person (the kitchen: a probe trial, an online
        person type) overrides it."""
        if model_path is None:
            model_path = protocol.model_path()
        policy = self.robot(trial.condition, task, comm_model, settings, model_path=model_path)
        return policy, None

    def probe_record(self, protocol, task, records: list[dict], **extra) -> dict:
        """Her robot model's record, made from her probe (the training trial of a protocol
        with `[robot] personalise` probe or probe+online; `records`: its log's steps):
        what `study_robot` gets as `personal` in her later trials; `extra`: what the record
        also keeps (the probe log and its sha256)."""
        raise self._no("personalise its robot from a probe")

    def live_robot(self, protocol, condition, task, comm_model, settings):
        """The robot of `condition` in a session with a person (the live planner process): by
        default the condition's robot with the protocol's model."""
        return self.robot(condition, task, comm_model, settings, model_path=protocol.model_path())

    # --- the people (the ground truth of a simulated study) -----------------------------------
    @abstractmethod
    def population(self, protocol):
        """The simulated population of `[population]`: `participant(seed, k)` is person k."""

    def departures(self, protocol) -> list[dict]:
        """Every ranged assumption of the simulated person (what `departures` prints and the
        robustness map sweeps): name, value (the distribution), range, source ("unsourced"
        where it names none) and the conditions it can touch. By default every parameter of
        `[population]` that has a range, the conditions it touches unstated."""
        section = protocol.settings.population
        rows = []
        for name in type(section).model_fields:
            d = getattr(section, name)
            if getattr(d, "range", None) is None:
                continue
            rows.append(
                {
                    "name": name,
                    "value": d.describe(),
                    "range": list(d.range),
                    "source": d.source or "unsourced",
                    "touches": "unstated",
                }
            )
        return rows

    @abstractmethod
    def simulated_human(self, task, comm_model, person):
        """A `humans.base.HumanSource` for a simulated `person` of `population`."""

    def mirror_human(self, protocol, task, comm_model, settings):
        """The person of a protocol whose population is the robot's own complete model of her
        (the true mirror: `sweep` and `headroom` test CommPlan in its own model's world), a
        `HumanSource`; None (the default): its population is people of `population`."""
        return None

    @abstractmethod
    def recorded_human(self, task, path):
        """A `HumanSource` replaying the human of a recording at `path` (a log or a CSV)."""

    # --- the pipeline (`replicate`, `demo`): demonstrations -> the robot's model -> replay ------
    model_file = "interim_model.npz"  # the learned model's file name

    @property
    def demonstrations(self) -> dict:
        """The demonstrations the domain's embedded model was learned from
        (`record_demonstrations`'s keywords: people, trials each, their population `seed`)."""
        raise self._no("record demonstrations")

    def record_demonstrations(self, out: Path, **demos) -> list[Path]:
        """Log no-communication trials of demonstrators (their own population seed) into
        `out`: what the robot's model of her is learned from (Sec. 6.2). Returns the logs."""
        raise self._no("record demonstrations")

    def learn_model(self, demonstrations: Path, path: Path, demos: dict) -> dict:
        """Learn the robot's model of her from the logs in `demonstrations` into the file
        `path` (what `[human_model] model` names); returns what the results page reports
        (held-out fit, training)."""
        raise self._no("learn its model from demonstrations")

    def learning_options(self) -> dict:
        """What the `demos` and `learn` commands take for this domain, each option by the
        command's name for it: "demos", the options `record_demonstrations` takes (of people,
        trials, seed, label_fraction, max_steps) -> default; "condition", the demonstrations'
        robot; "learn", those `learn_demonstrations` takes (of prior, stickiness, features,
        method, heldout) -> default; "choices", option -> the values it may take; "columns",
        the held-out figures' columns in the order `learn` prints them. An option absent is one
        the domain does not take (given, the command refuses it in one line)."""
        raise self._no("record demonstrations")

    def learn_demonstrations(self, directory: Path, *, compare=(), **options):
        """(save, report) of the `learn` command: the robot's model of her learned from the logs
        under `directory` with `options` (`learning_options()["learn"]`), `save(path)` writing
        its model file, and the report `learn` prints and publishes (settings, training, data,
        demonstrators, timing_s, heldout: each figure -> column -> value or None, and
        compared: each of the model files `compare` (None: the embedded one) scored on the same
        held-out trials)."""
        raise self._no("learn its model at the command line (`replicate` learns it)")

    def rerun_scene(self):
        """(send(log, rec, name), make_blueprint(logs)) of the domain's Rerun replay: what a
        trial log becomes in a recording stream, and the viewer's layout (`replay.scene_of`);
        None: the domain's trials cannot be replayed."""
        return None

    def message_kinds(self) -> dict[str, str]:
        """Each robot message's name (as a step record's `robot.message` says it) -> its kind
        (command, inform, ask): what the results page counts."""
        raise self._no("name its messages' kinds")

    def her_own_pace(self, task, comm_model, person, seed: int, max_steps: int) -> int | None:
        """The steps simulated `person` takes alone, the robot out of her way, in the trial of
        `seed` (the results page's headroom); None: the task has no such pace (a Movers box
        needs both movers)."""
        return None

    def model_sha256(self, path: Path | None) -> str:
        """The robot's model of her, hashed (a study's manifest and a prediction record keep
        it): the file at `path` (`[human_model] model`), or for None the domain's embedded
        model, named by the demonstrations it is learned from (the source tree's hash covers
        the code that learns it)."""
        from commplan_study.files import sha256_file

        if path is not None:
            return sha256_file(Path(path))
        recipe = {"domain": self.name, "embedded model learned from": self.demonstrations}
        return hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()

    def check_not_demonstrators(self, path, study_seed: int, participants, what: str) -> None:
        """BadInput if people k of population `study_seed` include the demonstrators the model
        at `path` (None: the embedded one) learned from: the robot would be tested on the
        people it learned from. By default the embedded model's demonstrators are people
        1..`people` of the demonstrations' seed; a model file names none."""
        if path is not None:
            return
        demos = self.demonstrations
        if int(demos.get("seed", -1)) != int(study_seed):
            return
        shared = sorted(set(int(k) for k in participants) & set(range(1, demos["people"] + 1)))
        if shared:
            raise BadInput(
                f"{what}: field study.seed: participants "
                f"{', '.join(f'P{k:02d}' for k in shared)} of population seed {study_seed} are "
                f"the demonstrators the {self.name} domain's embedded model learned from; "
                f"expected a study seed other than {study_seed}"
            )

    # --- the benchmarks of its robots -------------------------------------------------------
    def bench_planner(self, protocol, **options) -> dict:
        """`bench planner`'s figures on the protocol's task and people (its `--json` document:
        the decision latency, paired trials of each robot, her own pace); `options`: the
        command's (trials, time_budget, effort, seed, latency_steps, scenarios, workers,
        skip_latency, pomdp_py_trials)."""
        raise self._no("run bench planner")

    def personalise_benchmark(self):
        """What `personalise` runs (the probe's recovery of who she is against the pilot
        people's true parameters, and the personalised robots paired with the paper's): a
        module with `run_personalise(protocol, ...)` (the `--json` document), `figures`,
        `render` (the Markdown of `--update-readme`) and `README_MARKERS`."""
        raise self._no("personalise its robot from a probe")

    def _no(self, what: str) -> BadInput:
        return BadInput(f"the {self.name} domain does not {what}", field="task.domain")

    # --- a session with a person at a browser page (`web.session`) -----------------------------
    # the script that draws her page's scene, (package, file) of package data (the domain's
    # folder): its `SCENE`, which the participant's and the experimenter's pages draw and write
    # with (`web/static/participant.js` says what it holds); None: the domain has no live session
    live_scene: tuple[str, str] | None = None
    live_answers = 0  # her answers (keys 1..n): the utterances a_HC, in their order
    # the built-in protocol (`protocols/NAME.toml`) that runs the domain with a person: its
    # study planned in wall-clock time; a protocol with an effort budget is pointed to it
    live_protocol: str | None = None

    def live_config(self, protocol) -> dict:
        """What her page is told once (the config message, before the generic fields): the
        scene's fixed layout, and `messages` (message name -> the words her page shows)."""
        raise self._no("run a live session")

    def live_state(self, task, s: int, message: str | None) -> dict:
        """Her page's view of state `s` and the robot's `message` of the step (None: silence):
        the scene's fields, `message`, `message_text` and `message_note`."""
        raise self._no("run a live session")

    def live_human(self, task, channel, live):
        """The person at the page (a `humans.channel.LiveSource`): her keys through `channel`,
        the protocol's `[live]` settings `live`."""
        raise self._no("run a live session")

    def live_fallback(self, task, s: int) -> int:
        """The robot's move in state `s` when its planner misses the step's deadline."""
        raise self._no("run a live session")

    # --- the trial log's scene (Foxglove's 3D panel, Rerun's MCAP import) ----------------------
    def log_scene(self, metadata: dict):
        """The scene a trial log draws beside its JSON channels (`log.TrialLogWriter`), made
        from the log's `trial` metadata: an object with `schemas()` (topic -> (schema name,
        protobuf FileDescriptorSet)), `start(t_ns)`, `step(record, t_ns)` and
        `utterance(t_ns, speaker, text)`, each returning [(topic, bytes)]. None: a log of the
        JSON channels alone."""
        return None

    def log_scene_reference(self) -> list[str] | None:
        """The Markdown lines docs/log-schema.md gives the scene's channels (each topic, its
        schema, when it is written and what it holds; `log.schema_reference`); None: none."""
        return None

    # --- the trial --------------------------------------------------------------------------
    # a trial's step limit where no protocol gives one (`trial.loop.run_trial`'s default)
    max_steps: int

    @abstractmethod
    def env(self, task, comm_model, human, *, max_steps, hold_retreat_steps=None):
        """The trial environment: `reset(seed) -> (observation, info)` with
        `info["policy_rng"]`, `step(robot_action, message, robot) -> (observation, reward,
        terminated, truncated, info)` with `info["record"]`, the log's step record, and
        `info["message_text"]`, `info["utterance_text"]`, the words said (None: silence), which
        the log's dialogue writes (`trial.wrappers.TrialLogging`)."""
