"""The README's view figure, taken from Rerun's real web viewer in headless Chromium.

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
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))

from doraemon_replay.viz.web import serving, viewer_url  # noqa: E402

GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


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


def shoot(rrd: Path, out: Path, *, settle_ms: int = 15000, click_time: float | None = None,
          size: str = "1600x1000", timeout: float = 300.0,
          wait_region: tuple[float, float, float, float] | None = CAMERA_PANEL
          ) -> dict[str, Any]:
    """Serve ``rrd``, screenshot the web viewer into ``out``; return the page report."""
    port, grpc_port = free_port_pair()
    with tempfile.TemporaryDirectory(prefix="doraemon-chromium-") as profile, \
            serving([rrd], port=port, grpc_port=grpc_port):
        report_path = Path(profile) / "report.json"
        cmd = ["node", str(HERE / "shoot.mjs"), viewer_url(port, grpc_port), str(out),
               "--report", str(report_path), "--settle", str(settle_ms), "--size", size]
        if click_time is not None:
            cmd += ["--click-time", str(click_time)]
        if wait_region is not None:
            cmd += ["--wait-region", ",".join(map(str, wait_region)), "--wait-timeout", "150000"]
        env = {**os.environ, "CHROMIUM": chromium() or "", "PROFILE_DIR":
               str(Path(profile) / "chrome")}
        subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=timeout, env=env,
                       cwd=HERE)
        return json.loads(report_path.read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=GOLDEN[0] if GOLDEN else None)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "view_web.png")
    ap.add_argument("--click-time", type=float, default=0.75,
                    help="show the step at this fraction of the episode (default 0.75)")
    ap.add_argument("--settle-ms", type=int, default=15000)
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
        report = shoot(rrd, args.out, settle_ms=args.settle_ms, click_time=args.click_time)
    print(json.dumps(report, indent=2))
    ok = report["canvas"] and report["overlay"] is None
    print(f"wrote {args.out}" if ok else "the viewer did not render; see the report above")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
