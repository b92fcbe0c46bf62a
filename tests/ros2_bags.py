"""ROS 2 bags the tests write themselves with mcap_ros2.writer (RGB, 16UC1 depth, CameraInfo,
Odometry, TF): no public image bag is small enough to keep."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

HEADER = """std_msgs/Header header"""
DEPS_HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""
IMAGE = f"""{HEADER}
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
{DEPS_HEADER}"""
CAMERA_INFO = f"""{HEADER}
uint32 height
uint32 width
string distortion_model
float64[] d
float64[9] k
float64[9] r
float64[12] p
uint32 binning_x
uint32 binning_y
sensor_msgs/RegionOfInterest roi
{DEPS_HEADER}
================================================================================
MSG: sensor_msgs/RegionOfInterest
uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify"""
GEOM = """================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""
ODOMETRY = f"""{HEADER}
string child_frame_id
geometry_msgs/PoseWithCovariance pose
geometry_msgs/TwistWithCovariance twist
{DEPS_HEADER}
================================================================================
MSG: geometry_msgs/PoseWithCovariance
geometry_msgs/Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/TwistWithCovariance
geometry_msgs/Twist twist
float64[36] covariance
================================================================================
MSG: geometry_msgs/Twist
geometry_msgs/Vector3 linear
geometry_msgs/Vector3 angular
{GEOM}"""
TF = f"""geometry_msgs/TransformStamped[] transforms
================================================================================
MSG: geometry_msgs/TransformStamped
{HEADER}
string child_frame_id
geometry_msgs/Transform transform
================================================================================
MSG: geometry_msgs/Transform
geometry_msgs/Vector3 translation
geometry_msgs/Quaternion rotation
{DEPS_HEADER}
{GEOM}"""

CAM_HEIGHT = 1.0
CAM_PITCH = -0.5


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def _quat_yaw(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _optical_quaternion(pitch: float) -> dict:
    """base_link -> camera optical frame (x right, y down, z forward), pitched down."""
    fwd = np.array([math.cos(pitch), 0.0, math.sin(pitch)])
    right = np.array([0.0, -1.0, 0.0])
    m = np.stack([right, np.cross(fwd, right), fwd], axis=1)
    w = math.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    if w > 1e-6:
        return {"x": (m[2, 1] - m[1, 2]) / (4 * w), "y": (m[0, 2] - m[2, 0]) / (4 * w),
                "z": (m[1, 0] - m[0, 1]) / (4 * w), "w": w}
    raise ValueError("degenerate mount")


def floor_depth_mm(width: int, height: int, fx: float) -> np.ndarray:
    cy = (height - 1) / 2
    v = np.mgrid[0:height, 0:width][0].astype(np.float64)
    down = (v - cy) / fx * math.cos(CAM_PITCH) - math.sin(CAM_PITCH)
    z = np.where(down > 1e-6, CAM_HEIGHT / np.maximum(down, 1e-6), 0.0)
    return np.clip(np.rint(np.minimum(z, 8.0) * 1000), 0, 65535).astype(np.uint16)


def write_image_bag(path: Path, *, seconds: float = 6.0, hz: float = 5.0, width: int = 160,
                    height: int = 120, tf_gap: tuple[float, float] | None = None,
                    odometry: bool = True) -> dict:
    """A robot driving a circle of radius 2 m at 0.5 m/s with a camera; returns ground truth."""
    from mcap_ros2.writer import Writer

    fx = width / 2 / math.tan(math.radians(45))
    depth = floor_depth_mm(width, height, fx)
    v, u = np.mgrid[0:height, 0:width]
    with path.open("wb") as fh:
        w = Writer(fh)
        s_img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        s_info = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO)
        s_odom = w.register_msgdef("nav_msgs/msg/Odometry", ODOMETRY)
        s_tf = w.register_msgdef("tf2_msgs/msg/TFMessage", TF)
        static = {"transforms": [{"header": {"stamp": _stamp(0), "frame_id": "base_link"},
                                  "child_frame_id": "camera_optical",
                                  "transform": {"translation": {"x": 0.1, "y": 0.0,
                                                                "z": CAM_HEIGHT},
                                                "rotation": _optical_quaternion(CAM_PITCH)}}]}
        w.write_message("/tf_static", s_tf, static, log_time=0, publish_time=0)
        rate = 60  # odometry and tf at 60 Hz; images every rate / hz ticks
        every = max(1, round(rate / hz))
        n = int(seconds * rate)
        path_len = 0.0
        prev = None
        images = 0
        for i in range(n + 1):
            t = int(round(i * 1e9 / rate))
            ang = 0.25 * i / rate
            x, y, yaw = 2 * math.sin(ang), 2 - 2 * math.cos(ang), ang
            if prev is not None:
                path_len += math.hypot(x - prev[0], y - prev[1])
            prev = (x, y)
            pose = {"position": {"x": x, "y": y, "z": 0.0}, "orientation": _quat_yaw(yaw)}
            if odometry:
                w.write_message("/odom", s_odom, {
                    "header": {"stamp": _stamp(t), "frame_id": "odom"},
                    "child_frame_id": "base_link",
                    "pose": {"pose": pose, "covariance": [0.0] * 36},
                    "twist": {"twist": {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                                        "angular": {"x": 0.0, "y": 0.0, "z": 0.25}},
                              "covariance": [0.0] * 36}}, log_time=t, publish_time=t)
            in_gap = tf_gap is not None and tf_gap[0] <= t / 1e9 < tf_gap[1]
            if not in_gap:
                w.write_message("/tf", s_tf, {"transforms": [{
                    "header": {"stamp": _stamp(t), "frame_id": "odom"},
                    "child_frame_id": "base_link",
                    "transform": {"translation": {"x": x, "y": y, "z": 0.0},
                                  "rotation": _quat_yaw(yaw)}}]}, log_time=t, publish_time=t)
            if i % every == 0:
                images += 1
                rgb = np.stack([(u * 255 // width), (v * 255 // height),
                                np.full_like(u, (i * 7) % 255)], axis=-1).astype(np.uint8)
                hdr = {"stamp": _stamp(t), "frame_id": "camera_optical"}
                w.write_message("/camera/color/image_raw", s_img, {
                    "header": hdr, "height": height, "width": width, "encoding": "rgb8",
                    "is_bigendian": 0, "step": width * 3, "data": rgb.tobytes()},
                    log_time=t, publish_time=t)
                w.write_message("/camera/depth/image_rect_raw", s_img, {
                    "header": hdr, "height": height, "width": width, "encoding": "16UC1",
                    "is_bigendian": 0, "step": width * 2, "data": depth.tobytes()},
                    log_time=t, publish_time=t)
                w.write_message("/camera/color/camera_info", s_info, {
                    "header": hdr, "height": height, "width": width,
                    "distortion_model": "plumb_bob", "d": [0.0] * 5,
                    "k": [fx, 0.0, (width - 1) / 2, 0.0, fx, (height - 1) / 2, 0.0, 0.0, 1.0],
                    "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                    "p": [fx, 0.0, (width - 1) / 2, 0.0, 0.0, fx, (height - 1) / 2, 0.0, 0.0,
                          0.0, 1.0, 0.0], "binning_x": 0, "binning_y": 0,
                    "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                            "do_rectify": False}}, log_time=t, publish_time=t)
        w.finish()
    return {"path_length": path_len, "images": images}
