"""Building the standard Foxglove messages (protobuf) that Foxglove and Rerun show with no plugin."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, cast

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose as PbPose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from doraemon_replay.log.schema import FRAME_BASE, FRAME_CAMERA, FRAME_WORLD
from doraemon_replay.numeric import fixedmath
from doraemon_replay.types import CameraIntrinsics, Pose
from doraemon_replay.world.parts import Part

__all__ = ["MESSAGE_TYPES", "MONO16", "RGB8", "CompressedImage", "RawImage", "calibration", "image",
           "log_line", "matrix_quaternion", "pose_in_frame", "raw_image", "rgb_image", "scene", "stamp",
           "transforms", "yaw_quaternion"]

MESSAGE_TYPES: dict[str, Any] = {  # the generated protobuf classes are untyped
    "foxglove.CompressedImage": CompressedImage, "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.FrameTransforms": FrameTransforms, "foxglove.PoseInFrame": PoseInFrame,
    "foxglove.SceneUpdate": SceneUpdate, "foxglove.Log": Log, "foxglove.RawImage": RawImage,
}
# 16-bit single-channel pixels: Foxglove's Image panel colour-maps them (depth in mm, object ids).
MONO16 = "16UC1"


def stamp(t_ns: int) -> Timestamp:
    ts = Timestamp()
    ts.FromNanoseconds(int(t_ns))
    return ts


def yaw_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def matrix_quaternion(r: np.ndarray) -> Quaternion:
    """Quaternion of a rotation matrix (Shepperd's method, stable for every rotation)."""
    m = np.asarray(r, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return Quaternion(x=x, y=y, z=z, w=w)


def image(t_ns: int, data: bytes, fmt: str = "png") -> CompressedImage:
    """A compressed frame as it came (a ROS 2 bag's JPEG or PNG), not re-encoded."""
    return CompressedImage(timestamp=stamp(t_ns), frame_id=FRAME_CAMERA, data=data, format=fmt)


RGB8 = "rgb8"


def rgb_image(t_ns: int, pixels: np.ndarray) -> RawImage:
    """An (h, w, 3) ``uint8`` RGB image as ``foxglove.RawImage`` (``rgb8``, rows of ``3 w``
    bytes): the MCAP chunk's zstd compresses it to about half its PNG, losslessly."""
    arr = np.asarray(pixels)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"an rgb8 image is (h, w, 3) uint8, got {arr.dtype} {arr.shape}")
    h, w = arr.shape[:2]
    return RawImage(timestamp=stamp(t_ns), frame_id=FRAME_CAMERA, width=w, height=h,
                    encoding=RGB8, step=3 * w, data=np.ascontiguousarray(arr).tobytes())


def raw_image(t_ns: int, pixels: np.ndarray) -> RawImage:
    """A ``uint16`` image as ``foxglove.RawImage`` (``16UC1``, little-endian rows, no padding).

    The MCAP chunk's zstd compresses it (smaller than a 16-bit PNG here) and
    reading it back is a copy, where a browser would decode a 16-bit PNG to 8 bits.
    """
    if np.asarray(pixels).dtype.kind not in "ui":
        raise ValueError(f"a 16UC1 image holds integers, got {np.asarray(pixels).dtype}")
    arr = np.ascontiguousarray(pixels, dtype="<u2")
    if arr.ndim != 2:
        raise ValueError(f"a 16UC1 image is 2-D, got shape {arr.shape}")
    h, w = arr.shape
    return RawImage(timestamp=stamp(t_ns), frame_id=FRAME_CAMERA, width=w, height=h,
                    encoding=MONO16, step=2 * w, data=arr.tobytes())


def calibration(t_ns: int, k: CameraIntrinsics) -> CameraCalibration:
    return CameraCalibration(
        timestamp=stamp(t_ns), frame_id=FRAME_CAMERA, width=k.width, height=k.height,
        distortion_model="plumb_bob", D=[0.0] * 5,
        K=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0])


def transforms(t_ns: int, pose: Pose, t_world_camera: np.ndarray | None) -> FrameTransforms:
    ts = stamp(t_ns)
    out = [FrameTransform(timestamp=ts, parent_frame_id=FRAME_WORLD, child_frame_id=FRAME_BASE,
                          translation=Vector3(x=pose.x, y=pose.y, z=pose.z),
                          rotation=yaw_quaternion(pose.yaw))]
    if t_world_camera is not None:
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        t_world_base = np.array([[c, -s, 0, pose.x], [s, c, 0, pose.y], [0, 0, 1, pose.z],
                                 [0, 0, 0, 1.0]])
        t_base_cam = fixedmath.matmul(fixedmath.rigid_inverse(t_world_base), t_world_camera)
        tr = t_base_cam[:3, 3]
        out.append(FrameTransform(timestamp=ts, parent_frame_id=FRAME_BASE,
                                  child_frame_id=FRAME_CAMERA,
                                  translation=Vector3(x=tr[0], y=tr[1], z=tr[2]),
                                  rotation=matrix_quaternion(t_base_cam[:3, :3])))
    return FrameTransforms(transforms=out)


def pose_in_frame(t_ns: int, pose: Pose) -> PoseInFrame:
    return PoseInFrame(timestamp=stamp(t_ns), frame_id=FRAME_WORLD,
                       pose=PbPose(position=Vector3(x=pose.x, y=pose.y, z=pose.z),
                                   orientation=yaw_quaternion(pose.yaw)))


def scene(t_ns: int, parts: Iterable[Part], highlight: set[int]) -> SceneUpdate:
    """Walls and objects as cubes, cylinders and spheres; target objects in bright red."""
    entities: dict[str, SceneEntity] = {}
    for p in parts:
        if p.kind == "floor":
            continue
        key = f"object_{p.owner}" if p.owner else "walls"
        ent = entities.setdefault(key, SceneEntity(timestamp=stamp(t_ns), frame_id=FRAME_WORLD,
                                                   id=key, frame_locked=False))
        rgba = (1.0, 0.1, 0.1, 1.0) if p.owner in highlight else p.rgba
        pose = PbPose(position=Vector3(x=p.x, y=p.y, z=p.z), orientation=yaw_quaternion(p.yaw))
        color = Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        size = Vector3(x=2 * p.half[0], y=2 * p.half[1], z=2 * p.half[2])
        if p.shape == "box":
            ent.cubes.append(CubePrimitive(pose=pose, size=size, color=color))
        elif p.shape == "cylinder":
            ent.cylinders.append(CylinderPrimitive(pose=pose, size=size, bottom_scale=1.0,
                                                   top_scale=1.0, color=color))
        else:
            ent.spheres.append(SpherePrimitive(pose=pose, size=size, color=color))
    return SceneUpdate(entities=[entities[k] for k in sorted(entities)])


def log_line(t_ns: int, message: str, *, level: int = 2) -> Log:
    return Log(timestamp=stamp(t_ns), level=cast("Log.Level.ValueType", level), message=message,
               name="doraemon")
