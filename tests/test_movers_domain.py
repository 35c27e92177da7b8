"""Movers behind `domain.Domain`, read from protocols/movers.toml."""

from pathlib import Path

import pytest

from commplan_study import registry
from commplan_study.design.protocol import load_protocol
from commplan_study.domains.movers.simulated import DEFAULT_POPULATION
from commplan_study.errors import BadInput
from commplan_study.trial.loop import run_trial
from planner.solver.settings import Budget, DespotSettings

PROTOCOL = Path(__file__).resolve().parents[1] / "protocols" / "movers.toml"


@pytest.fixture
def protocol():
    assert registry.domains()["movers"] == "commplan_study.domains.movers"
    return load_protocol(PROTOCOL)


def test_the_protocol_reads_as_a_movers_study(protocol):
    domain = protocol.domain
    assert domain.name == "movers" and set(protocol.settings.study.conditions) <= set(
        domain.conditions
    )
    task = domain.task(protocol)
    assert task.n_states == 10028 and task.params.timestep_s == 0.3
    cm = domain.comm(protocol)
    assert cm.params.rho_b == 15.0 and cm.t_cap == 10
    settings = domain.robot_settings(protocol)
    assert settings.despot.K == 500 and settings.despot.budget.trials == 150
    assert settings.record()["human_model"]["p_c1"] == 0.9
    # the tables the protocol writes out are the population's own: the same people
    assert domain.population(protocol).participant(4420, 2) == DEFAULT_POPULATION.participant(
        4420, 2
    )


def test_a_trial_through_the_generic_loop(protocol):
    domain = protocol.domain
    task, cm = domain.task(protocol), domain.comm(protocol)
    settings = domain.robot_settings(protocol)
    small = type(settings)(
        despot=DespotSettings(K=60, D=40, budget=Budget(trials=20)),
        ambiguity=settings.ambiguity,
        human_model=settings.human_model,
    )
    person = domain.population(protocol).participant(protocol.settings.pilot.seed, 0)
    for condition in domain.conditions:
        policy = domain.robot(condition, task, cm, small)
        human = domain.simulated_human(task, cm, person)
        summary = run_trial(task, cm, policy, human, 3, max_steps=300, make_env=domain.env)
        assert summary["completed"], condition
        assert summary["collisions"] == 0
        assert summary["steps"] >= task.steps_to_go[task.start]


def test_the_generic_loop_takes_the_tasks_own_environment_and_step_limit(protocol):
    """`run_trial` without `make_env` or `max_steps`: the task's domain's (`Domain.env`,
    `Domain.max_steps`), not the kitchen's environment and its 1500 steps."""
    domain = protocol.domain
    task, cm = domain.task(protocol), domain.comm(protocol)
    person = domain.population(protocol).participant(protocol.settings.pilot.seed, 0)

    class Standing:  # a robot that stays put: she cannot lift a box alone, so no end
        name = "standing"

        def reset(self, observation, rng):
            pass

        def act(self, observation):
            from planner.movers.task import ACTIONS
            from planner.robot import Decision

            return Decision(robot_action=ACTIONS.index("stay"))

        def update(self, observation):
            pass

    human = domain.simulated_human(task, cm, person)
    summary = run_trial(task, cm, Standing(), human, 3)
    assert domain.max_steps == 600 and summary["steps"] == 600 and not summary["completed"]


def test_what_movers_does_not_read_is_refused(protocol):
    from commplan_study.design.protocol import with_overrides

    domain = protocol.domain
    for field, value in (("planner.hand_crafted_ask_once", True), ("human_model.p_c1", 0.5)):
        changed = with_overrides(protocol, {field: value})
        if field.startswith("planner"):
            with pytest.raises(BadInput, match="no such setting"):
                domain.robot_settings(changed)
        else:
            assert domain.robot_settings(changed).human_model.p_c1 == 0.5
    # the kitchen's untrained prior is no field of Movers' [human_model] (its own schema's table)
    with pytest.raises(BadInput, match="human_model: unknown field 'untrained_prior'"):
        with_overrides(protocol, {"human_model.untrained_prior": "landmark"})
    kitchen = load_protocol("hri2020")
    assert with_overrides(kitchen, {"human_model.untrained_prior": "landmark"})
    task = domain.task(protocol)
    with pytest.raises(BadInput, match="no arm"):
        domain.env(task, domain.comm(protocol), None, max_steps=5, hold_retreat_steps=3)


def test_movers_imports_nothing_of_the_kitchen():
    import ast

    root = Path(__file__).resolve().parents[1]
    files = [*(root / "planner" / "movers").glob("*.py")]
    files += [*(root / "commplan_study" / "domains" / "movers").glob("*.py")]
    kitchen = (
        "planner.kitchen",
        "commplan_study.domains.kitchen.simulated",
        "commplan_study.domains.kitchen.conditions",
    )
    # the kitchen's trial environment (domains.kitchen.trial); the trial loop and its logging are generic
    kitchen += (
        "commplan_study.domains.kitchen.models",
        "commplan_study.domains.kitchen",
        "commplan_study.domains.kitchen.trial",
    )
    assert len(files) >= 12
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                assert not name.startswith(kitchen), (path.name, name)
