"""Trial logs: schema v1 (ARCHITECTURE.md), one MCAP file per trial.

Writer: JSON messages with jsonschema schemas in zstd chunks; the chunk in progress is flushed to
disk at least every `flush_every_s` of wall time (and at every step when pacing a live trial), so a
killed writer loses at most that much. Layout:

- metadata record `trial`: each value JSON-encoded (MCAP metadata is a string map);
- `/commplan/step` (schema `commplan.Step`): one message per timestep;
- `/commplan/comm` (schema `foxglove.Log`): every utterance of robot or human, so Foxglove's log
  panel shows the dialogue;
- `/commplan/event` (schema `commplan.Event`): what happened to a paced (live) trial besides
  its steps: pauses and resumes, her page lost and back; written as it happens, and only by a
  trial that has such events (a simulated trial's log has no such channel);
- `/commplan/summary` (schema `commplan.TrialSummary`): once at the end;
- beside them, protobuf channels that Foxglove and Rerun's MCAP import read without this package:
  the domain's scene (`Domain.log_scene`; the kitchen's `log_scene.FoxgloveScene`, with the
  official foxglove-sdk: the kitchen once and the scene each step as `foxglove.SceneUpdate`, her
  hand's and the end effector's frames, the scene as a coloured `foxglove.PointCloud`, the
  dialogue and the step's numbers, `commplan.Metrics`), each channel in docs/log-schema.md
  (`Domain.log_scene_reference`).

Times: every message's log_time (and publish_time) is the trial's clock base plus its task time;
the base is `started_at` (the wall clock when the writer opened, whole milliseconds), so
`started_at` + t_s is each step's time. The dialogue's `timestamp` fields are that same time
(before this, `/commplan/comm`'s were task time: the reader gives both as task time).

Wall clock: the step records' `t_s` is the ideal task time (step x timestep). A paced trial also
measures the wall clock: each step's `wall` (`t_s`, seconds since the trial began when the step
was taken; `period_s`, since the step before), each event's `wall_s`, and the summary's `timing`
(`timing_summary`). An unpaced trial has none of these, so simulated logs are what they were.

Reader: reads any file of this schema, including one whose writer was killed (no summary, no
footer): it keeps every complete message before the damage and flags the trial incomplete. It
recomputes the summary from the steps and refuses a file whose summary disagrees. It decodes the
JSON channels and passes over every other one (the protobuf channels are for other readers).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from commplan_study import registry
from commplan_study.errors import BadInput, read_input

SCHEMA_VERSION = "1"
STEP_TOPIC, COMM_TOPIC, SUMMARY_TOPIC = "/commplan/step", "/commplan/comm", "/commplan/summary"
EVENT_TOPIC = "/commplan/event"
JSON_TOPICS = (STEP_TOPIC, COMM_TOPIC, EVENT_TOPIC, SUMMARY_TOPIC)
MCAP_MAGIC = b"\x89MCAP0\r\n"
# the summary's measures (what the analysis compares across conditions), and all its fields
SUMMARY_MEASURES = ("shared_reward", "task_time_s", "n_robot_comm", "collisions")
SUMMARY_FIELDS = ("completed", "steps") + SUMMARY_MEASURES

_NUM = {"type": "number"}
_STR_OR_NULL = {"type": ["string", "null"]}
STEP_SCHEMA = {
    "title": "commplan.Step",
    "type": "object",
    "required": [
        "step",
        "t_s",
        "state",
        "next_state",
        "human",
        "robot",
        "comm_state",
        "belief",
        "reward",
        "collision",
        "safety_stop",
        "terminated",
        "planner",
    ],
    "properties": {
        "step": {"type": "integer", "description": "0, 1, ...: the timestep"},
        "t_s": {**_NUM, "description": "ideal task time, step x timestep (s)"},
        "state": {"type": "object", "description": "task state when the step began (planner.task)"},
        "next_state": {"type": "integer", "description": "the MMDP state index after the step"},
        "human": {
            "type": "object",
            "properties": {
                "action": {"type": "string", "description": "a_H"},
                "utterance": {**_STR_OR_NULL, "description": "a_HC: what she said, if anything"},
                "subgoal": {**_STR_OR_NULL, "description": "the true x_H when known (simulated)"},
                "activity": {"enum": ["moving", "working", "idle"]},
            },
        },
        "robot": {
            "type": "object",
            "properties": {
                "action": {"type": "string", "description": "a_R"},
                "message": {
                    **_STR_OR_NULL,
                    "description": "a_RC: what the robot said, if anything",
                },
                "activity": {"enum": ["moving", "pouring", "refilling", "idle"]},
            },
        },
        "comm_state": {"type": "object", "description": "s_RC after the step"},
        "belief": {
            "type": ["object", "null"],
            "additionalProperties": _NUM,
            "description": "the robot's belief over x_H (null: a robot without one)",
        },
        "theta_belief": {
            "type": "object",
            "description": "a typed robot's posterior over her person type theta, of the "
            "belief the step's decision was made with, as `belief` (planner.kitchen.typed_model; "
            "absent for an untyped robot and in older logs)",
            "properties": {
                "types": {
                    "type": "object",
                    "description": "the types column-wise: each parameter (p_c1, pref_l1) a "
                    "list of its value in each type (null: the model's own)",
                },
                "p": {
                    "type": "array",
                    "items": _NUM,
                    "description": "P(theta) of each type, in the order of `types`",
                },
            },
        },
        "reward": {
            "type": "object",
            "properties": {
                "task": {**_NUM, "description": "-1 a step, -10 a collision"},
                "comm": {**_NUM, "description": "Eq. 1's cost, with the commitment part"},
                "total": {**_NUM, "description": "task + comm: the shared reward of the step"},
                "commitment": {**_NUM, "description": "the commitment bonus or penalty in comm"},
            },
        },
        "collision": {"type": "boolean"},
        "safety_stop": {"type": "boolean", "description": "the arm held for her safety"},
        "occlusion_stop": {
            "type": "boolean",
            "description": "the arm held because the sensing lost her hand (absent in older logs)",
        },
        "retreat": {
            "type": "boolean",
            "description": "the hold limit moved the arm back toward home this step (a "
            "protocol's [live] hold_retreat_steps; trial.env); present only on such steps",
        },
        "terminated": {"type": "boolean", "description": "all four meals done"},
        "truncated": {"type": "boolean", "description": "the step limit ended the trial"},
        "planner": {
            "type": "object",
            "properties": {
                "time_s": {**_NUM, "description": "seconds the decision took"},
                "effort": {**_NUM, "description": "DESPOT trials of the decision"},
            },
        },
        "wall": {
            "type": "object",
            "description": "measured wall clock (paced trials only)",
            "properties": {"t_s": _NUM, "period_s": _NUM},
        },
    },
}
# the kinds of `/commplan/event`: the trial stood still (pause: `reason` experimenter | page,
# resume: `paused_s`), her page's connection went (page_lost) or came back (page_back), her page
# began telling her to step back from the held arm (hold_warning: `held_steps`), the hold limit
# sent the arm home (retreat: `held_steps` before it; trial.env), the trial's first step came
# (start: `delay_s` after her board showed it); the last three are new in 1, absent in older logs
EVENT_KINDS = (
    "pause",
    "resume",
    "page_lost",
    "page_back",
    "hold_warning",
    "retreat",
    "start",
)
EVENT_SCHEMA = {
    "title": "commplan.Event",
    "type": "object",
    "required": ["kind", "step", "t_s", "wall_s"],
    "properties": {
        "kind": {"enum": list(EVENT_KINDS)},
        "step": {"type": "integer", "description": "the step in progress"},
        "t_s": {**_NUM, "description": "its ideal task time (step x timestep)"},
        "wall_s": {**_NUM, "description": "measured: seconds since the trial began"},
        "reason": {"type": "string"},
        "paused_s": _NUM,
        "held_steps": {
            "type": "integer",
            "description": "hold_warning, retreat: the arm's safety-stop steps in a row by then",
        },
        "delay_s": {
            **_NUM,
            "description": "start: seconds from the countdown's end (her board shows the "
            "trial) to its first step",
        },
    },
}
SUMMARY_SCHEMA = {
    "title": "commplan.TrialSummary",
    "type": "object",
    "required": list(SUMMARY_FIELDS),
    "properties": {
        "completed": {"type": "boolean"},
        "steps": {"type": "integer"},
        "shared_reward": _NUM,
        "task_time_s": _NUM,
        "n_robot_comm": {"type": "integer"},
        "collisions": {"type": "integer"},
        "timing": {
            "type": "object",
            "description": "measured (paced trials only): "
            "timing_summary, and key-to-screen latency of a live page",
        },
    },
}
# Foxglove's well-known schema, so Foxglove Studio's log panel shows the dialogue
FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0},
            },
        },
        "level": {"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


def _started_at(base_ns: int) -> str:
    """The clock base (whole milliseconds since 1970) as the metadata's ISO `started_at`."""
    ms = base_ns // 1_000_000
    return (_EPOCH + timedelta(milliseconds=ms)).isoformat(timespec="milliseconds")


def clock_base_ns(started_at: str) -> int:
    """`started_at` back to the nanoseconds every message's time counts from."""
    delta = datetime.fromisoformat(started_at) - _EPOCH
    return (delta // timedelta(milliseconds=1)) * 1_000_000


class TrialLogWriter:
    """Writes one trial as it runs. Use as a context manager or call `finish`."""

    def __init__(self, path: str | os.PathLike, metadata: dict, *, flush_every_s: float = 0.5):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise BadInput(f"{self.path}: cannot write the trial log ({exc.strerror})") from None
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=256 * 1024)
        self._writer.start(profile="", library="commplan-study")
        # Message times are wall-clock (the trial's start + its task time), so an MCAP viewer such
        # as Foxglove shows when the trial ran; the step records themselves carry only task time.
        # The start is whole milliseconds, so `started_at` says it exactly.
        self._start_ns = time.time_ns() // 1_000_000 * 1_000_000
        meta = {
            "schema_version": SCHEMA_VERSION,
            **metadata,
            "started_at": _started_at(self._start_ns),
        }
        self._writer.add_metadata(
            "trial", {k: json.dumps(v, sort_keys=True) for k, v in meta.items()}
        )
        enc = "jsonschema"
        ids = {}
        for topic, schema in (
            (STEP_TOPIC, STEP_SCHEMA),
            (COMM_TOPIC, FOXGLOVE_LOG_SCHEMA),
            (SUMMARY_TOPIC, SUMMARY_SCHEMA),
        ):
            sid = self._writer.register_schema(schema["title"], enc, json.dumps(schema).encode())
            ids[topic] = self._writer.register_channel(topic, "json", sid)
        # the Foxglove channels: one schema per name (the two SceneUpdate topics share one)
        # the domain's scene (`domain.Domain.log_scene`: the kitchen's `FoxgloveScene`)
        self._scene = registry.get(registry.of_metadata(metadata)).log_scene(metadata)
        sids = {}
        for topic, (name, data) in (self._scene.schemas() if self._scene else {}).items():
            if name not in sids:
                sids[name] = self._writer.register_schema(name, "protobuf", data)
            ids[topic] = self._writer.register_channel(topic, "protobuf", sids[name])
        self._channels = ids
        self._seq = 0
        self.steps = 0  # written so far (a progress line reads it from another thread)
        self.safety_stops = 0  # steps the arm stopped for her: a trial table's stop_steps
        self.flush_every_s = flush_every_s
        self._last_flush = time.monotonic()
        self.closed = False
        for topic, data in self._scene.start(self._start_ns) if self._scene else ():
            self._add_raw(topic, self._start_ns, data)
        self._writer.flush()

    def _add_raw(self, topic: str, t_ns: int, data: bytes) -> None:
        self._writer.add_message(
            self._channels[topic], log_time=t_ns, publish_time=t_ns, data=data, sequence=self._seq
        )
        self._seq += 1

    def _add(self, topic: str, t_s: float, payload: dict) -> None:
        data = json.dumps(payload, separators=(",", ":")).encode()
        self._add_raw(topic, self._start_ns + _ns(t_s), data)

    def write_step(self, record: dict, *, flush: bool = False) -> None:
        self._add(STEP_TOPIC, record["t_s"], record)
        t_ns = self._start_ns + _ns(record["t_s"])
        for topic, data in self._scene.step(record, t_ns) if self._scene else ():
            self._add_raw(topic, t_ns, data)
        self.steps += 1
        self.safety_stops += bool(record.get("safety_stop"))
        now = time.monotonic()
        if flush or now - self._last_flush >= self.flush_every_s:
            self._writer.flush()
            self._last_flush = now

    def write_event(self, event: dict) -> None:
        """One `/commplan/event` record, flushed at once (a pause may be followed by a kill). Its
        channel is registered with the first event, so a log without events has none."""
        if EVENT_TOPIC not in self._channels:
            sid = self._writer.register_schema(
                EVENT_SCHEMA["title"], "jsonschema", json.dumps(EVENT_SCHEMA).encode()
            )
            self._channels[EVENT_TOPIC] = self._writer.register_channel(EVENT_TOPIC, "json", sid)
        self._add(EVENT_TOPIC, event["t_s"], event)
        self._writer.flush()
        self._last_flush = time.monotonic()

    def write_utterance(self, t_s: float, speaker: str, text: str) -> None:
        t_ns = self._start_ns + _ns(t_s)  # its time on the clock of log_time, as Foxglove expects
        sec, nsec = divmod(t_ns, 1_000_000_000)
        self._add(
            COMM_TOPIC,
            t_s,
            {
                "timestamp": {"sec": sec, "nsec": nsec},
                "level": 2,
                "message": text,
                "name": speaker,
                "file": "",
                "line": 0,
            },
        )
        for topic, data in self._scene.utterance(t_ns, speaker, text) if self._scene else ():
            self._add_raw(topic, t_ns, data)

    def finish(self, summary: dict, t_s: float) -> None:
        self._add(SUMMARY_TOPIC, t_s, summary)
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True

    def abort(self) -> None:
        """Close without a summary (the file then reads as incomplete)."""
        if not self.closed:
            self._writer.flush()
            self._file.close()
            self.closed = True


def summarize_steps(records: list[dict], timestep_s: float) -> dict:
    """The trial summary, computed from the step records alone."""
    n = len(records)
    return {
        "completed": bool(n and records[-1]["terminated"]),
        "steps": n,
        "shared_reward": float(math.fsum(r["reward"]["total"] for r in records)),
        "task_time_s": round(n * timestep_s, 9),
        "n_robot_comm": sum(r["robot"]["message"] is not None for r in records),
        "collisions": sum(bool(r["collision"]) for r in records),
    }


def quantiles(values, scale: float = 1.0, ndigits: int = 4) -> dict:
    """n, p50, p99 and max of `values` x `scale` (None each when there are none)."""
    v = np.asarray(values, dtype=float) * scale
    if not v.size:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    return {
        "n": int(v.size),
        "p50": round(float(np.percentile(v, 50)), ndigits),
        "p99": round(float(np.percentile(v, 99)), ndigits),
        "max": round(float(v.max()), ndigits),
    }


def timing_summary(records: list[dict], events: list[dict]) -> dict:
    """What a paced trial's wall clock says, from its log alone: the step period over the steps
    in which it was not paused (`step_period_s`: n, p50, p99, max), the pauses (n, total_s, and
    each one's step, reason and seconds), her page's reconnections (`page_reloads`), missed
    planner deadlines and the planner's decision times (a live robot's `decision_s`)."""
    paused_steps = {e["step"] for e in events if e["kind"] == "pause"}
    periods = [
        r["wall"]["period_s"]
        for r in records
        if "wall" in r and r["step"] > 0 and r["step"] not in paused_steps
    ]
    pauses, open_ = [], {}
    for e in events:
        if e["kind"] == "pause":
            open_ = {"step": e["step"], "reason": e.get("reason", ""), "wall_s": e["wall_s"]}
        elif e["kind"] == "resume" and open_:
            pauses.append({**open_, "paused_s": e.get("paused_s")})
            open_ = {}
    if open_:  # the log ends inside a pause
        pauses.append({**open_, "paused_s": None})
    decisions = [r["planner"]["decision_s"] for r in records if "decision_s" in r["planner"]]
    return {
        "step_period_s": quantiles(periods),
        "pauses": {
            "n": len(pauses),
            "total_s": round(math.fsum(p["paused_s"] or 0.0 for p in pauses), 4),
            "each": pauses,
        },
        "page_reloads": sum(e["kind"] == "page_back" for e in events),
        "deadline_missed": sum(bool(r["planner"].get("deadline_missed")) for r in records),
        "decision_s": quantiles(decisions),
    }


def timing_text(timing: dict) -> str:
    """A summary's `timing` on one line, as the commands print it."""

    def s(v):
        return "n/a" if v is None else f"{v:.3f} s"

    period, pauses = timing["step_period_s"], timing["pauses"]
    text = (
        f"step period p50 {s(period['p50'])}, p99 {s(period['p99'])}, max {s(period['max'])}; "
        f"{pauses['n']} pause(s), {pauses['total_s']:.1f} s; {timing['page_reloads']} "
        f"reload(s); {timing['deadline_missed']} missed deadline(s)"
    )
    key = timing.get("key_to_screen_ms")
    if key and key.get("n"):
        text += f"; key to screen p50 {key['p50']:.0f} ms, p99 {key['p99']:.0f} ms"
    return text


def summaries_agree(a: dict, b: dict) -> list[str]:
    """Fields where two summaries disagree."""
    bad = []
    for k in SUMMARY_FIELDS:
        x, y = a.get(k), b.get(k)
        if isinstance(x, float) or isinstance(y, float):
            if x is None or y is None or not math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-9):
                bad.append(k)
        elif x != y:
            bad.append(k)
    return bad


@dataclass
class TrialLog:
    path: Path
    metadata: dict
    records: list[dict]
    utterances: list[dict]
    summary: dict | None
    complete: bool  # the writer finished: summary and footer present
    problems: list[str] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)  # /commplan/event (paced trials)

    @property
    def steps(self) -> pd.DataFrame:
        """One row per step; nested fields flattened with dots (reward.total, human.action, ...)."""
        if not self.records:
            return pd.DataFrame()
        return pd.json_normalize(self.records, sep=".")

    @property
    def completed(self) -> bool:
        """The task was finished (all four meals) in a log that is itself complete."""
        return bool(self.complete and self.summary and self.summary["completed"])

    @property
    def timestep_s(self) -> float:
        return float(self.metadata.get("timestep_s", 0.3))


def _check_magic(path: Path) -> None:
    head = read_input(path, "an MCAP trial log", len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise BadInput(f"{path}: not an MCAP file (bad magic bytes)")


def _decode_metadata(path: Path, raw: dict) -> dict:
    try:
        meta = {k: json.loads(v) for k, v in raw.items()}
    except json.JSONDecodeError:
        raise BadInput(
            f"{path}: metadata 'trial' is not JSON-encoded as schema v1 expects"
        ) from None
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise BadInput(
            f"{path}: field schema_version is {version!r}, this reader reads {SCHEMA_VERSION!r}"
        )
    return meta


def _check_step(payload, index: int) -> None:
    """A decoded step record has the fields the reader and the summary use (else ValueError: a
    record damaged inside an intact chunk is damage, not a KeyError later)."""
    if not (
        isinstance(payload, dict)
        and set(STEP_SCHEMA["required"]) <= payload.keys()
        and isinstance(payload.get("reward"), dict)
        and "total" in payload["reward"]
        and isinstance(payload.get("robot"), dict)
        and "message" in payload["robot"]
    ):
        raise ValueError(f"step record {index} lacks fields of {STEP_SCHEMA['title']}")


def _task_time(utterance: dict, meta: dict) -> dict:
    """An utterance with its `timestamp` in task time, as the log's readers use it: a log written
    since the dialogue's timestamps are on log_time's clock has them `started_at` + task time, an
    older one task time itself (less than the clock base by decades)."""
    ts = utterance.get("timestamp")
    if not (isinstance(ts, dict) and isinstance(meta.get("started_at"), str)):
        return utterance
    t_ns = int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0))
    base = clock_base_ns(meta["started_at"])
    if t_ns < base:
        return utterance
    sec, nsec = divmod(t_ns - base, 1_000_000_000)
    return {**utterance, "timestamp": {"sec": sec, "nsec": nsec}}


def read_trial(path: str | os.PathLike, *, verify: bool = True) -> TrialLog:
    """Read a trial log. A truncated file is read up to its last complete message and flagged
    incomplete; `verify` refuses (BadInput) a complete file whose summary disagrees with its steps."""
    from mcap.records import Footer, Message, Metadata, Schema, Channel
    from mcap.stream_reader import StreamReader

    path = Path(path)
    _check_magic(path)
    schemas, channels = {}, {}
    raw_meta = None
    records, utterances, events, summary = [], [], [], None
    footer = False
    problems = []
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise BadInput(f"{path}: cannot read the trial log ({exc.strerror})") from None
    with f:
        # CRCs checked: a damaged chunk is refused at the chunk, not decoded into garbage records
        reader = StreamReader(f, record_size_limit=1 << 28, validate_crcs=True)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata) and rec.name == "trial":
                    raw_meta = rec.metadata
                elif isinstance(rec, Message):
                    topic = channels[rec.channel_id].topic if rec.channel_id in channels else None
                    if topic not in JSON_TOPICS:
                        continue  # a protobuf channel (log_scene): for Foxglove and Rerun
                    payload = json.loads(rec.data)
                    if topic == STEP_TOPIC:
                        _check_step(payload, len(records))
                        records.append(payload)
                    elif topic == COMM_TOPIC:
                        utterances.append(payload)
                    elif topic == EVENT_TOPIC:
                        events.append(payload)
                    elif topic == SUMMARY_TOPIC:
                        summary = payload
                elif isinstance(rec, Footer):
                    footer = True
        except Exception as exc:  # noqa: BLE001
            # whatever the bytes make the decoder raise (a cut record: EOFError, struct.error; a
            # garbage length: OverflowError, MemoryError; a bad chunk: mcap's and zstandard's
            # own errors; a record that is not a step), the file is damaged from there on: every
            # complete message before it is kept and the log is flagged incomplete
            problems.append(
                f"truncated or damaged after {len(records)} steps ({type(exc).__name__})"
            )
    if raw_meta is None:
        raise BadInput(f"{path}: no 'trial' metadata record: not a commplan-study trial log")
    meta = _decode_metadata(path, raw_meta)
    utterances = [_task_time(u, meta) for u in utterances]
    # the channels travel in the first chunk: a writer killed before its first flush leaves only
    # the metadata, which is a trial log of zero steps, not a foreign file
    if not any(ch.topic == STEP_TOPIC for ch in channels.values()) and footer:
        raise BadInput(f"{path}: no {STEP_TOPIC} channel: not a commplan-study trial log")
    complete = footer and summary is not None and not problems
    if summary is None:
        problems.append("no summary: the writer did not finish (killed or crashed)")
    log = TrialLog(path, meta, records, utterances, summary, complete, problems, events)
    if verify and summary is not None:
        recomputed = summarize_steps(records, log.timestep_s)
        bad = summaries_agree(summary, recomputed)
        if bad:
            raise BadInput(f"{path}: summary disagrees with its steps in field(s) {', '.join(bad)}")
    return log


def read_summary(path: str | os.PathLike) -> tuple[dict, dict | None]:
    """(metadata, summary) of a log without decoding its steps; summary None if incomplete."""
    from mcap.reader import make_reader

    path = Path(path)
    _check_magic(path)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            meta = None
            for m in reader.iter_metadata():
                if m.name == "trial":
                    meta = m.metadata
            if meta is None:
                raise BadInput(
                    f"{path}: no 'trial' metadata record: not a commplan-study trial log"
                )
            summary = None
            for _, _, msg in reader.iter_messages(topics=[SUMMARY_TOPIC]):
                summary = json.loads(msg.data)
            return _decode_metadata(path, meta), summary
    except BadInput:
        raise
    except Exception:
        log = read_trial(path, verify=False)  # no usable summary section: fall back to a scan
        return log.metadata, log.summary if log.complete else None


# --- the schema reference (docs/log-schema.md is this, rendered; a test keeps them equal) -----

SCHEMAS = (
    (STEP_TOPIC, STEP_SCHEMA),
    (COMM_TOPIC, FOXGLOVE_LOG_SCHEMA),
    (EVENT_TOPIC, EVENT_SCHEMA),
    (SUMMARY_TOPIC, SUMMARY_SCHEMA),
)


def _type_of(spec: dict) -> str:
    if "enum" in spec:
        return "one of " + ", ".join(f"`{v}`" for v in spec["enum"])
    t = spec.get("type", "any")
    return " or ".join(t) if isinstance(t, list) else t


def _field_rows(props: dict, required: set, prefix: str = "") -> list[str]:
    rows = []
    for name, spec in props.items():
        path = f"{prefix}{name}"
        what = spec.get("description", "")
        extra = spec.get("additionalProperties")
        if isinstance(extra, dict):
            what = (what + "; " if what else "") + f"each value: {_type_of(extra)}"
        rows.append(
            f"| `{path}` | {_type_of(spec)} | {'yes' if name in required else ''} | {what} |"
        )
        rows += _field_rows(spec.get("properties", {}), set(spec.get("required", [])), f"{path}.")
    return rows


def schema_reference() -> str:
    """The log schema's reference (Markdown): every topic's message schema as the writer
    registers it (the same dicts), each field with its JSON type, whether it is required and
    what it is; nested objects' fields with dotted names, as the step table's columns."""
    lines = [
        f"# Trial log schema v{SCHEMA_VERSION} (MCAP): field reference",
        "",
        "Generated from the schemas `commplan_study.log` writes into every log (a test "
        "checks this file against them, so it cannot drift). JSON types: `number` is a "
        "float, `integer` an int, `null` absent. The prose of the layout is "
        'ARCHITECTURE.md\'s "Log schema v1"; `commplan-study export STUDY --format csv` '
        "writes the steps with these dotted names as columns.",
        "",
        "Metadata record `trial` (each value JSON-encoded): schema_version, study, "
        "participant, condition, repetition, position, training, seed, human_source, "
        "human, protocol_sha256, planner_settings, package_version, timestep_s, task, "
        "comm, started_at; a trial whose robot plans with a personal model (a "
        "personalised study's after her probe, Oracle-params) adds personal: that model's "
        "record (method, human_model, pref_l1, the probe's estimate) and its sha256.",
        "",
    ]
    for topic, schema in SCHEMAS:
        lines += [
            f"## `{topic}` (schema `{schema['title']}`)",
            "",
            "| field | type | required | description |",
            "|---|---|---|---|",
            *_field_rows(schema["properties"], set(schema.get("required", []))),
            "",
        ]
    for name in registry.domains():  # each domain's scene channels (`Domain.log_scene_reference`)
        lines += registry.get(name).log_scene_reference() or []
    return "\n".join(lines)


def check_recording(
    path: Path, protocol_sha256: str, task_info: dict, comm_params: dict
) -> str | None:
    """Whether the trial log at `path` was recorded under the protocol a study replays her in.
    A different task (grid, states, timestep) or communication model: BadInput, since her cells
    and timing mean nothing there (replayed, she collides and never finishes). Only another
    protocol's sha256: the warning to say up front (None when it is the same protocol, or a CSV,
    which records none)."""
    if path.suffix.lower() == ".csv":
        return None
    meta, _ = read_summary(path)
    theirs = meta.get("protocol_sha256")
    if theirs == protocol_sha256:
        return None
    for name, want in (("task", task_info), ("comm", comm_params)):
        got = meta.get(name)
        if got is not None and got != want:
            diff = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
            raise BadInput(
                f"{path}: recorded in another protocol (sha256 "
                f"{str(theirs)[:12]}) whose {name} differs from this study's in "
                f"{', '.join(diff)}; a recorded human replays only in the task she "
                "was recorded in"
            )
    return (
        f"{path}: recorded under another protocol (sha256 {str(theirs)[:12]}, this study's "
        f"{protocol_sha256[:12]}); same task and messages, but her trial had another robot "
        "and settings: she is replayed open-loop as recorded"
    )
