"""A golden log's recording in Rerun's real web viewer, in headless Chromium.

Skipped, saying why, where Chromium, node or puppeteer-core is missing
(``.ci/run`` installs Chromium with apt where it can and runs ``npm ci`` in
``docs/screenshots``).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.viz.blueprint import entities

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def _figures():
    spec = importlib.util.spec_from_file_location(
        "make_figures", ROOT / "docs" / "screenshots" / "make_figures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


figures = _figures()
pytestmark = pytest.mark.skipif(figures.missing() is not None,
                                reason=f"no headless browser: {figures.missing()}")


def test_the_web_viewer_renders_a_golden_recording(tmp_path):
    import cv2

    rrd = tmp_path / "golden.rrd"
    assert main(["view", str(GOLDEN[0]), "--save", str(rrd)]) == 0
    exe = str(Path(sys.executable).parent / "rerun")
    stats = subprocess.run([exe, "rrd", "stats", str(rrd)], check=True, capture_output=True,
                           text=True, timeout=120).stdout
    logged = [line.strip().split(":")[0] for line in stats.splitlines()
              if line.strip().startswith("/")]
    for root in entities([""]):
        assert any(e == root or e.startswith(root + "/") for e in logged), root

    png = tmp_path / "viewer.png"
    report = figures.shoot(rrd, png, settle_ms=5000)
    assert report["canvas"], report
    assert report["overlay"] is None, report  # Rerun's error overlay stayed hidden
    assert not report["errors"], report
    img = cv2.imread(str(png))
    h, w = img.shape[:2]
    # the camera panel: the left column's top band (the blueprint's column and row shares)
    x0, y0, x1, y1 = figures.CAMERA_PANEL
    camera = img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]
    assert camera.std() > 15, "the camera panel is blank"
    _, counts = np.unique(camera.reshape(-1, 3), axis=0, return_counts=True)
    assert counts.max() < 0.6 * counts.sum(), "the camera panel is mostly one colour: blank"
    assert len(counts) > 40, "the camera panel is blank"
    # and the map panel below it draws the house
    top_down = img[int(0.55 * h):int(0.95 * h), int(0.03 * w):int(0.40 * w)]
    assert top_down.std() > 15, "the map panel is blank"
