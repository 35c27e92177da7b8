"""The study's names, in one place and without dependencies (loading a protocol imports no
solver): the conditions, the sources of a trial's human, and the tags of every seed stream.

A stream tag is the last number of a `numpy.random.SeedSequence` key, so that generators keyed
by the same people never draw the same numbers (`seeds.trial_seed`).
"""

from __future__ import annotations

# The robots a trial can run: the paper's conditions (Sec. 8), the Oracle (told x_H, a reference),
# Oracle-params (CommPlan told her true compliance, response and preference: simulated people
# only, issue 31's upper reference) and `greedy` (the planner's default policy on its own; it
# records the demonstrations).
CONDITIONS = ("Silent", "Hand-crafted", "CommPlan", "Oracle", "Oracle-params", "greedy")
# the conditions that need a simulated person's own parameters (refused for recorded and live)
NEEDS_TRUE_PARAMS = ("Oracle-params",)

# `[robot] personalise`: how each person's robot model is made. "none": the protocol's one model
# for everyone (the paper's); "probe": estimated from her training trial, scripted as a probe
# (learning.personalise); "online": a person type folded into the latent state, so the belief
# learns who she is during each trial (planner.kitchen.typed_model); "probe+online": the online
# model whose prior over the types is her probe's posterior.
PERSONALISE = ("none", "probe", "online", "probe+online")
# the values whose training trial is the probe
PROBED = ("probe", "probe+online")
# the robots `personalise` compares (benchmarks.personalise): CommPlan with each personalised
# model beside the paper's robot, Silent and the one told her true parameters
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
LABELS = 0x1ABE1  # the subgoal labels of a demonstration (learning.demonstrations)
PROBE = 0x9B0E  # `personalise`'s probe trials (benchmarks.personalise)

# The population seed of the embedded model's demonstrators. No protocol draws its participants
# (study.seed) or its pilot (pilot.seed) from it, so the robot is never tested on, nor tuned on,
# the people it learned from (`run` refuses a study that would be).
DEMONSTRATOR_SEED = 1616

# The built-in protocol `demo` runs, and the folder of a pipeline's stage records
# (`OUT/stages/`): a study inside a `replicate` or `demo` output resumes by that command.
DEMO_PROTOCOL = "demo"
STAGES_DIR = "stages"
