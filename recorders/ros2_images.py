"""Stage 4 of the ROS 2 import: images, intrinsics and camera poses, and the pixels' second pass.

The first pass reads only each image's header (:class:`ImageRef`); the
camera pose of each RGB image comes from the TF chain from the world (or
the pose composed with the chain from the base). :class:`Pixels` then reads
the image topics again and decodes only the images the steps use, holding
no more than those read ahead of the steps, so memory does not grow with
the bag.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from doraemon_replay.log.records import MAX_COORD, MAX_NUMBER
from doraemon_replay.numeric import fixedmath
from doraemon_replay.types import CameraIntrinsics, Pose
from recorders.ros2_bag import Bag
from recorders.ros2_poses import (
    MAX_POSE_AGE_NS,
    Track,
    dynamic_events,
    sane_time,
    static_edges,
)
from recorders.ros2_tf import TfBuffer, edges, pose_matrix

if TYPE_CHECKING:
    from recorders.ros2_options import Choice, Stamped

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
MAX_PIXELS = 1 << 15  # a side longer than this is no camera's image
NEAREST_NS = 500_000_000  # an image further than this from a step's time is not the step's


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
    bad_infos: int = 0  # CameraInfo messages left out: not a camera's intrinsics


def images(timed: dict[str, list[Stamped]], choice: Choice, track: Track) -> Camera:
    """The chosen image topics in time order, the camera infos, and each RGB image's camera pose."""

    def typed(topic: str | None) -> list[tuple[int, ImageRef, str]]:
        if not topic:
            return []
        return sorted(((t, m, choice.types[topic]) for t, m in timed[topic] if sane_time(t)),
                      key=lambda i: i[0])

    rgb, depth = typed(choice.rgb), typed(choice.depth)
    timed_infos = [(t, m) for t, m in timed.get(choice.info, []) if sane_time(t)] \
        if choice.info else []
    infos = sorted(((t, m) for t, m in timed_infos if sane_intrinsics(m) is not None),
                   key=lambda i: i[0])
    return Camera(rgb, depth, infos, _camera_poses(rgb, timed, choice, track),
                  len(timed_infos) - len(infos))


def sane_matrix(m: np.ndarray | None) -> np.ndarray | None:
    """A camera pose the log's records accept (finite, within MAX_COORD), else None."""
    if m is None or not np.all(np.isfinite(m)) or np.abs(m).max() > MAX_COORD:
        return None
    return m


def sane_intrinsics(msg: Any) -> CameraIntrinsics | None:
    """The intrinsics of a CameraInfo, or None when they are not a camera's (NaN, 0 or
    negative focal lengths, an image of no pixels)."""
    try:
        cam = intrinsics(msg)
    except (ValueError, IndexError, TypeError, OverflowError):
        return None
    values = (cam.fx, cam.fy, cam.cx, cam.cy)
    if not (0 < cam.width <= MAX_PIXELS and 0 < cam.height <= MAX_PIXELS
            and all(math.isfinite(v) and abs(v) <= MAX_NUMBER for v in values)
            and cam.fx > 0 and cam.fy > 0):
        return None
    return cam


def _camera_poses(rgb: list[tuple[int, ImageRef, str]], timed: dict[str, list[Stamped]],
                  choice: Choice, track: Track) -> list[np.ndarray | None]:
    """world-from-camera at each RGB image: the TF chain from the world, else the pose composed
    with the TF chain from the base (an odometry pose in a world the TF tree lacks)."""
    if not rgb:
        return []
    buf = TfBuffer(static_edges(timed, choice))
    events = dynamic_events(timed, choice)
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
                m = fixedmath.matmul(pose_matrix(track.poses[j][1]), mount)
        out.append(sane_matrix(m))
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
        self.plan = [(nearest(camera.rgb, ts), nearest(camera.depth, ts)) for ts, _ in steps]
        self.wanted = Counter[tuple[str, int]]()
        for j, d in self.plan:
            if j is not None:
                self.wanted[self.rgb, camera.rgb[j][1].index] += 1
            if d is not None:
                self.wanted[self.depth, camera.depth[d][1].index] += 1
        self.held: dict[tuple[str, int], Any] = {}
        self.stream: Iterator[tuple[str, int, Any]] | None = None
        # A bag of compressed RGB frames keeps them as they came (format 1.3): the log's RGB
        # channel is then a foxglove.CompressedImage of the bag's own JPEG or PNG bytes.
        self.compressed_rgb = bool(camera.rgb) and self.kinds.get(self.rgb, ("", ""))[1] == COMPRESSED

    def at(self, k: int) -> tuple[np.ndarray | tuple[str, bytes] | None, np.ndarray | None]:
        """Step k's RGB and depth (uint16 mm) images; None where it has none, or where the
        image does not decode. RGB is uint8 pixels, or with :attr:`compressed_rgb` the bag's
        ``(format, bytes)`` (checked to decode), as :meth:`LogWriter.robot_frame` takes it."""
        j, d = self.plan[k]
        rgb = self._get(self.rgb, self.camera.rgb[j][1].index) if j is not None else None
        depth = self._get(self.depth, self.camera.depth[d][1].index) if d is not None else None
        return rgb, depth

    def _get(self, topic: str, index: int) -> Any:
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
            img: np.ndarray | tuple[str, bytes] | None  # pixels, or an rgb frame's own encoding
            try:
                img = None if msg is None else _rgb(msg, ty) if role == "rgb" else \
                    _depth_mm(msg, ty)
            except (ValueError, TypeError, OverflowError, cv2.error):  # sizes that do not fit
                img = None
            if img is not None and (img.size == 0 or max(img.shape[:2]) > MAX_PIXELS):
                img = None
            if img is not None and msg is not None and role == "rgb" and self.compressed_rgb:
                img = (_format_of(msg), bytes(msg.data))
            yield topic, index, img


def _format_of(msg: Any) -> str:
    """A CompressedImage's format as Foxglove names it (``jpeg``, ``png``): ROS 2 writes
    e.g. ``rgb8; jpeg compressed bgr8``; the bytes' own signature decides where it is unclear."""
    text = str(getattr(msg, "format", "")).lower()
    data = bytes(msg.data[:8])
    if data.startswith(b"\x89PNG") or ("png" in text and "jpeg" not in text):
        return "png"
    return "jpeg"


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


def intrinsics(msg: Any) -> CameraIntrinsics:
    k = [float(v) for v in msg.k]
    return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5])



def nearest(items: list[tuple[int, Any, str]], t: int, tol_ns: int = NEAREST_NS) -> int | None:
    if not items:
        return None
    keys = [i[0] for i in items]
    j = bisect.bisect_left(keys, t)
    best = min((c for c in (j - 1, j) if 0 <= c < len(items)), key=lambda c: abs(keys[c] - t))
    return best if abs(keys[best] - t) <= tol_ns else None


def latest(items: list[Stamped], t: int) -> Any:
    j = bisect.bisect_right([i[0] for i in items], t) - 1
    return items[j][1] if j >= 0 else None

