"""The registry of domains: the tasks CommPlan can be given, by the name `[task] domain` says.

A domain is a package `commplan_study.domains.NAME` with two modules:

- `schema`: its protocol tables, importing no solver (reading a protocol must stay cheap):
  `TaskSection` (extends `design.section.TaskSectionBase`), `HumanModelSection` (the robot's
  model of her: `design.section.HumanModelSectionBase`, or more) and `PopulationSection` (its
  simulated person's parameter distributions);
- `domain`: `DOMAIN`, a `commplan_study.domain.Domain`: the task MMDP, the communication
  model, the simulated and recorded human, the robot of each condition, the trial environment.

This module is the one place that names the domains; nothing generic imports one (the imports
here are by name, when a protocol asks for it), and it lives outside `commplan_study.domains`
so that a generic module reading it imports nothing of a domain. docs/your-task.md is the
walk-through.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from commplan_study.errors import BadInput

DEFAULT = "kitchen"
# name -> package; a new domain adds one line here, its folder and a protocol
DOMAINS = {
    "kitchen": "commplan_study.domains.kitchen",
    "movers": "commplan_study.domains.movers",
}


def check(name: object, *, field: str = "task.domain") -> str:
    """`name` if it is a registered domain, else BadInput naming the field and the choices."""
    if not isinstance(name, str) or name not in DOMAINS:
        raise BadInput(
            f"unknown domain {name!r}; expected one of {', '.join(DOMAINS)}", field=field
        )
    return name


def schema(name: str) -> ModuleType:
    """The domain's protocol tables (`TaskSection`, `HumanModelSection`, `PopulationSection`)."""
    return importlib.import_module(f"{DOMAINS[check(name)]}.schema")


def get(name: str):
    """The domain (`domain.Domain`) registered as `name`."""
    return importlib.import_module(f"{DOMAINS[check(name)]}.domain").DOMAIN


def of_task(task) -> str:
    """The domain of a task MMDP: the `domain` of its log record (`task.info()`; the kitchen's
    task, whose record never named one, is the kitchen's)."""
    return of_metadata({"task": task.info()})


def of_metadata(metadata: dict) -> str:
    """The domain of a trial log's `trial` metadata: its task record's `domain` (a kitchen log,
    whose task record never named one, is the kitchen's)."""
    return check((metadata.get("task") or {}).get("domain", DEFAULT), field="task.domain")
