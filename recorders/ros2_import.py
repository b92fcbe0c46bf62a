"""Importing a ROS 2 bag (sqlite3 ``.db3`` or ``.mcap``) into a log of ours (``source = "ros2"``).

The import runs in named stages, one code path for both storages:

1. **open** (:mod:`recorders.ros2_bag`): a bare file or a bag folder, by its
   first bytes; the type store of the bag's definitions over its
   distribution's standard types.
2. **choose topics** by message type (overridable): pose candidates in order
   (``nav_msgs/msg/Odometry``, the TF chain map or odom -> base_link or
   base_footprint, ``PoseStamped`` / ``PoseWithCovarianceStamped``), RGB and
   depth (``Image`` / ``CompressedImage``: 16UC1 millimetres, 32FC1 metres),
   ``CameraInfo``. Custom types are skipped with a count.
3. **read** the chosen topics once; **poses**: each candidate's track, the
   first that moves wins (a topic whose positions are all zero does not win
   over a moving one). Time is the header stamp by default (the
   measurement's own time; a stamp of zero falls back to the log time, with a
   note) or the log time.
4. **images**: RGB, depth and intrinsics, and each image's camera pose from
   TF (static transforms latched for the whole bag).
5. **resample** by a policy (every N seconds, every M metres or R radians,
   or on each image); each step's ``moved`` integrates the full-rate pose
   stream up to the next step, so the path length does not depend on it.
6. **write** the log.
"""

from __future__ import annotations

import bisect
import json
import math
import statistics
from collections import Counter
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
from recorders.ros2_bag import Bag, cdr_header, open_bag
from recorders.ros2_tf import Edge, TfBuffer, edges, planar, pose_matrix, yaw_of

ODOM = "nav_msgs/msg/Odometry"
TFM = "tf2_msgs/msg/TFMessage"
POSES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
WORLDS = ("map", "odom")  # searched in this order when --world-frame is not given
BASES = ("base_link", "base_footprint")  # searched in this order when --base-frame is not given
MAX_POSE_AGE_NS = 500_000_000  # a step whose latest pose is older than this has no transform
OTHER_CLOCK_NS = 1_000_000_000  # header stamps this far from the log time are another clock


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
class ImportSummary:
    out: Path
    steps: int
    path_length: float
    topics: dict[str, str]
    skipped: dict[str, int] = field(default_factory=dict)
    frames: tuple[str, str | None] = ("odom", None)  # world, base (None: the pose names none)
    storage: str = ""
    distro: str = ""
    notes: list[str] = field(default_factory=list)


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


@dataclass
class Track:
    """Stage 3's result: the chosen pose source, its frames and its full-rate poses."""

    kind: str
    topic: str
    world: str
    base: str | None
    poses: list[tuple[int, Pose]]


@dataclass(frozen=True)
class ImageRef:
    """An image as the first pass saw it: its place in its topic and its frame, no pixels."""

    index: int  # position among its topic's messages, in the bag's order
    frame_id: str


@dataclass
class Camera:
    """Stage 4's result: time-sorted image references, intrinsics, a camera pose per RGB image."""

    rgb: list[tuple[int, ImageRef, str]]
    depth: list[tuple[int, ImageRef, str]]
    infos: list[Stamped]
    poses: list[np.ndarray | None]


def import_bag(bag: str | Path, out: str | Path, options: ImportOptions | None = None, *,
               force: bool = False) -> ImportSummary:
    opt = options or ImportOptions()
    bag, out = Path(bag), Path(out)
    if out.exists() and not force:
        raise InputError(f"{out} exists; pass --force to overwrite it")
    skipped = {"pose_without_transform": 0, "steps_without_pose": 0, "undecodable_images": 0}
    with open_bag(bag, distro=opt.ros_distro) as b:
        notes = list(b.notes)
        choice = choose_topics(b, opt, skipped, notes)
        raw = read(b, choice)
        if b.undecodable:
            skipped["undecodable_messages"] = sum(b.undecodable.values())
            notes.append("messages that do not decode, left out: "
                         + ", ".join(f"{t} x{n}" for t, n in sorted(b.undecodable.items())))
        timed = stamp_times(raw, choice, opt, notes)
        track = poses(timed, choice, opt, skipped, notes, bag)
        camera = images(timed, choice, track)
        steps = resample(track.poses, camera.rgb, opt, skipped)
        used = {"pose": f"{track.topic} ({track.kind})", "rgb": choice.rgb or "-",
                "depth": choice.depth or "-", "camera_info": choice.info or "-"}
        summary = ImportSummary(out, len(steps), 0.0, used, skipped, (track.world, track.base),
                                b.storage, f"{b.distro} ({b.distro_source})", notes)
        summary.path_length = write(out, steps, track, camera, opt, summary,
                                    Pixels(b, choice, camera, steps), b.files, force=force)
    return summary


# -- stage 2: choose topics ---------------------------------------------------------------------

def choose_topics(bag: Bag, opt: ImportOptions, skipped: dict[str, int],
                  notes: list[str]) -> Choice:
    types = {t: topic.msgtype for t, topic in bag.topics.items()}
    bad = {t: topic.encoding for t, topic in bag.topics.items() if topic.encoding != "cdr"}
    if bad and len(bad) == len(types):
        t, enc = sorted(bad.items())[0]
        raise InputError(f"{bag.path}: message encoding {enc!r} (topic {t}) is not cdr; only "
                         "ROS 2 bags in cdr can be read")
    custom = {t: topic for t, topic in bag.topics.items() if not topic.standard}
    if custom:
        skipped["custom_type_messages"] = sum(topic.count for topic in custom.values())
        notes.append("custom types skipped: " + ", ".join(
            f"{t} ({topic.msgtype}) x{topic.count}" for t, topic in custom.items()))
    for flag, name in (("--pose-topic", opt.pose_topic), ("--rgb-topic", opt.rgb_topic),
                       ("--depth-topic", opt.depth_topic),
                       ("--camera-info-topic", opt.info_topic)):
        if name and name not in types:
            raise InputError(f"{flag} {name} is not in the bag (it has: {', '.join(types)})")
    tf_all = [t for t, ty in types.items() if ty == TFM]
    tf_static = [t for t in tf_all if t.endswith("tf_static")]
    tf = [t for t in tf_all if t not in tf_static]
    if opt.pose_topic:
        candidates = [_pose_override(bag, opt.pose_topic)]
        if candidates[0][0] == "tf" and opt.pose_topic not in tf_static:
            tf = [opt.pose_topic]
    else:
        odoms = [t for t, ty in types.items() if ty == ODOM]
        odoms.sort(key=lambda t: "odom" not in t)  # stable: an "odom" name first, then by name
        by_tf = [("tf", ",".join(tf_all))] if tf else []
        by_odom = [("odometry", t) for t in odoms]
        # Naming a frame asks for the TF chain in it, before any Odometry topic.
        first, then = (by_tf, by_odom) if opt.world_frame or opt.base_frame else (by_odom, by_tf)
        candidates = first + then + [("pose", t) for t, ty in types.items() if ty in POSES]
    if not candidates:
        have = ", ".join(f"{t} ({ty})" for t, ty in types.items())
        raise InputError(f"{bag.path}: none of the needed topics: a pose needs {ODOM}, {TFM} "
                         f"({' or '.join(WORLDS)} -> {' or '.join(BASES)}) or "
                         f"{' / '.join(POSES)}; the bag has: {have}")
    rgb = _camera_topic(opt.rgb_topic, "--rgb-topic", types, (IMAGE, COMPRESSED),
                        lambda t: "depth" not in t, ("rgb", "color", "image_raw"))
    depth = _camera_topic(opt.depth_topic, "--depth-topic", types, (IMAGE, COMPRESSED),
                          lambda t: "depth" in t, ())
    info = _camera_topic(opt.info_topic, "--camera-info-topic", types, (INFO,), lambda t: True,
                         ("color", "rgb"))
    choice = Choice(candidates, tf, tf_static, rgb, depth, info, types)
    for t in sorted(choice.topics()):
        topic = bag.topics[t]
        if topic.encoding != "cdr":
            raise InputError(f"{bag.path}: topic {t} uses message encoding {topic.encoding!r}; "
                             "only cdr (ROS 2) messages can be read")
        if not topic.decodable:
            raise InputError(f"{bag.path}: topic {t} ({topic.msgtype}) has no definition in the "
                             f"bag nor in the standard types of {bag.distro}; try --ros-distro")
    return choice


def _pose_override(bag: Bag, name: str) -> tuple[str, str]:
    topic = bag.topics[name]
    if topic.msgtype == ODOM:
        return "odometry", name
    if topic.msgtype in POSES:
        return "pose", name
    if topic.msgtype == TFM:
        return "tf", name
    what = "a custom type" if not topic.standard else "not a pose type"
    raise InputError(f"--pose-topic {name} is {topic.msgtype}, {what}: a pose needs {ODOM}, "
                     f"{TFM} or {' / '.join(POSES)}")


def _camera_topic(override: str | None, flag: str, types: dict[str, str], wanted: tuple[str, ...],
                  fits: Any, prefer: tuple[str, ...]) -> str | None:
    if override:
        if types[override] not in wanted:
            raise InputError(f"{flag} {override} is {types[override]}, not {' / '.join(wanted)}")
        return override
    found = [t for t, ty in types.items() if ty in wanted and fits(t)]
    for word in prefer:
        for t in found:
            if word in t:
                return t
    return found[0] if found else None


# -- stage 3: read once, then poses -------------------------------------------------------------

def read(bag: Bag, choice: Choice) -> dict[str, list[tuple[int, int, Any]]]:
    """(log time, header stamp or 0, message) per chosen topic, in the bag's order.

    Images are not decoded here: only their headers are read (an :class:`ImageRef`
    stands for each), so memory does not grow with the bag; the write stage
    decodes the images its steps use, in a second pass.
    """
    from tqdm import tqdm

    wanted = choice.topics()
    pictures = {t for t in (choice.rgb, choice.depth) if t}
    out: dict[str, list[tuple[int, int, Any]]] = {t: [] for t in sorted(wanted)}
    seen = Counter[str]()
    total = sum(bag.topics[t].count for t in wanted)
    with tqdm(total=total, desc="import: read", unit="msg", disable=None, leave=False) as bar:
        for topic, log_time, msg in bag.messages(wanted, raw=pictures):
            bar.update()
            if topic in pictures:
                index = seen[topic]
                seen[topic] += 1
                header = cdr_header(msg)
                if header is None:
                    bag.undecodable[topic] = bag.undecodable.get(topic, 0) + 1
                    continue
                out[topic].append((log_time, header[0], ImageRef(index, header[1].lstrip("/"))))
            else:
                out[topic].append((log_time, _header_stamp(msg), msg))
    return out


def _header_stamp(msg: Any) -> int:
    h = getattr(msg, "header", None)
    if h is None and getattr(msg, "transforms", None) is not None and len(msg.transforms):
        h = msg.transforms[0].header
    if h is None:
        return 0
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)


def stamp_times(raw: dict[str, list[tuple[int, int, Any]]], choice: Choice, opt: ImportOptions,
                notes: list[str]) -> dict[str, list[Stamped]]:
    """Each message's time: its header stamp, or its log time (by choice, or for a stamp of zero).

    When some topics have no stamps and the others' stamps are another clock
    than the log time (sim time), every topic takes the log time, so that all
    are on one clock.
    """
    timed = [t for t in raw if t not in choice.tf_static]  # a static transform holds at any time
    use_log = opt.time_source == "log"
    if not use_log:
        # A stamp of zero at log time zero may be real; either way the log time is the same.
        zeros = {t: sum(1 for lt, s, _ in raw[t] if s == 0 and lt != 0) for t in timed}
        fallback = [t for t in timed if zeros[t]]
        for t in fallback:
            n = len(raw[t])
            notes.append(f"stamps of zero on {t} ({zeros[t]} of {n}): log time used for "
                         f"{'them' if zeros[t] < n else 'the topic'}")
        offsets = [abs(s - lt) for t in timed for lt, s, _ in raw[t] if s]
        if fallback and offsets and statistics.median(offsets) > OTHER_CLOCK_NS:
            use_log = True
            notes.append("the other topics' header stamps are another clock than the bag's log "
                         "time (sim time?): log time used for every topic")
    return {t: [(lt if use_log or s == 0 else s, msg) for lt, s, msg in items]
            for t, items in raw.items()}


def poses(timed: dict[str, list[Stamped]], choice: Choice, opt: ImportOptions,
          skipped: dict[str, int], notes: list[str], bag: Path) -> Track:
    """The first candidate whose positions are not all zero (else the first with any pose)."""
    tracks: list[Track] = []
    misses: dict[int, int] = {}
    for kind, topic in choice.candidates:
        if kind == "tf":
            found, missed = _tf_tracks(timed, choice, opt, topic)
            for tr, n in zip(found, missed, strict=True):
                misses[id(tr)] = n
            tracks.extend(found)
        else:
            tracks.append(_message_track(kind, topic, timed[topic]))
    with_poses = [t for t in tracks if t.poses]
    if not with_poses:
        tf_frames = sorted(_static(timed, choice).keys() | _dynamic_frames(timed, choice))
        hint = (f"; the TF tree has frames {', '.join(tf_frames)}: name them with --world-frame "
                "/ --base-frame") if tf_frames else ""
        tried = ", ".join(f"{t.topic} ({t.kind}, {t.world} -> {t.base})" if t.kind == "tf"
                          else f"{t.topic} ({t.kind})" for t in tracks)
        raise InputError(f"{bag}: no pose could be resolved from {tried}{hint}")
    moving = [t for t in with_poses if any(p.x or p.y or p.z for _, p in t.poses)]
    track = moving[0] if moving else with_poses[0]
    still = {id(t) for t in with_poses} - {id(t) for t in moving}
    for t in with_poses:
        if t is track:
            break
        if id(t) in still and t.kind != "tf":
            notes.append(f"pose topic {t.topic} has positions all zero; {track.topic} used")
        elif id(t) in still:
            notes.append(f"TF {t.world} -> {t.base} has positions all zero; "
                         f"{track.topic} ({track.world} -> {track.base}) used")
    if not moving:
        notes.append(f"every pose candidate has positions all zero; {track.topic} used")
    skipped["pose_without_transform"] = misses.get(id(track), 0)
    fuller = [t for t in with_poses if t.kind == "tf" and track.kind == "tf"
              and t.base == track.base and len(t.poses) > len(track.poses)]
    if fuller:
        notes.append(f"{track.world} -> {track.base} resolves at {len(track.poses)} TF messages, "
                     f"{fuller[0].world} -> {track.base} at {len(fuller[0].poses)}: "
                     f"--world-frame {fuller[0].world} for more of the path")
    track.poses.sort(key=lambda p: p[0])
    return track


def _message_track(kind: str, topic: str, items: list[Stamped]) -> Track:
    out: list[tuple[int, Pose]] = []
    for t, msg in items:
        p = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
        out.append((t, Pose(float(p.position.x), float(p.position.y), float(p.position.z),
                            yaw_of(p.orientation))))
    world = str(items[0][1].header.frame_id).lstrip("/") if items else "odom"
    base = str(items[0][1].child_frame_id).lstrip("/") if items and kind == "odometry" else None
    return Track(kind, topic, world or "odom", base or None, out)


def _static(timed: dict[str, list[Stamped]], choice: Choice) -> dict[str, Edge]:
    static: dict[str, Edge] = {}
    for topic in choice.tf_static:
        for _, msg in timed.get(topic, []):
            static.update(edges(msg))
    return static


def _dynamic(timed: dict[str, list[Stamped]], choice: Choice) -> list[Stamped]:
    events = [(t, msg) for topic in choice.tf for t, msg in timed.get(topic, [])]
    events.sort(key=lambda e: e[0])
    return events


def _dynamic_frames(timed: dict[str, list[Stamped]], choice: Choice) -> set[str]:
    return {f for _, msg in _dynamic(timed, choice) for c, (p, _) in edges(msg) for f in (c, p)}


def _tf_tracks(timed: dict[str, list[Stamped]], choice: Choice, opt: ImportOptions,
               topic: str) -> tuple[list[Track], list[int]]:
    """A track per (world, base) pair to search, in order; and how often each did not resolve."""
    worlds = [opt.world_frame.lstrip("/")] if opt.world_frame else list(WORLDS)
    bases = [opt.base_frame.lstrip("/")] if opt.base_frame else list(BASES)
    pairs = [(w, b) for w in worlds for b in bases]
    found: list[list[tuple[int, Pose]]] = [[] for _ in pairs]
    missed = [0] * len(pairs)
    buf = TfBuffer(_static(timed, choice))
    for t, msg in _dynamic(timed, choice):
        buf.add(edges(msg))
        for k, (w, b) in enumerate(pairs):
            m = buf.lookup(w, b)
            if m is None:
                missed[k] += 1
            else:
                found[k].append((t, planar(m)))
    return [Track("tf", topic, w, b, p) for (w, b), p in zip(pairs, found, strict=True)], missed


# -- stage 4: images ----------------------------------------------------------------------------

def images(timed: dict[str, list[Stamped]], choice: Choice, track: Track) -> Camera:
    def typed(topic: str | None) -> list[tuple[int, ImageRef, str]]:
        if not topic:
            return []
        return sorted(((t, m, choice.types[topic]) for t, m in timed[topic]), key=lambda i: i[0])

    rgb, depth = typed(choice.rgb), typed(choice.depth)
    infos = sorted(timed.get(choice.info, []) if choice.info else [], key=lambda i: i[0])
    return Camera(rgb, depth, infos, _camera_poses(rgb, timed, choice, track))


def _camera_poses(rgb: list[tuple[int, ImageRef, str]], timed: dict[str, list[Stamped]],
                  choice: Choice, track: Track) -> list[np.ndarray | None]:
    """world-from-camera at each RGB image: the TF chain from the world, else the pose composed
    with the TF chain from the base (an odometry pose in a world the TF tree lacks)."""
    if not rgb:
        return []
    buf = TfBuffer(_static(timed, choice))
    events = _dynamic(timed, choice)
    times = [t for t, _ in track.poses]
    k = 0
    out: list[np.ndarray | None] = []
    for t, ref, _ in rgb:
        while k < len(events) and events[k][0] <= t:
            buf.add(edges(events[k][1]))
            k += 1
        frame = ref.frame_id
        m = buf.lookup(track.world, frame)
        if m is None and track.base:
            j = bisect.bisect_right(times, t) - 1
            mount = buf.lookup(track.base, frame)
            if j >= 0 and mount is not None and t - times[j] <= MAX_POSE_AGE_NS:
                m = pose_matrix(track.poses[j][1]) @ mount
        out.append(m)
    return out


class Pixels:
    """The second pass: decodes the images the steps use, in the bag's order, as they are asked
    for in the steps' order, holding only those read ahead and not yet used."""

    def __init__(self, bag: Bag, choice: Choice, camera: Camera,
                 steps: list[tuple[int, Pose]]) -> None:
        self.bag, self.camera = bag, camera
        self.rgb, self.depth = choice.rgb or "", choice.depth or ""
        self.kinds = {t: (role, ty) for role, t, ty in (
            ("rgb", self.rgb, camera.rgb[0][2] if camera.rgb else ""),
            ("depth", self.depth, camera.depth[0][2] if camera.depth else "")) if t}
        # per step: the nearest RGB and depth image (positions in the camera's time-sorted lists)
        self.plan = [(_nearest(camera.rgb, ts), _nearest(camera.depth, ts)) for ts, _ in steps]
        self.wanted = Counter[tuple[str, int]]()
        for j, d in self.plan:
            if j is not None:
                self.wanted[self.rgb, camera.rgb[j][1].index] += 1
            if d is not None:
                self.wanted[self.depth, camera.depth[d][1].index] += 1
        self.held: dict[tuple[str, int], np.ndarray | None] = {}
        self.stream: Iterator[tuple[str, int, Any]] | None = None

    def at(self, k: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Step k's RGB (uint8) and depth (uint16 mm) images; None where it has none, or where
        the image does not decode."""
        j, d = self.plan[k]
        rgb = self._get(self.rgb, self.camera.rgb[j][1].index) if j is not None else None
        depth = self._get(self.depth, self.camera.depth[d][1].index) if d is not None else None
        return rgb, depth

    def _get(self, topic: str, index: int) -> np.ndarray | None:
        key = (topic, index)
        if self.stream is None:
            self.stream = self._read()
        while key not in self.held:
            item = next(self.stream, None)
            if item is None:
                return None
            t, k, img = item
            self.held[t, k] = img
        img = self.held[key]
        self.wanted[key] -= 1
        if self.wanted[key] <= 0:
            del self.held[key]
        return img

    def _read(self) -> Iterator[tuple[str, int, Any]]:
        seen = Counter[str]()
        for topic, _, data in self.bag.messages(set(self.kinds), raw=set(self.kinds)):
            index = seen[topic]
            seen[topic] += 1
            if self.wanted[topic, index] <= 0:
                continue
            msg = self.bag.decode(topic, data)
            role, ty = self.kinds[topic]
            img = None if msg is None else _rgb(msg, ty) if role == "rgb" else _depth_mm(msg, ty)
            yield topic, index, img


def _rgb(msg: Any, ty: str) -> np.ndarray | None:
    if ty == COMPRESSED:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        return None if img is None else np.ascontiguousarray(img[..., ::-1])
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding).lower()
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    chans = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if chans is None or buf.size < h * int(msg.step):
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
    if enc in ("16UC1", "MONO16") and len(raw) >= 2 * h * w:
        return np.frombuffer(raw, "<u2")[: h * w].reshape(h, w).copy()
    if enc == "32FC1" and len(raw) >= 4 * h * w:
        m = np.frombuffer(raw, "<f4")[: h * w].reshape(h, w).astype(np.float64)
        return np.clip(np.where(np.isfinite(m) & (m > 0), np.rint(m * 1000), 0), 0,
                       65535).astype(np.uint16)
    return None


def _intrinsics(msg: Any) -> CameraIntrinsics:
    k = [float(v) for v in msg.k]
    return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5])


# -- stage 5: resample --------------------------------------------------------------------------

def resample(poses: list[tuple[int, Pose]], rgbs: list[tuple[int, Any, str]],
             opt: ImportOptions, skipped: dict[str, int]) -> list[tuple[int, Pose]]:
    """The steps' (time, pose): every N seconds, every M metres or R radians, or on each image."""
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
        what = "the bag has no RGB images" if opt.policy == "image" and not rgbs else \
            "the images come before any pose"
        raise InputError(f"no step could be placed: {what}")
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


def _nearest(items: list[tuple[int, Any, str]], t: int, tol_ns: int = 500_000_000) -> int | None:
    if not items:
        return None
    keys = [i[0] for i in items]
    j = bisect.bisect_left(keys, t)
    best = min((c for c in (j - 1, j) if 0 <= c < len(items)), key=lambda c: abs(keys[c] - t))
    return best if abs(keys[best] - t) <= tol_ns else None


def _latest(items: list[Stamped], t: int) -> Any:
    j = bisect.bisect_right([i[0] for i in items], t) - 1
    return items[j][1] if j >= 0 else None


# -- stage 6: write -----------------------------------------------------------------------------

def write(out: Path, steps: list[tuple[int, Pose]], track: Track, camera: Camera,
          opt: ImportOptions, summary: ImportSummary, pixels: Pixels, files: list[Path], *,
          force: bool) -> float:
    """Write the log; returns its path length."""
    from tqdm import tqdm

    poses_, times = track.poses, [t for t, _ in track.poses]
    config = Config()
    t0 = poses_[0][0]
    skipped = summary.skipped
    meta = {"schema_version": SCHEMA_VERSION, "toolkit_version": __version__, "source": "ros2",
            "config": config.to_json(), "config_hash": config.hash(), "preset": config.preset,
            "task": json.dumps({"category": opt.task, "instruction": None}),
            "robot": json.dumps({"base_frame": track.base, "world_frame": track.world}),
            "provenance": json.dumps({"bag": [str(f) for f in files], "topics": summary.topics,
                                      "frames": {"world": track.world, "base": track.base},
                                      "storage": summary.storage, "distro": summary.distro,
                                      "time_source": opt.time_source, "policy": opt.policy,
                                      "first_stamp_ns": t0, "skipped": skipped,
                                      "notes": summary.notes}, sort_keys=True),
            "vlm": json.dumps(None), "embedder": "none"}
    out.parent.mkdir(parents=True, exist_ok=True)
    total = 0.0
    with LogWriter(out, meta, overwrite=force) as w, \
            tqdm(total=len(steps), desc="import: write", unit="step", disable=None,
                 leave=False) as bar:
        for k, (ts, pose) in enumerate(steps):
            t_next = steps[k + 1][0] if k + 1 < len(steps) else ts
            moved = _path_between(poses_, times, ts, t_next)
            total += moved
            after = steps[k + 1][1] if k + 1 < len(steps) else pose
            rgb_img = depth_mm = intr = t_wc = None
            j = pixels.plan[k][0]
            rgb_img, depth_mm = pixels.at(k)
            if j is not None:
                if rgb_img is None:
                    skipped["undecodable_images"] += 1
                t_wc = camera.poses[j]
            if camera.infos:
                intr = _intrinsics(_latest(camera.infos, ts) or camera.infos[0][1])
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
            bar.update()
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
    return total
