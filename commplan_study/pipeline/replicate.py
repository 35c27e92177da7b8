"""The paper's study end to end (`replicate`, and `demo` on a smaller protocol).

Stages, each recorded when done and skipped when its inputs are unchanged (`pipeline.stages`):

1. demonstrations: no-communication trials of separate people (their own population seed,
   which no protocol uses for participants), as the paper learned its model from people who were
   not its study's participants;
2. model: the interim human model learned from them, with its held-out figures;
3. study: the protocol's within-subject study through the study runner (which itself resumes
   trial by trial);
4. analysis: Friedman and pairwise Wilcoxon (Holm), Table 1 and figures (`analysis.report`);
5. replay: a Rerun recording of every trial of one participant;
6. results: the results page (`pipeline.results`).

OUT/demonstrations, OUT/model, OUT/study (its analysis in OUT/study/results, where `analyze
OUT/study` writes), OUT/replay, OUT/results, OUT/stages.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
from pathlib import Path

from commplan_study.design.protocol import Protocol, load_protocol
from commplan_study.design.protocol import parse_protocol
from commplan_study.design.sealed import check_unsealed, confirmatory_settings
from commplan_study.errors import BadInput
from commplan_study.pipeline import results as R
from commplan_study.pipeline.stages import Pipeline, replace_dir
from commplan_study.vocabulary import STAGES_DIR
from commplan_study.runner.manifest import read_completed, read_meta

# the pipeline records the demonstrations of its domain's embedded model again
# (`Domain.demonstrations`) and learns the model its study's robot uses; the study's protocol
# copy finds it at OUT/study/protocol.toml -> OUT/model/ (`learned_model`)
REPLAY_PARTICIPANT = "P01"
STAGE_NAMES = ["demonstrations", "model", "study", "analysis", "replay", "results"]


def learned_model(domain) -> str:
    """The learned model's path as the study's protocol copy names it."""
    return f"../model/{domain.model_file}"


def _demonstrations(out: Path, domain, demos: dict):
    final = out / "demonstrations"
    for stale in out.glob(".demonstrations.*"):  # the remains of a killed attempt
        shutil.rmtree(stale)
    staged = out / f".demonstrations.{os.getpid()}"
    paths = domain.record_demonstrations(staged, **demos)
    replace_dir(staged, final)
    return [final / p.relative_to(staged) for p in paths], {"logs": len(paths), **demos}


def _model(out: Path, domain, demos: dict):
    path = out / "model" / domain.model_file
    return [path], domain.learn_model(out / "demonstrations", path, demos)


def completed_logs(study: Path) -> list[Path]:
    return [study / t["log_path"] for t in read_completed(study)]


def study_protocol(protocol: Protocol) -> bytes:
    """The protocol as the pipeline's study runs it: its robot uses the model the pipeline learned
    (a protocol that names its own model keeps it). The study directory's copy records the
    model's path relative to itself, and its manifest the model's sha256."""
    if protocol.settings.human_model.model is not None:
        return protocol.raw
    text, n = re.subn(
        r"(?m)^\[human_model\][^\n]*\n",
        lambda m: (
            f'{m.group(0)}model = "{learned_model(protocol.domain)}"   # learned by replicate\n'
        ),
        protocol.raw.decode("utf-8"),
        count=1,
    )
    if n != 1:
        raise BadInput(
            f"{protocol.path}: has no [human_model] section line to add the learned model to",
            field="human_model",
        )
    return text.encode("utf-8")


def _set_aside_if_superseded(study: Path, protocol: Protocol) -> None:
    """A study run with another model or protocol (its inputs changed) is not resumed, and not
    deleted either: it is moved to STUDY.previous-N and the study starts afresh."""
    meta = read_meta(study)
    if not meta:
        return
    if (
        meta.get("model_sha256") == protocol.domain.model_sha256(protocol.model_path())
        and meta.get("protocol_sha256") == protocol.sha256
    ):
        return
    n = 1 + sum(1 for _ in study.parent.glob(f"{study.name}.previous-*"))
    aside = study.with_name(f"{study.name}.previous-{n}")
    os.replace(study, aside)
    print(
        f"replicate: the study's model or protocol changed; the previous study is kept as {aside}",
        file=sys.stderr,
    )


def _study(out: Path, raw: bytes, workers, dask, progress: bool, confirmed: bool = False):
    from commplan_study.runner.study import run_study

    # parsed here, once the model stage has written the model it names
    protocol = parse_protocol(raw, out / "study" / "protocol.toml")
    _set_aside_if_superseded(out / "study", protocol)
    r = run_study(
        protocol, out / "study", workers=workers, dask=dask, progress=progress, confirmed=confirmed
    )
    if r["failed"] or r["completed"] != r["planned"]:
        raise BadInput(
            f"{r['failed']} trial(s) failed, {r['completed']} of {r['planned']} "
            f"completed; run replicate again to retry them",
            field="out",
            value=out,
        )
    return completed_logs(out / "study"), {
        k: r[k] for k in ("planned", "completed", "ran_now", "skipped", "recovered", "workers")
    }


def _analysis(out: Path):
    """The study's analysis, the full set `analyze` writes, into the one results folder
    `analyze OUT/study` writes too (OUT/study/results), with Table 1's columns for the page."""
    from analysis.report import analyze
    from commplan_study.runner.tables import load, result_files
    from commplan_study.files import write_all

    result = analyze(load(out / "study"))
    files = result_files(result, out / "study")
    doc = result.to_json()
    doc["source"] = "study"  # the directory is the pipeline's: do not record this machine's path
    files["stats.json"] = (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode()
    # Table 1's columns (robot communications too, which are not tested) for the results page
    table1 = {
        c: {
            m: [float(res.summary.set_index("condition").at[c, k]) for k in ("mean", "se")]
            for m, res in result.table1.items()
        }
        for c in result.conditions
    }
    files["table1.json"] = (json.dumps(table1, indent=2) + "\n").encode()
    folder = R.analysis_dir(out)
    write_all(folder, files)
    return [folder / name for name in files], {}


def _replay(out: Path):
    from commplan_study.replay import load_logs, save_rrd

    logs = [p for p in completed_logs(out / "study") if p.parent.name == REPLAY_PARTICIPANT]
    # one .rrd per trial (the viewer opens one recording of each file), in the participant's folder
    target = out / "replay" / REPLAY_PARTICIPANT
    if len(logs) == 1:
        target = target.with_suffix(".rrd")
    if target.is_dir():
        shutil.rmtree(target)  # this stage is rerunning: its old outputs are replaced
    target.parent.mkdir(parents=True, exist_ok=True)
    paths = save_rrd(load_logs(logs), target)  # each trial drawn in its domain's scene
    return paths, {"participant": REPLAY_PARTICIPANT, "trials": len(logs)}


# what a pipeline puts in OUT (its stages' folders; a staged folder's temporary is hidden)
# and a confirmation's frozen predictions, written before it (pipeline.prediction)
PIPELINE_ENTRIES = {"demonstrations", "model", "study", "replay", "results", STAGES_DIR}
PIPELINE_ENTRIES |= {"prediction.json", "preregistration.md"}


def _refuse_unrelated(out: Path) -> None:
    """OUT is new, empty, or a pipeline's own (it has stages/, or only what a pipeline killed
    before its first stage record leaves): anything else is someone's folder, refused as `run`
    refuses a non-study directory."""
    if out.exists() and not out.is_dir():
        raise BadInput("exists and is not a directory", field="out", value=out)
    if not out.is_dir() or (out / STAGES_DIR).is_dir():
        return
    other = sorted(
        p.name
        for p in out.iterdir()
        if p.name not in PIPELINE_ENTRIES and not p.name.startswith(".")
    )
    if other:
        raise BadInput(
            f"exists and is not a replicate/demo output (no {STAGES_DIR}/; contains "
            f"{', '.join(other[:3])}{' ...' if len(other) > 3 else ''}); give a new "
            "or empty directory",
            field="out",
            value=out,
        )


def confirmatory_protocol(protocol: Protocol, out: Path) -> tuple[dict, Protocol]:
    """(the prediction record, the protocol of the confirmatory study): `protocol` with the
    settings `design.sealed.confirmatory_settings` names (its sealed seed and N, its name,
    `confirmation.of`). Refused unless out/prediction.json is a record of this exact
    protocol, model and source; the seed is claimed for this run (pipeline.prediction.claim):
    a rerun of the same run resumes, any other confirmatory run on the seed is refused."""
    import tomllib

    from commplan_study.design.protocol import _toml_text
    from commplan_study.pipeline import prediction as P

    c = P.own_confirmation(protocol)
    path = out / P.RECORD
    if not path.is_file():
        raise BadInput(
            f"no prediction record {path}: the confirmation's people (seed {c.seed}) are "
            f"sealed until `commplan-study prereg {protocol.path} --predict --pilot PILOT.json "
            f"--map MAP --out {out}` has frozen the predictions",
            field="confirm",
        )
    from commplan_study.files import sha256_file

    record = {**P.read_record(path), "sha256": sha256_file(path)}
    changed = P.record_matches(record, protocol)
    if changed:
        raise BadInput(
            f"{path}: the {', '.join(k.removesuffix('_sha256') for k in changed)} changed since "
            "the predictions were frozen: this is a new, unconfirmed study; freeze its own "
            "predictions (`prereg --predict`) before a confirmatory run",
            field="confirm",
        )
    planned = confirmatory_settings(protocol)
    for field, key in (("confirmation_seed", "study.seed"), ("participants", "study.participants")):
        if record[field] != planned[key]:
            raise BadInput(f"{path}: field {field}: not the protocol's {planned[key]}")
    how = P.claim(record, out)
    print(
        f"replicate --confirm: {'resuming the' if how == 'resume' else 'the one'} confirmatory "
        f"run on seed {c.seed} ({record['participants']} people), predictions {path}",
        file=sys.stderr,
    )
    data = tomllib.loads(protocol.raw.decode("utf-8"))
    for key, value in planned.items():
        table, field = key.split(".")
        data[table][field] = value
    raw = (
        f"# the confirmatory study of {protocol.study.name} (sha256 {protocol.sha256}), "
        "written by replicate --confirm\n" + _toml_text(data)
    ).encode()
    return record, parse_protocol(raw, out / "study" / "protocol.toml")


def replicate(
    protocol: Protocol | str | os.PathLike,
    out: str | os.PathLike,
    *,
    workers: int | None = None,
    dask: str | None = None,
    demonstrations: dict | None = None,
    progress: bool = True,
    command: str = "commplan-study replicate",
    confirm: bool = False,
) -> dict:
    """Run (or resume) every stage under `out`; returns the results document and where things
    are. `command`: what made it, as the results page says (`demo` runs this too). `confirm`:
    the confirmatory run (`confirmatory_protocol`): the study on the protocol's sealed
    confirmation seed, once, with the prediction record `out`/prediction.json."""
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    record = None
    if confirm:
        record, protocol = confirmatory_protocol(protocol, Path(out))
    domain = protocol.domain
    demos = dict(demonstrations or domain.demonstrations)
    check_unsealed(protocol, demos["seed"], "demonstrator_seed")
    if demos["seed"] == protocol.study.seed:
        raise BadInput(
            "is the study's participant seed: the demonstrators would be its participants",
            field="demonstrator_seed",
            value=demos["seed"],
        )
    out = Path(out)
    _refuse_unrelated(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(
            f"cannot create the directory ({exc.strerror})", field="out", value=out
        ) from None
    p = Pipeline(out, STAGE_NAMES, progress=progress)
    d = p.stage(
        "demonstrations", {"demonstrations": demos}, lambda: _demonstrations(out, domain, demos)
    )
    m = p.stage("model", {"upstream": d.outputs}, lambda: _model(out, domain, demos))
    # a confirmation's robot plans with the model its record hashed, not the one learned here
    studied = protocol.raw if confirm else study_protocol(protocol)
    s = p.stage(
        "study",
        {"protocol_sha256": hashlib.sha256(studied).hexdigest(), "model": m.outputs},
        lambda: _study(out, studied, workers, dask, progress, confirmed=confirm),
    )
    a = p.stage("analysis", {"upstream": s.outputs}, lambda: _analysis(out))
    rp = p.stage("replay", {"upstream": s.outputs}, lambda: _replay(out))
    inputs = {
        "analysis": a.outputs,
        "model": m.outputs,
        "protocol_sha256": protocol.sha256,
        "command": command,
        # a confirmation's record (absent otherwise: a replication's stage inputs unchanged)
        **({"prediction": record} if record else {}),
    }
    p.stage(
        "results",
        inputs,
        lambda: R.write_results(
            out, protocol, m.info, s.info, completed_logs(out / "study"), command, record
        ),
    )
    doc = json.loads((out / R.RESULTS_JSON).read_text())
    return {
        "out": str(out),
        "ran": p.ran,
        "skipped": p.skipped,
        "stage_wall_s": {n: r.wall_s for n, r in p.records.items()},
        "files": {
            "results": str(out / R.RESULTS_MD),
            "figure": str(out / R.FIGURE),
            "analysis": str(R.analysis_dir(out)),
            "replay": str(out / next(iter(rp.outputs))),
            "model": str(out / next(iter(m.outputs))),
            "study": str(out / "study"),
        },
        "results": doc,
    }
