"""sqlite3 (.db3) ROS 2 bags the tests write with rosbags' own writer, and the scenes they hold.

:func:`write_db3` writes events (``tests.ros2_bags``) as a bag folder with
``metadata.yaml``; ``humble=True`` then turns the file into what Humble
records (schema 3: no ``message_definitions`` table, no type hashes), and
``bare=True`` keeps only the ``.db3`` file, as users often copy it.
"""

from __future__ import annotations

import functools
import itertools
import math
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from tests.ros2_bags import (
    ODOM_T,
    TF_T,
    Event,
    _quat_yaw,
    circle,
    odometry,
    transform,
)

ACKERMANN_T = "ackermann_msgs/msg/AckermannDriveStamped"
ACKERMANN = """std_msgs/Header header
ackermann_msgs/AckermannDrive drive
================================================================================
MSG: ackermann_msgs/AckermannDrive
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk"""
DTYPES = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
          "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
          "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
          "float32": np.float32, "float64": np.float64}


@functools.cache  # a store takes a tenth of a second to build; the fuzz writes hundreds of bags
def typestore(distro: str = "jazzy") -> Any:
    """The distribution's standard types plus the custom ackermann message."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores[f"ROS2_{distro.upper()}"])
    store.register(get_types_from_msg(ACKERMANN, ACKERMANN_T))
    return store


def to_message(store: Any, msgtype: str, value: dict) -> Any:
    """A rosbags message object from the dict form mcap_ros2 writes."""
    from rosbags.interfaces import Nodetype

    def convert(desc: Any, v: Any) -> Any:
        kind, detail = desc
        if kind == Nodetype.NAME:
            return to_message(store, detail, v)
        if kind == Nodetype.BASE:
            return v
        sub = detail[0]
        if sub[0] == Nodetype.BASE and sub[1][0] in DTYPES:
            if isinstance(v, bytes):
                return np.frombuffer(v, np.uint8).copy()
            return np.asarray(v, dtype=DTYPES[sub[1][0]])
        return [convert(sub, x) for x in v]

    _, fields = store.fielddefs[msgtype]
    return store.types[msgtype](**{name: convert(desc, value[name]) for name, desc in fields})


def write_db3(folder: Path, events: list[Event], *, humble: bool = False, bare: bool = False,
              distro: str = "jazzy") -> Path:
    """Write events as a .db3 bag folder (its name is the bag's); returns the folder, or the bare
    .db3 file (moved next to where the folder was) with ``bare``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore(distro)
    with Writer(folder, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns: dict[str, Any] = {}
        for topic, ty, t, msg in events:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=store)
            w.write(conns[topic], t, store.serialize_cdr(to_message(store, ty, msg), ty))
    db3 = folder / f"{folder.name}.db3"
    meta = folder / "metadata.yaml"
    meta.write_text(meta.read_text().replace("ros_distro: rosbags",
                                             f"ros_distro: {'humble' if humble else distro}"))
    con = sqlite3.connect(db3)
    try:
        con.execute("UPDATE schema SET ros_distro = ?", ("humble" if humble else distro,))
        if humble:
            con.executescript("""
                DROP TABLE message_definitions;
                ALTER TABLE topics DROP COLUMN type_description_hash;
                UPDATE schema SET schema_version = 3;""")
        con.commit()
    finally:
        con.close()
    if not bare:
        return folder
    out = folder.with_suffix(".db3")
    shutil.move(db3, out)
    shutil.rmtree(folder)
    return out


def _length(points: list[tuple[float, float]]) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points))


def odometry_scene(*, seconds: float = 8.0, rate: int = 30, frame: str = "map",
                   topic: str = "/odom", zero_stamps: bool = False,
                   standing: str | None = None) -> tuple[list[Event], dict]:
    """Odometry only, ``frame -> base_link``, on the circle; ``standing`` adds a second Odometry
    topic of that name whose positions are all zero (a driver that publishes nothing real)."""
    events: list[Event] = []
    points = []
    for i in range(int(seconds * rate) + 1):
        t = 1_000_000_000 + int(round(i * 1e9 / rate))  # the log starts at 1 s, not at 0
        x, y, yaw = circle(i / rate)
        points.append((x, y))
        events.append((topic, ODOM_T, t,
                       odometry(t, x, y, yaw, frame=frame, stamp=0 if zero_stamps else t)))
        if standing:
            events.append((standing, ODOM_T, t, odometry(t, 0.0, 0.0, 0.0, frame=frame)))
    return events, {"path_length": _length(points), "world": frame, "base": "base_link",
                    "messages": int(seconds * rate) + 1}


def tf_scene(*, seconds: float = 8.0, rate: int = 30, base_link: bool = True,
             static_at_s: float = 2.0) -> tuple[list[Event], dict]:
    """TF only: a dynamic ``odom -> base_footprint`` on /tf and, with ``base_link``, a static
    ``base_footprint -> base_link`` 0.3 m ahead on /tf_static, written ``static_at_s`` into the
    bag (latched for the whole bag, so it holds before that too)."""
    ahead = 0.3
    events: list[Event] = []
    foot, link = [], []
    for i in range(int(seconds * rate) + 1):
        t = int(round(i * 1e9 / rate))
        x, y, yaw = circle(i / rate)
        foot.append((x, y))
        link.append((x + ahead * math.cos(yaw), y + ahead * math.sin(yaw)))
        events.append(("/tf", TF_T, t, {"transforms": [
            transform(t, "odom", "base_footprint", x, y, 0.0, _quat_yaw(yaw))]}))
        if base_link and i == int(static_at_s * rate):
            events.append(("/tf_static", TF_T, t, {"transforms": [
                transform(0, "base_footprint", "base_link", ahead, 0.0, 0.1, _quat_yaw(0.0))]}))
    if base_link:
        return events, {"path_length": _length(link), "world": "odom", "base": "base_link"}
    return events, {"path_length": _length(foot), "world": "odom", "base": "base_footprint"}


def ackermann(t: int) -> dict:
    return {"header": {"stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000},
                       "frame_id": "base_link"},
            "drive": {"steering_angle": 0.1, "steering_angle_velocity": 0.0, "speed": 0.5,
                      "acceleration": 0.0, "jerk": 0.0}}
