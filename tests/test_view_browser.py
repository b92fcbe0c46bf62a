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
needs_browser = pytest.mark.skipif(figures.missing() is not None,
                                   reason=f"no headless browser: {figures.missing()}")


def test_the_blank_check_tells_a_blank_panel_from_a_picture():
    import cv2

    blank = np.full((220, 590, 3), 255, np.uint8)
    cv2.putText(blank, "camera + arrows (chosen green)", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (40, 40, 40), 1)
    assert not figures.drawn(blank)
    assert figures.camera_drawn(ROOT / "docs" / "view_web.png")


@needs_browser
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
    assert report["ready"], report  # the camera panel drew while the browser waited
    img = cv2.imread(str(png))
    assert figures.drawn(figures.panel(img)), "the camera panel is blank"
    h, w = img.shape[:2]
    # and the map panel below it draws the house
    assert img[int(0.55 * h):int(0.95 * h), int(0.03 * w):int(0.40 * w)].std() > 15, "map blank"
