"""The study design: the protocol file (`protocol`) and the counterbalanced schedule (`schedule`)."""

# the protocols shipped with the package (`protocols/`), by name; here, not in `protocol`, so that
# the commands' help can name them without importing the planner
BUILTIN = (
    "hri2020",
    "hri2020-live",
    "hri2020-pool",
    "quick",
    "demo",
    "hri2020-tuned",
    "hri2020-personal",
    "movers",  # the second domain (issue 44): the Unhelkar lab's Movers team task
    "movers-demo",  # its demo: one Williams block
)
