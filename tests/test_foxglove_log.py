"""The trial log's Foxglove channels (issue 45): Foxglove's well-known schemas written beside the
JSON ones, decoded here with a second reader (google.protobuf from the schema bytes in the file
itself, not the foxglove-sdk that wrote them) and checked against the step records; one clock for
every message; and the log opened by Rerun's own MCAP import, without this package's replay."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from datetime import datetime

import numpy as np
import pyarrow as pa
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from test_trial_log import AskingGreedy, logged_trial

from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.domains.kitchen.log_scene import (
    ASK_SHOWN_S,
    CUP_OFFSET,
    HUMAN_WORDS_SHOWN_S,
    ROBOT_MESSAGE_SHOWN_S,
    EMPTY_CUP,
    JUICE,
    LANDMARK_COLORS,
    KitchenGeometry,
)

# the schema list of a new log: topic -> (schema name, schema encoding, message encoding)
NEW_LOG_SCHEMAS = {
    "/commplan/step": ("commplan.Step", "jsonschema", "json"),
    "/commplan/comm": ("foxglove.Log", "jsonschema", "json"),
    "/commplan/summary": ("commplan.TrialSummary", "jsonschema", "json"),
    "/foxglove/kitchen": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/foxglove/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/foxglove/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
    "/foxglove/points": ("foxglove.PointCloud", "protobuf", "protobuf"),
    "/foxglove/log": ("foxglove.Log", "protobuf", "protobuf"),
    "/commplan/metrics": ("commplan.Metrics", "protobuf", "protobuf"),
}


def decoded(path) -> tuple[dict, dict]:
    """({topic: [(log_time, message)]} with every protobuf message decoded by google.protobuf from
    the FileDescriptorSet the file carries, {topic: (schema, encodings)})."""
    classes, out, schemas = {}, defaultdict(list), {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if channel.message_encoding != "protobuf":
                continue
            if schema.id not in classes:
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                classes[schema.id] = message_factory.GetMessageClass(
                    pool.FindMessageTypeByName(schema.name)
                )
            out[channel.topic].append(
                (message.log_time, classes[schema.id].FromString(message.data))
            )
    return out, schemas


def stamp(ts) -> int:
    """A google.protobuf.Timestamp (Foxglove's `timestamp`) in nanoseconds."""
    return ts.seconds * 1_000_000_000 + ts.nanos


@pytest.fixture(scope="module")
def talking(task, comm_model, tmp_path_factory):
    """A trial of a robot that asks and informs, with a belief: every channel has messages."""
    path = tmp_path_factory.mktemp("foxglove") / "t.mcap"
    logged_trial(task, comm_model, path, seed=1, policy=AskingGreedy(task))
    return path, read_trial(path), *decoded(path)


def test_a_new_log_lists_foxglove_schemas_beside_the_json_ones(talking):
    path, log, msgs, schemas = talking
    assert schemas == NEW_LOG_SCHEMAS
    n = len(log.records)
    counts = {t: len(v) for t, v in msgs.items()}
    assert counts == {
        "/foxglove/kitchen": 1,
        "/foxglove/scene": n,
        "/foxglove/tf": n,
        "/foxglove/points": n,
        "/foxglove/log": len(log.utterances),
        "/commplan/metrics": n,
    }
    # the reader passes over them: what it reads is the JSON channels, as before
    assert log.complete and log.summary["steps"] == n


def test_one_clock_timestamp_is_log_time_is_started_at_plus_task_time(talking):
    path, log, msgs, _ = talking
    base = datetime.fromisoformat(log.metadata["started_at"]).timestamp()
    base_ns = round(base * 1000) * 1_000_000
    with open(path, "rb") as f:
        steps = [
            m.log_time for _, c, m in make_reader(f).iter_messages() if c.topic == "/commplan/step"
        ]
    assert steps == [base_ns + round(r["t_s"] * 1e9) for r in log.records]
    spoken = {t for t, _ in msgs["/foxglove/log"]}
    for topic, rows in msgs.items():
        for log_time, m in rows:
            stamps = [m.timestamp] if hasattr(m, "timestamp") else []
            stamps += [t.timestamp for t in getattr(m, "transforms", [])]
            entities = getattr(m, "entities", [])
            stamps += [e.timestamp for e in entities if not e.id.startswith("says/")]
            assert all(stamp(s) == log_time for s in stamps), topic
            # the words keep the time they were said at (their lifetime counts from it)
            said = [stamp(e.timestamp) for e in entities if e.id.startswith("says/")]
            assert all(t <= log_time and t in spoken for t in said)
            assert topic == "/commplan/metrics" or stamps, topic
    # the JSON dialogue: on the same clock in the file (Foxglove's Log panel: not 1970) ...
    with open(path, "rb") as f:
        raw = [
            (m.log_time, json.loads(m.data))
            for _, c, m in make_reader(f).iter_messages()
            if c.topic == "/commplan/comm"
        ]
    assert raw and all(t == p["timestamp"]["sec"] * 10**9 + p["timestamp"]["nsec"] for t, p in raw)
    # ... and in task time as the reader gives it, which replay and inspect read
    for (t, _), u in zip(raw, log.utterances):
        assert u["timestamp"]["sec"] * 10**9 + u["timestamp"]["nsec"] == t - base_ns
    assert [u["message"] for u in log.utterances] == [m.message for _, m in msgs["/foxglove/log"]]
    assert [u["name"] for u in log.utterances] == [m.name for _, m in msgs["/foxglove/log"]]


def test_the_scene_is_the_step_records(talking):
    _, log, msgs, _ = talking
    kitchen = msgs["/foxglove/kitchen"][0][1]
    ids = [e.id for e in kitchen.entities]
    assert ids == ["grid"] + [f"station/L{i}" for i in range(1, 7)] + ["robot/base"]
    for e in kitchen.entities[1:7]:
        rgb = LANDMARK_COLORS[e.id.split("/")[1]]
        c = e.cubes[0].color
        assert (round(c.r * 255), round(c.g * 255), round(c.b * 255)) == rgb
    per_step = [m for _, m in msgs["/foxglove/scene"]]
    assert all(m.entities[0].id == "person" for m in per_step)
    cloud_xyz = []
    for rec, scene, (_, tf), (_, cloud) in zip(
        log.records, per_step, msgs["/foxglove/tf"], msgs["/foxglove/points"]
    ):
        s = rec["state"]
        ent = {e.id: e for e in scene.entities}
        p = ent["person"].spheres[0].pose.position
        assert (p.x, p.y) == tuple(s["human_cell"])
        ee = ent["robot/arm"].spheres[0].pose.position
        assert (ee.x, ee.y) == tuple(s["robot"]["end_effector"])
        frames = {t.child_frame_id: t.translation for t in tf.transforms}
        assert (frames["person"].x, frames["person"].y) == tuple(s["human_cell"])
        assert (frames["end_effector"].x, frames["end_effector"].y) == tuple(
            s["robot"]["end_effector"]
        )
        colours = [
            (round(c.color.r * 255), round(c.color.g * 255), round(c.color.b * 255))
            for c in ent["cups"].cylinders
        ]
        assert colours == [JUICE if f else EMPTY_CUP for f in s["cups_filled"]]
        # a target tile while the arm has a target, its deletion while it has none
        target = s["robot"]["target"]
        assert ("robot/target" in ent) == (target is not None)
        assert [d.id for d in scene.deletions] == ([] if target else ["robot/target"])
        pts = np.frombuffer(
            cloud.data,
            dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)],
        )
        assert cloud.point_stride == 16 and len(pts) == 13
        cloud_xyz.append(pts["xyz"])
    # the cloud: stations and base fixed, then her hand and the end effector, then the cups
    cloud_xyz = np.stack(cloud_xyz)
    hand = np.array([r["state"]["human_cell"] for r in log.records], dtype=np.float32)
    assert np.array_equal(cloud_xyz[:, 7, :2], hand)
    assert (cloud_xyz[:, :7] == cloud_xyz[0, :7]).all()
    l1 = KitchenGeometry.from_metadata(log.metadata).landmarks["L1"]
    assert np.allclose(cloud_xyz[0, 9, :2], np.add(l1, CUP_OFFSET), atol=1e-6)  # L1's cup
    # the arm moved, her hand moved, some cup was filled
    assert len({tuple(r["state"]["human_cell"]) for r in log.records}) > 3
    assert any(any(r["state"]["cups_filled"]) for r in log.records)


def test_the_words_are_in_every_step_while_her_page_shows_them(talking):
    """Each step's SceneUpdate carries the words on screen then (a viewer that seeks shows only
    the topic's last message), the robot's for 6 s (an ask 10 s) or until its next message."""
    _, log, msgs, _ = talking
    dt = log.timestep_s
    said = {"robot": {}, "human": {}}
    for u in log.utterances:
        k = round((u["timestamp"]["sec"] + u["timestamp"]["nsec"] / 1e9) / dt)
        said[u["name"]][k] = u["message"]
    for speaker, hold in (("robot", ROBOT_MESSAGE_SHOWN_S), ("human", HUMAN_WORDS_SHOWN_S)):
        expected, current, until = [], None, -1
        for k in range(len(log.records)):
            if k in said[speaker]:
                current = said[speaker][k]
                shown = ASK_SHOWN_S if current == "Where are you going?" else hold
                until = k + math.ceil(shown / dt - 1e-9)  # the steps before t + shown
            expected.append(current if k < until else None)
        got = []
        for _, m in msgs["/foxglove/scene"]:
            words = [e.texts[0].text for e in m.entities if e.id == f"says/{speaker}"]
            got.append(words[0].split(": ", 1)[1].strip("\u201c\u201d") if words else None)
        assert got == expected, speaker
        assert any(expected), speaker


def test_reward_and_belief_are_plottable_numbers(talking):
    _, log, msgs, _ = talking
    metrics = [m for _, m in msgs["/commplan/metrics"]]
    assert [m.step for m in metrics] == [r["step"] for r in log.records]
    assert [m.reward_total for m in metrics] == [r["reward"]["total"] for r in log.records]
    assert [m.reward_comm for m in metrics] == [r["reward"]["comm"] for r in log.records]
    assert math.isclose(metrics[-1].reward_cumulative, log.summary["shared_reward"], abs_tol=1e-9)
    assert metrics[-1].collisions == log.summary["collisions"]
    for m, r in zip(metrics, log.records):
        assert [getattr(m, f"belief_{g}") for g in r["belief"]] == list(r["belief"].values())


def test_no_belief_is_nan_not_zero(task, comm_model, tmp_path):
    """A robot without a belief: NaN (a gap in a plot), not an absent field a viewer draws as 0."""
    path = tmp_path / "greedy.mcap"
    logged_trial(task, comm_model, path, seed=2)
    msgs, _ = decoded(path)
    m = msgs["/commplan/metrics"][0][1]
    assert all(math.isnan(getattr(m, f"belief_L{i}")) for i in range(1, 6))
    assert m.reward_total == -1.0


def test_a_log_without_foxglove_channels_and_task_time_dialogue_reads_as_before(talking, tmp_path):
    """A log written before issue 45: JSON channels only, the dialogue's timestamps task time."""
    path, log, _, _ = talking
    old = tmp_path / "old.mcap"
    base_ns = round(datetime.fromisoformat(log.metadata["started_at"]).timestamp() * 1000) * 10**6
    with open(path, "rb") as f, open(old, "wb") as out:
        reader = make_reader(f)
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="commplan-study")
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        ids = {}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json":
                continue
            if channel.topic not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.topic] = w.register_channel(channel.topic, "json", sid)
            data = json.loads(message.data)
            if channel.topic == "/commplan/comm":  # task time, as the old writer had it
                sec, nsec = divmod(message.log_time - base_ns, 10**9)
                data["timestamp"] = {"sec": sec, "nsec": nsec}
            w.add_message(ids[channel.topic], message.log_time, json.dumps(data).encode(), 0)
        w.finish()
    again = read_trial(old)
    assert again.complete and again.records == log.records
    assert again.utterances == log.utterances


def test_a_writer_killed_mid_trial_keeps_the_scene_of_its_flushed_steps(task, comm_model, tmp_path):
    """The Foxglove channels are flushed with the steps: the disk holds the scene of every step
    the reader reads (the writer flushes every 0.5 s; here every step)."""
    src = tmp_path / "src.mcap"
    logged_trial(task, comm_model, src, seed=4)
    records = read_trial(src).records[:40]
    path = tmp_path / "killed.mcap"
    meta = {
        k: v
        for k, v in read_trial(src).metadata.items()
        if k not in ("schema_version", "started_at")
    }
    w = TrialLogWriter(path, meta, flush_every_s=0)
    for r in records:
        w.write_step(r)
    w._file.flush()  # what a kill leaves: the flushed chunks, no summary, no footer
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data)
    w.abort()
    log = read_trial(cut)
    assert not log.complete and len(log.records) == 40
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    with open(cut, "rb") as f:
        reader = StreamReader(f)
        channels, n = {}, defaultdict(int)
        try:
            for rec in reader.records:
                if hasattr(rec, "topic"):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    n[channels[rec.channel_id]] += 1
        except Exception:  # noqa: BLE001  (the cut end)
            pass
    assert n["/foxglove/scene"] == n["/foxglove/points"] == n["/commplan/metrics"] == 40


# --- Rerun's own MCAP import ------------------------------------------------------------------


def test_rerun_imports_the_log_and_finds_the_scene(talking, tmp_path):
    """The .mcap loaded by the rerun SDK's own MCAP importer (`log_file_from_path`), saved to
    .rrd and read back: the point cloud, the frames and the dialogue arrive as Rerun archetypes,
    the SceneUpdates and metrics as decoded protobuf, one row per message."""
    rr = pytest.importorskip("rerun")
    path, log, _, _ = talking
    rrd = tmp_path / "imported.rrd"
    rec = rr.RecordingStream("mcap-import", recording_id="imported", send_properties=False)
    rec.save(rrd)
    rec.log_file_from_path(path)
    rec.flush()
    rec.disconnect()
    reader = rr.chunk.RrdReader(rrd)
    tables = defaultdict(list)
    for store in reader.recordings():
        for chunk in reader.stream(store=store).to_chunks():
            if not chunk.is_static:
                tables[chunk.entity_path].append(pa.Table.from_batches([chunk.to_record_batch()]))
    t = {
        e: pa.concat_tables(ts, promote_options="permissive").sort_by("message_log_time")
        for e, ts in tables.items()
    }
    n = len(log.records)
    points = t["/foxglove/points"]
    assert points.num_rows == n
    positions = points.column("Points3D:positions").to_pylist()
    assert all(len(p) == 13 for p in positions)
    hand = [tuple(p[7][:2]) for p in positions]
    assert hand == [tuple(map(float, r["state"]["human_cell"])) for r in log.records]
    assert len(points.column("Points3D:colors").to_pylist()[0]) == 13
    tf = t["/foxglove/tf"]
    assert tf.num_rows == 2 * n  # the importer scatters each FrameTransforms into its transforms
    children = [c[0] for c in tf.column("Transform3D:child_frame").to_pylist()]
    assert sorted(children) == ["end_effector"] * n + ["person"] * n
    person = [
        tuple(x[0][:2])
        for x, c in zip(tf.column("Transform3D:translation").to_pylist(), children)
        if c == "person"
    ]
    assert person == hand
    text = t["/foxglove/log"].column("TextLog:text").to_pylist()
    assert [x[0] for x in text] == [u["message"] for u in log.utterances]
    assert t["/foxglove/scene"].num_rows == n
    assert "foxglove.SceneUpdate:message" in t["/foxglove/scene"].column_names
    metrics = t["/commplan/metrics"].column("commplan.Metrics:message").to_pylist()
    assert [m[0]["reward_total"] for m in metrics] == [r["reward"]["total"] for r in log.records]
    # the times are the log's: the step's log_time, started_at + t_s
    times = points.column("message_log_time").cast(pa.int64()).to_pylist()
    start_ns = round(datetime.fromisoformat(log.metadata["started_at"]).timestamp() * 1000) * 10**6
    assert times == [start_ns + round(r["t_s"] * 1e9) for r in log.records]
