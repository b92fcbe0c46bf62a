"""Stage 3 of the ROS 2 import: the pose track, from Odometry, the TF chain or pose messages.

Each candidate the choose stage names becomes a track (the TF chain one per
world and base frame searched: map or odom, base_link or base_footprint);
the first whose positions are not all zero wins, so a topic that never
moves does not win over one that does. Static transforms hold for the
whole bag (:mod:`recorders.ros2_tf`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from doraemon_replay.errors import InputError
from doraemon_replay.log.records import MAX_COORD, MAX_INT
from doraemon_replay.types import Pose
from recorders.ros2_tf import Edge, TfBuffer, edges, planar, yaw_of

if TYPE_CHECKING:
    from recorders.ros2_options import Choice, ImportOptions, Stamped

WORLDS = ("map", "odom")  # searched in this order when --world-frame is not given
BASES = ("base_link", "base_footprint")  # searched in this order when --base-frame is not given
MAX_POSE_AGE_NS = 500_000_000  # a step whose latest pose is older than this has no transform


@dataclass
class Track:
    """Stage 3's result: the chosen pose source, its frames and its full-rate poses."""

    kind: str
    topic: str
    world: str
    base: str | None
    poses: list[tuple[int, Pose]]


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
    bad = {id(t): in_range(t) for t in tracks}
    with_poses = [t for t in tracks if t.poses]
    if not with_poses and any(n for n, _ in bad.values()):
        n, first = next(v for v in bad.values() if v[0])
        raise InputError(f"{bag}: every pose is out of range ({n} skipped; the first: {first}): "
                         f"coordinates must be finite and within {MAX_COORD:g} m, times "
                         f"within [0, {MAX_INT}] ns")
    if not with_poses:
        tf_frames = sorted(static_edges(timed, choice).keys() | _dynamic_frames(timed, choice))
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
    n, first = bad[id(track)]
    if n:
        skipped["poses_out_of_range"] = n
        notes.append(f"{n} poses out of range left out (non-finite, beyond {MAX_COORD:g} m, or "
                     f"a time outside [0, {MAX_INT}] ns); the first: {first}")
    fuller = [t for t in with_poses if t.kind == "tf" and track.kind == "tf"
              and t.base == track.base and len(t.poses) > len(track.poses)]
    if fuller:
        notes.append(f"{track.world} -> {track.base} resolves at {len(track.poses)} TF messages, "
                     f"{fuller[0].world} -> {track.base} at {len(fuller[0].poses)}: "
                     f"--world-frame {fuller[0].world} for more of the path")
    track.poses.sort(key=lambda p: p[0])
    return track


def sane_time(t: int) -> bool:
    """A time a log can hold (MCAP times and our records are non-negative int64)."""
    return 0 <= t <= MAX_INT


def sane_pose(p: Pose) -> bool:
    """A pose the log's records accept: finite, within MAX_COORD metres."""
    return all(math.isfinite(v) and abs(v) <= MAX_COORD for v in (p.x, p.y, p.z)) and \
        math.isfinite(p.yaw)


def in_range(track: Track) -> tuple[int, str]:
    """Drop the poses no log may hold (NaN, infinities, 1e300 m, a time before 0 or past
    int64) from ``track``; how many, and the first of them (topic, time, value)."""
    kept = [(t, p) for t, p in track.poses if sane_time(t) and sane_pose(p)]
    n = len(track.poses) - len(kept)
    first = ""
    if n:
        t, p = next((t, p) for t, p in track.poses if not (sane_time(t) and sane_pose(p)))
        first = (f"{track.topic} at t={t} ns: x={p.x:g}, y={p.y:g}, z={p.z:g}, "
                 f"yaw={p.yaw:g}")
        track.poses = kept
    return n, first


def _message_track(kind: str, topic: str, items: list[Stamped]) -> Track:
    out: list[tuple[int, Pose]] = []
    for t, msg in items:
        p = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
        out.append((t, Pose(float(p.position.x), float(p.position.y), float(p.position.z),
                            yaw_of(p.orientation))))
    world = str(items[0][1].header.frame_id).lstrip("/") if items else "odom"
    base = str(items[0][1].child_frame_id).lstrip("/") if items and kind == "odometry" else None
    return Track(kind, topic, world or "odom", base or None, out)


def static_edges(timed: dict[str, list[Stamped]], choice: Choice) -> dict[str, Edge]:
    """Every static transform of the bag, whenever it was written: they hold for the whole bag."""
    static: dict[str, Edge] = {}
    for topic in choice.tf_static:
        for _, msg in timed.get(topic, []):
            static.update(edges(msg))
    return static


def dynamic_events(timed: dict[str, list[Stamped]], choice: Choice) -> list[Stamped]:
    """The dynamic TF messages of every TF topic, in time order."""
    events = [(t, msg) for topic in choice.tf for t, msg in timed.get(topic, [])]
    events.sort(key=lambda e: e[0])
    return events


def _dynamic_frames(timed: dict[str, list[Stamped]], choice: Choice) -> set[str]:
    return {f for _, msg in dynamic_events(timed, choice) for c, (p, _) in edges(msg) for f in (c, p)}


def _tf_tracks(timed: dict[str, list[Stamped]], choice: Choice, opt: ImportOptions,
               topic: str) -> tuple[list[Track], list[int]]:
    """A track per (world, base) pair to search, in order; and how often each did not resolve."""
    worlds = [opt.world_frame.lstrip("/")] if opt.world_frame else list(WORLDS)
    bases = [opt.base_frame.lstrip("/")] if opt.base_frame else list(BASES)
    pairs = [(w, b) for w in worlds for b in bases]
    found: list[list[tuple[int, Pose]]] = [[] for _ in pairs]
    missed = [0] * len(pairs)
    buf = TfBuffer(static_edges(timed, choice))
    for t, msg in dynamic_events(timed, choice):
        buf.add(edges(msg))
        for k, (w, b) in enumerate(pairs):
            m = buf.lookup(w, b)
            if m is None:
                missed[k] += 1
            else:
                found[k].append((t, planar(m)))
    return [Track("tf", topic, w, b, p) for (w, b), p in zip(pairs, found, strict=True)], missed

