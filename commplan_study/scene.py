"""What every domain's trial-log scene draws with (`Domain.log_scene`): Foxglove's messages in
one frame, a coloured point cloud's layout, a message of numbers of our own, and how long a page
shows what was said. The kitchen's scene (`log_scene.FoxgloveScene`) and Movers'
(`domains.movers.log_scene.MoversScene`) are built from these; each keeps its own look.
"""

from __future__ import annotations

import struct
from functools import lru_cache

from foxglove.messages import (
    Color,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    Quaternion,
    Timestamp,
    Vector3,
)

# how long a message stays on screen, as the participant's page shows it (web/static/
# participant.js: the robot's banner 6 s, an ask 10 s, or until the next message; her own words
# 4 s)
ROBOT_MESSAGE_SHOWN_S, ASK_SHOWN_S, HUMAN_WORDS_SHOWN_S = 6.0, 10.0, 4.0


def shown_s(speaker: str, text: str, asks) -> float:
    """How long her page shows an utterance; `asks`: the domain's texts of an ask."""
    if speaker == "human":
        return HUMAN_WORDS_SHOWN_S
    return ASK_SHOWN_S if text in asks else ROBOT_MESSAGE_SHOWN_S


def rgba(rgb, a: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=a)


def pose(x: float, y: float, z: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=0, y=0, z=0, w=1))


def timestamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


# a point cloud's layout: x, y, z float32, then red, green, blue, alpha uint8
POINT = struct.Struct("<fffBBBB")
POINT_FIELDS = [
    PackedElementField(name=n, offset=o, type=t)
    for n, o, t in (
        ("x", 0, PackedElementFieldNumericType.Float32),
        ("y", 4, PackedElementFieldNumericType.Float32),
        ("z", 8, PackedElementFieldNumericType.Float32),
        ("red", 12, PackedElementFieldNumericType.Uint8),
        ("green", 13, PackedElementFieldNumericType.Uint8),
        ("blue", 14, PackedElementFieldNumericType.Uint8),
        ("alpha", 15, PackedElementFieldNumericType.Uint8),
    )
]


@lru_cache(maxsize=8)
def numbers_schema(name: str, file: str, fields: tuple[str, ...]) -> tuple[bytes, type]:
    """(the FileDescriptorSet, the message class) of a protobuf message `name` ("package.Name",
    in proto file `file`) of optional doubles `fields`: every one a number series for
    Foxglove's Plot panel and Rerun's protobuf import (NaN, not absent, for a gap)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    package, _, message = name.rpartition(".")
    fds = descriptor_pb2.FileDescriptorSet()
    f = fds.file.add(name=file, package=package, syntax="proto2")
    msg = f.message_type.add(name=message)
    for number, field in enumerate(fields, start=1):
        msg.field.add(
            name=field,
            number=number,
            type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
            label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
        )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    return fds.SerializeToString(), cls


def foxglove_schemas(classes: dict) -> dict[str, tuple[str, bytes]]:
    """topic -> (schema name, protobuf FileDescriptorSet) of Foxglove message classes by topic,
    as the log's writer registers them."""
    out = {}
    for topic, cls in classes.items():
        s = cls.get_schema()
        out[topic] = (s.name, bytes(s.data))
    return out
