"""The view figure of the README and the viewing guide, from Rerun's real web viewer in headless
Chromium.

Example (from the repository root; needs chromium and `npm ci` in docs/screenshots):

    .venv/bin/python docs/screenshots/make_figures.py                 # writes docs/view_web.png
    .venv/bin/python docs/screenshots/make_figures.py --log LOG.mcap --out x.png --click-time 0.5

It builds the recording with ``doraemon view LOG --save``, serves it with
``rerun --serve-web`` on 127.0.0.1 (``doraemon_replay.viz.web``), opens the
viewer URL in Chromium with SwiftShader WebGL (``shoot.mjs``, puppeteer-core)
and saves a screenshot plus a report (error overlay, canvas, page errors).
The test ``tests/test_view_browser.py`` runs the same :func:`shoot`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))

from doraemon_replay.viz.web import serving, viewer_url  # noqa: E402

GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
# The log docs/view_web.png shows: the longest golden that succeeds (32 steps, noisy stand-in).
FIGURE_LOG = ROOT / "fixtures" / "golden" / "house5_ep002_seed4798071711077901425_cfgfad94903.mcap"


def chromium() -> str | None:
    """The browser: $CHROMIUM if it names one that runs, else chromium on the PATH."""
    named = os.environ.get("CHROMIUM")
    if named:
        return shutil.which(named)
    return shutil.which("chromium") or shutil.which("chromium-browser")


def missing() -> str | None:
    """Why a browser screenshot cannot be taken here, or None when it can."""
    if chromium() is None:
        return "chromium is not installed (apt-get install chromium)"
    if shutil.which("node") is None:
        return "node is not installed"
    if not (HERE / "node_modules" / "puppeteer-core").is_dir():
        return "puppeteer-core is not installed (npm ci in docs/screenshots)"
    return None


def free_port_pair() -> tuple[int, int]:
    """Two consecutive free ports on 127.0.0.1 (the viewer page and its data)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port < 65535:
            try:
                with socket.socket() as a, socket.socket() as b:
                    a.bind(("127.0.0.1", port))
                    b.bind(("127.0.0.1", port + 1))
                return port, port + 1
            except OSError:
                continue
    raise RuntimeError("no two consecutive free ports on 127.0.0.1")


CAMERA_PANEL = (0.03, 0.06, 0.40, 0.28)  # fractions of the page: the blueprint's camera view


def panel(img: Any, region: tuple[float, float, float, float] = CAMERA_PANEL) -> Any:
    h, w = img.shape[:2]
    x0, y0, x1, y1 = region
    return img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]


def drawn(part: Any) -> bool:
    """A panel shows a picture: varied, and not mostly its background colour. A flat-shaded
    160x90 MuJoCo frame scaled up to the panel has fewer than 20 distinct colours (a blank
    panel with its caption fails the other two tests)."""
    import numpy as np

    _, counts = np.unique(part.reshape(-1, 3), axis=0, return_counts=True)
    return bool(part.std() > 15 and counts.max() < 0.6 * counts.sum() and len(counts) > 12)


def camera_drawn(path: Path) -> bool:
    import cv2

    img = cv2.imread(str(path))
    return img is not None and drawn(panel(img))


def shoot(rrd: Path, out: Path, *, settle_ms: int = 15000, click_time: float | None = None,
          size: str = "1600x1000", timeout: float = 300.0,
          ready: Callable[[Path], bool] | None = camera_drawn) -> dict[str, Any]:
    """Serve ``rrd``, screenshot the web viewer into ``out``; return the page report.

    ``ready`` judges the screenshots taken while the viewer loads; the final one is
    taken once it says yes (or the browser's wait runs out: ``report["ready"]``).
    """
    port, grpc_port = free_port_pair()
    with tempfile.TemporaryDirectory(prefix="doraemon-chromium-") as profile, \
            serving([rrd], port=port, grpc_port=grpc_port):
        report_path = Path(profile) / "report.json"
        flag, poll = Path(profile) / "ready", Path(profile) / "poll.png"
        cmd = ["node", str(HERE / "shoot.mjs"), viewer_url(port, grpc_port), str(out),
               "--report", str(report_path), "--settle", str(settle_ms), "--size", size]
        if click_time is not None:
            cmd += ["--click-time", str(click_time)]
        if ready is not None:
            cmd += ["--until-file", str(flag), "--poll-out", str(poll),
                    "--max-wait", str(int(timeout * 1000 * 0.6))]
        env = {**os.environ, "CHROMIUM": chromium() or "", "PROFILE_DIR":
               str(Path(profile) / "chrome")}
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                env=env, cwd=HERE)
        deadline = time.monotonic() + timeout
        try:
            while proc.poll() is None and time.monotonic() < deadline:
                if ready is not None and not flag.exists() and poll.exists():
                    with contextlib.suppress(Exception):  # a screenshot being written
                        if ready(poll):
                            flag.touch()
                time.sleep(1.0)
            if proc.poll() is None:
                raise TimeoutError(f"the browser did not finish within {timeout:.0f} s")
        finally:
            if proc.poll() is None:
                proc.kill()
            err = proc.communicate()[1]
        if proc.returncode != 0:
            raise RuntimeError(f"shoot.mjs failed ({proc.returncode}): {err[-800:]}")
        return json.loads(report_path.read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=FIGURE_LOG if FIGURE_LOG.exists() else GOLDEN[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "view_web.png")
    ap.add_argument("--click-time", type=float, default=0.75,
                    help="show the step at this fraction of the episode (default 0.75)")
    ap.add_argument("--settle-ms", type=int, default=15000)
    ap.add_argument("--timeout", type=float, default=300.0,
                    help="seconds the browser may take (a long log on a busy machine needs more)")
    args = ap.parse_args(argv)
    why = missing()
    if why:
        print(f"cannot take the screenshot: {why}", file=sys.stderr)
        return 2
    from doraemon_replay.cli.main import main as doraemon

    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "view.rrd"
        if doraemon(["view", str(args.log), "--save", str(rrd)]) != 0:
            return 1
        # shoot.mjs runs in this folder: a relative --out is the caller's
        report = shoot(rrd, args.out.resolve(), settle_ms=args.settle_ms,
                       click_time=args.click_time, timeout=args.timeout)
    print(json.dumps(report, indent=2))
    ok = report["canvas"] and report["overlay"] is None and report.get("ready", True)
    print(f"wrote {args.out}" if ok else "the viewer did not render; see the report above")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
