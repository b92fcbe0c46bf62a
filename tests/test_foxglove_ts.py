"""Foxglove reads our logs: the official TypeScript MCAP reader (``@mcap/core`` with zstd)
decodes a freshly recorded log's RGB (``rgb8``), depth and segmentation (``16UC1``) as
``foxglove.RawImage``.

Needs Node.js and ``npm ci --prefix tests/node`` (``.ci/run`` does it from the committed
lockfile); without them the test is skipped and says why.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.log import schema as topics
from doraemon_replay.log.reader import EpisodeLog, image_pixels

NODE_DIR = Path(__file__).resolve().parent / "node"
ROOT = NODE_DIR.parents[1]


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is absent: the Foxglove TypeScript-reader check needs Node.js 18+")
    if not (NODE_DIR / "node_modules" / "@mcap" / "core").is_dir():
        pytest.skip("tests/node has no node_modules: run 'npm ci --prefix tests/node' first")
    return node


def test_typescript_reader_decodes_rgb_depth_and_segmentation_as_raw_images(tmp_path):
    node = _node()
    out = tmp_path / "logs"
    subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "record", "--house-seed",
                    "3", "--episodes", "1", "--first-episode", "1", "--max-steps", "3",
                    "--set", "sim.width=160", "--set", "sim.height=90", "--out", str(out)],
                   check=True, capture_output=True, cwd=ROOT)
    (log,) = sorted(out.glob("*.mcap"))
    res = subprocess.run([node, str(NODE_DIR / "read_rawimage.mjs"), str(log)],
                         capture_output=True, text=True, cwd=NODE_DIR, timeout=120)
    assert res.returncode == 0, res.stderr
    seen = json.loads(res.stdout)
    with EpisodeLog(log) as lg:
        ours = {t: [image_pixels(m.data, rgb=t == topics.RGB).astype(np.int64)
                    for m in lg.messages([t])]
                for t in (topics.RGB, topics.DEPTH, topics.SEGMENTATION)}
    for topic, arrays in ours.items():
        got = seen[topic]
        rgb = topic == topics.RGB
        assert got["schema"] == "foxglove.RawImage"
        assert got["encoding"] == ("rgb8" if rgb else "16UC1")
        assert (got["width"], got["height"], got["step"]) == (160, 90, 480 if rgb else 320)
        assert got["frame_id"] == "camera"
        assert len(got["messages"]) == len(arrays) >= 1
        for m, a in zip(got["messages"], arrays, strict=True):
            assert (m["sum"], m["min"], m["max"], m["zeros"]) == (
                int(a.sum()), int(a.min()), int(a.max()), int((a == 0).sum()))
    assert max(m["max"] for m in seen[topics.DEPTH]["messages"]) > 0  # real depth, in mm
