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

from commplan_study.design.questionnaire import MAX_TEXT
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
    stop_steps        INTEGER,                     -- its log's safety-stop steps, once completed
    PRIMARY KEY (participant, position)
)"""
# columns added to `trials` after its first version: a study made before one gets it when a run
# or session opens it (`Manifest.upgrade`); its trials completed before then have it NULL
_ADDED_COLUMNS = {"stop_steps": "INTEGER"}
_STUDY_DDL = "CREATE TABLE study (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
# the tables of a session with people (design.questionnaire's forms, the experimenter's notes)
_PEOPLE_DDL = (
    """CREATE TABLE IF NOT EXISTS answers (
        participant   TEXT NOT NULL,
        form          TEXT NOT NULL,
        condition     TEXT NOT NULL DEFAULT '',   -- the condition a questionnaire is about
        answers_json  TEXT NOT NULL,
        submitted_utc TEXT NOT NULL,
        PRIMARY KEY (participant, form, condition))""",
    """CREATE TABLE IF NOT EXISTS annotations (
        participant TEXT    NOT NULL,
        position    INTEGER,                      -- the trial, if one was current
        step        INTEGER,                      -- its step when the note was taken
        utc         TEXT    NOT NULL,
        text        TEXT    NOT NULL)""",
    # an online study's participants (`serve`): who arrived for which slot of the schedule,
    # given atomically, so two people arriving at once never share one; `panel_json`: what a
    # recruiting panel's link said of her (Prolific's ids), stored, never shown
    """CREATE TABLE IF NOT EXISTS assignments (
        participant  TEXT PRIMARY KEY,
        assigned_utc TEXT NOT NULL,
        panel_json   TEXT NOT NULL DEFAULT '{}')""",
    # an online study's participants who returned (quit on her page, or the panel's return):
    # her slot is hers still (her finished trials are kept, the analysis leaves her out by
    # `[exclusions] returned`); `replaced_by`: the slot added beyond the plan with her order of
    # conditions, which the next arrival is given first (`Manifest.record_return`)
    """CREATE TABLE IF NOT EXISTS returns (
        participant  TEXT PRIMARY KEY,
        how          TEXT NOT NULL,               -- page | panel
        returned_utc TEXT NOT NULL,
        replaced_by  TEXT)""",
    # the experimenter's aborts, one row each: the trial's row keeps only its latest attempt
    """CREATE TABLE IF NOT EXISTS aborts (
        participant TEXT    NOT NULL,
        position    INTEGER NOT NULL,
        attempt     INTEGER NOT NULL,             -- the trial's attempt that was aborted
        step        INTEGER NOT NULL,             -- steps it had run
        partial_log TEXT,                         -- its log, kept aside (relative to the study)
        utc         TEXT    NOT NULL)""",
)
# a personalised study's robot models (design.protocol `[robot] personalise`): one row per
# participant, written once her probe (the training trial) has completed, read by every trial
# of hers after it
_PERSONAL_DDL = """CREATE TABLE IF NOT EXISTS personal (
    participant      TEXT PRIMARY KEY,
    method           TEXT NOT NULL,                 -- probe
    record_json      TEXT NOT NULL,                 -- domains.kitchen.learning.personalise.personal_record
    sha256           TEXT NOT NULL,                 -- the record's (of its canonical JSON)
    probe_log        TEXT NOT NULL,                 -- the probe's log, relative to the study
    probe_sha256     TEXT NOT NULL,                 -- the log's, as recorded at completion
    made_utc         TEXT NOT NULL)"""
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
            conn.executemany(
                "INSERT INTO study VALUES (?, ?)", [(k, str(v)) for k, v in meta.items()]
            )
        conn.close()
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)

    def upgrade(self) -> None:
        """Add the `trials` columns a manifest made by an older version lacks (_ADDED_COLUMNS)."""
        have = {row[1] for row in self.conn.execute("PRAGMA table_info(trials)")}
        for name, kind in _ADDED_COLUMNS.items():
            if name not in have:
                with self.transaction() as c:
                    c.execute(f"ALTER TABLE trials ADD COLUMN {name} {kind}")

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
        return {
            (r["participant"], r["position"]): r
            for r in self.conn.execute("SELECT * FROM trials ORDER BY participant_index, position")
        }

    def plan(self, trials: list[PlannedTrial]) -> None:
        """Insert the rows of trials not yet planned; refuse if a planned row differs (the
        schedule of a participant already planned must never change)."""
        existing = self.rows()
        new = []
        for t in trials:
            row = existing.get((t.participant, t.position))
            want = {
                "condition": t.condition,
                "repetition": t.repetition,
                "training": int(t.training),
                "seed": t.seed,
                "log_path": t.log_path,
                "participant_index": t.participant_index,
            }
            if row is None:
                new.append(want | {"participant": t.participant, "position": t.position})
                continue
            diff = [k for k in _PLAN_FIELDS if row[k] != want[k]]
            if diff:
                raise BadInput(
                    f"{self.path}: {t.participant} position {t.position} was planned "
                    f"with a different {', '.join(diff)} than this protocol's schedule "
                    "gives now; refusing to change a running study"
                )
        if new:
            with self.transaction() as c:
                _insert_plan(c, new)

    def start(self, t: PlannedTrial, human_source: str) -> int:
        with self.transaction() as c:
            c.execute(
                "UPDATE trials SET status='running', attempts=attempts+1, started_utc=?, "
                "human_source=?, error=NULL WHERE participant=? AND position=?",
                (now_utc(), human_source, t.participant, t.position),
            )
            return c.execute(
                "SELECT attempts FROM trials WHERE participant=? AND position=?",
                (t.participant, t.position),
            ).fetchone()[0]

    def complete(
        self,
        t: PlannedTrial,
        sha256: str,
        summary: dict,
        trial_s: float,
        human_source: str,
        stop_steps: int | None,
    ) -> None:
        """`stop_steps`: the arm's safety-stop steps its log records (None: its log unread)."""
        with self.transaction() as c:
            c.execute(
                "UPDATE trials SET status='completed', sha256=?, summary_json=?, "
                "trial_s=?, human_source=?, stop_steps=?, finished_utc=?, "
                "completions=completions+1, error=NULL WHERE participant=? AND position=?",
                (
                    sha256,
                    json.dumps(summary, sort_keys=True),
                    trial_s,
                    human_source,
                    stop_steps,
                    now_utc(),
                    t.participant,
                    t.position,
                ),
            )

    def fail(self, t: PlannedTrial, error: str) -> None:
        with self.transaction() as c:
            c.execute(
                "UPDATE trials SET status='failed', error=?, finished_utc=? "
                "WHERE participant=? AND position=?",
                (error, now_utc(), t.participant, t.position),
            )

    def reset(self, keys: list[tuple[str, int]], note: str | None = None) -> None:
        if keys:
            with self.transaction() as c:
                c.executemany(
                    "UPDATE trials SET status='planned', sha256=NULL, summary_json=NULL, "
                    "stop_steps=NULL, error=? WHERE participant=? AND position=?",
                    [(note, p, pos) for p, pos in keys],
                )

    def assign_next(self, order: list[str], panel: dict | None = None) -> str | None:
        """The first participant of `order` (the schedule's) that nobody has: not assigned, no
        trial started, no form stored. Taken in one IMMEDIATE transaction, so two servers or
        threads never give one slot twice; None when every slot is taken."""
        with self.transaction() as c:
            taken = {r[0] for r in c.execute("SELECT participant FROM assignments")}
            taken |= {
                r[0]
                for r in c.execute(
                    "SELECT DISTINCT participant FROM trials WHERE status!='planned' OR attempts>0"
                )
            }
            taken |= {r[0] for r in c.execute("SELECT DISTINCT participant FROM answers")}
            free = next((p for p in order if p not in taken), None)
            if free is not None:
                c.execute(
                    "INSERT INTO assignments VALUES (?, ?, ?)",
                    (free, now_utc(), json.dumps(panel or {}, sort_keys=True)),
                )
            return free

    def record_return(
        self, participant: str, how: str, replacement: list[PlannedTrial] = ()
    ) -> bool:
        """She returned (`how`: page | panel), and the participant `replacement` plans (her
        order of conditions, beyond the plan: the trials of every participant up to it) is
        planned with it, in one transaction. False, and nothing written, if she had returned
        already."""
        with self.transaction() as c:
            ensure_tables(c)
            replaced_by = replacement[-1].participant if replacement else None
            cur = c.execute(
                "INSERT OR IGNORE INTO returns VALUES (?, ?, ?, ?)",
                (participant, how, now_utc(), replaced_by),
            )
            if cur.rowcount != 1:
                return False
            if replacement:
                _insert_plan(
                    c,
                    [
                        {
                            "participant": t.participant,
                            "position": t.position,
                            "condition": t.condition,
                            "repetition": t.repetition,
                            "training": int(t.training),
                            "seed": t.seed,
                            "log_path": t.log_path,
                            "participant_index": t.participant_index,
                        }
                        for t in replacement
                    ],
                )
                n = replacement[-1].participant_index
                c.execute("INSERT OR REPLACE INTO study VALUES ('participants', ?)", (str(n),))
                self.meta["participants"] = str(n)
            return True

    def returned(self) -> dict[str, dict]:
        """Table `returns`: participant -> how, returned_utc, replaced_by."""
        return _returned(self.conn)

    def panel_participant(self, key: str, value: str) -> str | None:
        """The participant whose panel record has `key` = `value` (a Prolific participant who
        comes back gets her own slot again), or None."""
        row = self.conn.execute(
            "SELECT participant FROM assignments WHERE json_extract(panel_json, ?) = ?",
            (f"$.{key}", value),
        ).fetchone()
        return None if row is None else row[0]

    def assigned(self) -> list[str]:
        """The participants an online study has given out, in the order they were given."""
        return [
            r[0] for r in self.conn.execute("SELECT participant FROM assignments ORDER BY rowid")
        ]

    def record_abort(self, t: PlannedTrial, step: int, partial_log: str | None) -> None:
        """The experimenter aborted trial `t` after `step` steps (table `aborts`)."""
        with self.transaction() as c:
            attempt = c.execute(
                "SELECT attempts FROM trials WHERE participant=? AND position=?",
                (t.participant, t.position),
            ).fetchone()[0]
            c.execute(
                "INSERT INTO aborts VALUES (?, ?, ?, ?, ?, ?)",
                (t.participant, t.position, attempt, step, partial_log, now_utc()),
            )

    def answered(self, participant: str) -> set[tuple[str, str]]:
        """(form, condition) pairs stored for `participant` (the tables of `ensure_tables`)."""
        return _answered(self.conn, participant)

    def personal(self, participant: str) -> dict | None:
        """Her robot model's record (table `personal`), or None if none is stored yet."""
        if not self.conn.execute(
            "SELECT 1 FROM sqlite_master WHERE type='table' AND name='personal'"
        ).fetchone():
            return None
        row = self.conn.execute(
            "SELECT record_json FROM personal WHERE participant=?", (participant,)
        ).fetchone()
        return None if row is None else json.loads(row[0])

    def store_personal(
        self, participant: str, record: dict, probe_log: str, probe_sha256: str
    ) -> None:
        """Her robot model's record, once (a stored one is never replaced: every trial of hers
        plans with the same model)."""
        with self.transaction() as c:
            c.execute(_PERSONAL_DDL)
            c.execute(
                "INSERT OR IGNORE INTO personal VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    participant,
                    record["method"],
                    json.dumps(record, sort_keys=True),
                    record["sha256"],
                    probe_log,
                    probe_sha256,
                    now_utc(),
                ),
            )

    def close(self) -> None:
        self.conn.close()


# --- answers and annotations: the tables of a session with people -----------------------------


def _insert_plan(c: sqlite3.Connection, rows: list[dict]) -> None:
    cols = ("participant", "position") + _PLAN_FIELDS
    c.executemany(
        f"INSERT INTO trials ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
        [tuple(r[k] for k in cols) for r in rows],
    )


def ensure_tables(conn: sqlite3.Connection) -> None:
    """Add the tables to a manifest (one made before sessions with people had them)."""
    for ddl in _PEOPLE_DDL:
        conn.execute(ddl)


def _connect(manifest: Path) -> sqlite3.Connection:
    # used by one thread at a time (the web server's, then the closing one after it stopped)
    conn = sqlite3.connect(manifest, isolation_level=None, timeout=30, check_same_thread=False)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    ensure_tables(conn)
    return conn


def _answered(conn: sqlite3.Connection, participant: str) -> set[tuple[str, str]]:
    return {
        (f, c)
        for f, c in conn.execute(
            "SELECT form, condition FROM answers WHERE participant=?", (participant,)
        )
    }


def _returned(conn: sqlite3.Connection) -> dict[str, dict]:
    try:
        rows = conn.execute(
            "SELECT participant, how, returned_utc, replaced_by FROM returns ORDER BY rowid"
        ).fetchall()
    except sqlite3.OperationalError:  # a manifest made before the table
        return {}
    return {r[0]: {"how": r[1], "returned_utc": r[2], "replaced_by": r[3]} for r in rows}


def read_returned(manifest: Path) -> dict[str, dict]:
    """Table `returns`, read-only ({} for a study that has none)."""
    with sqlite3.connect(f"file:{manifest}?mode=ro", uri=True) as conn:
        return _returned(conn)


def read_aborts(manifest: Path) -> list[dict]:
    """Table `aborts`, read-only, in order of participant, position and attempt ([] where the
    manifest has none: a study without people, or made before it was recorded)."""
    with sqlite3.connect(f"file:{manifest}?mode=ro", uri=True) as conn:
        conn.row_factory = sqlite3.Row
        try:
            rows = conn.execute(
                "SELECT * FROM aborts ORDER BY participant, position, attempt"
            ).fetchall()
        except sqlite3.OperationalError:
            return []
    return [dict(r) for r in rows]


def read_assigned(manifest: Path) -> list[str]:
    """An online study's participants given a slot (table `assignments`), read-only; [] for a
    study served otherwise."""
    with sqlite3.connect(f"file:{manifest}?mode=ro", uri=True) as conn:
        try:
            return [
                r[0] for r in conn.execute("SELECT participant FROM assignments ORDER BY rowid")
            ]
        except sqlite3.OperationalError:
            return []


def stored_forms(manifest: Path) -> dict[str, set[tuple[str, str]]]:
    """(form, condition) pairs stored per participant (table `answers`), read-only; {} where
    the manifest has no such table (a study without people)."""
    with sqlite3.connect(f"file:{manifest}?mode=ro", uri=True) as conn:
        try:
            rows = conn.execute("SELECT participant, form, condition FROM answers").fetchall()
        except sqlite3.OperationalError:
            return {}
    out: dict[str, set[tuple[str, str]]] = {}
    for p, f, c in rows:
        out.setdefault(p, set()).add((f, c or ""))
    return out


class AnswerStore:
    """The `answers` and `annotations` tables of one study's manifest (its own connection, so
    the web server's thread never shares the study driver's)."""

    def __init__(self, manifest: str | Path):
        self.conn = _connect(Path(manifest))

    def store(self, participant: str, form: str, condition: str, answers: dict) -> bool:
        """Store one form in one transaction; False if that form was stored already (a page
        sent twice keeps the first answers)."""
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            cur = self.conn.execute(
                "INSERT OR IGNORE INTO answers VALUES (?, ?, ?, ?, ?)",
                (participant, form, condition, json.dumps(answers, sort_keys=True), now_utc()),
            )
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")
        return cur.rowcount == 1

    def answered(self, participant: str) -> set[tuple[str, str]]:
        """(form, condition) pairs stored for `participant`."""
        return _answered(self.conn, participant)

    def annotate(self, participant: str, position: int | None, step: int | None, text: str) -> None:
        with self.conn:
            self.conn.execute(
                "INSERT INTO annotations VALUES (?, ?, ?, ?, ?)",
                (participant, position, step, now_utc(), text[:MAX_TEXT]),
            )

    def close(self) -> None:
        self.conn.close()


def read_answers(manifest: str | Path) -> list[dict]:
    """Every stored form of a study (read-only; [] for a study without answers)."""
    manifest = Path(manifest)
    try:
        with sqlite3.connect(f"file:{manifest}?mode=ro", uri=True) as conn:
            rows = conn.execute(
                "SELECT participant, form, condition, answers_json FROM answers "
                "ORDER BY participant, form, condition"
            ).fetchall()
    except sqlite3.OperationalError as exc:
        if "no such table" in str(exc):
            return []
        raise BadInput(f"{manifest}: cannot read table 'answers' ({exc})") from None
    out = []
    for participant, form, condition, text in rows:
        try:
            answers = json.loads(text)
        except json.JSONDecodeError:
            raise BadInput(
                f"{manifest}: field 'answers_json' of {participant} {form} {condition} is not JSON"
            ) from None
        out.append(
            {"participant": participant, "form": form, "condition": condition, "answers": answers}
        )
    return out


def read_trials(manifest: str | Path):
    """Table `trials` of a manifest, read-only, as a pandas DataFrame (what the analysis reads;
    a study may be running)."""
    import pandas as pd

    manifest = Path(manifest)
    try:
        with sqlite3.connect(f"file:{manifest}?mode=ro", uri=True) as conn:
            return pd.read_sql_query("SELECT * FROM trials", conn)
    except (sqlite3.DatabaseError, pd.errors.DatabaseError) as exc:
        raise BadInput(f"{manifest}: cannot read table 'trials' ({exc})") from None


def completed_trials(conn: sqlite3.Connection, participant: str | None = None) -> list[dict]:
    """The completed trials of a manifest (of one participant, if given), in the order of
    participant and position: position, participant, condition, repetition, training, log_path
    and the stored summary (a dict; {} where none or unreadable)."""
    where, args = ("AND participant=? ", (participant,)) if participant is not None else ("", ())
    out = []
    for row in conn.execute(
        "SELECT participant, position, condition, repetition, training, log_path, "
        f"summary_json FROM trials WHERE status='completed' {where}"
        "ORDER BY participant, position",
        args,
    ):
        try:
            summary = json.loads(row[6]) if row[6] else {}
        except json.JSONDecodeError:
            summary = {}
        out.append(
            {
                "participant": row[0],
                "position": row[1],
                "condition": row[2],
                "repetition": row[3],
                "training": bool(row[4]),
                "log_path": row[5],
                "summary": summary,
            }
        )
    return out


def read_completed(study: Path) -> list[dict]:
    """`completed_trials` of a study directory's manifest, read-only."""
    with sqlite3.connect(f"file:{Path(study) / MANIFEST}?mode=ro", uri=True) as conn:
        return completed_trials(conn)


def read_meta(study: Path) -> dict[str, str]:
    """The `study` table of a study directory's manifest (read-only), {} if it has none yet."""
    manifest = Path(study) / MANIFEST
    if not manifest.is_file():
        return {}
    with sqlite3.connect(f"file:{manifest}?mode=ro", uri=True) as conn:
        try:
            return dict(conn.execute("SELECT key, value FROM study").fetchall())
        except sqlite3.OperationalError as exc:
            if "no such table" in str(exc):
                return {}
            raise BadInput(f"{manifest}: cannot read table 'study' ({exc})") from None
