"""The recorder's fast paths write exactly what the plain ones did: RGB frames as raw rgb8
pixels (a bag's compressed frames as they came), the depth millimetres, a step record's
visible objects, and the order of batched records."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from doraemon_replay.log.foxglove import RawImage, rgb_image
from doraemon_replay.log.records import PoseRecord, StepRecord
from doraemon_replay.log.writer import LogWriter, visible_ids
from doraemon_replay.numeric.quantize import as_logged, depth_to_mm, logged_mm
from doraemon_replay.types import CameraIntrinsics, Observation, Pose


def _frame(rng: np.random.Generator) -> Observation:
    depth = rng.uniform(-1.0, 9.0, (36, 64)).astype(np.float32)
    depth[0, :4] = [np.nan, np.inf, -np.inf, 0.0]
    seg = rng.choice(np.array([0, 3, 7, 11], np.int32), size=(36, 64), p=[0.5, 0.3, 0.19, 0.01])
    return Observation(rgb=rng.integers(0, 256, (36, 64, 3), dtype=np.uint8), depth=depth,
                       pose=Pose(1.0, 2.0, 0.0, 0.5),
                       intrinsics=CameraIntrinsics.from_hfov(64, 36, 79.0),
                       t_world_camera=np.eye(4), step=0, t_ns=5, segmentation=seg)


def _images(rng: np.random.Generator) -> list[np.ndarray]:
    flat = np.zeros((90, 160, 3), np.uint8)
    flat[30:60, 40:120] = (200, 10, 77)  # a sim-like frame: long runs, a few edges
    return [rng.integers(0, 256, (36, 64, 3), dtype=np.uint8),
            rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)[::2, ::3],
            np.asfortranarray(rng.integers(0, 256, (9, 7, 3), dtype=np.uint8)),
            rng.integers(0, 256, (1, 1, 3), dtype=np.uint8),
            rng.integers(0, 256, (1, 33, 3), dtype=np.uint8),
            rng.integers(0, 256, (17, 1, 3), dtype=np.uint8), flat]


def test_rgb_frames_are_raw_rgb8_images_of_the_very_pixels(tmp_path: Path) -> None:
    """Format 1.3: every RGB frame (any layout, strided views too) is a foxglove.RawImage
    ``rgb8`` holding the pixels as they are; the reader gives them back exactly."""
    from doraemon_replay.log.reader import EpisodeLog, image_pixels
    from doraemon_replay.log.schema import RGB, SUBGOAL_IMAGE

    rng = np.random.default_rng(2)
    images = _images(rng)
    path = tmp_path / "frames.mcap"
    with LogWriter(path, {"schema_version": "1.3"}) as w:
        for t, image in enumerate(images):
            w.robot_frame(t, Pose(0.0, 0.0, 0.0, 0.0), rgb=image)
            w.image(SUBGOAL_IMAGE, t, image)
            w.end_step()
    with EpisodeLog(path) as log:
        for topic in (RGB, SUBGOAL_IMAGE):
            got = [m.data for m in log.messages([topic])]
            assert [(m.encoding, m.step) for m in got] == [("rgb8", 3 * i.shape[1]) for i in images]
            for m, image in zip(got, images, strict=True):
                assert np.array_equal(image_pixels(m, rgb=True), image)
    with pytest.raises(ValueError, match="rgb8"):
        rgb_image(0, np.zeros((4, 4), np.uint8))


def test_a_bags_compressed_frames_are_kept_as_they_came(tmp_path: Path) -> None:
    from doraemon_replay.log.reader import EpisodeLog, image_pixels
    from doraemon_replay.log.schema import RGB

    image = np.random.default_rng(3).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", image[..., ::-1])[1].tobytes()
    png = cv2.imencode(".png", image[..., ::-1])[1].tobytes()
    path = tmp_path / "bag.mcap"
    with LogWriter(path, {"schema_version": "1.3"}, compressed_rgb=True) as w:
        w.robot_frame(0, Pose(0.0, 0.0, 0.0, 0.0), rgb=("jpeg", jpeg))
        w.robot_frame(1, Pose(0.0, 0.0, 0.0, 0.0), rgb=("png", png))
        with pytest.raises(ValueError, match="compressed_rgb"):
            w.robot_frame(2, Pose(0.0, 0.0, 0.0, 0.0), rgb=image)
    with EpisodeLog(path) as log:
        got = [m.data for m in log.messages([RGB])]
    assert [(m.format, m.data) for m in got] == [("jpeg", jpeg), ("png", png)]
    assert np.array_equal(image_pixels(got[1], rgb=True), image)  # PNG: lossless, RGB order
    want = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2RGB)
    assert np.array_equal(image_pixels(got[0], rgb=True), want)


def _plain_visible(seg: np.ndarray, min_pixels: int) -> list[int]:
    ids, counts = np.unique(seg, return_counts=True)
    return [int(i) for i, c in zip(ids, counts, strict=True) if i != 0 and c >= min_pixels]


def test_visible_ids_both_ways(kernels: str) -> None:
    rng = np.random.default_rng(5)
    segs = [rng.choice(np.array([0, 3, 7, 11, 65535], np.int32), size=(36, 64)),
            np.repeat(rng.integers(0, 1200, (40, 8), dtype=np.int32), 9, axis=1),
            np.zeros((0, 4), np.int32), np.zeros((3, 3), np.int32),
            np.full((3, 3), 65535, np.int32),
            rng.integers(-3, 5, (20, 20), dtype=np.int32),  # negatives: np.unique decides
            rng.integers(65530, 65540, (20, 20), dtype=np.int32),  # past 16 bits: the same
            rng.integers(0, 9, (30, 30), dtype=np.int32)[::2, ::3],  # not contiguous
            rng.integers(0, 9, (30, 30), dtype=np.int64), rng.integers(0, 9, (30, 30), np.uint16)]
    for seg in segs:
        for min_pixels in (-1, 0, 1, 2, 7, 50, 10**6):
            assert visible_ids(seg, min_pixels) == _plain_visible(seg, min_pixels), (seg, min_pixels)
    seg = np.array([1, 1, 2], np.int32)
    for odd in (2**63, -(10**30), 2**64, 2.5, float("inf"), float("-inf"), np.int64(2)):
        assert visible_ids(seg, odd) == _plain_visible(seg, odd)  # type: ignore[arg-type]
        assert visible_ids(seg[:0], odd) == []  # type: ignore[arg-type]
    if kernels == "compiled":
        from doraemon_replay import _kernels

        with pytest.raises(ValueError, match="int32"):
            _kernels.seg_ids(b"\0" * 7, 1)
        with pytest.raises(ValueError, match="int32"):
            _kernels.seg_ids(memoryview(bytearray(9))[1:], 1)


def test_logged_mm_is_the_frames_own_quantisation() -> None:
    obs = _frame(np.random.default_rng(2))
    seen = as_logged(obs)
    assert np.array_equal(logged_mm(seen), depth_to_mm(obs.depth))
    assert np.array_equal(logged_mm(seen), depth_to_mm(seen.depth))
    # every millimetre value survives the round trip the kept array stands for
    k = np.arange(65536, dtype=np.uint16)
    assert np.array_equal(logged_mm(as_logged(dataclasses.replace(obs, depth=k / 1000.0))), k)
    # a frame whose depth was replaced after as_logged is quantised afresh, not from extras
    other = dataclasses.replace(seen, depth=np.full_like(seen.depth, 2.5))
    assert np.array_equal(logged_mm(other), np.full(seen.depth.shape, 2500, np.uint16))
    assert np.array_equal(logged_mm(obs), depth_to_mm(obs.depth))  # not as_logged at all


def _messages(path: Path) -> list[tuple[str, bytes]]:
    with path.open("rb") as fh:
        return [(c.topic, m.data) for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]


def test_step_visible_objects_and_batched_order(tmp_path: Path) -> None:
    obs = as_logged(_frame(np.random.default_rng(3)))
    assert obs.segmentation is not None
    record = StepRecord(step=0, t_ns=5, pose=PoseRecord.of(obs.pose))
    path = tmp_path / "a.mcap"
    with LogWriter(path, {"schema_version": "1.2"}) as w:
        w.log(0, "first")
        w.frame(obs)
        w.step(5, record, segmentation=obs.segmentation, min_pixels=50)
        w.step(5, record)  # no segmentation: the record as given
        w.log(5, "last")
        w.end_step()
    msgs = _messages(path)
    topics = [t for t, _ in msgs]
    assert topics.index("/log") < topics.index("/camera/rgb") < topics.index("/doraemon/step")
    steps = [json.loads(d) for t, d in msgs if t == "/doraemon/step"]
    ids, counts = np.unique(obs.segmentation, return_counts=True)
    expected = [int(i) for i, c in zip(ids, counts, strict=True) if i != 0 and c >= 50]
    assert expected and 11 not in expected  # the rare id is below min_pixels
    assert steps[0]["visible_objects"] == expected == visible_ids(obs.segmentation, 50)
    assert steps[1]["visible_objects"] is None
    assert [t for t in topics if t == "/log"] == ["/log", "/log"] and topics[-1] == "/log"
    (depth,) = [RawImage.FromString(d) for t, d in msgs if t == "/camera/depth"]
    pixels = np.frombuffer(depth.data, "<u2").reshape(depth.height, depth.width)
    assert np.array_equal(pixels, logged_mm(obs))

