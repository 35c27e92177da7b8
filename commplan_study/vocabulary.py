"""The study's names, in one place and without dependencies (loading a protocol imports no
solver): the conditions, the sources of a trial's human, and the tags of every seed stream.

A stream tag is the last number of a `numpy.random.SeedSequence` key, so that generators keyed
by the same people never draw the same numbers (`seeds.trial_seed`).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Condition:
    """A robot a trial can run, in one place: its name (the logs', the manifest's, the
    protocol's), the abbreviation a narrow list shows, whether it talks (plans with the
    messages A_RC, or is silent), which robot a domain builds for it (`robot`: "planned" in
    the derived POMDP, "hand-crafted" by the domain's rules, "oracle" told x_H, "greedy" the
    default policy alone), whether it is one of the paper's conditions, and whether it needs
    a simulated person's own parameters (refused for recorded and live people)."""

    name: str
    abbreviation: str
    talks: bool
    robot: str
    paper: bool = False
    needs_true_params: bool = False


# The robots a trial can run: the paper's conditions (Sec. 8), the Oracle (told x_H, a reference),
# Oracle-params (CommPlan told her true compliance, response and preference: simulated people
# only, issue 31's upper reference) and `greedy` (the planner's default policy on its own; it
# records the demonstrations). Hand-crafted plans its task actions silently and talks by its
# rules, so it is not a talking planner here.
CONDITION_REGISTRY = {
    c.name: c
    for c in (
        Condition("Silent", "S", talks=False, robot="planned", paper=True),
        Condition("Hand-crafted", "HC", talks=False, robot="hand-crafted", paper=True),
        Condition("CommPlan", "CP", talks=True, robot="planned", paper=True),
        Condition("Oracle", "O", talks=False, robot="oracle"),
        Condition("Oracle-params", "OP", talks=True, robot="planned", needs_true_params=True),
        Condition("greedy", "G", talks=False, robot="greedy"),
    )
}
CONDITIONS = tuple(CONDITION_REGISTRY)
# the conditions that need a simulated person's own parameters (refused for recorded and live)
NEEDS_TRUE_PARAMS = tuple(c.name for c in CONDITION_REGISTRY.values() if c.needs_true_params)

# `[robot] personalise`: how each person's robot model is made. "none": the protocol's one model
# for everyone (the paper's); "probe": estimated from her training trial, scripted as a probe
# (domains.kitchen.learning.personalise); "online": a person type folded into the latent state, so the belief
# learns who she is during each trial (planner.kitchen.typed_model); "probe+online": the online
# model whose prior over the types is her probe's posterior.
PERSONALISE = ("none", "probe", "online", "probe+online")
# the values whose training trial is the probe
PROBED = ("probe", "probe+online")
# the robots `personalise` compares (domains/kitchen/personalise.py): CommPlan with each
# personalised model beside the paper's robot, Silent and the one told her true parameters
PERSONALISE_ROBOTS = (
    "Silent",
    "CommPlan",
    "CommPlan-probe",
    "CommPlan-online",
    "CommPlan-probe+online",
    "Oracle-params",
)

# Where a trial's human comes from, as each log's `human_source` says; `session --human` names
# the live one `browser` (the person is at a browser page).
HUMAN_SOURCES = ("simulated", "recorded", "live")
HUMAN_KINDS = ("simulated", "recorded")  # the sources a study's worker can make
HUMAN_SOURCE = {"simulated": "simulated", "recorded": "recorded", "browser": "live"}

# Seed stream tags.
DEMONSTRATIONS = 0xDE05  # the trials of `demos`
BENCHMARKS = 0xBE7C  # `bench planner`'s and `sweep`'s paired trials
ORDER = 0x0DE4  # the condition order of `counterbalancing = "random"` (schedule)
PARTICIPANT = 0x5EED  # a simulated participant's parameters, drawn from her population
LABELS = 0x1ABE1  # the subgoal labels of a demonstration (domains.kitchen.learning.demonstrations)
PROBE = 0x9B0E  # `personalise`'s probe trials (domains/kitchen/personalise.py)

# The population seed of the embedded model's demonstrators. No protocol draws its participants
# (study.seed) or its pilot (pilot.seed) from it, so the robot is never tested on, nor tuned on,
# the people it learned from (`run` refuses a study that would be).
DEMONSTRATOR_SEED = 1616

# The built-in protocol `demo` runs, and the folder of a pipeline's stage records
# (`OUT/stages/`): a study inside a `replicate` or `demo` output resumes by that command.
DEMO_PROTOCOL = "demo"
STAGES_DIR = "stages"
