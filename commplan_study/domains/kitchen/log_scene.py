"""The kitchen as drawn, and the trial log's Foxglove channels.

`KitchenGeometry` and the colours are the one description of the kitchen's look, shared by the
Rerun replay (`replay`) and the log's own scene (`FoxgloveScene`), so an L3 is the same green in
both.

`FoxgloveScene` turns the step records into Foxglove's well-known schemas (protobuf, encoded by the
official `foxglove-sdk`) and one schema of our own (`commplan.Metrics`), written by the trial log's
writer beside its JSON channels into the same MCAP file (`FOXGLOVE_SCHEMAS`): Foxglove's 3D,
Log and Plot panels show the trial, and Rerun's MCAP import turns the transforms, the point cloud
and the log into its own archetypes, without this package. Coordinates: frame `kitchen`, one
metre a grid cell, x and y the task's cell (x, y) (y grows from her side of the table to the
robot's), z up.

Every message carries the time of its step as `timestamp`, the same nanoseconds as its MCAP
log_time: the trial's clock base (`started_at`) plus the step's task time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    PointCloud,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Vector3,
)

from commplan_study import scene
from commplan_study.scene import ASK_SHOWN_S, HUMAN_WORDS_SHOWN_S, ROBOT_MESSAGE_SHOWN_S  # noqa: F401
from commplan_study.scene import POINT as _POINT
from commplan_study.scene import POINT_FIELDS as _POINT_FIELDS
from commplan_study.scene import pose as _pose
from commplan_study.scene import rgba as _rgba
from commplan_study.scene import timestamp as _timestamp
from planner.kitchen.comm import MESSAGE_TEXT, MESSAGE_TYPE

# the channels beside the JSON ones (log.py registers them; ARCHITECTURE.md's log schema)
FOXGLOVE_KITCHEN_TOPIC = "/foxglove/kitchen"  # foxglove.SceneUpdate, once: grid, stations, base
FOXGLOVE_SCENE_TOPIC = "/foxglove/scene"  # foxglove.SceneUpdate, each step (and each utterance)
FOXGLOVE_TF_TOPIC = "/foxglove/tf"  # foxglove.FrameTransforms: kitchen -> person, end_effector
FOXGLOVE_POINTS_TOPIC = "/foxglove/points"  # foxglove.PointCloud: the scene as coloured points
FOXGLOVE_LOG_TOPIC = "/foxglove/log"  # foxglove.Log: the dialogue
METRICS_TOPIC = "/commplan/metrics"  # commplan.Metrics: reward, safety counts, belief

# one colour per landmark, shared by the kitchen and the belief series so L3 is the same green everywhere
LANDMARK_COLORS = {
    "L1": (228, 26, 28),
    "L2": (55, 126, 184),
    "L3": (77, 175, 74),
    "L4": (152, 78, 163),
    "L5": (255, 127, 0),
    "L6": (166, 86, 40),
}
LANDMARK_ROLES = {
    "L1": "cook",
    "L2": "cook",
    "L3": "wrap",
    "L4": "wrap",
    "L5": "pantry",
    "L6": "refill",
}
# hand and robot in colours no landmark has (a red robot on the red L1 cell could not be seen)
HAND_COLOR, ROBOT_COLOR = (0, 215, 215), (240, 240, 240)
JUICE, EMPTY_CUP = (255, 165, 0), (120, 120, 120)
# in a landmark cell (task coordinates): the cup in the corner nearer her, the pitcher (L6) on
# the right edge
CUP_OFFSET = (0.3, -0.3)
PITCHER_OFFSET = (0.38, 0.0)
# how long her page shows a message (`scene.shown_s`: the robot's 6 s, an ask 10 s, hers 4 s)
ASKS = {t for t, kind in zip(MESSAGE_TEXT, MESSAGE_TYPE) if kind == "ask"}


def shown_s(speaker: str, text: str) -> float:
    """How long her page shows an utterance."""
    return scene.shown_s(speaker, text, ASKS)


@dataclass(frozen=True)
class KitchenGeometry:
    """The kitchen as drawn. Log metadata v1 records only the grid size, so the landmark cells and
    robot paths are the task's defaults unless the metadata's `task` record carries them."""

    grid: tuple[int, int]
    landmarks: dict
    robot_home: tuple[int, int]
    robot_paths: dict
    pitcher_capacity: int

    @classmethod
    def from_metadata(cls, metadata: dict) -> "KitchenGeometry":
        from planner.kitchen.task import (
            TaskParams,
        )  # a dataclass of defaults: building the MMDP is not needed

        p, task = TaskParams(), metadata.get("task") or {}
        landmarks = {k: tuple(v) for k, v in dict(task.get("landmarks", p.landmarks)).items()}
        paths = {
            k: tuple(tuple(c) for c in v)
            for k, v in dict(task.get("robot_paths", p.robot_paths)).items()
        }
        return cls(
            grid=tuple(task.get("grid", p.grid)),
            landmarks=landmarks,
            robot_home=tuple(task.get("robot_home", p.robot_home)),
            robot_paths=paths,
            pitcher_capacity=int(task.get("pitcher_capacity", p.pitcher_capacity)),
        )


def display_xy(cells) -> np.ndarray:
    """Task cells (x, y) -> Rerun's 2-D view coordinates (x, -y): her side at the bottom."""
    a = np.asarray(cells, dtype=np.float32).reshape(-1, 2)
    return a * np.array([1.0, -1.0], dtype=np.float32)


# --- commplan.Metrics: the step's numbers as one flat protobuf message --------------------------

# (field, what): every one a double, so Foxglove's Plot panel and Rerun's protobuf import read
# each as a number series; belief_* are NaN for a robot without a belief (a gap in a plot, where
# an absent field would be drawn as 0)
METRICS_FIELDS = (
    ("step", "the timestep"),
    ("t_s", "ideal task time (s)"),
    ("reward_task", "the step's task reward"),
    ("reward_comm", "the step's communication reward (Eq. 1's cost, with the commitment part)"),
    ("reward_total", "the step's shared reward"),
    ("reward_cumulative", "the shared reward so far"),
    ("collisions", "collisions so far"),
    ("safety_stops", "safety stops so far"),
    *(
        (f"belief_{g}", f"the robot's Pr(x_H = {g}), NaN for a robot without a belief")
        for g in ("L1", "L2", "L3", "L4", "L5")
    ),
)
METRICS_SCHEMA_NAME = "commplan.Metrics"


def metrics_schema() -> tuple[bytes, type]:
    """(the FileDescriptorSet of `commplan.Metrics`, its message class)."""
    return scene.numbers_schema(
        METRICS_SCHEMA_NAME, "commplan/metrics.proto", tuple(n for n, _ in METRICS_FIELDS)
    )


# --- the scene --------------------------------------------------------------------------------


FRAME = "kitchen"
HAND_Z, ARM_Z = 0.25, 0.6  # heights (m) of her hand and of the arm above the table
_IDENTITY = Quaternion(x=0, y=0, z=0, w=1)
_ORIGIN = _pose(0, 0, 0)
_HAND_SIZE, _EE_SIZE = Vector3(x=0.4, y=0.4, z=0.4), Vector3(x=0.3, y=0.3, z=0.3)
_HAND_RGBA, _ROBOT_RGBA = _rgba(HAND_COLOR), _rgba(ROBOT_COLOR)


class FoxgloveScene:
    """The messages of one trial's Foxglove channels, made from its step records and utterances.
    Each method returns [(topic, payload bytes)], for the writer to put at the step's time."""

    def __init__(self, metadata: dict):
        self.geo = KitchenGeometry.from_metadata(metadata)
        # what repeats, made once: arm shapes by (target, progress), cups by (index, filled),
        # pitcher bars by level, target tiles by landmark
        self._arms: dict[tuple, list] = {}
        self._cups: dict[tuple, tuple] = {}
        self._pitchers: dict[int, CubePrimitive] = {}
        self._targets: dict[str, CubePrimitive] = {}
        self._said: dict[str, tuple[int, SceneEntity]] = {}  # speaker -> (shown until, words)
        self._cumulative = 0.0
        self._collisions = self._stops = 0
        self._metrics_cls = metrics_schema()[1]
        self._stations = [  # the cloud's fixed points: each station, the robot base
            _POINT.pack(x, y, 0.0, *LANDMARK_COLORS.get(k, (128, 128, 128)), 255)
            for k, (x, y) in sorted(self.geo.landmarks.items())
        ] + [_POINT.pack(*self.geo.robot_home, 0.0, *ROBOT_COLOR, 255)]

    @staticmethod
    def schemas() -> dict[str, tuple[str, bytes]]:
        """topic -> (schema name, protobuf FileDescriptorSet), as the writer registers them."""
        out = scene.foxglove_schemas(
            {
                FOXGLOVE_KITCHEN_TOPIC: SceneUpdate,
                FOXGLOVE_SCENE_TOPIC: SceneUpdate,
                FOXGLOVE_TF_TOPIC: FrameTransforms,
                FOXGLOVE_POINTS_TOPIC: PointCloud,
                FOXGLOVE_LOG_TOPIC: Log,
            }
        )
        out[METRICS_TOPIC] = (METRICS_SCHEMA_NAME, metrics_schema()[0])
        return out

    def start(self, t_ns: int) -> list[tuple[str, bytes]]:
        """What the log writes once, when it opens: the kitchen."""
        return [(FOXGLOVE_KITCHEN_TOPIC, self.kitchen(t_ns))]

    def kitchen(self, t_ns: int) -> bytes:
        """The static kitchen (`/foxglove/kitchen`, once): the grid, each station as a tile in
        its colour with its name, the robot's base."""

        ts = _timestamp(t_ns)
        nx, ny = self.geo.grid
        pts = []
        for x in np.arange(nx + 1) - 0.5:
            pts += [Point3(x=x, y=-0.5, z=0), Point3(x=x, y=ny - 0.5, z=0)]
        for y in np.arange(ny + 1) - 0.5:
            pts += [Point3(x=-0.5, y=y, z=0), Point3(x=nx - 0.5, y=y, z=0)]
        grid = SceneEntity(
            timestamp=ts,
            frame_id=FRAME,
            id="grid",
            lines=[
                LinePrimitive(
                    type=LinePrimitiveLineType.LineList,
                    pose=_pose(0, 0, 0),
                    thickness=0.02,
                    points=pts,
                    color=_rgba((90, 90, 90)),
                )
            ],
        )
        entities = [grid]
        for name, (x, y) in sorted(self.geo.landmarks.items()):
            color = LANDMARK_COLORS.get(name, (128, 128, 128))
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=FRAME,
                    id=f"station/{name}",
                    cubes=[
                        CubePrimitive(
                            pose=_pose(x, y, -0.025),
                            size=Vector3(x=0.9, y=0.9, z=0.05),
                            color=_rgba(color, 0.6),
                        )
                    ],
                    texts=[
                        TextPrimitive(
                            pose=_pose(x, y + 0.3, 0.05),
                            billboard=True,
                            font_size=14,
                            scale_invariant=True,
                            color=_rgba((245, 245, 245)),
                            text=f"{name} {LANDMARK_ROLES.get(name, '')}".strip(),
                        )
                    ],
                )
            )
        hx, hy = self.geo.robot_home
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="robot/base",
                cubes=[
                    CubePrimitive(
                        pose=_pose(hx, hy, ARM_Z / 2),
                        size=Vector3(x=0.9, y=0.6, z=ARM_Z),
                        color=_rgba(ROBOT_COLOR, 0.8),
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=_pose(hx, hy + 0.45, ARM_Z),
                        billboard=True,
                        font_size=14,
                        scale_invariant=True,
                        color=_rgba((245, 245, 245)),
                        text="robot base",
                    )
                ],
            )
        )
        return SceneUpdate(entities=entities).encode()

    def _arm(self, target, progress: int) -> list:
        """The arm: its base, then the waypoints of its current target up to its progress (the
        joint-space path of planner.kitchen.task, which the end effector alone does not show)."""

        key = (target, progress)
        if key not in self._arms:
            way = self.geo.robot_paths[target][:progress] if target else ()
            self._arms[key] = [
                Point3(x=float(x), y=float(y), z=ARM_Z) for x, y in (self.geo.robot_home, *way)
            ]
        return self._arms[key]

    def _cup(self, i: int, full: bool):
        """Cup i (0..3, at L1..L4) as a cylinder and as a point of the cloud, filled or empty."""
        key = (i, full)
        if key not in self._cups:
            x, y = self.geo.landmarks[f"L{i + 1}"]
            x, y, rgb = x + CUP_OFFSET[0], y + CUP_OFFSET[1], JUICE if full else EMPTY_CUP
            cylinder = CylinderPrimitive(
                pose=_pose(x, y, 0.1),
                size=Vector3(x=0.22, y=0.22, z=0.2),
                bottom_scale=0.8,
                top_scale=1.0,
                color=_rgba(rgb),
            )
            self._cups[key] = (cylinder, _POINT.pack(x, y, 0.1, *rgb, 255))
        return self._cups[key]

    def _pitcher(self, level: int):
        """The pitcher beside L6: a bar whose height is the juice left (0..capacity)."""
        if level not in self._pitchers:
            lx, ly = self.geo.landmarks["L6"]
            h = 0.8 * level / max(self.geo.pitcher_capacity, 1)
            self._pitchers[level] = CubePrimitive(
                pose=_pose(lx + PITCHER_OFFSET[0], ly + PITCHER_OFFSET[1], h / 2),
                size=Vector3(x=0.12, y=0.3, z=max(h, 0.01)),
                color=_rgba(JUICE),
            )
        return self._pitchers[level]

    def _target(self, target: str):
        """The arm's target: its landmark cell, highlighted."""
        if target not in self._targets:
            tx, ty = self.geo.landmarks[target]
            self._targets[target] = CubePrimitive(
                pose=_pose(tx, ty, 0.01),
                size=Vector3(x=0.98, y=0.98, z=0.02),
                color=_rgba(ROBOT_COLOR, 0.35),
            )
        return self._targets[target]

    def step(self, record: dict, t_ns: int) -> list[tuple[str, bytes]]:
        """One step's messages: her hand, the arm, its target, the cups and the pitcher (a
        SceneUpdate), the frames of her hand and of the end effector, the scene as a coloured
        point cloud, and the step's numbers. What repeats (cups, pitcher, target, arm shapes) is
        made once and reused: this runs inside the trial loop."""
        geo, state, ts = self.geo, record["state"], _timestamp(t_ns)
        hx, hy = (float(v) for v in state["human_cell"])
        robot = state["robot"]
        ex, ey = (float(v) for v in robot["end_effector"])
        target = robot.get("target")
        cups = [self._cup(i, bool(f)) for i, f in enumerate(state["cups_filled"])]
        entities = [
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="person",
                spheres=[
                    SpherePrimitive(pose=_pose(hx, hy, HAND_Z), size=_HAND_SIZE, color=_HAND_RGBA)
                ],
            ),
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="robot/arm",
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=_ORIGIN,
                        thickness=0.08,
                        points=self._arm(target, int(robot.get("progress") or 0)),
                        color=_ROBOT_RGBA,
                    )
                ],
                spheres=[
                    SpherePrimitive(pose=_pose(ex, ey, ARM_Z), size=_EE_SIZE, color=_ROBOT_RGBA)
                ],
            ),
            SceneEntity(timestamp=ts, frame_id=FRAME, id="cups", cylinders=[c for c, _ in cups]),
        ]
        if "L6" in geo.landmarks:
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=FRAME,
                    id="pitcher",
                    cubes=[self._pitcher(int(state["pitcher"]))],
                )
            )
        deletions = []
        if target in geo.landmarks:
            entities.append(
                SceneEntity(
                    timestamp=ts, frame_id=FRAME, id="robot/target", cubes=[self._target(target)]
                )
            )
        else:  # no target: the last one's box goes
            deletions.append(
                SceneEntityDeletion(
                    timestamp=ts, type=SceneEntityDeletionType.MatchingId, id="robot/target"
                )
            )
        entities += [words for until, words in self._said.values() if t_ns < until]
        scene = SceneUpdate(deletions=deletions, entities=entities).encode()
        frames = FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=ts,
                    parent_frame_id=FRAME,
                    child_frame_id=child,
                    translation=Vector3(x=x, y=y, z=z),
                    rotation=_IDENTITY,
                )
                for child, (x, y, z) in (
                    ("person", (hx, hy, HAND_Z)),
                    ("end_effector", (ex, ey, ARM_Z)),
                )
            ]
        ).encode()
        points = [
            *self._stations,
            _POINT.pack(hx, hy, HAND_Z, *HAND_COLOR, 255),
            _POINT.pack(ex, ey, ARM_Z, *ROBOT_COLOR, 255),
            *(b for _, b in cups),
        ]
        cloud = PointCloud(
            timestamp=ts,
            frame_id=FRAME,
            pose=_ORIGIN,
            point_stride=_POINT.size,
            fields=_POINT_FIELDS,
            data=b"".join(points),
        ).encode()
        return [
            (FOXGLOVE_SCENE_TOPIC, scene),
            (FOXGLOVE_TF_TOPIC, frames),
            (FOXGLOVE_POINTS_TOPIC, cloud),
            (METRICS_TOPIC, self.metrics(record)),
        ]

    def metrics(self, record: dict) -> bytes:
        reward = record["reward"]
        self._cumulative += reward["total"]
        self._collisions += bool(record["collision"])
        self._stops += bool(record["safety_stop"])
        values = {
            "step": record["step"],
            "t_s": record["t_s"],
            "reward_task": reward["task"],
            "reward_comm": reward["comm"],
            "reward_total": reward["total"],
            "reward_cumulative": self._cumulative,
            "collisions": self._collisions,
            "safety_stops": self._stops,
        }
        belief = record.get("belief") or {}
        for name, _ in METRICS_FIELDS:
            if name.startswith("belief_"):
                values[name] = belief.get(name.removeprefix("belief_"), math.nan)
        return self._metrics_cls(**values).SerializeToString()

    def utterance(self, t_ns: int, speaker: str, text: str) -> list[tuple[str, bytes]]:
        """What was said: a `foxglove.Log` line now, and the words in the scene for as long as her
        page shows them (the robot's above its base, hers above her hand): in every step's
        SceneUpdate until then, since a viewer that seeks shows the last message of a topic."""

        ts = _timestamp(t_ns)
        line = Log(timestamp=ts, level=LogLevel.Info, message=text, name=speaker).encode()
        shown = shown_s(speaker, text)
        hx, hy = self.geo.robot_home
        words = SceneEntity(
            timestamp=ts,
            frame_id="person" if speaker == "human" else FRAME,
            id=f"says/{speaker}",
            lifetime=Duration(sec=int(shown), nsec=int(round(shown % 1 * 1e9))),
            frame_locked=speaker == "human",
            texts=[
                TextPrimitive(
                    pose=_pose(0, 0, 0.7) if speaker == "human" else _pose(hx, hy + 0.6, 1.4),
                    billboard=True,
                    font_size=16,
                    scale_invariant=True,
                    color=_rgba(HAND_COLOR if speaker == "human" else ROBOT_COLOR),
                    text=f"{speaker}: \u201c{text}\u201d",
                )
            ],
        )
        self._said[speaker] = (t_ns + int(round(shown * 1e9)), words)
        return [(FOXGLOVE_LOG_TOPIC, line)]


# the protobuf channels (FoxgloveScene), for Foxglove and Rerun's MCAP import: topic,
# schema, when, what
FOXGLOVE_SCHEMAS = (
    (
        FOXGLOVE_KITCHEN_TOPIC,
        "foxglove.SceneUpdate",
        "once, at the start",
        "the kitchen: the grid, each station (L1..L6) a tile in its colour with its name and "
        "role, the robot's base",
    ),
    (
        FOXGLOVE_SCENE_TOPIC,
        "foxglove.SceneUpdate",
        "each step",
        "entities `person` (her hand), `robot/arm` (base, waypoints, end effector), "
        "`robot/target` (deleted while it has none), `cups` (orange filled, grey empty), "
        "`pitcher` (its height the juice left); `says/robot`, `says/human`: the words, in every "
        "step's update for as long as her page shows them (a viewer that seeks shows a topic's "
        "last message)",
    ),
    (
        FOXGLOVE_TF_TOPIC,
        "foxglove.FrameTransforms",
        "each step",
        "two `foxglove.FrameTransform`s: frames `kitchen` -> `person` (her hand) and "
        "`kitchen` -> `end_effector`",
    ),
    (
        FOXGLOVE_POINTS_TOPIC,
        "foxglove.PointCloud",
        "each step",
        "the scene as coloured points (stations, robot base, hand, end effector, cups): what "
        "Rerun's MCAP import draws (it converts no SceneUpdate)",
    ),
    (
        FOXGLOVE_LOG_TOPIC,
        "foxglove.Log",
        "each utterance",
        "the dialogue (`name` robot or human), as `/commplan/comm`",
    ),
    (
        METRICS_TOPIC,
        "commplan.Metrics",
        "each step",
        "the step's numbers, each a double, to plot: "
        + ", ".join(f"`{name}` ({what})" for name, what in METRICS_FIELDS),
    ),
)


def reference() -> list[str]:
    """docs/log-schema.md's section of these channels (`log.schema_reference`), as lines."""
    return [
        "## The protobuf channels (for Foxglove and Rerun)",
        "",
        "Foxglove's well-known schemas, as the official `foxglove-sdk` encodes them, and "
        "`commplan.Metrics`; every message's `timestamp` is its log_time, `started_at` + t_s. "
        "This package's reader passes over them. Coordinates: frame `kitchen`, one metre a "
        "grid cell, x and y the task's cell (x, y), z up.",
        "",
        "| topic | schema | when | what |",
        "|---|---|---|---|",
        *(f"| `{t}` | `{s}` | {when} | {what} |" for t, s, when, what in FOXGLOVE_SCHEMAS),
        "",
    ]
