"""Importing a ROS 2 bag (MCAP, profile ros2, cdr) into a log of ours (``source = "ros2"``).

Topics are picked by message type (overridable): the pose from
``nav_msgs/msg/Odometry`` when present, else the TF chain (map or odom ->
base_link, resolved at each time), else ``PoseStamped`` /
``PoseWithCovarianceStamped``; RGB and depth from ``sensor_msgs/msg/Image``
or ``CompressedImage`` (16UC1 millimetres, 32FC1 metres); intrinsics from
``CameraInfo``. Time is the header stamp by default (the measurement's own
time; the log time of a bag is when it was written) or the log time. Steps
are resampled by a policy (every N seconds, every M metres or R radians, or
on each image); each step's ``moved`` integrates the full-rate pose stream
up to the next step, so the path length does not depend on the policy.
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from doraemon_replay import __version__
from doraemon_replay.config import Config
from doraemon_replay.errors import InputError
from doraemon_replay.log.schema import EPISODE, SCHEMA_VERSION, STEP
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.metrics import spl
from doraemon_replay.types import CameraIntrinsics, Pose, wrap_angle

ODOM = "nav_msgs/msg/Odometry"
TFM = "tf2_msgs/msg/TFMessage"
POSES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
MAGIC = b"\x89MCAP0\r\n"
MAX_POSE_AGE_NS = 500_000_000  # a step whose latest pose is older than this has no transform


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
    base_frame: str = "base_link"
    task: str | None = None
    goal: tuple[float, float] | None = None
    goal_radius: float = 0.5


@dataclass
class ImportSummary:
    out: Path
    steps: int
    path_length: float
    topics: dict[str, str]
    skipped: dict[str, int] = field(default_factory=dict)


def bag_files(path: Path) -> list[Path]:
    """A bag file, or the .mcap files of a split bag folder (in metadata.yaml's order)."""
    if path.is_dir():
        meta = path / "metadata.yaml"
        files: list[Path] = []
        if meta.exists():
            import yaml

            try:
                info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
                files = [path / f for f in info.get("relative_file_paths", [])]
            except (yaml.YAMLError, KeyError, TypeError) as exc:
                raise InputError(f"{meta}: not a rosbag2 metadata.yaml ({exc})") from None
        files = files or sorted(path.glob("*.mcap"))
        if not files:
            raise InputError(f"{path}: a folder with no .mcap files, not a ROS 2 bag")
        return files
    if not path.exists():
        raise InputError(f"{path}: no such bag")
    return [path]


def _open(path: Path) -> tuple[Any, Any, Any]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with path.open("rb") as fh:
        if fh.read(8) != MAGIC:
            raise InputError(f"{path}: not an MCAP file, so not a ROS 2 bag")
    fh = path.open("rb")
    try:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
    except Exception as exc:  # the mcap reader's damage errors are of several types
        fh.close()
        raise InputError(f"{path}: a damaged or truncated bag ({type(exc).__name__}); "
                         "try 'mcap recover' from the mcap CLI") from None
    if summary is None:
        fh.close()
        raise InputError(f"{path}: the bag has no summary (truncated); try 'mcap recover'")
    if header.profile != "ros2":
        fh.close()
        hint = " (it is one of our own logs already)" if any(
            m.name == "doraemon.episode" for m in reader.iter_metadata()) else ""
        raise InputError(f"{path}: MCAP profile {header.profile!r}, not a ROS 2 bag{hint}")
    return fh, reader, summary


def _channels(summary: Any) -> dict[str, tuple[str, str]]:
    return {c.topic: (summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
                      c.message_encoding) for c in summary.channels.values()}


def _pick(channels: dict[str, tuple[str, str]], types: tuple[str, ...], *,
          prefer: tuple[str, ...] = (), override: str | None = None) -> str | None:
    if override:
        if override not in channels:
            raise InputError(f"topic {override} is not in the bag (it has: "
                             f"{', '.join(sorted(channels))})")
        return override
    found = sorted(t for t, (ty, _) in channels.items() if ty in types)
    for word in prefer:
        for t in found:
            if word in t:
                return t
    return found[0] if found else None


def _stamp(msg: Any, log_time: int, source: str) -> int:
    h = getattr(msg, "header", None)
    if source == "header" and h is not None:
        return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)
    return int(log_time)


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _matrix(t: Any, q: Any) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = [t.x, t.y, t.z]
    return m


class TfBuffer:
    """Latest transform per child frame (dynamic and static), and chain lookups."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, msg: Any) -> None:
        for tr in msg.transforms:
            self.parent[tr.child_frame_id] = (tr.header.frame_id,
                                              _matrix(tr.transform.translation,
                                                      tr.transform.rotation))

    def lookup(self, world: str, frame: str) -> np.ndarray | None:
        """world-from-frame, or None if the chain is broken."""
        m = np.eye(4)
        seen = 0
        while frame != world:
            if frame not in self.parent or seen > 64:
                return None
            parent, tf = self.parent[frame]
            m = tf @ m
            frame = parent
            seen += 1
        return m


def _rgb(msg: Any, ty: str) -> np.ndarray | None:
    if ty == COMPRESSED:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        return None if img is None else np.ascontiguousarray(img[..., ::-1])
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding).lower()
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    chans = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if chans is None:
        return None
    img = buf[: h * int(msg.step)].reshape(h, int(msg.step))[:, : w * chans].reshape(h, w, chans)
    if enc == "mono8":
        return np.repeat(img, 3, axis=2)
    img = img[..., :3]
    return np.ascontiguousarray(img[..., ::-1] if enc.startswith("bgr") else img)


def _depth_mm(msg: Any, ty: str) -> np.ndarray | None:
    if ty == COMPRESSED:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        return None if img is None or img.dtype != np.uint16 else img
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding).upper()
    raw = bytes(msg.data)
    if enc in ("16UC1", "MONO16"):
        return np.frombuffer(raw, "<u2")[: h * w].reshape(h, w).copy()
    if enc == "32FC1":
        m = np.frombuffer(raw, "<f4")[: h * w].reshape(h, w).astype(np.float64)
        return np.clip(np.where(np.isfinite(m) & (m > 0), np.rint(m * 1000), 0), 0,
                       65535).astype(np.uint16)
    return None


def _intrinsics(msg: Any) -> CameraIntrinsics:
    k = list(msg.k)
    return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5])


def _messages(files: list[Path], topics: list[str]) -> Iterator[tuple[str, Any, int]]:
    for f in files:
        fh, reader, summary = _open(f)
        chans = _channels(summary)
        for t in topics:
            if t in chans and chans[t][1] != "cdr":
                fh.close()
                raise InputError(f"{f}: topic {t} uses message encoding {chans[t][1]!r}; only "
                                 "cdr (ROS 2) messages can be read")
        try:
            for _, channel, msg, decoded in reader.iter_decoded_messages(
                    topics=[t for t in topics if t in chans], log_time_order=True):
                yield channel.topic, decoded, int(msg.log_time)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{f}: cannot decode the bag ({type(exc).__name__}: "
                             f"{str(exc)[:120]})") from None
        finally:
            fh.close()


def import_bag(bag: str | Path, out: str | Path, options: ImportOptions | None = None, *,
               force: bool = False) -> ImportSummary:
    opt = options or ImportOptions()
    bag, out = Path(bag), Path(out)
    if out.exists() and not force:
        raise InputError(f"{out} exists; pass --force to overwrite it")
    files = bag_files(bag)
    channels: dict[str, tuple[str, str]] = {}
    for f in files:
        fh, _, summary = _open(f)
        fh.close()
        channels.update(_channels(summary))
    bad = {t: enc for t, (_, enc) in channels.items() if enc != "cdr"}
    if bad and len(bad) == len(channels):
        t, enc = sorted(bad.items())[0]
        raise InputError(f"{bag}: message encoding {enc!r} (topic {t}) is not cdr; only ROS 2 "
                         "bags in cdr can be read")
    odom = _pick(channels, (ODOM,), prefer=("odom",), override=opt.pose_topic
                 if opt.pose_topic and channels.get(opt.pose_topic, ("",))[0] == ODOM else None)
    tf_topics = sorted(t for t, (ty, _) in channels.items() if ty == TFM)
    pose_topic = _pick(channels, POSES, override=opt.pose_topic
                       if opt.pose_topic and channels.get(opt.pose_topic, ("",))[0] in POSES
                       else None)
    rgb = _pick(channels, (IMAGE, COMPRESSED), prefer=("rgb", "color", "image_raw"),
                override=opt.rgb_topic)
    if rgb and "depth" in rgb and not opt.rgb_topic:
        rgb = next((t for t, (ty, _) in sorted(channels.items()) if ty in (IMAGE, COMPRESSED)
                    and "depth" not in t), None)
    depth = opt.depth_topic or next((t for t, (ty, _) in sorted(channels.items())
                                     if ty in (IMAGE, COMPRESSED) and "depth" in t), None)
    info = _pick(channels, (INFO,), prefer=("color", "rgb"), override=opt.info_topic)
    if odom:
        source = ("odometry", odom)
    elif tf_topics:
        source = ("tf", ",".join(tf_topics))
    elif pose_topic:
        source = ("pose", pose_topic)
    else:
        have = ", ".join(f"{t} ({ty})" for t, (ty, _) in sorted(channels.items()))
        raise InputError(f"{bag}: none of the needed topics: a pose needs {ODOM}, {TFM} (map or "
                         f"odom -> {opt.base_frame}) or {' / '.join(POSES)}; the bag has: {have}")
    wanted = sorted({*([odom] if odom else []), *tf_topics, *([pose_topic] if pose_topic else []),
                     *([rgb] if rgb else []), *([depth] if depth else []),
                     *([info] if info else [])})
    poses: list[tuple[int, Pose]] = []
    rgbs: list[tuple[int, Any, str]] = []
    depths: list[tuple[int, Any, str]] = []
    infos: list[tuple[int, Any]] = []
    tf = TfBuffer()
    world = opt.world_frame
    skipped = {"pose_without_transform": 0, "steps_without_pose": 0, "undecodable_images": 0}
    cam_frames: list[tuple[int, str]] = []
    tf_snapshots: list[tuple[int, dict[str, tuple[str, np.ndarray]]]] = []
    for topic, msg, log_time in _messages(files, wanted):
        t = _stamp(msg, log_time, opt.time_source)
        ty = channels[topic][0]
        if ty == TFM:
            if opt.time_source == "header" and msg.transforms:
                t = _stamp(msg.transforms[0], log_time, "header")
            tf.add(msg)
            if world is None and any(p == "map" for p, _ in tf.parent.values()):
                world = "map"
            if source[0] == "tf":
                w = world or "odom"
                m = tf.lookup(w, opt.base_frame)
                if m is None:
                    skipped["pose_without_transform"] += 1
                else:
                    poses.append((t, Pose(float(m[0, 3]), float(m[1, 3]), float(m[2, 3]),
                                          math.atan2(m[1, 0], m[0, 0]))))
            if rgb:
                tf_snapshots.append((t, dict(tf.parent)))
        elif ty == ODOM and source[0] == "odometry":
            p = msg.pose.pose
            poses.append((t, Pose(float(p.position.x), float(p.position.y), float(p.position.z),
                                  _yaw(p.orientation))))
        elif ty in POSES and source[0] == "pose":
            p = msg.pose.pose if ty.endswith("WithCovarianceStamped") else msg.pose
            poses.append((t, Pose(float(p.position.x), float(p.position.y), float(p.position.z),
                                  _yaw(p.orientation))))
        elif topic == rgb:
            rgbs.append((t, msg, ty))
            cam_frames.append((t, msg.header.frame_id))
        elif topic == depth:
            depths.append((t, msg, ty))
        elif topic == info:
            infos.append((t, msg))
    if not poses:
        raise InputError(f"{bag}: no pose could be resolved ({source[0]} from {source[1]}; "
                         f"{skipped['pose_without_transform']} transforms missing)")
    poses.sort(key=lambda p: p[0])
    times = [t for t, _ in poses]
    steps = _resample(poses, rgbs, opt, skipped)
    used = {"pose": f"{source[1]} ({source[0]})", "rgb": rgb or "-", "depth": depth or "-",
            "camera_info": info or "-"}
    config = Config()
    t0 = poses[0][0]
    meta = {"schema_version": SCHEMA_VERSION, "toolkit_version": __version__, "source": "ros2",
            "config": config.to_json(), "config_hash": config.hash(), "preset": config.preset,
            "task": json.dumps({"category": opt.task, "instruction": None}),
            "robot": json.dumps({"base_frame": opt.base_frame, "world_frame": world or "odom"}),
            "provenance": json.dumps({"bag": [str(f) for f in files], "topics": used,
                                      "time_source": opt.time_source, "policy": opt.policy,
                                      "first_stamp_ns": t0, "skipped": skipped}, sort_keys=True),
            "vlm": json.dumps(None), "embedder": "none"}
    out.parent.mkdir(parents=True, exist_ok=True)
    total = 0.0
    with LogWriter(out, meta, overwrite=force) as w:
        for k, (ts, pose) in enumerate(steps):
            t_next = steps[k + 1][0] if k + 1 < len(steps) else ts
            moved = _path_between(poses, times, ts, t_next)
            total += moved
            after = steps[k + 1][1] if k + 1 < len(steps) else pose
            rgb_img = depth_mm = None
            intr = None
            t_wc = None
            if rgb:
                m = _nearest(rgbs, ts)
                if m is not None:
                    rgb_img = _rgb(m[1], m[2])
                    if rgb_img is None:
                        skipped["undecodable_images"] += 1
                    t_wc = _camera_pose(tf_snapshots, m[0], m[1].header.frame_id,
                                        world or "odom")
            if depth:
                d = _nearest(depths, ts)
                if d is not None:
                    depth_mm = _depth_mm(d[1], d[2])
            if infos:
                intr = _intrinsics(_latest(infos, ts) or infos[0][1])
            rel = ts - t0
            w.robot_frame(rel, pose, rgb=rgb_img, depth_mm=depth_mm, intrinsics=intr,
                          t_world_camera=t_wc)
            w.json(STEP, rel, {
                "step": k, "t_ns": rel, "pose": pose.to_dict(), "pose_after": after.to_dict(),
                "moved": moved, "collided": None, "action": None, "candidates": None,
                "chosen": None, "stop_votes": None, "precision_mode": None, "stuck": None,
                "retrieval": None, "camera_pose": [float(v) for v in t_wc.reshape(-1)]
                if t_wc is not None else None, "visible_objects": None, "decision": None,
                "stamp_ns": ts})
            w.end_step()
        final = steps[-1][1]
        success = None
        geo = None
        if opt.goal is not None:
            success = math.hypot(final.x - opt.goal[0], final.y - opt.goal[1]) <= opt.goal_radius
            geo = max(0.0, math.hypot(steps[0][1].x - opt.goal[0], steps[0][1].y - opt.goal[1])
                      - opt.goal_radius)
        w.json(EPISODE, steps[-1][0] - t0, {
            "success": success, "spl": spl(bool(success), geo, total) if success is not None
            else None, "path_length": total, "geodesic_distance": geo, "steps": len(steps),
            "stop_reason": "end_of_bag", "target": opt.task, "final_pose": final.to_dict(),
            "found_object": None, "interrupted": False})
    return ImportSummary(out, len(steps), total, used, skipped)


def _latest(items: list[tuple[int, Any]], t: int) -> Any:
    best = None
    for ts, msg in items:
        if ts <= t:
            best = msg
        else:
            break
    return best


def _nearest(items: list[tuple[int, Any, str]], t: int, tol_ns: int = 500_000_000
             ) -> tuple[int, Any, str] | None:
    if not items:
        return None
    keys = [i[0] for i in items]
    j = bisect.bisect_left(keys, t)
    best = min((c for c in (j - 1, j) if 0 <= c < len(items)), key=lambda c: abs(keys[c] - t))
    return items[best] if abs(keys[best] - t) <= tol_ns else None


def _camera_pose(snapshots: list[tuple[int, dict[str, Any]]], t: int, frame: str,
                 world: str) -> np.ndarray | None:
    keys = [s[0] for s in snapshots]
    j = bisect.bisect_right(keys, t) - 1
    if j < 0:
        return None
    buf = TfBuffer()
    buf.parent = snapshots[j][1]
    return buf.lookup(world, frame)


def _resample(poses: list[tuple[int, Pose]], rgbs: list[tuple[int, Any, str]],
              opt: ImportOptions, skipped: dict[str, int]) -> list[tuple[int, Pose]]:
    times = [t for t, _ in poses]

    def pose_at(t: int) -> Pose | None:
        """The latest pose at or before t, unless it is older than MAX_POSE_AGE_NS."""
        j = bisect.bisect_right(times, t) - 1
        if j < 0 or t - times[j] > MAX_POSE_AGE_NS:
            return None
        return poses[j][1]

    out: list[tuple[int, Pose]] = []
    if opt.policy == "image":
        for t, _, _ in rgbs:
            p = pose_at(t)
            if p is None:
                skipped["steps_without_pose"] = skipped.get("steps_without_pose", 0) + 1
            elif not out or t > out[-1][0]:
                out.append((t, p))
    elif opt.policy == "distance":
        for t, p in poses:
            if not out:
                out.append((t, p))
                continue
            last = out[-1][1]
            if (math.hypot(p.x - last.x, p.y - last.y) >= opt.every_m
                    or abs(wrap_angle(p.yaw - last.yaw)) >= opt.every_rad):
                out.append((t, p))
    else:
        step = int(opt.every_s * 1e9)
        t = times[0]
        while t <= times[-1]:
            p = pose_at(t)
            if p is None:
                skipped["steps_without_pose"] = skipped.get("steps_without_pose", 0) + 1
            else:
                out.append((t, p))
            t += step
    if not out:
        raise InputError("no step could be placed: the images come before any pose")
    if out[-1][0] != times[-1] and opt.policy != "image":
        out.append((times[-1], poses[-1][1]))  # end where the bag ends: nothing of the path is cut
    return out


def _path_between(poses: list[tuple[int, Pose]], times: list[int], t0: int, t1: int) -> float:
    """Length of the full-rate pose stream from t0 to t1 (both ends at the latest pose)."""
    if t1 <= t0:
        return 0.0
    j0 = max(0, bisect.bisect_right(times, t0) - 1)
    j1 = max(0, bisect.bisect_right(times, t1) - 1)
    total = 0.0
    for a, b in zip(poses[j0:j1], poses[j0 + 1:j1 + 1], strict=False):
        total += math.hypot(b[1].x - a[1].x, b[1].y - a[1].y)
    return total
