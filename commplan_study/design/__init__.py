"""The study design: the protocol file (`protocol`) and the counterbalanced schedule (`schedule`)."""

import importlib.resources

# the protocols shipped with the package (`protocols/`), by name: every TOML file of that folder,
# so that a domain's protocol needs no line here; read here, not in `protocol`, so that the
# commands' help can name them without importing the planner
BUILTIN = tuple(
    sorted(
        f.name.removesuffix(".toml")
        for f in importlib.resources.files("commplan_study.protocols").iterdir()
        if f.name.endswith(".toml")
    )
)
