"""TF as robots publish it: dynamic transforms that change, static ones latched for the whole bag.

A static transform (``/tf_static``) holds from the bag's first message to
its last, wherever in the bag it was written, so a static
``base_footprint -> base_link`` composes with a dynamic
``odom -> base_footprint`` at every time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from doraemon_replay.numeric import fixedmath
from doraemon_replay.types import Pose

MAX_CHAIN = 64  # deeper than any robot's tree: a longer walk is a loop in the transforms

Edge = tuple[str, np.ndarray]  # parent frame, parent-from-child


def yaw_of(q: Any) -> float:
    """The yaw of a quaternion; NaN when any component is not finite (atan2 would make a
    finite angle of an infinite one)."""
    if not all(math.isfinite(float(v)) for v in (q.x, q.y, q.z, q.w)):
        return math.nan
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def matrix(t: Any, q: Any) -> np.ndarray:
    """The 4x4 transform of a translation and a unit quaternion."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = [float(t.x), float(t.y), float(t.z)]
    return m


def pose_matrix(p: Pose) -> np.ndarray:
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = [p.x, p.y, p.z]
    return m


def planar(m: np.ndarray) -> Pose:
    return Pose(float(m[0, 3]), float(m[1, 3]), float(m[2, 3]), math.atan2(m[1, 0], m[0, 0]))


def edges(msg: Any) -> list[tuple[str, Edge]]:
    """(child, (parent, parent-from-child)) of each transform of a TFMessage."""
    return [(str(tr.child_frame_id).lstrip("/"),
             (str(tr.header.frame_id).lstrip("/"),
              matrix(tr.transform.translation, tr.transform.rotation)))
            for tr in msg.transforms]


class TfBuffer:
    """The latest dynamic transform per child frame over the latched static ones."""

    def __init__(self, static: dict[str, Edge] | None = None) -> None:
        self.static: dict[str, Edge] = dict(static or {})
        self.dynamic: dict[str, Edge] = {}

    def add(self, items: list[tuple[str, Edge]]) -> None:
        for child, edge in items:
            self.dynamic[child] = edge

    def lookup(self, world: str, frame: str) -> np.ndarray | None:
        """world-from-frame, or None while the chain is broken."""
        m = np.eye(4)
        with np.errstate(invalid="ignore", over="ignore"):  # a NaN transform: the pose says so
            return self._walk(world, frame, m)

    def _walk(self, world: str, frame: str, m: np.ndarray) -> np.ndarray | None:
        for _ in range(MAX_CHAIN):
            if frame == world:
                return m
            edge = self.dynamic.get(frame) or self.static.get(frame)
            if edge is None:
                return None
            frame, tf = edge
            m = fixedmath.matmul(tf, m)
        return None
