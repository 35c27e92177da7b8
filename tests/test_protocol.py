"""Protocol files: the paper's parameters, the mapping to the dataclasses, one line per problem."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from commplan_study import cli
from commplan_study.design import protocol
from commplan_study.errors import BadInput
from commplan_study.humans import distributions
from commplan_study.domains.kitchen.simulated import Distribution, Population
from commplan_study.domains.kitchen.settings import comm_params, task_params

REPO = Path(__file__).resolve().parents[1]
PAPER_CONDITIONS = ["Silent", "Hand-crafted", "CommPlan"]


def tiny_text(**study) -> str:
    """quick (resolved: every setting written out) with the fast greedy condition, [study] keys
    overridden."""
    cond = "greedy"
    text = protocol.load_protocol("quick").raw.decode()
    values = {"conditions": [cond], "training_condition": cond} | study
    for key, v in values.items():
        toml = (
            "[" + ", ".join(f'"{x}"' for x in v) + "]"
            if isinstance(v, list)
            else f'"{v}"'
            if isinstance(v, str)
            else str(v).lower()
            if isinstance(v, bool)
            else str(v)
        )
        text, n = re.subn(rf"(?m)^{key} = [^#\n]*", f"{key} = {toml}  ", text, count=1)
        assert n == 1, key
    return text


def test_hri2020_is_the_papers_design():
    p = protocol.load_protocol(REPO / "protocols" / "hri2020.toml")
    s = p.settings
    assert s.study.participants == 15 and s.study.repetitions == 2 and s.study.training
    assert s.study.conditions == PAPER_CONDITIONS and s.study.training_condition == "Silent"
    assert s.task.timestep_s == 0.3
    c = comm_params(p)
    assert (c.h_rc_s, c.rho_a, c.rho_b) == (3.0, 1.0, 15.0)
    assert (s.human_model.p_r, s.human_model.p_t, s.human_model.p_a) == (0.9, 0.9, 0.01)
    assert 0 <= s.human_model.p_c1 <= 1 and 0 <= s.human_model.p_c2 <= 1
    assert task_params(p).timestep_s == 0.3
    ps = p.planner_settings()
    assert ps["ambiguity"] == 0.35
    assert {"scenarios", "depth", "lam", "xi", "discount"} <= set(ps)
    assert len(ps["budget"]) == 1 and set(ps["budget"]) <= {"trials", "time_s"}
    assert ps["human_model"] == s.human_model.model_dump(exclude={"model"})
    pop = p.population()
    assert isinstance(pop, Population) and all(
        isinstance(getattr(pop, f), Distribution) for f in protocol.population_parameters("kitchen")
    )
    pop.participant(s.study.seed, 1)  # every drawn parameter within its range
    assert re.fullmatch(r"[0-9a-f]{64}", p.sha256)


def test_quick_is_small():
    s = protocol.load_protocol("quick").settings  # built-in name -> packaged copy
    assert s.study.participants <= 3 and s.study.repetitions == 1
    assert s.planner.budget.trials is not None and s.planner.budget.trials <= 20


@pytest.mark.parametrize("name", protocol.BUILTIN)
def test_every_builtin_protocol_loads(name):
    """demo.toml once lacked the sections the honest-simulation change added, and `demo` failed
    on its first line: every built-in protocol must validate."""
    p = protocol.load_protocol(name)
    assert p.study.participants >= 1 and p.settings.pilot.seed != p.study.seed


@pytest.mark.parametrize("name", protocol.BUILTIN)
def test_builtin_protocols_are_the_one_protocols_folder(name):
    """A built-in name reads the repository's protocols/ itself: there is no second copy."""
    import commplan_study

    if not Path(commplan_study.__file__).resolve().is_relative_to(REPO):
        pytest.skip("the package is not this checkout (a wheel): test_readonly_install covers it")
    assert protocol.builtin_path(name).resolve() == (REPO / "protocols" / f"{name}.toml").resolve()
    assert protocol.resolve(name) == protocol.builtin_path(name)
    assert sorted(p.name for p in (REPO / "commplan_study").rglob("*.toml")) == []


def test_sha256_is_of_the_file_bytes(tmp_path):
    import hashlib

    f = tmp_path / "p.toml"
    f.write_text(tiny_text())
    assert protocol.load_protocol(f).sha256 == hashlib.sha256(f.read_bytes()).hexdigest()


def test_population_maps_each_kind(tmp_path):
    uniform = '[population.speed]\nkind = "uniform"\nlow = 0.8\nhigh = 0.95'
    assert uniform in tiny_text()
    text = tiny_text().replace(
        uniform, '[population.speed]\nkind = "normal"\nmean = 0.9\nsd = 0.05\nlow = 0.7\nhigh = 1.0'
    )
    p = protocol.parse_protocol(text.encode())
    pop = p.population()
    assert pop.speed == distributions.normal(0.9, 0.05, low=0.7, high=1.0)
    assert pop.dwell_sd == distributions.fixed(3.0)
    assert pop.pref_l1.kind == "beta" and (pop.pref_l1.a, pop.pref_l1.b) == (2.0, 2.0)


BAD = [
    (
        "typo",
        lambda t: t.replace("rho_b = 15.0", "rho_bb = 15.0"),
        "field communication: unknown field 'rho_bb'; expected one of h_rc_s, rho_a, rho_b",
    ),
    (
        "unknown condition",
        lambda t: tiny_text(conditions=["Sielnt"]),
        "field study.conditions: unknown condition 'Sielnt'; expected one of",
    ),
    (
        "repetitions 0",
        lambda t: tiny_text(repetitions=0),
        "field study.repetitions: must be >= 1, got 0",
    ),
    (
        "missing population parameter",
        lambda t: re.sub(r"\[population\.p_a\][^\[]*", "", t),
        "field population.p_a: missing (required)",
    ),
    (
        "wrong type",
        lambda t: tiny_text(participants="three"),
        "field study.participants: expected an integer, got 'three'",
    ),
    (
        "bad distribution kind",
        lambda t: t.replace('kind = "fixed"', 'kind = "constant"'),
        "field population.dwell_sd: distribution kind 'constant' unknown; expected one of fixed, "
        "uniform, beta, normal",
    ),
    (
        "probability out of range",
        lambda t: t.replace("high = 0.04", "high = 1.5"),
        "field population.motion_noise: a probability",
    ),
    (
        "two budgets",
        lambda t: re.sub(r"(?m)^trials = (\d+)", r"trials = \1\ntime_s = 0.3", t),
        "field planner.budget: give exactly one of 'trials' (effort) or 'time_s' (wall clock)",
    ),
    ("not toml", lambda t: t + "\n[study\n", "not valid TOML"),
]


@pytest.mark.parametrize("label,edit,message", BAD, ids=[b[0] for b in BAD])
def test_bad_protocol_one_line_exit_2_no_study(tmp_path, capsys, label, edit, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(tiny_text()))
    out = tmp_path / "S"
    status = cli.main(["run", str(bad), "--out", str(out), "--workers", "1"])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{bad}: " in err and message in err, err
    assert not out.exists()
    assert cli.main(["schedule", str(bad)]) == 2  # the same check for every command
    assert capsys.readouterr().err.count("\n") == 1


def test_missing_protocol_file(tmp_path, capsys):
    assert cli.main(["schedule", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert "nope.toml: no such file (expected a protocol TOML file" in err and err.count("\n") == 1


def test_wrong_type_names_value(tmp_path):
    with pytest.raises(BadInput, match=r"field task\.timestep_s: expected a number, got '0.3'"):
        protocol.parse_protocol(
            tiny_text().replace("timestep_s = 0.3", 'timestep_s = "0.3"').encode(), "x.toml"
        )


def test_a_protocol_loads_in_a_process_without_numba():
    """Loading and validating a protocol needs no solver: with numba's import refused,
    `design.protocol` imports and reads hri2020 (the names it checks against are in
    `commplan_study.vocabulary`)."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import importlib.abc, sys

        class NoNumba(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "numba" or name.startswith("numba."):
                    raise ImportError("numba is not installed here")

        sys.meta_path.insert(0, NoNumba())
        from commplan_study.design.protocol import load_protocol
        from commplan_study.domains.kitchen.settings import robot_settings
        p = load_protocol("hri2020")
        assert robot_settings(p).despot.K == p.settings.planner.scenarios
        assert "numba" not in sys.modules
        try:
            import planner.solver.despot  # noqa: F401
        except ImportError:
            print("blocked")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "blocked"  # the finder does refuse numba


def test_a_protocol_extends_another_and_is_stored_resolved(tmp_path):
    """`extends` takes the other protocol's settings and this file's over them: tables merge by
    field, a distribution and the budget are replaced whole. `raw` is the resolved protocol,
    which reads alone (a study directory stores it) and gives the same settings."""
    base = protocol.load_protocol("hri2020")
    (tmp_path / "x.toml").write_text(
        'extends = "hri2020"\n[study]\nname = "x"\nparticipants = 4\n'
        "[planner.budget]\ntime_s = 0.2\n"
        '[population.p_c1]\nkind = "fixed"\nvalue = 0.5\n'
    )
    p = protocol.load_protocol(tmp_path / "x.toml")
    diff = {k: (a, b) for k, a, b in protocol.setting_differences(base, p)}
    assert {
        "study.name",
        "study.participants",
        "planner.budget.trials",
        "planner.budget.time_s",
        "population.p_c1.kind",
        "population.p_c1.value",
    } <= set(diff)
    assert all(
        k.split(".")[0] == "study" or k.startswith(("planner.budget.", "population.p_c1."))
        for k in diff
    )
    assert p.settings.population.p_c1.kind == "fixed" and p.settings.planner.budget.trials is None
    assert b"extends" not in p.raw
    alone = protocol.parse_protocol(p.raw, tmp_path / "elsewhere" / "protocol.toml")
    assert alone.settings == p.settings and alone.sha256 == p.sha256
    # a protocol file that extends nothing keeps its bytes (and so its sha256)
    assert base.raw == protocol.builtin_path("hri2020").read_bytes()


def test_an_extends_cycle_is_refused(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(BadInput, match="cycle"):
        protocol.load_protocol(tmp_path / "a.toml")


@pytest.mark.parametrize("name", ["quick", "demo", "hri2020-live", "hri2020-pool"])
def test_the_builtin_variants_state_only_what_differs_from_hri2020(name):
    text = protocol.builtin_path(name).read_text()
    assert 'extends = "hri2020"' in text
    settings = [ln for ln in text.splitlines() if "=" in ln.split("#")[0]]
    assert len(settings) <= 12  # hri2020.toml states about 95
