"""Format 1.1: depth and segmentation as foxglove.RawImage; every 1.0 log keeps reading."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from doraemon_replay.log import schema as topics
from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog, decode_compressed, decode_raw, image_pixels
from doraemon_replay.log.records import PoseRecord, StepRecord
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.numeric.quantize import depth_to_mm, mm_to_depth
from doraemon_replay.types import CameraIntrinsics, Observation, Pose

ROOT = Path(__file__).resolve().parents[1]
GOLDEN_1_0 = sorted((ROOT / "fixtures" / "golden-1.0").glob("*.mcap"))


def _frame(step: int, rng: np.random.Generator, w: int = 64, h: int = 36) -> Observation:
    depth = rng.uniform(0.0, 70.0, size=(h, w)).astype(np.float32)  # beyond 65.535 m clips
    depth[0, :3] = [np.nan, -1.0, np.inf]  # unknown depth is stored as 0
    seg = rng.integers(0, 300, size=(h, w)).astype(np.int32)
    return Observation(rgb=rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8), depth=depth,
                       pose=Pose(1.0, 2.0, 0.0, 0.5), intrinsics=CameraIntrinsics.from_hfov(w, h, 131.0),
                       t_world_camera=np.eye(4), step=step, t_ns=step * 10**9, segmentation=seg)


@pytest.fixture(scope="module")
def raw_log(tmp_path_factory) -> tuple[Path, list[Observation]]:
    path = tmp_path_factory.mktemp("fmt") / "raw.mcap"
    rng = np.random.default_rng(7)
    frames = [_frame(i, rng) for i in range(3)]
    meta = {"schema_version": topics.SCHEMA_VERSION, "source": "sim", "toolkit_version": "test"}
    with LogWriter(path, meta) as w:
        for obs in frames:
            w.frame(obs)
            w.record(obs.t_ns, StepRecord(step=obs.step, t_ns=obs.t_ns,
                                          pose=PoseRecord.of(obs.pose)))
            w.end_step()
    return path, frames


def test_version_is_at_least_1_1():
    # 1.1: raw depth and segmentation; 1.2 added the GOAT subgoal topics; 1.3: raw rgb8.
    major, minor = map(int, topics.SCHEMA_VERSION.split("."))
    assert (major, minor) >= (1, 3) and topics.SCHEMA_MAJOR == major


def test_depth_and_segmentation_are_raw_16uc1(raw_log):
    path, frames = raw_log
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        by_topic = {ch.topic: summary.schemas[ch.schema_id].name
                    for ch in summary.channels.values()}
    assert by_topic[topics.DEPTH] == by_topic[topics.SEGMENTATION] == "foxglove.RawImage"
    assert by_topic[topics.RGB] == "foxglove.RawImage"  # 1.3: raw rgb8 under the chunk's zstd
    with EpisodeLog(path) as log:
        msgs = [m for m in log.messages([topics.DEPTH, topics.SEGMENTATION])]
        rgb = [m.data for m in log.messages([topics.RGB])]
    obs = frames[0]
    assert [(m.encoding, m.step, m.frame_id) for m in rgb[:1]] == [("rgb8", 64 * 3, "camera")]
    assert np.array_equal(decode_raw(rgb[0]), obs.rgb)
    for m in msgs[:2]:
        assert m.data.encoding == "16UC1" and m.data.frame_id == "camera"
        assert (m.data.width, m.data.height, m.data.step) == (64, 36, 128)
        assert len(m.data.data) == 64 * 36 * 2
    depth_msg = next(m for m in msgs if m.topic == topics.DEPTH)
    np.testing.assert_array_equal(decode_raw(depth_msg.data), depth_to_mm(obs.depth))
    assert decode_raw(depth_msg.data)[0, :3].tolist() == [0, 0, 0]
    assert decode_raw(depth_msg.data).max() == 65535


def test_frames_read_back_exactly(raw_log):
    path, frames = raw_log
    with EpisodeLog(path) as log:
        got = list(log.frames())
    assert len(got) == len(frames)
    for (_, seen), obs in zip(got, frames, strict=True):
        np.testing.assert_array_equal(seen.rgb, obs.rgb)
        np.testing.assert_array_equal(seen.depth, mm_to_depth(depth_to_mm(obs.depth)))
        np.testing.assert_array_equal(seen.segmentation, obs.segmentation)
        assert seen.depth.dtype == np.float32 and seen.segmentation.dtype == np.int32


def test_raw_rows_with_padding_and_bad_sizes():
    from doraemon_replay.log.foxglove import RawImage

    pixels = np.arange(12, dtype="<u2").reshape(3, 4)
    padded = np.zeros((3, 6), dtype="<u2")
    padded[:, :4] = pixels
    msg = RawImage(width=4, height=3, encoding="16UC1", step=12, data=padded.tobytes())
    np.testing.assert_array_equal(decode_raw(msg), pixels)
    with pytest.raises(ValueError, match="holds"):
        decode_raw(RawImage(width=4, height=3, encoding="16UC1", step=8, data=b"\0" * 10))
    with pytest.raises(ValueError, match="encoding"):
        decode_raw(RawImage(width=4, height=3, encoding="bayer_rggb8", step=4, data=b"\0" * 12))


@pytest.mark.parametrize("log", GOLDEN_1_0, ids=lambda p: p.name)
def test_1_0_logs_keep_reading(log):
    with EpisodeLog(log) as lg:
        assert lg.metadata["schema_version"] == "1.0"
        images = [m for m in lg.messages([topics.DEPTH, topics.SEGMENTATION])]
        frames = list(lg.frames())
    assert images and all(m.schema == "foxglove.CompressedImage" for m in images)
    for m in images:  # a 1.0 image is a 16-bit PNG, decoded to the same pixels
        np.testing.assert_array_equal(image_pixels(m.data), decode_compressed(m.data.data, rgb=False))
    assert frames and all(obs.depth.dtype == np.float32 for _, obs in frames)
    assert check(log).status == "healthy"


@pytest.mark.parametrize("log", GOLDEN_1_0, ids=lambda p: p.name)
def test_1_0_logs_evaluate_unchanged(log):
    from evaluators.logs import evaluate_log

    got = json.loads(json.dumps(evaluate_log(log)))
    want = json.loads(log.with_suffix(".expected.json").read_text())
    for key, value in want.items():
        assert got[key] == value or (isinstance(value, float) and math.isclose(got[key], value)), key
