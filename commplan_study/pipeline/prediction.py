"""Predictions frozen before the confirmation's people are drawn, and the seal on those people.

A protocol's `[confirmation] seed` names a population no command draws (`check_unsealed`; the
protocol's own validation refuses it as study or pilot seed) until `prereg PROTOCOL --predict`
has written a prediction record for that exact protocol, model and source: each hypothesis's
predicted sign and interval, from the pilot runs (a `sweep` JSON: each pilot person's paired
difference) and the robustness map (`robustness`: the share of the assumption space in which the
difference keeps its sign, and the assumptions it rests on), with three hashes:

- `protocol_sha256`: of the resolved protocol's bytes (`Protocol.sha256`);
- `model_sha256`: of the robot's human model (the file the protocol names, else the domain's
  embedded model: `Domain.model_sha256`);
- `source_sha256`: of the package's source tree (`source_sha256`): the sha256 of the lines
  "<sha256 of the file>  <path>\\n", sorted by path, of every file of the packages `planner`,
  `analysis` and `commplan_study` (code, data folders, a domain's page script, the protocols),
  paths relative to the folder holding them ("commplan_study/cli/args.py"; the protocols as
  "commplan_study/protocols/NAME.toml"), caches (__pycache__, .pyc) and dot-files left out.
  Where the tree is installed does not change it.

`replicate --confirm` (pipeline.replicate) runs the study once on the confirmation seed: it
claims the seed in the ledger (`claim`) with the record's hashes and its output folder; a rerun
of that same claim resumes, any other claim of the seed is refused. The ledger is one JSON file
per seed in the folder COMMPLAN_STUDY_LEDGER names, by default the user's state folder
($XDG_STATE_HOME or ~/.local/state, then commplan-study/confirmations): a guard against running
a confirmation twice by accident on one machine, not against someone who deletes it; the public
guard is the prediction record published (committed) before the run.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
from scipy import stats

# check_unsealed is also read from here
from commplan_study.design.sealed import check_unsealed, confirmatory_settings  # noqa: F401
from commplan_study.errors import BadInput, read_input
from commplan_study.files import write_text

from commplan_study.pipeline.results import PAPER_TABLE1

#: the measure of the pilot's paired differences (a `sweep`'s), so of every prediction: the
#: protocol's hypotheses judged on it are predicted
MEASURE = "shared_reward"
#: predicted beside the protocol's hypotheses when it runs both conditions: what the rules'
#: messages buy over silence, on which the robustness of a CommPlan - Hand-crafted rests
BESIDE = {"Hand-crafted - Silent": ("Hand-crafted", "Silent")}
RECORD = "prediction.json"
KIND = "commplan-prediction"
SOURCE_PACKAGES = ("planner", "analysis", "commplan_study")


def package_roots() -> dict[str, Path]:
    """Where each package of the source tree is (installed or editable)."""
    import importlib.util

    return {p: Path(importlib.util.find_spec(p).origin).parent for p in SOURCE_PACKAGES}


def _source_files(roots: dict[str, Path] | None = None) -> list[tuple[str, Path]]:
    roots = roots or package_roots()
    files = []
    for pkg, root in roots.items():
        for f in root.rglob("*"):
            rel = f.relative_to(root)
            if not f.is_file() or any(p.startswith(".") or p == "__pycache__" for p in rel.parts):
                continue
            if f.suffix not in (".pyc", ".pyo"):  # every file it ships: code, data, pages
                files.append((f"{pkg}/{rel.as_posix()}", f))
    from commplan_study.design.protocol import builtin_path  # the protocols ship apart

    protocols = builtin_path("hri2020").parent
    if protocols != roots["commplan_study"] / "protocols":
        for f in protocols.iterdir():  # as a wheel holds them: the .toml files, __init__.py
            if f.suffix not in (".py", ".toml"):
                continue
            files.append((f"commplan_study/protocols/{f.name}", f))
    return sorted(files)


def source_sha256(roots: dict[str, Path] | None = None) -> tuple[str, int]:
    """(the source tree's sha256, the number of files it covers): module doc. `roots`: the
    packages' folders (default: where they are imported from)."""
    lines = [
        f"{hashlib.sha256(f.read_bytes()).hexdigest()}  {name}\n"
        for name, f in _source_files(roots)
    ]
    return hashlib.sha256("".join(lines).encode()).hexdigest(), len(lines)


def model_sha256(protocol) -> str:
    return protocol.domain.model_sha256(protocol.model_path())


def identity(protocol) -> dict:
    """The three hashes a prediction record is for."""
    src, n = source_sha256()
    return {
        "protocol_sha256": protocol.sha256,
        "model_sha256": model_sha256(protocol),
        "source_sha256": src,
        "source_files": n,
    }


def own_confirmation(protocol):
    """The protocol's `[confirmation]`, which must be stated in its own file: a protocol that
    only inherits it (`extends`) would spend its base's sealed people on another study."""
    import tomllib

    c = protocol.settings.confirmation
    if c is None:
        raise BadInput(
            f"{protocol.path}: field confirmation: missing; a confirmatory run needs a "
            "[confirmation] table with the seed of its sealed population"
        )
    try:
        data = tomllib.loads(protocol.path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return c
    if "extends" in data and "confirmation" not in data:
        raise BadInput(
            f"{protocol.path}: field confirmation: inherited from {data['extends']}; state this "
            "protocol's own [confirmation] seed (its base's people are its base's to confirm)"
        )
    return c


# --- the prediction ----------------------------------------------------------------------------


def _pilot_point(protocol, pilot: dict, source: str) -> dict:
    """The `sweep` JSON's point at the protocol's own settings (the point whose `set` is empty,
    or the only one, whose settings must then be the protocol's): the predictions are of the
    study's robot and person, on pilot people (the protocol's pilot seed, never a sealed one)."""
    from commplan_study.design.protocol import setting_differences, with_overrides

    point = _pilot_points(pilot, source)
    seed = pilot.get("pilot_seed")
    if seed != protocol.settings.pilot.seed:
        raise BadInput(
            f"{source}: field pilot_seed: {seed}; expected the protocol's pilot people "
            f"(seed {protocol.settings.pilot.seed})"
        )
    changed = setting_differences(protocol, with_overrides(protocol, point.get("set") or {}))
    if changed:
        raise BadInput(
            f"{source}: field points: the pilot ran with "
            + ", ".join(f"{k} = {b} (the protocol's {a})" for k, a, b in changed)
            + "; the predictions are of the study's own settings: pilot at those"
        )
    return point


def _pilot_points(pilot: dict, source: str) -> dict:
    points = pilot.get("points")
    if not isinstance(points, list) or not points:
        raise BadInput(f"{source}: field points: expected the JSON a `sweep` wrote")
    point = next((p for p in points if not p.get("set")), points[0] if len(points) == 1 else None)
    if point is None:
        raise BadInput(
            f"{source}: field points: {len(points)} points and none at the protocol's own "
            "settings; expected a sweep of one point"
        )
    rewards = point.get("rewards", {})
    missing = [c for c in ("Silent", "Hand-crafted", "CommPlan") if c not in rewards]
    if missing:
        raise BadInput(
            f"{source}: field rewards: no per-person rewards of {', '.join(missing)}; expected "
            "a sweep of all three conditions"
        )
    return point


def _pilot_differences(point: dict, a: str, b: str) -> np.ndarray:
    """Each pilot person's paired difference a - b in shared reward."""
    rewards = point["rewards"]
    return np.asarray(rewards[a], float) - np.asarray(rewards[b], float)


def predicted(d: np.ndarray, n_confirm: int, level: float = 0.95) -> dict:
    """The prediction of the confirmation's mean paired difference over its `n_confirm` people
    from the pilot's `d`: the t prediction interval of a new sample mean, mean ± t(n-1) s
    sqrt(1/n + 1/N). It takes a confirmation person's difference to vary as a pilot person's
    single trial does: the study averages two repetitions, so it is on the wide side. The
    predicted sign is the interval's when it excludes 0, else none."""
    n = d.size
    if n < 2:
        raise BadInput("expected at least 2 pilot people", field="pilot")
    m, s = float(d.mean()), float(d.std(ddof=1))
    h = float(stats.t.ppf(0.5 + level / 2, n - 1) * s * math.sqrt(1 / n + 1 / n_confirm))
    lo, hi = m - h, m + h
    sign = "+" if lo > 0 else "-" if hi < 0 else "none"
    return {"sign": sign, "interval": [lo, hi], "pilot_mean": m, "pilot_sd": s, "pilot_n": n}


def make_record(protocol, pilot: dict, pilot_source: str, pilot_sha: str, robustness: dict | None,
                map_sha: str | None) -> dict:  # fmt: skip
    """The prediction record (module doc)."""
    from commplan_study import __version__
    from commplan_study.benchmarks.robustness import output_name, rests_on

    c = own_confirmation(protocol)
    if pilot.get("protocol") != protocol.study.name:
        raise BadInput(
            f"{pilot_source}: field protocol: {pilot.get('protocol')!r}; expected a pilot of "
            f"{protocol.study.name}"
        )
    from commplan_study.benchmarks.robustness import settings_sha256

    if robustness is not None and robustness.get("settings_sha256") != settings_sha256(protocol):
        raise BadInput(
            "a map of another protocol's settings (its protocol sha256 "
            f"{str(robustness.get('protocol_sha256'))[:12]}"
            f", this one {protocol.sha256[:12]}); run `robustness` on this protocol",
            field="map",
        )
    n_confirm = confirmatory_settings(protocol)["study.participants"]
    point = _pilot_point(protocol, pilot, pilot_source)
    hyps = {}
    for h, (a, b) in predicted_contrasts(protocol).items():
        p = predicted(_pilot_differences(point, a, b), n_confirm)
        paper = (  # none: a condition the paper did not run
            PAPER_TABLE1[a][MEASURE][0] - PAPER_TABLE1[b][MEASURE][0]
            if {a, b} <= set(PAPER_TABLE1)
            else None
        )
        entry = {"contrast": f"{a} - {b}", "measure": MEASURE, **p, "paper": paper}
        o = output_name(f"{a} - {b}", MEASURE)
        if robustness is not None and o in robustness["sign_shares"]:
            share = robustness["sign_shares"][o]
            entry["map"] = {
                "above_0": share["above_0"],
                "below_0": share["below_0"],
                "points": share["points"],
                "rests_on": rests_on(robustness, o),
            }
        hyps[h] = entry
    return {
        "kind": KIND,
        "protocol": protocol.study.name,
        **identity(protocol),
        "package_version": __version__,
        "confirmation_seed": c.seed,
        "participants": n_confirm,
        "created_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "pilot": {"file": Path(pilot_source).name, "sha256": pilot_sha,
                  "pilot_seed": pilot.get("pilot_seed"), "people": pilot.get("trials"),
                  "set": point.get("set") or {}},
        "map": None if robustness is None else {
            "sha256": map_sha, "trials": robustness["trials"]["total"],
            "people": robustness["people"], "set": robustness["set"],
        },
        "rule": "held when the observed mean paired difference lies inside the predicted interval "
        "(95 % t prediction interval of the confirmation's mean from the pilot people)",
        "hypotheses": hyps,
    }  # fmt: skip


def predicted_contrasts(protocol) -> dict[str, tuple[str, str]]:
    """What a prediction record predicts: the protocol's hypotheses judged on the pilot's
    measure (`design.hypotheses`; the paper's H1 and H2 by default), then `BESIDE` where the
    protocol runs its conditions and states no hypothesis of that contrast."""
    from commplan_study.design.hypotheses import of_settings

    stated = {
        h: hyp.conditions
        for h, hyp in of_settings(protocol.settings).items()
        if MEASURE in hyp.measures
    }
    run = set(protocol.study.conditions)
    return stated | {h: c for h, c in BESIDE.items() if set(c) <= run and c not in stated.values()}


def write_record(record: dict, out: Path) -> Path:
    path = out / RECORD if out.suffix != ".json" else out
    if path.exists():
        old = read_record(path)
        if old.get("confirmed_by") or claimed(old["confirmation_seed"]):
            raise BadInput(
                "holds a prediction whose confirmation has begun; it is frozen",
                field="out",
                value=path,
            )
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(record, indent=2) + "\n")
    return path


def read_record(path: str | os.PathLike) -> dict:
    raw = read_input(Path(path), f"a prediction record written by `prereg --predict` ({RECORD})")
    try:
        doc = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        raise BadInput(f"{path}: not JSON; expected a prediction record") from None
    if not isinstance(doc, dict) or doc.get("kind") != KIND:
        raise BadInput(f"{path}: field kind: expected {KIND!r} (a `prereg --predict` record)")
    return doc


def record_matches(record: dict, protocol) -> list[str]:
    """The hashes in which `record` differs from the protocol, model and source of now."""
    now = identity(protocol)
    return [
        k for k in ("protocol_sha256", "model_sha256", "source_sha256") if record.get(k) != now[k]
    ]


def render_section(record: dict) -> str:
    """The preregistration's section of the frozen predictions."""
    lines = [
        "## Predictions (frozen before the confirmation)",
        "",
        f"Confirmatory population: seed {record['confirmation_seed']}, "
        f"{record['participants']} people, drawn once by `replicate --confirm` after this "
        f"record. Protocol sha256 `{record['protocol_sha256']}`, human model sha256 "
        f"`{record['model_sha256']}`, source tree sha256 `{record['source_sha256']}` "
        f"({record['source_files']} files). Pilot: {record['pilot']['file']} (sha256 "
        f"{record['pilot']['sha256'][:12]}, pilot seed {record['pilot']['pilot_seed']}, "
        f"{record['pilot']['people']} people)"
        + (
            f"; robustness map: {record['map']['trials']} trials on {record['map']['people']} "
            f"pilot people (sha256 {record['map']['sha256'][:12]})."
            if record["map"]
            else "; no robustness map."
        ),
        "",
        f"Rule: {record['rule']}.",
        "",
        "| hypothesis | difference (shared reward) | predicted sign | predicted interval | "
        "pilot mean | share of the map keeping it | rests on | paper |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for h, e in record["hypotheses"].items():
        m = e.get("map")
        keep = "—"
        if m:
            keep = f"{m['above_0']:.0%} above 0, {m['below_0']:.0%} below ({m['points']} points)"
        lo, hi = e["interval"]
        lines.append(
            f"| {h} | {e['contrast']} | {e['sign']} | [{lo:+.1f}, {hi:+.1f}] | "
            f"{e['pilot_mean']:+.1f} | {keep} | {', '.join(m['rests_on']) if m else '—'} | "
            f"{'—' if e['paper'] is None else format(e['paper'], '+.1f')} |"
        )
    return "\n".join(lines) + "\n"


# --- the ledger of confirmatory runs ---------------------------------------------------------


def ledger_dir() -> Path:
    env = os.environ.get("COMMPLAN_STUDY_LEDGER")
    if env:
        return Path(env)
    state = os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state"
    return Path(state) / "commplan-study" / "confirmations"


def _ledger_file(seed: int) -> Path:
    return ledger_dir() / f"seed-{int(seed)}.json"


def claimed(seed: int) -> dict | None:
    try:
        return json.loads(_ledger_file(seed).read_text())
    except (OSError, ValueError):
        return None


def claim(record: dict, out: Path) -> str:
    """Claim the confirmation seed for this record's run in `out`: "new" the first time,
    "resume" for the same record and folder; BadInput for any other (the seed is spent)."""
    seed = record["confirmation_seed"]
    entry = {
        "seed": seed,
        "protocol": record["protocol"],
        "protocol_sha256": record["protocol_sha256"],
        "model_sha256": record["model_sha256"],
        "source_sha256": record["source_sha256"],
        "out": str(Path(out).resolve()),
    }
    old = claimed(seed)
    if old is not None:
        if {k: old.get(k) for k in entry} == entry:
            return "resume"
        raise BadInput(
            f"confirmation seed {seed} was spent by the confirmatory run of "
            f"{old.get('protocol')} in {old.get('out')} (protocol {old.get('protocol_sha256', '')[:12]}, "
            f"source {old.get('source_sha256', '')[:12]}, begun {old.get('at')}); a second "
            "confirmatory run on its people is refused: name a new [confirmation] seed, and this "
            "is a new study",
            field="confirm",
        )
    path = _ledger_file(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    entry["at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    try:  # exclusive create: two runs that start together cannot both claim it
        with open(path, "x") as fh:
            fh.write(json.dumps(entry, indent=2) + "\n")
    except FileExistsError:
        return claim(record, out)
    return "new"
