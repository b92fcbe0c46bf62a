"""The recorder's fast paths write exactly what the plain ones did: the PNG bytes, the depth
millimetres, a step record's visible objects, and the order of batched records."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from doraemon_replay.log.foxglove import RawImage
from doraemon_replay.log.records import StepRecord
from doraemon_replay.log.writer import PNG_PARAMS, LogWriter, encode_png, visible_ids
from doraemon_replay.quantize import as_logged, depth_to_mm, logged_mm
from doraemon_replay.types import CameraIntrinsics, Observation, Pose


def _frame(rng: np.random.Generator) -> Observation:
    depth = rng.uniform(-1.0, 9.0, (36, 64)).astype(np.float32)
    depth[0, :4] = [np.nan, np.inf, -np.inf, 0.0]
    seg = rng.choice(np.array([0, 3, 7, 11], np.int32), size=(36, 64), p=[0.5, 0.3, 0.19, 0.01])
    return Observation(rgb=rng.integers(0, 256, (36, 64, 3), dtype=np.uint8), depth=depth,
                       pose=Pose(1.0, 2.0, 0.0, 0.5),
                       intrinsics=CameraIntrinsics.from_hfov(64, 36, 79.0),
                       t_world_camera=np.eye(4), step=0, t_ns=5, segmentation=seg)


def test_rgb_png_is_the_reversed_view_encoded() -> None:
    rng = np.random.default_rng(1)
    for image in (rng.integers(0, 256, (36, 64, 3), dtype=np.uint8),
                  rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)[::2, ::3],
                  np.asfortranarray(rng.integers(0, 256, (9, 7, 3), dtype=np.uint8))):
        ok, plain = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]), PNG_PARAMS)
        assert ok
        png = encode_png(image, rgb=True)
        assert png == plain.tobytes()
        back = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(back[..., ::-1], image)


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
    record = StepRecord(step=0, t_ns=5, pose=obs.pose.to_dict())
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
