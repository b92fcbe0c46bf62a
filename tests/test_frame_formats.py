"""Frames of every earlier format decode to the pixels they always did (format 1.3 stores RGB
as raw rgb8; 1.0-1.2 logs hold PNGs, now decoded by OpenCV alone)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.log.reader import EpisodeLog, image_pixels
from doraemon_replay.log.schema import DEPTH, RGB, SEGMENTATION
from doraemon_replay.replay.strict import replay_log

ROOT = Path(__file__).resolve().parents[1]
# SHA-256 of each topic's decoded frames as the 1.2 reader (its PNG kernel, and OpenCV,
# which agreed) decoded them, made before the PNG codec was deleted.
HASHES = json.loads((ROOT / "tests" / "data" / "frame_hashes.json").read_text())


def _hashes(path: Path) -> dict[str, str]:
    found: dict[str, hashlib._Hash] = {}
    with EpisodeLog(path) as log:
        for m in log.messages([RGB, DEPTH, SEGMENTATION]):
            px = np.ascontiguousarray(image_pixels(m.data, rgb=m.topic == RGB))
            h = found.setdefault(m.topic, hashlib.sha256())
            h.update(f"{px.shape}{px.dtype}".encode())
            h.update(px.tobytes())
    return {t: h.hexdigest() for t, h in sorted(found.items())}


@pytest.mark.parametrize("name", sorted(HASHES))
def test_older_frames_decode_to_the_same_pixels(name: str) -> None:
    assert _hashes(ROOT / name) == HASHES[name]


def test_the_frozen_1_2_log_is_png_and_still_replays_strictly() -> None:
    log = next((ROOT / "fixtures" / "golden-1.2").glob("*.mcap"))
    with EpisodeLog(log) as lg:
        assert lg.metadata["schema_version"] == "1.2"
        assert {m.schema for m in lg.messages([RGB])} == {"foxglove.CompressedImage"}
    assert replay_log(log).first is None


def test_current_goldens_store_rgb_as_raw_rgb8() -> None:
    for log in sorted((ROOT / "fixtures" / "golden").glob("*.mcap")):
        with EpisodeLog(log) as lg:
            msgs = list(lg.messages([RGB]))
        assert {m.schema for m in msgs} == {"foxglove.RawImage"}
        assert {m.data.encoding for m in msgs} == {"rgb8"}
