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
3. **read** the chosen topics once (images: their headers only). Time is the
   header stamp by default (the measurement's own time; a stamp of zero
   falls back to the log time, with a note) or the log time. **poses**
   (:mod:`recorders.ros2_poses`): each candidate's track; the first that
   moves wins (a topic whose positions are all zero does not win over a
   moving one).
4. **images** (:mod:`recorders.ros2_images`): RGB, depth and intrinsics, each
   image's camera pose from TF (static transforms latched for the whole
   bag); their pixels are decoded in a second pass, as the write needs them.
5. **resample** by a policy (every N seconds, every M metres or R radians,
   or on each image); each step's ``moved`` integrates the full-rate pose
   stream up to the next step, so the path length does not depend on it.
6. **write** the log.
"""

from __future__ import annotations

import bisect
import math
import statistics
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from doraemon_replay.config import Config
from doraemon_replay.errors import InputError
from doraemon_replay.log.records import (
    EpisodeRecord,
    Metadata,
    PoseRecord,
    Record,
    TaskSpec,
    step_record,
)
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.numeric.metrics import spl
from doraemon_replay.types import Pose, wrap_angle
from recorders.ros2_bag import Bag, cdr_header, open_bag
from recorders.ros2_images import (
    COMPRESSED,
    IMAGE,
    INFO,
    Camera,
    ImageRef,
    Pixels,
    images,
    intrinsics,
    latest,
)
from recorders.ros2_options import Choice, ImportOptions, Stamped
from recorders.ros2_poses import BASES, MAX_POSE_AGE_NS, WORLDS, Track, poses

ODOM = "nav_msgs/msg/Odometry"
TFM = "tf2_msgs/msg/TFMessage"
POSES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
OTHER_CLOCK_NS = 1_000_000_000  # header stamps this far from the log time are another clock
MAX_STEPS = 1_000_000  # steps of one imported log: 11 days at one a second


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
        if camera.bad_infos:
            skipped["camera_infos_out_of_range"] = camera.bad_infos
            notes.append(f"{camera.bad_infos} CameraInfo messages left out: not a camera's "
                         "intrinsics (non-finite, zero or negative focal lengths, no pixels)")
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



# -- stage 5: resample --------------------------------------------------------------------------

def resample(stream: list[tuple[int, Pose]], rgbs: list[tuple[int, Any, str]],
             opt: ImportOptions, skipped: dict[str, int]) -> list[tuple[int, Pose]]:
    """The steps' (time, pose): every N seconds, every M metres or R radians, or on each image."""
    times = [t for t, _ in stream]

    def pose_at(t: int) -> Pose | None:
        """The latest pose at or before t, unless it is older than MAX_POSE_AGE_NS."""
        j = bisect.bisect_right(times, t) - 1
        if j < 0 or t - times[j] > MAX_POSE_AGE_NS:
            return None
        return stream[j][1]

    out: list[tuple[int, Pose]] = []
    if opt.policy == "image":
        for t, _, _ in rgbs:
            p = pose_at(t)
            if p is None:
                skipped["steps_without_pose"] = skipped.get("steps_without_pose", 0) + 1
            elif not out or t > out[-1][0]:
                out.append((t, p))
    elif opt.policy == "distance":
        for t, p in stream:
            if not out:
                out.append((t, p))
                continue
            last = out[-1][1]
            if (math.hypot(p.x - last.x, p.y - last.y) >= opt.every_m
                    or abs(wrap_angle(p.yaw - last.yaw)) >= opt.every_rad):
                out.append((t, p))
    else:
        step = max(1, int(opt.every_s * 1e9))
        planned = (times[-1] - times[0]) // step + 1
        if planned > MAX_STEPS:
            raise InputError(
                f"the poses span {(times[-1] - times[0]) / 1e9:.6g} s (t={times[0]} to "
                f"{times[-1]} ns): a step every {opt.every_s:g} s would make {planned} steps, "
                f"more than {MAX_STEPS}; pass a larger --every-seconds, or --every-meters")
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
        out.append((times[-1], stream[-1][1]))  # end where the bag ends: nothing of the path is cut
    return out


def _path_between(stream: list[tuple[int, Pose]], times: list[int], t0: int, t1: int) -> float:
    """Length of the full-rate pose stream from t0 to t1 (both ends at the latest pose)."""
    if t1 <= t0:
        return 0.0
    j0 = max(0, bisect.bisect_right(times, t0) - 1)
    j1 = max(0, bisect.bisect_right(times, t1) - 1)
    total = 0.0
    for a, b in zip(stream[j0:j1], stream[j0 + 1:j1 + 1], strict=False):
        total += math.hypot(b[1].x - a[1].x, b[1].y - a[1].y)
    return total



# -- stage 6: write -----------------------------------------------------------------------------

def write(out: Path, steps: list[tuple[int, Pose]], track: Track, camera: Camera,
          opt: ImportOptions, summary: ImportSummary, pixels: Pixels, files: list[Path], *,
          force: bool) -> float:
    """Write the log, every record checked by the log's own rules first; returns its path
    length. A record the rules refuse stops the import (exit 3) and nothing is published."""
    config = Config()
    t0 = track.poses[0][0]
    skipped = summary.skipped
    meta = Metadata.of(
        source="ros2", config=config, task=TaskSpec.of(opt.task),
        robot={"base_frame": track.base, "world_frame": track.world},
        provenance={"bag": [str(f) for f in files], "topics": summary.topics,
                    "frames": {"world": track.world, "base": track.base},
                    "storage": summary.storage, "distro": summary.distro,
                    "time_source": opt.time_source, "policy": opt.policy,
                    "first_stamp_ns": t0, "skipped": skipped, "notes": summary.notes},
        embedder="none")
    problems = Metadata.problems(meta.to_json())
    if problems:  # a note or a frame name the bag gave that no log may hold
        raise InputError(f"{summary.topics['pose']}: the log's {problems[0]}")
    out.parent.mkdir(parents=True, exist_ok=True)
    w = LogWriter(out, meta, overwrite=force, compressed_rgb=pixels.compressed_rgb)
    try:
        total = _write_steps(w, steps, track, camera, opt, summary, pixels)
    except BaseException:
        # Nothing half-written is published: a log the toolkit would refuse is not a log.
        w.abandon()
        w.partial.unlink(missing_ok=True)
        raise
    w.close()
    return total


def _checked(record: Record, where: str) -> Record:
    """``record`` if the log's rules accept it; else the import stops, naming the sample."""
    what = type(record).problem(record.to_json())
    if what is not None:
        raise InputError(f"{where}: {what}; the bag's values are out of the range a log holds "
                         "(the log was not written)")
    return record


def _write_steps(w: LogWriter, steps: list[tuple[int, Pose]], track: Track, camera: Camera,
                 opt: ImportOptions, summary: ImportSummary, pixels: Pixels) -> float:
    from tqdm import tqdm

    poses_, times = track.poses, [t for t, _ in track.poses]
    t0 = poses_[0][0]
    skipped = summary.skipped
    total = 0.0
    with tqdm(total=len(steps), desc="import: write", unit="step", disable=None,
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
            if camera.infos:  # each one a camera's (images() left out the others)
                intr = intrinsics(latest(camera.infos, ts) or camera.infos[0][1])
            rel = ts - t0
            record = _checked(step_record(step=k, t_ns=rel, pose=pose, pose_after=after,
                                          moved=moved, t_world_camera=t_wc, stamp_ns=ts),
                              f"{track.topic} at t={ts} ns (step {k})")
            w.robot_frame(rel, pose, rgb=rgb_img, depth_mm=depth_mm, intrinsics=intr,
                          t_world_camera=t_wc)
            w.record(rel, record)
            w.end_step()
            bar.update()
        final = steps[-1][1]
        success = None
        geo = None
        if opt.goal is not None:
            success = math.hypot(final.x - opt.goal[0], final.y - opt.goal[1]) <= opt.goal_radius
            geo = max(0.0, math.hypot(steps[0][1].x - opt.goal[0], steps[0][1].y - opt.goal[1])
                      - opt.goal_radius)
        w.record(steps[-1][0] - t0, _checked(EpisodeRecord(
            success=success, spl=spl(bool(success), geo, total) if success is not None
            else None, path_length=total, geodesic_distance=geo, steps=len(steps),
            stop_reason="end_of_bag", target=opt.task, final_pose=PoseRecord.of(final),
            found_object=None, interrupted=False), f"{track.topic} over the whole bag"))
    return total
