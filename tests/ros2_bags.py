"""ROS 2 bag scenes the tests write themselves (RGB, 16UC1 depth, CameraInfo, Odometry, TF): no
public image bag is small enough to keep. A scene is a list of events (topic, type, time, message
as a dict); :func:`write_mcap` writes it with mcap_ros2.writer, ``tests.ros2_db3`` as a .db3 with
rosbags' writer, so both storages carry the same messages."""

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


Event = tuple[str, str, int, dict]  # topic, message type, log time (ns), message as a dict

ODOM_T = "nav_msgs/msg/Odometry"
TF_T = "tf2_msgs/msg/TFMessage"
IMAGE_T = "sensor_msgs/msg/Image"
INFO_T = "sensor_msgs/msg/CameraInfo"
DEFINITIONS = {IMAGE_T: IMAGE, INFO_T: CAMERA_INFO, ODOM_T: ODOMETRY, TF_T: TF}


def circle(t_s: float) -> tuple[float, float, float]:
    """The robot of every scene: a circle of radius 2 m at 0.5 m/s, (x, y, yaw) at t_s."""
    ang = 0.25 * t_s
    return 2 * math.sin(ang), 2 - 2 * math.cos(ang), ang


def odometry(t: int, x: float, y: float, yaw: float, *, frame: str = "odom",
             child: str = "base_link", stamp: int | None = None) -> dict:
    pose = {"position": {"x": x, "y": y, "z": 0.0}, "orientation": _quat_yaw(yaw)}
    return {"header": {"stamp": _stamp(t if stamp is None else stamp), "frame_id": frame},
            "child_frame_id": child, "pose": {"pose": pose, "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                                "angular": {"x": 0.0, "y": 0.0, "z": 0.25}},
                      "covariance": [0.0] * 36}}


def transform(t: int, parent: str, child: str, x: float, y: float, z: float,
              rotation: dict) -> dict:
    return {"header": {"stamp": _stamp(t), "frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": {"x": x, "y": y, "z": z}, "rotation": rotation}}


def image_scene(*, seconds: float = 6.0, hz: float = 5.0, width: int = 160, height: int = 120,
                tf_gap: tuple[float, float] | None = None,
                odometry_topic: bool = True) -> tuple[list[Event], dict]:
    """A robot driving the circle with a camera: odometry and TF at 60 Hz, RGB, 16UC1 depth and
    CameraInfo at ``hz``, a static base_link -> camera_optical; returns events and ground truth."""
    fx = width / 2 / math.tan(math.radians(45))
    depth = floor_depth_mm(width, height, fx)
    v, u = np.mgrid[0:height, 0:width]
    events: list[Event] = [("/tf_static", TF_T, 0, {"transforms": [transform(
        0, "base_link", "camera_optical", 0.1, 0.0, CAM_HEIGHT, _optical_quaternion(CAM_PITCH))]})]
    rate = 60  # odometry and tf at 60 Hz; images every rate / hz ticks
    every = max(1, round(rate / hz))
    n = int(seconds * rate)
    path_len = 0.0
    prev = None
    images = 0
    for i in range(n + 1):
        t = int(round(i * 1e9 / rate))
        x, y, yaw = circle(i / rate)
        if prev is not None:
            path_len += math.hypot(x - prev[0], y - prev[1])
        prev = (x, y)
        if odometry_topic:
            events.append(("/odom", ODOM_T, t, odometry(t, x, y, yaw)))
        in_gap = tf_gap is not None and tf_gap[0] <= t / 1e9 < tf_gap[1]
        if not in_gap:
            events.append(("/tf", TF_T, t, {"transforms": [
                transform(t, "odom", "base_link", x, y, 0.0, _quat_yaw(yaw))]}))
        if i % every == 0:
            images += 1
            rgb = np.stack([(u * 255 // width), (v * 255 // height),
                            np.full_like(u, (i * 7) % 255)], axis=-1).astype(np.uint8)
            hdr = {"stamp": _stamp(t), "frame_id": "camera_optical"}
            events.append(("/camera/color/image_raw", IMAGE_T, t, {
                "header": hdr, "height": height, "width": width, "encoding": "rgb8",
                "is_bigendian": 0, "step": width * 3, "data": rgb.tobytes()}))
            events.append(("/camera/depth/image_rect_raw", IMAGE_T, t, {
                "header": hdr, "height": height, "width": width, "encoding": "16UC1",
                "is_bigendian": 0, "step": width * 2, "data": depth.tobytes()}))
            events.append(("/camera/color/camera_info", INFO_T, t, {
                "header": hdr, "height": height, "width": width,
                "distortion_model": "plumb_bob", "d": [0.0] * 5,
                "k": [fx, 0.0, (width - 1) / 2, 0.0, fx, (height - 1) / 2, 0.0, 0.0, 1.0],
                "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                "p": [fx, 0.0, (width - 1) / 2, 0.0, 0.0, fx, (height - 1) / 2, 0.0, 0.0,
                      0.0, 1.0, 0.0], "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                        "do_rectify": False}}))
    return events, {"path_length": path_len, "images": images}


def write_mcap(path: Path, events: list[Event]) -> None:
    """Write events as a ROS 2 MCAP bag with mcap_ros2.writer."""
    from mcap_ros2.writer import Writer

    with path.open("wb") as fh:
        w = Writer(fh)
        schemas = {ty: w.register_msgdef(ty, DEFINITIONS[ty]) for ty in sorted({e[1] for e in events})}
        for topic, ty, t, msg in events:
            w.write_message(topic, schemas[ty], msg, log_time=t, publish_time=t)
        w.finish()


def write_image_bag(path: Path, *, seconds: float = 6.0, hz: float = 5.0, width: int = 160,
                    height: int = 120, tf_gap: tuple[float, float] | None = None,
                    odometry: bool = True) -> dict:
    """The image scene as an MCAP bag; returns ground truth."""
    events, truth = image_scene(seconds=seconds, hz=hz, width=width, height=height, tf_gap=tf_gap,
                                odometry_topic=odometry)
    write_mcap(path, events)
    return truth
