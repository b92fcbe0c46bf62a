"""What a ROS 2 import is asked for and what it chose: the options, the chosen topics.

Every stage of :mod:`recorders.ros2_import` reads these (:mod:`recorders.ros2_poses`,
:mod:`recorders.ros2_images` too), so they live below all of them: a stage that named
them from :mod:`recorders.ros2_import` would close an import circle with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class ImportOptions:
    pose_topic: str | None = None
    rgb_topic: str | None = None
    depth_topic: str | None = None
    info_topic: str | None = None
    time_source: str = "header"  # "header" or "log"
    policy: str = "seconds"  # "seconds", "distance" or "image"
    every_s: float = 1.0
    every_m: float = 0.5
    every_rad: float = 0.5
    world_frame: str | None = None  # default: map if the TF tree has it, else odom
    base_frame: str | None = None  # default: base_link, else base_footprint
    ros_distro: str | None = None  # default: the bag's own, else humble
    task: str | None = None
    goal: tuple[float, float] | None = None
    goal_radius: float = 0.5


@dataclass
class Choice:
    """Stage 2's result: pose candidates in order of preference and the camera topics."""

    candidates: list[tuple[str, str]]  # (kind, topic): kind is "odometry", "tf" or "pose"
    tf: list[str]  # dynamic TF topics
    tf_static: list[str]
    rgb: str | None
    depth: str | None
    info: str | None
    types: dict[str, str]  # topic -> message type, of the whole bag

    def topics(self) -> set[str]:
        named = {t for k, t in self.candidates if k != "tf"} | set(self.tf) | set(self.tf_static)
        return named | {t for t in (self.rgb, self.depth, self.info) if t}


Stamped = tuple[int, Any]  # time in ns, message
