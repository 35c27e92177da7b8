"""`study.sqlite`, a study's manifest: one row per planned trial, and the study's own facts.

Only the driver writes it (runner.study); see ARCHITECTURE.md for the table and its invariants.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
from datetime import datetime, timezone
from pathlib import Path

from commplan_study.design.schedule import PlannedTrial
from commplan_study.errors import BadInput
from commplan_study.files import fsync_dir

MANIFEST = "study.sqlite"
MANIFEST_SCHEMA_VERSION = "1"

_TRIALS_DDL = """
CREATE TABLE trials (
    participant       TEXT    NOT NULL,
    position          INTEGER NOT NULL,
    condition         TEXT    NOT NULL,
    repetition        INTEGER NOT NULL,
    training          INTEGER NOT NULL CHECK (training IN (0, 1)),
    seed              INTEGER NOT NULL,
    log_path          TEXT    NOT NULL,            -- relative to the study directory
    status            TEXT    NOT NULL DEFAULT 'planned'
                      CHECK (status IN ('planned', 'running', 'completed', 'failed')),
    sha256            TEXT,                        -- of the log file, once completed
    summary_json      TEXT,                        -- the trial summary, once completed
    participant_index INTEGER NOT NULL,            -- k: population draw, counterbalancing row
    human_source      TEXT,                        -- simulated | recorded | live
    attempts          INTEGER NOT NULL DEFAULT 0,  -- times the trial was started
    completions       INTEGER NOT NULL DEFAULT 0,  -- times it completed: 1 at most, by design
    trial_s           REAL,                        -- in-trial wall time of the completed attempt
    started_utc       TEXT,
    finished_utc      TEXT,
    error             TEXT,                        -- why the latest attempt failed
    PRIMARY KEY (participant, position)
)"""
_STUDY_DDL = "CREATE TABLE study (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
_PLAN_FIELDS = ("condition", "repetition", "training", "seed", "log_path", "participant_index")

def now_utc() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")



class Manifest:
    """`study.sqlite`, in WAL mode so that readers (analysis, opening it read-only while a study
    runs) never block the driver.

    synchronous=NORMAL: a commit survives the death of the process (SIGKILL, crash) at once, and
    only a power loss can undo the latest commits. That costs nothing but a rerun: a trial whose
    completion is undone has its log moved aside and runs again, so nothing is lost. FULL would
    add an fsync per commit, two per trial."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.conn = sqlite3.connect(path, isolation_level=None, timeout=30)
            self.conn.row_factory = sqlite3.Row
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")
            self.meta = dict(self.conn.execute("SELECT key, value FROM study").fetchall())
        except sqlite3.DatabaseError as exc:
            raise BadInput(f"{path}: not a study manifest ({exc})") from None

    @staticmethod
    def create(path: Path, meta: dict) -> None:
        """A new manifest, built under a temporary name and renamed: never half-created."""
        tmp = path.with_name(f"{path.name}.tmp")
        # a killed earlier attempt's file and journal: SQLite would roll a stale journal back
        # into the new file
        for stale in (tmp, tmp.with_name(f"{tmp.name}-journal")):
            stale.unlink(missing_ok=True)
        conn = sqlite3.connect(tmp)
        with conn:
            conn.execute(_STUDY_DDL)
            conn.execute(_TRIALS_DDL)
            conn.executemany("INSERT INTO study VALUES (?, ?)", [(k, str(v)) for k, v in meta.items()])
        conn.close()
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)

    @contextlib.contextmanager
    def transaction(self):
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield self.conn
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")

    def set_meta(self, key: str, value) -> None:
        with self.transaction() as c:
            c.execute("INSERT OR REPLACE INTO study VALUES (?, ?)", (key, str(value)))
        self.meta[key] = str(value)

    def rows(self) -> dict[tuple[str, int], sqlite3.Row]:
        return {(r["participant"], r["position"]): r
                for r in self.conn.execute("SELECT * FROM trials ORDER BY participant_index, position")}

    def plan(self, trials: list[PlannedTrial]) -> None:
        """Insert the rows of trials not yet planned; refuse if a planned row differs (the
        schedule of a participant already planned must never change)."""
        existing = self.rows()
        new = []
        for t in trials:
            row = existing.get((t.participant, t.position))
            want = {"condition": t.condition, "repetition": t.repetition,
                    "training": int(t.training), "seed": t.seed, "log_path": t.log_path,
                    "participant_index": t.participant_index}
            if row is None:
                new.append(want | {"participant": t.participant, "position": t.position})
                continue
            diff = [k for k in _PLAN_FIELDS if row[k] != want[k]]
            if diff:
                raise BadInput(f"{self.path}: {t.participant} position {t.position} was planned "
                               f"with a different {', '.join(diff)} than this protocol's schedule "
                               "gives now; refusing to change a running study")
        if new:
            cols = ("participant", "position") + _PLAN_FIELDS
            with self.transaction() as c:
                c.executemany(f"INSERT INTO trials ({', '.join(cols)}) VALUES "
                              f"({', '.join('?' * len(cols))})", [tuple(r[k] for k in cols) for r in new])

    def start(self, t: PlannedTrial, human_source: str) -> int:
        with self.transaction() as c:
            c.execute("UPDATE trials SET status='running', attempts=attempts+1, started_utc=?, "
                      "human_source=?, error=NULL WHERE participant=? AND position=?",
                      (now_utc(), human_source, t.participant, t.position))
            return c.execute("SELECT attempts FROM trials WHERE participant=? AND position=?",
                             (t.participant, t.position)).fetchone()[0]

    def complete(self, t: PlannedTrial, sha256: str, summary: dict, trial_s: float,
                 human_source: str) -> None:
        with self.transaction() as c:
            c.execute("UPDATE trials SET status='completed', sha256=?, summary_json=?, "
                      "trial_s=?, human_source=?, finished_utc=?, completions=completions+1, "
                      "error=NULL WHERE participant=? AND position=?",
                      (sha256, json.dumps(summary, sort_keys=True), trial_s, human_source, now_utc(),
                       t.participant, t.position))

    def fail(self, t: PlannedTrial, error: str) -> None:
        with self.transaction() as c:
            c.execute("UPDATE trials SET status='failed', error=?, finished_utc=? "
                      "WHERE participant=? AND position=?",
                      (error, now_utc(), t.participant, t.position))

    def reset(self, keys: list[tuple[str, int]], note: str | None = None) -> None:
        if keys:
            with self.transaction() as c:
                c.executemany("UPDATE trials SET status='planned', sha256=NULL, summary_json=NULL, "
                              "error=? WHERE participant=? AND position=?",
                              [(note, p, pos) for p, pos in keys])

    def close(self) -> None:
        self.conn.close()
