"""A trial assembled from a protocol, in one place: `assemble(protocol)`.

Every caller that runs a trial (a study's worker, a session with a person, the live planner
process, `trial`, the benchmarks) gets its task, communication model, robot settings, robots,
people, log metadata and the run itself from the `Assembly` of its protocol, which asks the
protocol's domain (`domain.Domain`) for each. A new feature of a trial is added here once.

    a = assemble(protocol)
    human = a.simulated_human(a.person(seed, k))
    summary = a.run(a.robot("CommPlan"), human, trial_seed, writer=TrialLogWriter(path, meta))

An assembly is cached per protocol (its bytes and file): building the task tables, the bounds
and the compiled robot happens once a process.
"""

from __future__ import annotations

import collections
import hashlib
from dataclasses import dataclass

from commplan_study.design.protocol import Protocol, parse_protocol


@dataclass(frozen=True, eq=False)
class Assembly:
    protocol: Protocol
    domain: object  # domain.Domain
    task: object
    comm: object
    settings: object  # the robot's settings (the kitchen's planner.kitchen.settings.RobotSettings)

    # --- robots --------------------------------------------------------------------------
    def robot(self, condition: str, *, human_model=None, settings=None, model_path=None):
        """The robot of `condition` with the protocol's settings (or `settings`) and model
        file (or `model_path`; or the model `human_model`)."""
        return self.domain.robot(
            condition,
            self.task,
            self.comm,
            self.settings if settings is None else settings,
            human_model=human_model,
            model_path=self.protocol.model_path() if model_path is None else model_path,
        )

    def study_robot(self, trial, human, personal=None, *, model_path=None):
        """(policy, personal record or None) of a planned trial of the study: its
        condition's robot, personalised as the protocol and the domain say, with the
        protocol's model file (or `model_path`)."""
        return self.domain.study_robot(
            self.protocol,
            trial,
            self.task,
            self.comm,
            self.settings,
            human,
            personal,
            model_path=model_path,
        )

    def live_robot(self, condition: str):
        """The robot of `condition` in a session with a person (`web.planner_process`)."""
        return self.domain.live_robot(self.protocol, condition, self.task, self.comm, self.settings)

    # --- people --------------------------------------------------------------------------
    def person(self, seed: int, k: int):
        """Simulated person k of the population drawn with `seed`."""
        return self.protocol.population().participant(seed, k)

    def simulated_human(self, person):
        return self.domain.simulated_human(self.task, self.comm, person)

    def recorded_human(self, path):
        return self.domain.recorded_human(self.task, path)

    def human(self, kind: str, path: str | None, *, study_seed: int, k: int, log_name: str):
        """The human of participant k's trial `log_name`: simulated (drawn from the protocol's
        population with `study_seed`) or the recording at `path` (a file, or the same-named
        log in a directory)."""
        from commplan_study.errors import BadInput
        from commplan_study.files import recording_for
        from commplan_study.vocabulary import HUMAN_KINDS

        if kind == "simulated":
            return self.simulated_human(self.person(study_seed, k))
        if kind == "recorded":
            return self.recorded_human(recording_for(path, log_name))
        raise BadInput(f"expected one of {', '.join(HUMAN_KINDS)}", field="human", value=repr(kind))

    # --- the trial -----------------------------------------------------------------------
    def metadata(self, *, condition: str, seed: int, human, **fields) -> dict:
        """The log's `trial` record of a trial of this protocol (`trial.loop.trial_metadata`):
        `fields` are the trial's place in the study (participant, repetition, ...)."""
        from commplan_study.trial.loop import trial_metadata

        fields.setdefault("study", self.protocol.study.name)
        fields.setdefault("planner_settings", self.settings.record())
        return trial_metadata(
            condition=condition,
            seed=seed,
            task=self.task,
            comm_model=self.comm,
            human=human,
            protocol_sha256=self.protocol.sha256,
            **fields,
        )

    def run(self, policy, human, seed: int, *, max_steps: int | None = None, **hooks) -> dict:
        """Run one trial (`trial.loop.run_trial`) in the domain's environment, with the
        protocol's step limit (or `max_steps`) and the arm's hold limit; `hooks`: the writer,
        pacing and a live session's callbacks. Returns the summary."""
        from commplan_study.trial.loop import run_trial

        return run_trial(
            self.task,
            self.comm,
            policy,
            human,
            seed,
            max_steps=self.protocol.study.max_steps if max_steps is None else max_steps,
            make_env=self.domain.env,
            **hooks,
        )


_CACHE: collections.OrderedDict = collections.OrderedDict()
_CACHE_SIZE = 24  # a sweep's grid points in one worker, each its own protocol


def assemble(protocol: Protocol) -> Assembly:
    """The assembly of `protocol` (cached by its bytes and file)."""
    key = (protocol.sha256, str(protocol.path))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    domain = protocol.domain
    a = _CACHE[key] = Assembly(
        protocol=protocol,
        domain=domain,
        task=domain.task(protocol),
        comm=domain.comm(protocol),
        settings=domain.robot_settings(protocol),
    )
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return a


def assemble_bytes(raw: bytes, file: str) -> Assembly:
    """The assembly of a protocol sent as its bytes (a worker's `TrialJob`), parsed once."""
    key = (hashlib.sha256(raw).hexdigest(), str(file))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    return assemble(parse_protocol(raw, file))
