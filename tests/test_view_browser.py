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


def drawn(panel: np.ndarray) -> bool:
    """A panel shows a picture: varied, not mostly its background colour."""
    _, counts = np.unique(panel.reshape(-1, 3), axis=0, return_counts=True)
    return bool(panel.std() > 15 and counts.max() < 0.6 * counts.sum() and len(counts) > 40)


def test_the_blank_check_tells_a_blank_panel_from_a_picture():
    import cv2

    blank = np.full((220, 590, 3), 255, np.uint8)
    cv2.putText(blank, "camera + arrows (chosen green)", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (40, 40, 40), 1)
    assert not drawn(blank)
    picture = cv2.imread(str(ROOT / "docs" / "view_web.png"))
    h, w = picture.shape[:2]
    x0, y0, x1, y1 = figures.CAMERA_PANEL
    assert drawn(picture[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)])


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
    img = cv2.imread(str(png))
    h, w = img.shape[:2]
    # the camera panel: the left column's top band (the blueprint's column and row shares)
    x0, y0, x1, y1 = figures.CAMERA_PANEL
    assert drawn(img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]), "camera panel blank"
    # and the map panel below it draws the house
    top_down = img[int(0.55 * h):int(0.95 * h), int(0.03 * w):int(0.40 * w)]
    assert top_down.std() > 15, "the map panel is blank"
