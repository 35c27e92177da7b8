"""A sealed confirmation on a tiny protocol: its seed refused everywhere, predictions frozen with
their hashes, `replicate --confirm` accepted once with a record, resumed, refused on reuse and
on a changed protocol or source; the results page's predicted / observed / paper / held."""

from __future__ import annotations

import json
import shutil

import pytest

from commplan_study.benchmarks import robustness as RB
from commplan_study.benchmarks.sweep import run_sweep
from commplan_study.cli import main
from commplan_study.design.protocol import load_protocol
from commplan_study.errors import BadInput
from commplan_study.pipeline import prediction as P
from commplan_study.pipeline.replicate import replicate
from test_replicate import DEMOS
from test_robustness import tiny_protocol

SEALED = 4141


def one_line_refusal(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"commplan-study {argv[0]}: error: "), err
    for n in needles:
        assert n in err[0], err[0]
    return err[0]


@pytest.fixture(scope="module")
def sealed(tmp_path_factory):
    """The tiny protocol with a sealed seed; its pilot (a sweep at its own settings) and map."""
    tmp = tmp_path_factory.mktemp("seal")
    path = tiny_protocol(tmp, f"\n[confirmation]\nseed = {SEALED}\n")
    proto = load_protocol(path)
    pilot = run_sweep(proto, [], trials=3, workers=1, progress=False, pace=False)
    (tmp / "pilot.json").write_text(json.dumps(pilot))
    m = RB.run_map(proto, tmp / "map", trajectories=1, people=2, progress=False, say=list)
    RB.write(m, tmp / "map")
    return path, tmp


@pytest.fixture()
def ledger(tmp_path, monkeypatch):
    monkeypatch.setenv("COMMPLAN_STUDY_LEDGER", str(tmp_path / "ledger"))
    return tmp_path / "ledger"


def test_no_command_draws_the_sealed_people(sealed, capsys, tmp_path):
    path, tmp = sealed
    one_line_refusal(
        capsys,
        ["trial", "--protocol", str(path), "--study-seed", str(SEALED), "--out",
         str(tmp_path / "t.mcap")],
        "--study-seed", "sealed confirmation seed",
    )  # fmt: skip
    one_line_refusal(
        capsys,
        ["sweep", str(path), "--set", f"pilot.seed={SEALED}", "--figure", str(tmp_path / "s.png")],
        "confirmation",
    )
    one_line_refusal(
        capsys, ["calibrate", str(path), "--pilot-seed", str(SEALED), "--out",
                 str(tmp_path / "c.toml")], "--pilot-seed", "sealed",
    )  # fmt: skip
    assert not list(tmp_path.iterdir())  # nothing written
    # a protocol whose study draws them
    bad = path.with_name("bad.toml")
    bad.write_text(f'extends = "tiny.toml"\n\n[study]\nseed = {SEALED}\n')
    with pytest.raises(BadInput, match="sealed confirmation seed"):
        load_protocol(bad)


def test_confirm_is_refused_without_a_prediction_record(sealed, capsys, tmp_path, ledger):
    path, _ = sealed
    out = tmp_path / "confirm"
    one_line_refusal(
        capsys,
        ["replicate", "--protocol", str(path), "--confirm", "--out", str(out)],
        "--confirm", "no prediction record", "sealed until",
    )  # fmt: skip
    assert not out.exists() and not ledger.exists()


def test_a_prediction_record_and_its_hashes(sealed, capsys, tmp_path, ledger):
    path, tmp = sealed
    out = tmp_path / "confirm"
    argv = ["prereg", str(path), "--predict", "--pilot", str(tmp / "pilot.json"), "--map",
            str(tmp / "map"), "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    rec = json.loads((out / "prediction.json").read_text())
    proto = load_protocol(path)
    assert rec["protocol_sha256"] == proto.sha256
    assert rec["model_sha256"] == P.model_sha256(proto)
    assert (rec["source_sha256"], rec["source_files"]) == P.source_sha256()
    assert rec["confirmation_seed"] == SEALED and rec["participants"] == 2
    pilot = json.loads((tmp / "pilot.json").read_text())["points"][0]["rewards"]
    assert list(rec["hypotheses"]) == ["H1", "H2", "Hand-crafted - Silent"]
    for h, (a, b) in P.predicted_contrasts(proto).items():
        e = rec["hypotheses"][h]
        d = [x - y for x, y in zip(pilot[a], pilot[b])]
        assert e["pilot_mean"] == pytest.approx(sum(d) / len(d))
        lo, hi = e["interval"]
        assert lo < e["pilot_mean"] < hi
        assert e["sign"] == ("+" if lo > 0 else "-" if hi < 0 else "none")
        assert set(e["map"]) == {"above_0", "below_0", "points", "rests_on"}
    doc = (out / "preregistration.md").read_text()
    assert "## Predictions (frozen before the confirmation)" in doc
    assert rec["source_sha256"] in doc and "<!-- commplan-prereg " in doc
    assert doc.index("## Predictions") < doc.index("<!-- commplan-prereg ")


def test_a_pilot_of_other_settings_or_other_people_is_refused(sealed, capsys, tmp_path):
    path, tmp = sealed
    pilot = json.loads((tmp / "pilot.json").read_text())
    cheaper = json.loads(json.dumps(pilot))
    cheaper["points"][0]["set"] = {"planner.budget.trials": 40}
    (tmp_path / "cheaper.json").write_text(json.dumps(cheaper))
    others = {**pilot, "pilot_seed": 9999}
    (tmp_path / "others.json").write_text(json.dumps(others))
    for name, needle in (("cheaper", "planner.budget.trials = 40 (the protocol's 1)"),
                         ("others", "field pilot_seed: 9999")):  # fmt: skip
        argv = ["prereg", str(path), "--predict", "--pilot", str(tmp_path / f"{name}.json"),
                "--out", str(tmp_path / name)]  # fmt: skip
        one_line_refusal(capsys, argv, needle)
        assert not (tmp_path / name).exists()


def test_tune_and_the_demonstrators_refuse_the_sealed_seed(sealed, tmp_path):
    from commplan_study.benchmarks.tune import _check_seed

    proto = load_protocol(sealed[0])
    with pytest.raises(BadInput, match="sealed confirmation seed"):
        _check_seed(proto, SEALED, "validate_seed")
    with pytest.raises(BadInput, match="sealed confirmation seed"):
        replicate(proto, tmp_path / "r", demonstrations=DEMOS | {"seed": SEALED}, progress=False)
    assert not (tmp_path / "r").exists()


def test_a_map_made_before_the_confirmation_table_is_a_map_of_the_protocol(sealed, tmp_path):
    """Naming the sealed seed changes the protocol's sha256 but not what the map ran: its
    settings digest leaves [confirmation] out, and any other setting changes it."""
    path, _ = sealed
    text = path.read_text()
    before = tmp_path / "tiny.toml"
    before.write_text(text.split("\n[confirmation]")[0] + "\n")
    (tmp_path / "base.toml").write_text(path.with_name("base.toml").read_text())
    a, b = load_protocol(path), load_protocol(before)
    # without its own table it has the one it extends (hri2020's), not the tiny protocol's seed
    assert a.sha256 != b.sha256 and b.settings.confirmation != a.settings.confirmation
    assert RB.settings_sha256(a) == RB.settings_sha256(b)
    other = tmp_path / "other.toml"
    other.write_text('extends = "tiny.toml"\n\n[planner]\nmessage_margin = 0.75\n')
    assert RB.settings_sha256(load_protocol(other)) != RB.settings_sha256(b)


def test_the_source_hash_is_of_the_files_not_of_where_they_are(tmp_path):
    """A second reader: the hash recomputed from a copy of the tree elsewhere is the same, and a
    changed byte of one file changes it."""
    h, n = P.source_sha256()
    copies = {}
    for pkg, root in P.package_roots().items():
        copies[pkg] = tmp_path / "elsewhere" / pkg
        shutil.copytree(root, copies[pkg], ignore=shutil.ignore_patterns("__pycache__"))
    assert P.source_sha256(copies) == (h, n) and n > 100
    stats = copies["analysis"] / "stats.py"
    stats.write_bytes(stats.read_bytes() + b"\n")
    assert P.source_sha256(copies)[0] != h


def test_confirm_runs_once_resumes_and_refuses_reuse(sealed, capsys, tmp_path, ledger,
                                                      monkeypatch):  # fmt: skip
    src, tmp = sealed
    path = tmp_path / "tiny.toml"  # a copy: this test changes it
    for f in ("base.toml", "tiny.toml"):
        shutil.copy(src.with_name(f), tmp_path / f)
    out = tmp_path / "confirm"
    argv = ["prereg", str(path), "--predict", "--pilot", str(tmp / "pilot.json"), "--map",
            str(tmp / "map"), "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    r = replicate(path, out, workers=1, demonstrations=DEMOS, progress=False, confirm=True)
    doc = r["results"]
    # the study ran on the sealed people, with the model the record hashed
    study = (out / "study" / "protocol.toml").read_text()
    assert f"seed = {SEALED}" in study and "of = " in study
    assert doc["protocol"]["seed"] == SEALED and doc["protocol"]["name"] == "tiny-confirmation"
    conf = doc["confirmation"]
    assert set(conf["hypotheses"]) == {"H1", "H2", "Hand-crafted - Silent"}
    t1 = doc["table1"]
    for h, row in conf["hypotheses"].items():
        a, b = P.predicted_contrasts(load_protocol(path))[h]
        assert row["observed"] == pytest.approx(
            t1[a]["shared_reward"][0] - t1[b]["shared_reward"][0]
        )
        lo, hi = row["predicted_interval"]
        assert row["held"] == (lo <= row["observed"] <= hi)
    page = (out / "results" / "results.md").read_text()
    assert "**Confirmation**" in page and "| H1 | CommPlan - Silent |" in page
    assert json.loads(next(ledger.iterdir()).read_text())["out"] == str(out.resolve())
    # its deviations against its preregistration: none, the differences by design named as such
    res = tmp_path / "analysed"
    argv_a = ["analyze", str(out / "study"), "--prereg", str(out / "preregistration.md")]
    assert main([*argv_a, "--out", str(res)]) == 0
    settings = (res / "deviations.md").read_text().split("## Settings")[1]
    assert ": 0 setting(s) changed; the study is the confirmation" in settings
    assert "differs from it in 3 setting(s) by design" in settings, settings
    assert settings.count("(planned for a confirmation)") == 3

    # a rerun of the same confirmation resumes: every stage skipped
    again = replicate(path, out, workers=1, demonstrations=DEMOS, progress=False, confirm=True)
    assert again["ran"] == [] and again["results"]["confirmation"] == conf
    capsys.readouterr()
    # the record is frozen now
    one_line_refusal(capsys, argv, "--out", "frozen")
    # a second confirmatory run on the seed, elsewhere, with the same record: refused
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(out / "prediction.json", other / "prediction.json")
    one_line_refusal(
        capsys,
        ["replicate", "--protocol", str(path), "--confirm", "--out", str(other)],
        "--confirm", f"confirmation seed {SEALED} was spent", "second confirmatory run",
    )  # fmt: skip
    assert sorted(p.name for p in other.iterdir()) == ["prediction.json"]
    # the confirmatory study's people cannot be run outside replicate --confirm
    one_line_refusal(
        capsys,
        ["run", str(out / "study" / "protocol.toml"), "--out", str(out / "study")],
        "sealed confirmation seed",
    )
    # nor in a session of one participant
    one_line_refusal(
        capsys,
        ["session", str(out / "study" / "protocol.toml"), "--study", str(out / "study"),
         "--participant", "1", "--no-wait"],
        "sealed confirmation seed",
    )  # fmt: skip
    # a changed protocol: a new, unconfirmed study, and it says so
    path.write_text(path.read_text() + "\n[planner]\nmessage_margin = 0.75\n")
    one_line_refusal(
        capsys,
        ["replicate", "--protocol", str(path), "--confirm", "--out", str(out)],
        "the protocol changed", "new, unconfirmed study",
    )  # fmt: skip
    # and with its own new record, the seed is still spent
    new = tmp_path / "new"
    one_line_refusal(capsys, [*argv[:-1], str(new)], "--map", "a map of another protocol")
    assert main([*argv[:5], "--out", str(new)]) == 0  # its predictions from the pilot alone
    capsys.readouterr()
    one_line_refusal(
        capsys,
        ["replicate", "--protocol", str(path), "--confirm", "--out", str(new)],
        "was spent",
    )  # fmt: skip
    # a changed source: the same
    monkeypatch.setattr(P, "source_sha256", lambda: ("0" * 64, 1))
    one_line_refusal(
        capsys,
        ["replicate", "--protocol", str(path), "--confirm", "--out", str(new)],
        "the source changed", "new, unconfirmed study",
    )  # fmt: skip


def test_a_built_in_protocols_sealed_seed_is_refused_to_every_protocol(tmp_path, capsys,
                                                                        monkeypatch):  # fmt: skip
    """A protocol of one's own, or a command that takes none (`demos`), cannot draw a built-in
    protocol's sealed people either."""
    from commplan_study.design import sealed

    monkeypatch.setattr(sealed, "builtin_sealed", lambda: {4242: "hri2020"})
    one_line_refusal(
        capsys, ["demos", "--seed", "4242", "--out", str(tmp_path / "d")], "--seed", "hri2020's"
    )
    path = tiny_protocol(tmp_path)
    own = tmp_path / "own.toml"
    own.write_text('extends = "tiny.toml"\n\n[study]\nseed = 4242\n')
    assert main(["run", str(own), "--out", str(tmp_path / "s")]) == 2  # after the design's note
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("commplan-study run: error: ") and "hri2020's sealed" in err
    one_line_refusal(
        capsys,
        ["sweep", str(path), "--set", "pilot.seed=4242", "--figure", str(tmp_path / "s.png")],
        "hri2020's sealed",
    )
    one_line_refusal(
        capsys,
        [
            "trial",
            "--protocol",
            str(path),
            "--study-seed",
            "4242",
            "--out",
            str(tmp_path / "t.mcap"),
        ],
        "hri2020's sealed",
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["base.toml", "own.toml", "tiny.toml"]


def test_a_setting_a_later_version_adds_at_its_default_leaves_the_settings_digest(tmp_path):
    """A map stays a map of the protocol when a later version adds a setting whose default
    keeps every trial as it was (the settings as that version reads them, one field wider);
    the same setting at another value changes the digest, as does a changed value."""
    from types import SimpleNamespace

    from pydantic import create_model

    base = load_protocol("hri2020")
    wider = create_model("Wider", __base__=type(base.settings), later_setting=(int, 0))

    def digest(value):
        settings = wider.model_construct(**dict(base.settings), later_setting=value)
        return RB.settings_sha256(SimpleNamespace(settings=settings))

    assert digest(0) == RB.settings_sha256(base)
    assert digest(1) != RB.settings_sha256(base)
    other = tmp_path / "other.toml"
    other.write_text('extends = "hri2020"\n\n[planner]\nmessage_margin = 0.75\n')
    assert RB.settings_sha256(load_protocol(other)) != RB.settings_sha256(base)
