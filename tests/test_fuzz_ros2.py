"""Fuzz: hostile ROS 2 bags through import-ros2, then eval and agent-pass (issue 30).

Hypothesis (derandomised, no database) builds small bags, in both storages and
four forms (an MCAP file, an MCAP folder, a .db3 folder with its
metadata.yaml, a bare .db3), of odometry, TF and optionally a tiny camera
(RGB, 16UC1 depth, CameraInfo), then mutates them: field values (NaN,
infinities, 1e300, coordinates past 1e6 m, the ends of each integer type,
odd frame names and encodings, short image data), log times (0 to 2**64-1),
message order (shuffled, reversed, duplicated, dropped), the file itself
(truncated, bytes flipped) and the folder's metadata.yaml (garbage, empty,
wrong keys, a directory). Each bag goes through ``main(argv)`` in this process:
``import-ros2`` with one of the sampling policies, then, when it wrote a log,
``doctor``, ``eval`` and ``agent-pass`` on it.

What must hold for every bag: no exit code outside the documented table
(never 70), nothing runs past its watchdog, a refused bag leaves no output
(nor a ``.partial``), and every log written reads back whole with the
reader's validation on, is healthy to its own doctor, and evaluates.
"""

from __future__ import annotations

import copy
import math
import os
import random
import shutil
import signal
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from doraemon_replay.cli.main import main
from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.schema import RGB
from tests.ros2_bags import (
    DEFINITIONS,
    DEPS_HEADER,
    GEOM,
    HEADER,
    IMAGE_T,
    INFO_T,
    ODOM_T,
    ODOMETRY,
    TF_T,
    _optical_quaternion,
    _quat_yaw,
    _stamp,
    circle,
    odometry,
    transform,
)
from tests.ros2_db3 import ACKERMANN, ACKERMANN_T, Event, ackermann, write_db3

# Bags per default run (the issue asks for at least 300); FUZZ_ROS2_BAGS for a longer hunt.
EXAMPLES = int(os.environ.get("FUZZ_ROS2_BAGS", "320"))
TABLE = {0, 1, 2, 3, 4, 130}
WATCHDOG_S = 60  # one bag's import, eval and agent pass; a hang is a failure, not a wait

POSE_T = "geometry_msgs/msg/PoseStamped"
COMPRESSED_T = "sensor_msgs/msg/CompressedImage"
POSE_STAMPED = f"{HEADER}\ngeometry_msgs/Pose pose\n{DEPS_HEADER}\n{GEOM}"
COMPRESSED = f"{HEADER}\nstring format\nuint8[] data\n{DEPS_HEADER}"
PNG_HEAD = b"\x89PNG\r\n\x1a\n"
FLOATS = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e6 + 1, -1e6 - 1, 0.0, 5e5, 1e-300]
INT32 = [-(2**31), -1, 0, 1, 2**31 - 1]
UINT32 = [0, 1, 2**32 - 1]
STRINGS = ["", "odom", "map", "base_link", "/", "x" * 300, "ünï", "odom\n", "camera_optical"]
LOG_TIMES = [0, 1, 2**62, 2**63 - 1, 2**63, 2**64 - 1]
FIELDS: dict[str, list[tuple[tuple[Any, ...], list[Any]]]] = {
    ODOM_T: [(("pose", "pose", "position", "x"), FLOATS), (("pose", "pose", "position", "y"), FLOATS),
             (("pose", "pose", "position", "z"), FLOATS),
             (("pose", "pose", "orientation", "w"), FLOATS),
             (("pose", "pose", "orientation", "z"), FLOATS),
             (("header", "stamp", "sec"), INT32), (("header", "stamp", "nanosec"), UINT32),
             (("header", "frame_id"), STRINGS), (("child_frame_id",), STRINGS)],
    TF_T: [(("transforms", 0, "transform", "translation", "x"), FLOATS),
           (("transforms", 0, "transform", "rotation", "w"), FLOATS),
           (("transforms", 0, "header", "frame_id"), STRINGS),
           (("transforms", 0, "child_frame_id"), STRINGS),
           (("transforms", 0, "header", "stamp", "sec"), INT32)],
    IMAGE_T: [(("height",), UINT32), (("width",), UINT32), (("step",), UINT32),
              (("encoding",), ["rgb8", "bgr8", "mono8", "16UC1", "32FC1", "yuv422", ""]),
              (("data",), ["empty", "half"]), (("header", "stamp", "sec"), INT32),
              (("header", "frame_id"), STRINGS)],
    INFO_T: [(("k", 0), FLOATS), (("k", 4), FLOATS), (("k", 2), FLOATS), (("height",), UINT32),
             (("width",), UINT32)],
}
POLICIES = [[], ["--every-seconds", "0.1"], ["--every-seconds", "1000"],
            ["--every-meters", "0.5"], ["--every-meters", "0.5", "--every-radians", "0.1"],
            ["--on-image"], ["--time", "log"]]
FORMS = ["mcap", "mcap-folder", "db3-folder", "db3-file"]
YAML_EDITS = ["garbage", "empty", "no-files", "wrong-storage", "directory", "missing-file",
              "a-list", "binary"]

# What the run saw, for the test after the fuzz: that the bags reached every stage.
SEEN: dict[str, int] = {"bags": 0, "imported": 0, "refused": 0, "agent_pass": 0}


class Hang(BaseException):
    """Raised by the watchdog: no handler of the toolkit catches it."""


def _watchdog(signum: int, frame: Any) -> None:
    raise Hang(f"a bag took more than {WATCHDOG_S} s")


def scene(poses: int, rate: int, with_tf: bool, images: int) -> list[Event]:
    """Odometry on the circle, optionally TF (odom -> base_link) and a 4x3 camera."""
    events: list[Event] = []
    if images:
        events.append(("/tf_static", TF_T, 0, {"transforms": [transform(
            0, "base_link", "camera_optical", 0.1, 0.0, 1.0, _optical_quaternion(-0.5))]}))
    every = max(1, poses // max(images, 1))
    for i in range(poses):
        t = 1_000_000_000 + i * 1_000_000_000 // rate
        x, y, yaw = circle(i / rate * 4)
        events.append(("/odom", ODOM_T, t, odometry(t, x, y, yaw)))
        if with_tf:
            events.append(("/tf", TF_T, t, {"transforms": [
                transform(t, "odom", "base_link", x, y, 0.0, _quat_yaw(yaw))]}))
        if images and i % every == 0:
            hdr = {"stamp": _stamp(t), "frame_id": "camera_optical"}
            events.append(("/camera/color/image_raw", IMAGE_T, t, {
                "header": hdr, "height": 3, "width": 4, "encoding": "rgb8", "is_bigendian": 0,
                "step": 12, "data": bytes(range(36))}))
            events.append(("/camera/depth/image_rect_raw", IMAGE_T, t, {
                "header": hdr, "height": 3, "width": 4, "encoding": "16UC1", "is_bigendian": 0,
                "step": 8, "data": bytes([0xE8, 0x03] * 12)}))
            events.append(("/camera/color/camera_info", INFO_T, t, {
                "header": hdr, "height": 3, "width": 4, "distortion_model": "plumb_bob",
                "d": [0.0] * 5, "k": [2.0, 0.0, 1.5, 0.0, 2.0, 1.0, 0.0, 0.0, 1.0],
                "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                "p": [2.0, 0.0, 1.5, 0.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                        "do_rectify": False}}))
    return events


def _set(msg: dict, path: tuple[Any, ...], value: Any) -> None:
    for key in path[:-1]:
        msg = msg[key]
    last = path[-1]
    if last == "data":
        msg["data"] = b"" if value == "empty" else msg["data"][: len(msg["data"]) // 2]
    else:
        msg[last] = value


def mutated(events: list[Event], edits: list[tuple[int, int, int]], order: str,
            seed: int) -> list[Event]:
    out = [list(e) for e in copy.deepcopy(events)]
    for at, which, pick in edits:
        event = out[at % len(out)]
        if which == 0:  # the log time
            event[2] = LOG_TIMES[pick % len(LOG_TIMES)]
            continue
        path, values = FIELDS[event[1]][which % len(FIELDS[event[1]])]
        _set(event[3], path, values[pick % len(values)])
    rng = random.Random(seed)
    if order == "shuffle":
        rng.shuffle(out)
    elif order == "reverse":
        out.reverse()
    elif order == "duplicate":
        out.insert(rng.randrange(len(out) + 1), copy.deepcopy(out[rng.randrange(len(out))]))
    elif order == "drop" and len(out) > 1:
        del out[rng.randrange(len(out))]
    return [tuple(e) for e in out]  # type: ignore[misc]


def retyped(events: list[Event], how: str, form: str) -> tuple[list[Event], dict[str, str]]:
    """The events with message types changed; and definitions an MCAP bag carries in place of
    the standard ones (a type named for one message and defined as another: ``mislabelled``)."""
    out: list[Event] = []
    defs: dict[str, str] = {}
    for topic, ty, t, msg in events:
        if ty == ODOM_T and how == "mislabelled" and form.startswith("mcap"):
            defs[POSE_T] = ODOMETRY  # PoseStamped by name, Odometry by definition
            out.append(("/odom", POSE_T, t, msg))
        elif ty == ODOM_T and how in ("pose-stamped", "mislabelled"):
            out.append(("/pose", POSE_T, t, {"header": msg["header"],
                                             "pose": msg["pose"]["pose"]}))
        elif ty == IMAGE_T and how == "compressed" and "color" in topic:
            data = bytes(msg["data"][:7]) if msg["data"] else b""
            out.append((topic + "/compressed", COMPRESSED_T, t, {
                "header": msg["header"], "format": "png", "data": PNG_HEAD + data}))
        else:
            out.append((topic, ty, t, msg))
        if how == "custom" and ty == ODOM_T:
            out.append(("/drive", ACKERMANN_T, t, ackermann(t % 2**63)))
    return out, defs


def _write_mcap(path: Path, events: list[Event], defs: dict[str, str]) -> None:
    """Events as a ROS 2 MCAP bag, each type with the definition ``defs`` gives, else ours."""
    from mcap_ros2.writer import Writer

    known = {**DEFINITIONS, POSE_T: POSE_STAMPED, COMPRESSED_T: COMPRESSED,
             ACKERMANN_T: f"{ACKERMANN}\n{DEPS_HEADER}",
             **defs}
    with path.open("wb") as fh:
        w = Writer(fh)
        schemas = {ty: w.register_msgdef(ty, known[ty]) for ty in sorted({e[1] for e in events})}
        for topic, ty, t, msg in events:
            w.write_message(topic, schemas[ty], msg, log_time=t, publish_time=t)
        w.finish()


def write_bag(root: Path, events: list[Event], form: str,
              defs: dict[str, str]) -> tuple[Path, Path]:
    """(what to import, its data file)."""
    if form == "mcap":
        _write_mcap(root / "bag.mcap", events, defs)
        return root / "bag.mcap", root / "bag.mcap"
    if form == "mcap-folder":
        (root / "mbag").mkdir()
        _write_mcap(root / "mbag" / "mbag_0.mcap", events, defs)
        return root / "mbag", root / "mbag" / "mbag_0.mcap"
    # SQLite holds int64 times: a .db3 cannot carry a log time past 2**63 - 1.
    events = [(topic, ty, min(t, 2**63 - 1), msg) for topic, ty, t, msg in events]
    bag = write_db3(root / "dbag", events, bare=form == "db3-file")
    return bag, bag if form == "db3-file" else bag / "dbag.db3"


def damage(data_file: Path, how: str, where: float) -> None:
    data = data_file.read_bytes()
    at = min(len(data) - 1, int(len(data) * where))
    if how == "truncate":
        data_file.write_bytes(data[:at])
    elif how == "flip":
        data_file.write_bytes(data[:at] + bytes([data[at] ^ 0x5A]) + data[at + 1:])


def edit_yaml(bag: Path, how: str) -> None:
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    if how == "directory":
        meta.unlink()
        meta.mkdir()
        return
    meta.write_bytes({
        "garbage": b"rosbag2_bagfile_information: {a: [1,\n  b: ::\n",
        "empty": b"",
        "no-files": text.replace("relative_file_paths:", "relative_file_pathz:").encode(),
        "wrong-storage": text.replace("storage_identifier: sqlite3",
                                      "storage_identifier: zarr").encode(),
        "missing-file": text.replace("- dbag.db3", "- nothere.db3").encode(),
        "a-list": b"- 1\n- 2\n",
        "binary": b"\xff\xfe\x00\x81 not text",
    }[how])


@pytest.fixture(scope="module", autouse=True)
def one_embedder() -> Iterator[None]:
    """The agent pass's MiniLM, loaded once for the whole run, not once per bag."""
    import doraemon_replay.replay.agent_pass as agent_pass
    from doraemon_replay.vlm.embedders import make_embedder

    loaded: dict[str, Any] = {}

    def cached(name: str, **kwargs: Any) -> Any:
        if name not in loaded:
            loaded[name] = make_embedder(name, **kwargs)
        return loaded[name]

    cached("minilm")  # loaded here, outside any bag's watchdog: a slow disk is no hang
    with pytest.MonkeyPatch.context() as m:
        m.setattr(agent_pass, "make_embedder", cached)
        yield


def _run(argv: list[str]) -> int:
    code = main(argv)
    assert code in TABLE, (argv, code)
    return code


def _reads_back(path: Path) -> bool:
    """Every message of the log, validated; whether it holds camera images."""
    with EpisodeLog(path) as log:
        topics = {m.topic for m in log.messages()}
        assert log.episode() is not None
    return RGB in topics


bag_spec = st.fixed_dictionaries({
    "form": st.sampled_from(FORMS),
    "poses": st.integers(1, 14), "rate": st.sampled_from([2, 10, 30]),
    "tf": st.booleans(), "images": st.sampled_from([0, 0, 0, 2, 3]),
    "edits": st.lists(st.tuples(st.integers(0, 200), st.integers(0, 9), st.integers(0, 12)),
                      max_size=3),
    "types": st.sampled_from(["keep"] * 4 + ["pose-stamped", "mislabelled", "custom",
                                             "compressed"]),
    "order": st.sampled_from(["keep", "keep", "keep", "shuffle", "reverse", "duplicate", "drop"]),
    "seed": st.integers(0, 2**16),
    "damage": st.sampled_from(["none"] * 6 + ["truncate", "flip"]),
    "where": st.floats(0.05, 0.999),
    "yaml": st.sampled_from([None] * 6 + YAML_EDITS),
    "policy": st.sampled_from(POLICIES), "goal": st.booleans(),
})


@settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(spec=bag_spec)
def test_hostile_bags_never_crash_hang_or_write_a_log_the_toolkit_rejects(spec):
    root = Path(tempfile.mkdtemp(prefix="fuzz-ros2-"))
    previous = signal.signal(signal.SIGALRM, _watchdog)
    signal.alarm(WATCHDOG_S)
    try:
        events = mutated(scene(spec["poses"], spec["rate"], spec["tf"], spec["images"]),
                         spec["edits"], spec["order"], spec["seed"])
        events, defs = retyped(events, spec["types"], spec["form"])
        try:
            bag, data_file = write_bag(root, events, spec["form"], defs)
        except (struct.error, OverflowError):
            reject()  # a value the bag writers themselves cannot encode: no such bag exists
        damage(data_file, spec["damage"], spec["where"])
        if spec["yaml"] and spec["form"] == "db3-folder":
            edit_yaml(bag, spec["yaml"])
        out = root / "out" / "log.mcap"
        SEEN["bags"] += 1
        argv = ["import-ros2", str(bag), "--out", str(out), *spec["policy"]]
        code = _run(argv + (["--goal", "1,1"] if spec["goal"] else []))
        if code != 0:
            SEEN["refused"] += 1
            assert code == 3, (argv, code)  # a bag is an input: refused as one
            assert not out.exists() and not list((root / "out").glob("*.partial")) \
                if (root / "out").exists() else True
            return
        SEEN["imported"] += 1
        has_images = _reads_back(out)
        verdict = check(out)
        assert verdict.status == "healthy", verdict.lines()
        assert _run(["eval", str(out)]) == 0
        passed = root / "out" / "memory.mcap"
        code = _run(["agent-pass", str(out), "--out", str(passed), "--task", "chair"])
        if code == 0:
            SEEN["agent_pass"] += 1
            _reads_back(passed)
        else:
            assert code == 3 and not passed.exists(), code
            assert not has_images or not list(passed.parent.glob("*.partial"))
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        shutil.rmtree(root, ignore_errors=True)


def test_the_fuzz_reached_every_stage():
    """The run above imported bags, refused others and ran agent passes (not all refused)."""
    if SEEN["bags"] < EXAMPLES:
        pytest.skip("the fuzz test did not run in this session")
    assert SEEN["imported"] >= EXAMPLES // 5 and SEEN["refused"] >= EXAMPLES // 10, SEEN
    assert SEEN["agent_pass"] >= 10, SEEN
