"""Stages that record their completion, so that a pipeline killed at any moment resumes.

A stage is done when its record `OUT/stages/NAME.json` exists, was made from the same inputs
(the sha256 of its settings and of its upstream outputs) and every output it lists is on disk
with the sha256 it had. The record is written atomically after the outputs, so a stage killed
half-way has no record and runs again; its outputs are written atomically too (a temporary file
or directory renamed into place), so what it finds of an earlier attempt is whole or absent.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from commplan_study.files import sha256_file, write_text
from commplan_study.vocabulary import STAGES_DIR


def inputs_sha256(inputs: dict) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()


def output_hashes(root: Path, paths: list[Path]) -> dict[str, str]:
    """{path relative to root: sha256} of the files `paths` (sorted)."""
    return {str(p.relative_to(root)): sha256_file(p) for p in sorted(paths)}


@dataclass
class StageRecord:
    name: str
    inputs_sha256: str
    outputs: dict[str, str]  # relative path -> sha256
    info: dict = field(default_factory=dict)  # what the stage found (figures, counts)
    wall_s: float = 0.0

    def to_json(self) -> str:
        return (
            json.dumps(
                {
                    "stage": self.name,
                    "inputs_sha256": self.inputs_sha256,
                    "outputs": self.outputs,
                    "info": self.info,
                    "wall_s": self.wall_s,
                },
                indent=2,
                sort_keys=True,
            )
            + "\n"
        )


class Pipeline:
    """Runs named stages in order under OUT, skipping those already done; progress on stderr."""

    def __init__(self, out: Path, names: list[str], *, progress: bool = True):
        self.out, self.names, self.progress = Path(out), names, progress
        self.records: dict[str, StageRecord] = {}
        self.ran: list[str] = []
        self.skipped: list[str] = []
        self.t0 = time.perf_counter()

    def _record_path(self, name: str) -> Path:
        return self.out / STAGES_DIR / f"{name}.json"

    def _done(self, name: str, sha: str) -> StageRecord | None:
        try:
            doc = json.loads(self._record_path(name).read_text())
        except (FileNotFoundError, ValueError):
            return None
        if doc.get("inputs_sha256") != sha:
            return None
        for rel, digest in doc.get("outputs", {}).items():
            path = self.out / rel
            if not path.is_file() or sha256_file(path) != digest:
                return None
        return StageRecord(name, sha, doc["outputs"], doc.get("info", {}), doc.get("wall_s", 0.0))

    def say(self, text: str) -> None:
        if self.progress:
            print(text, file=sys.stderr, flush=True)

    def stage(self, name: str, inputs: dict, run) -> StageRecord:
        """`run()` -> (output paths, info) when the stage is not done for these `inputs`."""
        i = self.names.index(name) + 1
        sha = inputs_sha256({"stage": name, **inputs})
        elapsed = time.perf_counter() - self.t0
        done = self._done(name, sha)
        if done is not None:
            self.say(
                f"[{i}/{len(self.names)}] {name}: done already (inputs {sha[:12]}), "
                f"skipped  [{elapsed:.0f} s elapsed]"
            )
            self.skipped.append(name)
            self.records[name] = done
            return done
        self.say(f"[{i}/{len(self.names)}] {name} ...  [{elapsed:.0f} s elapsed]")
        t = time.perf_counter()
        paths, info = run()
        record = StageRecord(
            name, sha, output_hashes(self.out, paths), info, time.perf_counter() - t
        )
        path = self._record_path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, record.to_json())
        self.say(f"[{i}/{len(self.names)}] {name}: done in {record.wall_s:.1f} s")
        self.ran.append(name)
        self.records[name] = record
        return record


def replace_dir(staged: Path, final: Path) -> None:
    """Move a fully written directory into place (an earlier partial copy is removed first)."""
    import shutil

    if final.exists():
        shutil.rmtree(final)
    os.replace(staged, final)
