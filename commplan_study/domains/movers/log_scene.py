"""The Movers grid as drawn: the trial log's Foxglove channels and the colours of its replay.

`MoversGeometry` is the map as a log's metadata records it (`MoversTask.info`: the grid, the
walls, the boxes' places, the truck, both starts), so a log is drawn without building the MMDP.
`MoversScene` is the domain's `log_scene` (`domain.Domain.log_scene`): what the trial log's
writer puts beside its JSON channels, in Foxglove's well-known schemas (protobuf, encoded by the
official foxglove-sdk) and one of its own (`commplan.MoversMetrics`):

- `/foxglove/movers` (foxglove.SceneUpdate, once): the grid, each wall a block, the truck, each
  box's place a tile with its name;
- `/foxglove/scene` (foxglove.SceneUpdate, each step): `person` and `robot` (spheres), `boxes`
  (cubes: at their place, carried on the movers' cell, or loaded on the truck), and the words
  said, for as long as a page would show them (`says/robot`, `says/human`);
- `/foxglove/tf` (foxglove.FrameTransforms): frames `movers` -> `person`, `movers` -> `robot`;
- `/foxglove/points` (foxglove.PointCloud): the scene as coloured points, what Rerun's MCAP import
  draws;
- `/foxglove/log` (foxglove.Log): the dialogue;
- `/commplan/metrics` (commplan.MoversMetrics): the step's reward and the robot's belief over x_H.

Coordinates: frame `movers`, one metre a cell, x the task's x and y = (rows - 1 - the task's y)
(the lab's y grows downward: its top row is drawn on top), z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foxglove.messages import (
    CubePrimitive,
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
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Vector3,
)

from commplan_study import scene
from commplan_study.scene import POINT as _POINT
from commplan_study.scene import POINT_FIELDS as _POINT_FIELDS
from commplan_study.scene import pose as _pose
from commplan_study.scene import rgba as _rgba
from commplan_study.scene import timestamp as _timestamp
from planner.movers.comm import MESSAGE_TEXT, MESSAGE_TYPE
from planner.movers.task import BOX_NAMES, SUBGOALS, MoversParams

STATIC_TOPIC = "/foxglove/movers"
SCENE_TOPIC, TF_TOPIC = "/foxglove/scene", "/foxglove/tf"
POINTS_TOPIC, LOG_TOPIC, METRICS_TOPIC = "/foxglove/points", "/foxglove/log", "/commplan/metrics"
FRAME = "movers"

# one colour per box, the same in the log's scene, the replay and the belief series
BOX_COLORS = {"box-1": (228, 26, 28), "box-2": (55, 126, 184), "box-3": (77, 175, 74)}
SUBGOAL_COLORS = {**BOX_COLORS, "truck": (255, 127, 0)}
TRUCK_COLOR, WALL_COLOR, GRID_COLOR = (255, 127, 0), (70, 70, 70), (90, 90, 90)
HUMAN_COLOR, ROBOT_COLOR = (0, 215, 215), (240, 240, 240)  # colours no box has
# how long words stay on screen (`scene.shown_s`: the robot's 6 s, an ask 10 s, hers 4 s)
ASKS = {t for t, kind in zip(MESSAGE_TEXT, MESSAGE_TYPE) if kind == "ask"}
AGENT_Z, BOX_SIZE = 0.3, 0.55
# the two movers share cells: each drawn a little off the cell's centre, her left, the robot right
HUMAN_OFFSET, ROBOT_OFFSET = -0.18, 0.18


def shown_s(speaker: str, text: str) -> float:
    return scene.shown_s(speaker, text, ASKS)


@dataclass(frozen=True)
class MoversGeometry:
    grid: tuple[int, int]
    walls: tuple[tuple[int, int], ...]
    boxes: tuple[tuple[int, int], ...]
    truck: tuple[int, int]

    @classmethod
    def from_metadata(cls, metadata: dict) -> "MoversGeometry":
        """The map of a log's `task` record (the task's defaults where an older record lacks
        one)."""
        p, task = MoversParams(), metadata.get("task") or {}

        def cells(key, default):
            return tuple(tuple(int(v) for v in c) for c in task.get(key, default))

        return cls(
            grid=tuple(int(v) for v in task.get("grid", p.grid)),
            walls=cells("walls", p.walls),
            boxes=cells("boxes", p.boxes),
            truck=tuple(int(v) for v in task.get("truck", p.truck)),
        )

    def xy(self, cell) -> tuple[float, float]:
        """A task cell (x, y) in the drawing's coordinates (the lab's top row on top)."""
        return float(cell[0]), float(self.grid[1] - 1 - cell[1])

    def box_xy(self, k: int, status: str, carriers) -> tuple[float, float] | None:
        """Where box k is drawn: its place, the movers' cell while carried, None once loaded
        (the truck shows its load)."""
        if status == "at-place":
            return self.xy(self.boxes[k])
        if status == "carried":
            return self.xy(carriers)
        return None


def _text(x, y, z, text, rgb=(245, 245, 245), size=14) -> TextPrimitive:
    return TextPrimitive(
        pose=_pose(x, y, z),
        billboard=True,
        font_size=size,
        scale_invariant=True,
        color=_rgba(rgb),
        text=text,
    )


# --- commplan.MoversMetrics: the step's numbers, each a double (NaN: a robot without a belief) --

METRICS_FIELDS = (
    "step",
    "t_s",
    "reward_task",
    "reward_comm",
    "reward_total",
    "reward_cumulative",
    *(f"belief_{g.replace('-', '_')}" for g in SUBGOALS),
)
METRICS_SCHEMA_NAME = "commplan.MoversMetrics"


def metrics_schema() -> tuple[bytes, type]:
    """(the FileDescriptorSet of `commplan.MoversMetrics`, its message class)."""
    return scene.numbers_schema(
        METRICS_SCHEMA_NAME, "commplan/movers_metrics.proto", METRICS_FIELDS
    )


class MoversScene:
    """The messages of one Movers trial's Foxglove channels; each method returns
    [(topic, payload bytes)] for the log's writer to put at the step's time."""

    def __init__(self, metadata: dict):
        self.geo = MoversGeometry.from_metadata(metadata)
        self._said: dict[str, tuple[int, SceneEntity]] = {}  # speaker -> (shown until, words)
        self._cumulative = 0.0
        self._metrics_cls = metrics_schema()[1]
        self._fixed = [  # the cloud's points that never move: walls and the truck
            _POINT.pack(*self.geo.xy(w), 0.0, *WALL_COLOR, 255) for w in self.geo.walls
        ] + [_POINT.pack(*self.geo.xy(self.geo.truck), 0.0, *TRUCK_COLOR, 255)]

    @staticmethod
    def schemas() -> dict[str, tuple[str, bytes]]:
        """topic -> (schema name, protobuf FileDescriptorSet), as the writer registers them."""
        out = scene.foxglove_schemas(
            {
                STATIC_TOPIC: SceneUpdate,
                SCENE_TOPIC: SceneUpdate,
                TF_TOPIC: FrameTransforms,
                POINTS_TOPIC: PointCloud,
                LOG_TOPIC: Log,
            }
        )
        out[METRICS_TOPIC] = (METRICS_SCHEMA_NAME, metrics_schema()[0])
        return out

    def start(self, t_ns: int) -> list[tuple[str, bytes]]:
        """The map, once: the grid, the walls, the truck, each box's place."""
        geo, ts = self.geo, _timestamp(t_ns)
        nx, ny = geo.grid
        pts = []
        for x in range(nx + 1):
            pts += [Point3(x=x - 0.5, y=-0.5, z=0), Point3(x=x - 0.5, y=ny - 0.5, z=0)]
        for y in range(ny + 1):
            pts += [Point3(x=-0.5, y=y - 0.5, z=0), Point3(x=nx - 0.5, y=y - 0.5, z=0)]
        line = LinePrimitive(
            type=LinePrimitiveLineType.LineList,
            pose=_pose(0, 0, 0),
            thickness=0.02,
            points=pts,
            color=_rgba(GRID_COLOR),
        )
        walls = [
            CubePrimitive(
                pose=_pose(*geo.xy(w), 0.25),
                size=Vector3(x=1.0, y=1.0, z=0.5),
                color=_rgba(WALL_COLOR),
            )
            for w in geo.walls
        ]
        tx, ty = geo.xy(geo.truck)
        entities = [
            SceneEntity(timestamp=ts, frame_id=FRAME, id="grid", lines=[line]),
            SceneEntity(timestamp=ts, frame_id=FRAME, id="walls", cubes=walls),
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id="truck",
                cubes=[
                    CubePrimitive(
                        pose=_pose(tx, ty, -0.025),
                        size=Vector3(x=0.95, y=0.95, z=0.05),
                        color=_rgba(TRUCK_COLOR, 0.7),
                    )
                ],
                texts=[_text(tx, ty + 0.35, 0.05, "truck")],
            ),
        ]
        for name, place in zip(BOX_NAMES, geo.boxes):
            x, y = geo.xy(place)
            entities.append(
                SceneEntity(
                    timestamp=ts,
                    frame_id=FRAME,
                    id=f"place/{name}",
                    cubes=[
                        CubePrimitive(
                            pose=_pose(x, y, -0.025),
                            size=Vector3(x=0.9, y=0.9, z=0.05),
                            color=_rgba(BOX_COLORS[name], 0.3),
                        )
                    ],
                    texts=[_text(x, y + 0.35, 0.05, name)],
                )
            )
        return [(STATIC_TOPIC, SceneUpdate(entities=entities).encode())]

    def step(self, record: dict, t_ns: int) -> list[tuple[str, bytes]]:
        """One step's messages: both movers, the boxes, the words still shown, the frames, the
        cloud and the step's numbers (of the state the step began in, as the kitchen's)."""
        geo, state, ts = self.geo, record["state"], _timestamp(t_ns)
        hx, hy = geo.xy(state["human_cell"])
        rx, ry = geo.xy(state["robot_cell"])
        hx, rx = hx + HUMAN_OFFSET, rx + ROBOT_OFFSET
        loaded = 0
        cubes, box_points = [], []
        for k, (name, status) in enumerate(zip(BOX_NAMES, state["boxes"])):
            where = geo.box_xy(k, status, state["human_cell"])
            if where is None:  # on the truck: stacked on its cell
                tx, ty = geo.xy(geo.truck)
                where, z = (tx - 0.25 + 0.25 * loaded, ty), 0.15
                loaded += 1
                size = Vector3(x=0.22, y=0.22, z=0.22)
            else:
                z = 0.75 if status == "carried" else BOX_SIZE / 2
                size = Vector3(x=BOX_SIZE, y=BOX_SIZE, z=BOX_SIZE)
            cubes.append(
                CubePrimitive(
                    pose=_pose(where[0], where[1], z), size=size, color=_rgba(BOX_COLORS[name])
                )
            )
            box_points.append(_POINT.pack(where[0], where[1], z, *BOX_COLORS[name], 255))
        entities = [
            SceneEntity(
                timestamp=ts,
                frame_id=FRAME,
                id=who,
                spheres=[
                    SpherePrimitive(
                        pose=_pose(x, y, AGENT_Z),
                        size=Vector3(x=0.4, y=0.4, z=0.4),
                        color=_rgba(rgb),
                    )
                ],
            )
            for who, x, y, rgb in (
                ("person", hx, hy, HUMAN_COLOR),
                ("robot", rx, ry, ROBOT_COLOR),
            )
        ]
        entities.append(SceneEntity(timestamp=ts, frame_id=FRAME, id="boxes", cubes=cubes))
        entities += [words for until, words in self._said.values() if t_ns < until]
        frames = FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=ts,
                    parent_frame_id=FRAME,
                    child_frame_id=child,
                    translation=Vector3(x=x, y=y, z=AGENT_Z),
                    rotation=Quaternion(x=0, y=0, z=0, w=1),
                )
                for child, x, y in (("person", hx, hy), ("robot", rx, ry))
            ]
        ).encode()
        cloud = PointCloud(
            timestamp=ts,
            frame_id=FRAME,
            pose=_pose(0, 0, 0),
            point_stride=_POINT.size,
            fields=_POINT_FIELDS,
            data=b"".join(
                [
                    *self._fixed,
                    _POINT.pack(hx, hy, AGENT_Z, *HUMAN_COLOR, 255),
                    _POINT.pack(rx, ry, AGENT_Z, *ROBOT_COLOR, 255),
                    *box_points,
                ]
            ),
        ).encode()
        return [
            (SCENE_TOPIC, SceneUpdate(entities=entities).encode()),
            (TF_TOPIC, frames),
            (POINTS_TOPIC, cloud),
            (METRICS_TOPIC, self.metrics(record)),
        ]

    def metrics(self, record: dict) -> bytes:
        reward = record["reward"]
        self._cumulative += reward["total"]
        belief = record.get("belief") or {}
        values = {
            "step": record["step"],
            "t_s": record["t_s"],
            "reward_task": reward["task"],
            "reward_comm": reward["comm"],
            "reward_total": reward["total"],
            "reward_cumulative": self._cumulative,
            **{f"belief_{g.replace('-', '_')}": belief.get(g, math.nan) for g in SUBGOALS},
        }
        return self._metrics_cls(**values).SerializeToString()

    def utterance(self, t_ns: int, speaker: str, text: str) -> list[tuple[str, bytes]]:
        """A `foxglove.Log` line now, and the words above the speaker while they are shown."""
        ts = _timestamp(t_ns)
        line = Log(timestamp=ts, level=LogLevel.Info, message=text, name=speaker).encode()
        shown = shown_s(speaker, text)
        words = SceneEntity(
            timestamp=ts,
            frame_id="person" if speaker == "human" else "robot",
            id=f"says/{speaker}",
            lifetime=Duration(sec=int(shown), nsec=int(round(shown % 1 * 1e9))),
            frame_locked=True,
            texts=[
                _text(
                    0,
                    0,
                    0.7,
                    f"{speaker}: \u201c{text}\u201d",
                    HUMAN_COLOR if speaker == "human" else ROBOT_COLOR,
                    16,
                )
            ],
        )
        self._said[speaker] = (t_ns + int(round(shown * 1e9)), words)
        return [(LOG_TOPIC, line)]
