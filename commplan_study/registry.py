"""The registry of domains: the tasks CommPlan can be given, by the name `[task] domain` says.

A domain is a package with two modules (the built-in ones are `commplan_study.domains.NAME`):

- `schema`: its protocol tables, importing no solver (reading a protocol must stay cheap):
  `TaskSection` (extends `design.section.TaskSectionBase`), `HumanModelSection` (the robot's
  model of her: `design.section.HumanModelSectionBase`, or more) and `PopulationSection` (its
  simulated person's parameter distributions);
- `domain`: `DOMAIN`, a `commplan_study.domain.Domain`: the task MMDP, the communication
  model, the simulated and recorded human, the robot of each condition, the trial environment.

This module is the one place that names the domains; nothing generic imports one (the imports
here are by name, when a protocol asks for it), and it lives outside `commplan_study.domains`
so that a generic module reading it imports nothing of a domain. A domain of a package of your
own needs no change here: its distribution declares an entry point in the group
`commplan_study.domains` (in its pyproject.toml, `[project.entry-points."commplan_study.domains"]
NAME = "your_package.your_domain"`), and `domains()` finds it once it is installed.
docs/your-task.md is the walk-through.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
from types import ModuleType

from commplan_study.errors import BadInput

DEFAULT = "kitchen"
# name -> package of the domains this package ships; a domain of this tree adds one line here,
# its folders and a protocol (one of another package declares an entry point instead)
BUILTIN_DOMAINS = {
    "kitchen": "commplan_study.domains.kitchen",
    "movers": "commplan_study.domains.movers",
}
ENTRY_POINTS = "commplan_study.domains"  # the entry-point group of other packages' domains


@functools.cache
def domains() -> dict[str, str]:
    """name -> package of every domain: the built-in ones, then each installed distribution's
    entry point of the group `commplan_study.domains` (a name already taken is refused)."""
    out = dict(BUILTIN_DOMAINS)
    for ep in importlib.metadata.entry_points(group=ENTRY_POINTS):
        where = f"entry point {ep.name!r} = {ep.value!r} of {ep.dist.name if ep.dist else '?'}"
        if ep.name in out:
            raise BadInput(f"{where}: the domain name {ep.name!r} is taken", field=ENTRY_POINTS)
        out[ep.name] = ep.value
    return out


def check(name: object, *, field: str = "task.domain") -> str:
    """`name` if it is a registered domain, else BadInput naming the field and the choices."""
    if not isinstance(name, str) or name not in domains():
        raise BadInput(
            f"unknown domain {name!r}; expected one of {', '.join(domains())}", field=field
        )
    return name


def _module(name: str, part: str) -> ModuleType:
    package = domains()[check(name)]
    try:
        return importlib.import_module(f"{package}.{part}")
    except ModuleNotFoundError as exc:
        if exc.name is None or not f"{package}.{part}".startswith(exc.name):
            raise  # a module the domain imports is missing: its own error, not a registry's
        raise BadInput(
            f"domain {name!r}: no module {package}.{part} (a domain is a package with the "
            "modules schema and domain)",
            field="task.domain",
        ) from None


def schema(name: str) -> ModuleType:
    """The domain's protocol tables (`TaskSection`, `HumanModelSection`, `PopulationSection`)."""
    return _module(name, "schema")


def get(name: str):
    """The domain (`domain.Domain`) registered as `name`."""
    return _module(name, "domain").DOMAIN


def of_task(task) -> str:
    """The domain of a task MMDP: the `domain` of its log record (`task.info()`; the kitchen's
    task, whose record never named one, is the kitchen's)."""
    return of_metadata({"task": task.info()})


def of_metadata(metadata: dict) -> str:
    """The domain of a trial log's `trial` metadata: its task record's `domain` (a kitchen log,
    whose task record never named one, is the kitchen's)."""
    return check((metadata.get("task") or {}).get("domain", DEFAULT), field="task.domain")
